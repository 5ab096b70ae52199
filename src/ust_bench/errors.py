"""Errors raised on bad input. The CLI turns them into a one-line message and a non-zero exit."""

from __future__ import annotations

from pathlib import Path


class InputError(ValueError):
    """Bad input: names the file, the 1-based line (or row) and the field that is wrong.

    Args:
        path: the offending file or directory.
        line: 1-based line or row number, or None when the whole file is at fault.
        field: the column or field name, or None.
        message: what is wrong.
    """

    def __init__(self, path: str | Path, line: int | None, field: str | None, message: str) -> None:
        self.path = Path(path)
        self.line = line
        self.field = field
        self.message = message
        where = str(self.path)
        if line is not None:
            where += f":{line}"
        if field is not None:
            where += f" [{field}]"
        super().__init__(f"{where}: {message}")
