"""Errors raised on bad input. The CLI turns them into a one-line message and a non-zero exit.

The contract every reader keeps: bad input raises :class:`InputError`, never another exception type, and its text
is one line, ``FILE[:LINE] [FIELD]: what is wrong``, that shows offending values as the file has them (``211.5``,
``"abc"``), never as Python reprs (``np.float64(211.5)``, ``'abc'``): :func:`shown` renders them.
"""

from __future__ import annotations

import json
import numbers
import os
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, Final

if TYPE_CHECKING:  # numpy is imported where a reader needs it, not at CLI start-up
    import numpy as np

#: Characters of a shown value at most: a token of binary junk is cut, not printed whole.
SHOWN_CHARS: Final[int] = 40


def _printable(text: str) -> str:
    """``text`` with every unprintable character (controls, line and paragraph separators) escaped as ``\\uXXXX``,
    so it prints as one line and shows what is there."""
    if text.isprintable():
        return text
    return "".join(
        c if c.isprintable() else f"\\u{ord(c):04x}" if ord(c) <= 0xFFFF else f"\\U{ord(c):08x}" for c in text
    )


def shown(value: Any) -> str:
    """A value as an error message shows it: numbers plainly (a numpy scalar as its Python value, ``211.5``), text
    in double quotes with unprintable characters escaped (``"a\\u0000b"``), containers and null as JSON. Text
    longer than :data:`SHOWN_CHARS` characters is cut, with an ellipsis.

    Args:
        value: a token (``str`` or ``bytes``), a number, a JSON value or a numpy scalar.
    """
    if getattr(value, "ndim", None) == 0 and callable(getattr(value, "item", None)):
        value = value.item()  # numpy scalar -> Python number
    if isinstance(value, (bytes, bytearray)):
        value = bytes(value).decode("utf-8", errors="replace")
    if isinstance(value, bool) or value is None:
        return json.dumps(value)
    if isinstance(value, numbers.Integral):
        return str(int(value))
    if isinstance(value, numbers.Real):
        return repr(float(value))  # the shortest form that reads back: 211.5, 1e+34, nan, inf
    if isinstance(value, str):
        cut = value[:SHOWN_CHARS]
        return _printable(json.dumps(cut, ensure_ascii=False)[:-1]) + ("\u2026" if len(value) > len(cut) else "") + '"'
    try:
        text = json.dumps(value, ensure_ascii=False, default=str)
    except (TypeError, ValueError):
        text = json.dumps(str(value), ensure_ascii=False)
    return _printable(text if len(text) <= SHOWN_CHARS else text[:SHOWN_CHARS] + "\u2026")


def one_of(values: Iterable[Any]) -> str:
    """Valid values for an error message: ``AGENT, AV or OTHERS``, ``1, 2 or 3``."""
    items = [str(v) for v in values]
    if len(items) <= 1:
        return items[0] if items else "nothing"
    return ", ".join(items[:-1]) + " or " + items[-1]


class InputError(ValueError):
    """Bad input: names the file, the 1-based line (or row) and the field that is wrong.

    Its text is ``FILE[:LINE] [FIELD]: message`` on one line: unprintable characters, line breaks among them, are
    escaped.

    Args:
        path: the offending file or directory, or an archive member (``archive!member``, kept as its label).
        line: 1-based line or row number, or None when the whole file is at fault.
        field: the column or field name, or None.
        message: what is wrong; values in it are rendered with :func:`shown`.
    """

    def __init__(self, path: object, line: int | None, field: str | None, message: str) -> None:
        self.path = Path(path) if isinstance(path, (str, os.PathLike)) else Path(str(path))
        self.line = None if line is None else int(line)
        self.field = None if field is None else _printable(str(field))
        self.message = _printable(str(message))
        where = _printable(str(self.path))
        if self.line is not None:
            where += f":{self.line}"
        if self.field is not None:
            where += f" [{self.field}]"
        super().__init__(f"{where}: {self.message}")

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
                    raise InputError(path, lineno, fields[col], f"not a number: {shown(tok)}") from None
        raise InputError(path, None, None, "not a table of numbers") from None  # pragma: no cover - never seen
    bad = ~np.isfinite(values)
    if bad.any():
        row, col = (int(v) for v in np.argwhere(bad)[0])
        raise InputError(path, numbered[row][0], fields[col], f"not finite: {shown(values[row, col])}")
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
