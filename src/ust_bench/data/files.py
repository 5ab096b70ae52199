"""Finding raw input files: a directory, an archive, one file, or a list of them (every reader's ``--raw``).

Archives (``.zip``, ``.tar``, ``.tar.gz``/``.tgz``, ``.tar.xz``, ``.tar.bz2``) are searched like directories and
yield :class:`~ust_bench.data.archives.ArchiveMember` sources, read in place (:mod:`ust_bench.data.archives`).
"""

from __future__ import annotations

from collections.abc import Callable
from fnmatch import fnmatchcase
from pathlib import Path, PurePosixPath
from typing import Any, Final

from ust_bench.data.archives import ArchiveMember, Source, archive_kind, list_members, sort_sources
from ust_bench.errors import InputError


def _archive_members(archive: Path, pattern: str, what: str, recursive: bool) -> list[ArchiveMember]:
    """An archive's members matching ``pattern`` by base name; without ``recursive``, only those at the top level
    or in one top folder (an archive of a flat directory, ``tar -czf x.tgz folder/``)."""
    found = [
        m
        for m in list_members(archive)
        if fnmatchcase(m.name, pattern) and (recursive or len(PurePosixPath(m.member).parts) <= 2)
    ]
    if not found:
        raise InputError(archive, None, None, f"no {what} files ({pattern}) in this archive")
    return found


def discover_files(raw: Any, pattern: str, what: str, *, recursive: bool = True) -> list[Source]:
    """The raw sources named by ``raw``, sorted (:func:`~ust_bench.data.archives.source_key`).

    Args:
        raw: a directory (searched for ``pattern``), an archive (its members matching ``pattern``), a file, or a
            list/tuple of files and archives.
        pattern: glob of the raw files' base names, e.g. ``"*.txt"``.
        what: how to name them in an error, e.g. ``"ApolloScape .txt"``.
        recursive: search subdirectories too.

    Raises:
        InputError: a missing file or directory, an unreadable archive, or a directory or archive without matching
            files.
    """
    if isinstance(raw, (list, tuple)):
        files: list[Source] = []
        for item in raw:
            if isinstance(item, ArchiveMember):
                files.append(item)
                continue
            p = Path(item)
            if not p.is_file():
                raise InputError(p, None, None, "no such file")
            files.extend(_archive_members(p, pattern, what, recursive) if archive_kind(p) else [p])
        return sort_sources(files)
    raw = Path(raw)
    if raw.is_file():
        return _archive_members(raw, pattern, what, recursive) if archive_kind(raw) else [raw]
    if not raw.is_dir():
        raise InputError(raw, None, None, "no such file" if raw.suffix else "no such directory")
    files = sorted(p for p in (raw.rglob(pattern) if recursive else raw.glob(pattern)) if p.is_file())
    if not files:
        raise InputError(raw, None, None, f"no {what} files ({pattern}) in this directory")
    return files


#: The file-level validation split of every dataset that has one: the sorted index i % VAL_EVERY == VAL_OFFSET.
VAL_EVERY: Final[int] = 5
VAL_OFFSET: Final[int] = 2


def file_level_split(files: list[Source], key: Callable[[Source], Any] = lambda p: p.name) -> dict[str, list[Source]]:
    """Deterministic file-level train/val split: sorted by ``key``, index i % 5 == 2 is validation (one in five).

    Whole files go to one side, so windows of one recording never land on both. A single file goes to training.

    Args:
        files: the raw files (or archive members) to split.
        key: the sort key (default: the file name).
    """
    ordered = sorted(files, key=key)
    out: dict[str, list[Source]] = {"train": [], "val": []}
    for i, p in enumerate(ordered):
        out["val" if len(ordered) > 1 and i % VAL_EVERY == VAL_OFFSET else "train"].append(p)
    return out
