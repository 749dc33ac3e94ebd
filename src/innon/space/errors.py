from __future__ import annotations


class SpaceError(ValueError):
    """Bad input to the human-centric space; the message names the field."""

    def __init__(self, field: str, problem: str, where: str = ""):
        self.field = field
        self.where = where
        prefix = f"{where}: " if where else ""
        super().__init__(f"{prefix}field '{field}': {problem}")
