"""Source converters, one module per source; `SOURCES` maps the CLI name to the converter class."""

from .egodex import EgoDexSource
from .ph2d import PH2DSource

SOURCES = {
    "egodex": EgoDexSource,
    "ph2d": PH2DSource,
}

__all__ = ["SOURCES", "EgoDexSource", "PH2DSource"]
