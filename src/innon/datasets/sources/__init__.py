"""Source converters, one module per source; `SOURCES` maps the CLI name to the converter class."""

from .actionnet import ActionNetSource
from .aria import AriaSource
from .egodex import EgoDexSource
from .ph2d import PH2DSource
from .visionpro import VisionProSource

SOURCES = {
    "egodex": EgoDexSource,
    "ph2d": PH2DSource,
    "actionnet": ActionNetSource,
    "visionpro": VisionProSource,
    "aria": AriaSource,
}

__all__ = ["SOURCES", "ActionNetSource", "AriaSource", "EgoDexSource", "PH2DSource", "VisionProSource"]
