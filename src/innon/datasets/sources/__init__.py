"""Source converters, one module per source; `SOURCES` maps the CLI name to the converter class."""

from .egodex import EgoDexSource

SOURCES = {
    "egodex": EgoDexSource,
}

__all__ = ["SOURCES", "EgoDexSource"]
