"""The one error type for bad input: it names the file, the item and the field."""

from __future__ import annotations


class DataError(ValueError):
    """Bad input data: a malformed file, an unknown scan or viewpoint, a missing feature.

    The message always starts with the file (when there is one), then the item and the field,
    so a user can go straight to the offending line.
    """

    def __init__(self, message: str, *, file: str | None = None, item: str | None = None,
                 field: str | None = None):
        where = []
        if file is not None:
            where.append(str(file))
        if item is not None:
            where.append(f"item {item}")
        if field is not None:
            where.append(f"field '{field}'")
        self.file, self.item, self.field = file, item, field
        super().__init__(f"{': '.join(where)}: {message}" if where else message)
