"""The reader functions of the Argoverse 1 and 2 registry entries: discovery, the split rule, and raw sources ->
recordings with their map keys (paper section IV-A, Table II).

The formats are read by :mod:`~ust_bench.datasets.argoverse.av1` (sequence CSVs) and
:mod:`~ust_bench.datasets.argoverse.av2` (scenario parquet); this module only adapts them to the registry's
:class:`~ust_bench.data.entry.Reader`: each source gives one recording whose ``map_key`` says which lane map it lies
on (AV1: its city; AV2: its log map's path, or ``archive!member``), or the :class:`SkipRecording` its reader raised.
"""

from __future__ import annotations

from typing import Any

from ust_bench.data.archives import ArchiveMember, Source
from ust_bench.data.files import discover_files, file_level_split
from ust_bench.data.windows import Recording
from ust_bench.datasets.argoverse.av1 import read_av1_csv, read_av1_csvs
from ust_bench.datasets.argoverse.av2 import av2_map_path, read_av2_scenario
from ust_bench.errors import SkipRecording


def discover_av1(raw: Any) -> list[Source]:
    """Argoverse 1 sequence CSVs under ``--raw``."""
    return discover_files(raw, "*.csv", "Argoverse 1 CSV")


def discover_av2(raw: Any) -> list[Source]:
    """Argoverse 2 ``scenario_*.parquet`` files under ``--raw``."""
    return discover_files(raw, "scenario_*.parquet", "Argoverse 2 scenario")


def _sequence_key(p: Source) -> tuple[int, str]:
    return (int(p.stem), p.name) if p.stem.isdigit() else (1 << 62, p.name)


def split_files(files: list[Source]) -> dict[str, list[Source]]:
    """The file-level split (:func:`~ust_bench.data.files.file_level_split`), sequences sorted by numeric id.

    The official train/val/test archives are already separate; this split is for a directory of one archive (such
    as the 200 sample CSVs here), so a user can train and validate without another download.
    """
    return file_level_split(files, key=_sequence_key)


def read_av1(path: Source) -> list[Recording]:
    """One AV1 sequence as a recording whose ``map_key`` is its city (may raise ``SkipRecording``)."""
    rec, info = read_av1_csv(path)
    rec.map_key = info.city
    return [rec]


def read_av1_many(paths: list[Source]) -> list[list[Recording] | SkipRecording]:
    """:func:`read_av1` of each source (its recordings, or the :class:`SkipRecording` it raises), from one Arrow
    parse of them all (:func:`~ust_bench.datasets.argoverse.av1.read_av1_csvs`): the same recordings and errors."""
    out: list[list[Recording] | SkipRecording] = []
    for got in read_av1_csvs(paths):
        if isinstance(got, SkipRecording):
            out.append(got)
            continue
        rec, info = got
        rec.map_key = info.city
        out.append([rec])
    return out


def read_av2(path: Source) -> list[Recording]:
    """One AV2 scenario as a recording whose ``map_key`` is its log map's path (or ``archive!member``), if present."""
    rec, _ = read_av2_scenario(path)
    map_file = av2_map_path(path)
    present = map_file is not None and (isinstance(map_file, ArchiveMember) or map_file.is_file())
    rec.map_key = str(map_file) if present else None
    return [rec]
