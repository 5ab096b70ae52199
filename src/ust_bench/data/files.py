"""Finding raw input files: a directory, one file, or a list of files (every reader's ``--raw``)."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any, Final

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


#: The file-level validation split of every dataset that has one: the sorted index i % VAL_EVERY == VAL_OFFSET.
VAL_EVERY: Final[int] = 5
VAL_OFFSET: Final[int] = 2


def file_level_split(files: list[Path], key: Callable[[Path], Any] = lambda p: p.name) -> dict[str, list[Path]]:
    """Deterministic file-level train/val split: sorted by ``key``, index i % 5 == 2 is validation (one in five).

    Whole files go to one side, so windows of one recording never land on both. A single file goes to training.

    Args:
        files: the raw files (or archive members) to split.
        key: the sort key (default: the file name).
    """
    ordered = sorted(files, key=key)
    out: dict[str, list[Path]] = {"train": [], "val": []}
    for i, p in enumerate(ordered):
        out["val" if len(ordered) > 1 and i % VAL_EVERY == VAL_OFFSET else "train"].append(p)
    return out
