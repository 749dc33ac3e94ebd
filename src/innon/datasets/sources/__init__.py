"""Source converters, one module per source (`_registry.py` says what makes one); `SOURCES` maps
the CLI name to the converter class, found in this package's files."""

from innon._lazy import lazy_exports

__getattr__, __all__ = lazy_exports(__name__, {"_registry": ("SOURCES", "SourceEntry", "source_entries")})
