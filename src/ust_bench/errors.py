"""Errors raised on bad input. The CLI turns them into a one-line message and a non-zero exit."""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:  # numpy is imported where a reader needs it, not at CLI start-up
    import numpy as np


class InputError(ValueError):
    """Bad input: names the file, the 1-based line (or row) and the field that is wrong.

    Args:
        path: the offending file or directory, or an archive member (``archive!member``, kept as its label).
        line: 1-based line or row number, or None when the whole file is at fault.
        field: the column or field name, or None.
        message: what is wrong.
    """

    def __init__(self, path: object, line: int | None, field: str | None, message: str) -> None:
        self.path = Path(path) if isinstance(path, (str, os.PathLike)) else Path(str(path))
        self.line = line
        self.field = field
        self.message = message
        where = str(self.path)
        if line is not None:
            where += f":{line}"
        if field is not None:
            where += f" [{field}]"
        super().__init__(f"{where}: {message}")

    def __reduce__(self) -> tuple[type, tuple[Path, int | None, str | None, str]]:
        # pickled by its parts (a pool worker's error is re-raised in the parent), not by the formatted message
        return type(self), (self.path, self.line, self.field, self.message)


def first_duplicate(key: np.ndarray) -> tuple[int, int] | None:
    """The rows of the repeated key that sorts first, if any row key repeats (vectorised; for readers' checks).

    Args:
        key: [R] integer key per row, e.g. ``frame * n_tracks + track``.

    Returns:
        (earlier row, later row) of that key in row order, or None when every key is unique.
    """
    import numpy as np

    if len(key) < 2:
        return None
    lo, hi = int(key.min()), int(key.max())
    if hi - lo <= 8 * len(key) + 4096 and np.bincount(key - lo).max() <= 1:  # small key range: count, no sort
        return None
    order = np.argsort(key, kind="stable")  # equal keys keep row order
    dup = np.flatnonzero(key[order][1:] == key[order][:-1])
    if not len(dup):
        return None
    return int(order[dup[0]]), int(order[dup[0] + 1])


def numeric_rows(path: Any, numbered: list[tuple[int, list[str]]], fields: Sequence[str]) -> np.ndarray:
    """Whitespace-split text rows of equal length as numbers, for the readers of text formats.

    Args:
        path: the source, for the error.
        numbered: (1-based line number, tokens) of each data line.
        fields: the column names, for the error.

    Returns:
        [R, C] float64 values.

    Raises:
        InputError: naming the line and field of the first token that is not a number, or of the first value that
            is not finite.
    """
    import numpy as np

    ncols = len(numbered[0][1])
    try:
        values = np.array([t for _, parts in numbered for t in parts], dtype=np.float64).reshape(len(numbered), ncols)
    except ValueError:
        for lineno, parts in numbered:
            for col, tok in enumerate(parts):
                try:
                    float(tok)
                except ValueError:
                    raise InputError(path, lineno, fields[col], f"not a number: {tok!r}") from None
        raise  # pragma: no cover - numpy and float() disagree
    bad = ~np.isfinite(values)
    if bad.any():
        row, col = (int(v) for v in np.argwhere(bad)[0])
        raise InputError(path, numbered[row][0], fields[col], f"not finite: {values[row, col]}")
    return values


class SkipRecording(Exception):  # noqa: N818 - a control-flow signal, not an error
    """A well-formed raw file or recording that yields no sample; the converter counts it in its manifest.

    Args:
        reason: short machine-friendly reason, e.g. ``"no AGENT track"`` (the manifest's key).
        path: the raw file, when known.
    """

    def __init__(self, reason: str, path: object = None) -> None:
        self.reason = reason
        self.path = None if path is None else Path(path) if isinstance(path, (str, os.PathLike)) else Path(str(path))
        super().__init__(reason if path is None else f"{self.path}: skipped: {reason}")

    def __reduce__(self) -> tuple[type, tuple[str, Path | None]]:
        return type(self), (self.reason, self.path)
