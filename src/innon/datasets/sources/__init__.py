"""Source converters, one module per source; `SOURCES` maps the CLI name to the converter class."""

from .actionnet import ActionNetSource
from .egodex import EgoDexSource
from .ph2d import PH2DSource

SOURCES = {
    "egodex": EgoDexSource,
    "ph2d": PH2DSource,
    "actionnet": ActionNetSource,
}

__all__ = ["SOURCES", "ActionNetSource", "EgoDexSource", "PH2DSource"]
