"""Finding raw input files: a directory, one file, or a list of files (every reader's ``--raw``)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from ust_bench.errors import InputError


def discover_files(raw: Any, pattern: str, what: str, *, recursive: bool = True) -> list[Path]:
    """The raw files named by ``raw``, sorted.

    Args:
        raw: a directory (searched for ``pattern``), a file, or a list/tuple of files.
        pattern: glob of the raw files, e.g. ``"*.txt"``.
        what: how to name them in an error, e.g. ``"ApolloScape .txt"``.
        recursive: search subdirectories too.

    Raises:
        InputError: a missing file or directory, or a directory without matching files.
    """
    if isinstance(raw, (list, tuple)):
        files = [Path(p) for p in raw]
        for p in files:
            if not p.is_file():
                raise InputError(p, None, None, "no such file")
        return sorted(files)
    raw = Path(raw)
    if raw.is_file():
        return [raw]
    if not raw.is_dir():
        raise InputError(raw, None, None, "no such file" if raw.suffix else "no such directory")
    files = sorted(p for p in (raw.rglob(pattern) if recursive else raw.glob(pattern)) if p.is_file())
    if not files:
        raise InputError(raw, None, None, f"no {what} files ({pattern}) in this directory")
    return files
