"""The Argoverse 2 motion-forecasting scenario: ``scenario_<id>.parquet`` (av2-api ``data_schema.py``).

One row per observed (track, timestep); ``timestep`` is the step (0 to 109: 5 s observed and 6 s predicted at
10 Hz) and ``t = timestep * 0.1`` s; positions are map-frame metres; the target is the focal track; the
``object_type`` strings become the integer codes of :data:`AV2_OBJECT_TYPES`. The scenario's log map,
``log_map_archive_<id>.json``, lies beside it (:func:`av2_map_path`; read by :mod:`~.av2_map`).

Track ids become int64 per file (:class:`~.sequence.SequenceInfo`). A scenario whose focal track cannot be predicted
raises :class:`SkipRecording` with its reason. Malformed files raise :class:`~ust_bench.errors.InputError` naming the
file, the 1-based row (first data row = row 1) and the column. Every reader takes a file or an archive member
(:mod:`ust_bench.data.archives`); a scenario read from an archive finds its log map beside it in the same archive
folder.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Final

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from ust_bench.data.archives import ArchiveMember, Source, as_source, read_bytes, sibling
from ust_bench.data.spec import DatasetSpec
from ust_bench.data.windows import Recording
from ust_bench.datasets.argoverse.sequence import SequenceInfo, dictionary_codes
from ust_bench.datasets.argoverse.spec import ARGOVERSE2
from ust_bench.errors import InputError, SkipRecording, first_duplicate, shown

#: AV2 ``object_type`` strings -> raw integer codes (ours; the parquet stores strings). Order of av2-api's
#: ``ObjectType`` enum: dynamic types first, then static, then unknown.
AV2_OBJECT_TYPES: Final[dict[str, int]] = {
    "vehicle": 0,
    "pedestrian": 1,
    "motorcyclist": 2,
    "cyclist": 3,
    "bus": 4,
    "static": 5,
    "background": 6,
    "construction": 7,
    "riderless_bicycle": 8,
    "unknown": 9,
}


#: Columns read, with the Arrow type kind they must have.
AV2_COLUMNS: Final[dict[str, str]] = {
    "track_id": "string",
    "object_type": "string",
    "object_category": "integer",
    "timestep": "integer",
    "position_x": "floating",
    "position_y": "floating",
    "focal_track_id": "string",
    "scenario_id": "string",
    "city": "string",
    "start_timestamp": "number",
}
_KIND = {
    "string": pa.types.is_string,
    "integer": pa.types.is_integer,
    "floating": pa.types.is_floating,
    "number": lambda t: pa.types.is_integer(t) or pa.types.is_floating(t),
}
_NS = 1e-9  # av2 timestamps are nanoseconds


def _first_row(mask: np.ndarray) -> int:
    return int(np.argmax(mask)) + 1  # 1-based data row


def read_av2_scenario(
    path: str | Path | ArchiveMember, spec: DatasetSpec = ARGOVERSE2
) -> tuple[Recording, SequenceInfo]:
    """Read one Argoverse 2 ``scenario_<id>.parquet``.

    Args:
        path: the scenario parquet (columns as in av2-api ``data_schema.py``; a file or an archive member).
        spec: the dataset facts (``dt`` and ``hist_steps``).

    Returns:
        The Recording (``step = timestep``, ``t = timestep * dt`` s, x/y in map metres, ``raw_type`` codes of
        :data:`AV2_OBJECT_TYPES`, ``targets`` = [focal], ``anchors`` = [hist_steps - 1]) and its
        :class:`SequenceInfo` (``t_origin`` is ``start_timestamp`` in seconds).

    Raises:
        InputError: unreadable file, missing, repeated or wrongly typed column, empty table, null/NaN value, a
            timestep outside the scenario's ``hist_steps + fut_steps``, unknown object_type, several scenarios in
            one file, a duplicate (timestep, track_id) row, or a ``map_id`` that is not an integer.
        SkipRecording: the focal track has no rows, or fewer than ``hist_steps`` observed steps.
    """
    path = as_source(path)
    table = _read_av2_table(path)
    x, y, step = _av2_positions_and_steps(path, table, spec.hist_steps + spec.fut_steps)
    track, track_ids, raw_type = _av2_tracks_and_types(path, table, step)
    focal_id = table.column("focal_track_id")[0].as_py()
    if focal_id not in track_ids:
        raise SkipRecording(f"focal track {focal_id} has no rows", path)
    focal = track_ids.index(focal_id)
    th = spec.hist_steps
    observed = int(np.count_nonzero((track == focal) & (step < th)))
    if observed < th:
        raise SkipRecording(f"focal track observed at {observed} of the first {th} steps", path)
    start = float(table.column("start_timestamp")[0].as_py())
    if not np.isfinite(start):
        raise InputError(path, 1, "start_timestamp", f"not a finite number: {shown(start)}")
    uniq_steps = np.unique(step)
    rec = Recording(
        name=str(table.column("scenario_id")[0].as_py()),
        source=path,
        step=step,
        t=step * spec.dt,
        track=track,
        raw_type=raw_type,
        x=x,
        y=y,
        targets=np.array([focal], dtype=np.int64),
        anchors=np.array([th - 1], dtype=np.int64),
    )
    map_id = _map_id(path, table)
    info = SequenceInfo(
        seq_id=rec.name,
        city=str(table.column("city")[0].as_py()),
        track_ids=tuple(track_ids),
        target_track=focal,
        target_id=focal_id,
        t_origin=start * _NS,
        num_steps=len(uniq_steps),
        has_future=bool(uniq_steps.max() >= th),
        map_id=map_id,
    )
    return rec, info


def _map_id(path: Source, table: pa.Table) -> int | None:
    """The scenario's ``map_id`` (None without the column), an integer."""
    if "map_id" not in table.column_names:
        return None
    value = table.column("map_id")[0].as_py()
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, int | float) or not float(value).is_integer():
        raise InputError(path, 1, "map_id", f"expected an integer, got {shown(value)}")
    return int(value)


#: The prefix Arrow puts before why a parquet file cannot be opened (it names the file, as our error does already).
_ARROW_OPEN = re.compile(r"^Could not open Parquet input source '.*?': ", re.DOTALL)


def _read_av2_table(path: Source) -> pa.Table:
    """The scenario's columns, checked for presence, type and nulls."""
    try:
        parquet = pq.ParquetFile(pa.BufferReader(read_bytes(path)) if isinstance(path, ArchiveMember) else path)
        schema = parquet.schema_arrow
        names = schema.names
        missing = [c for c in AV2_COLUMNS if c not in names]
        if missing:
            raise InputError(path, None, missing[0], "missing column")
        twice = [c for c in [*AV2_COLUMNS, "map_id"] if names.count(c) > 1]
        if twice:
            raise InputError(path, None, twice[0], f"{names.count(twice[0])} columns of this name")
        for name, kind in AV2_COLUMNS.items():
            if not _KIND[kind](schema.field(name).type):
                raise InputError(path, None, name, f"expected a {kind} column, got {schema.field(name).type}")
        extra = ["map_id"] if "map_id" in names else []
        table = parquet.read(columns=list(AV2_COLUMNS) + extra)
    except FileNotFoundError:
        raise InputError(path, None, None, "no such file") from None
    except (pa.ArrowException, OSError) as exc:  # ArrowException: every Arrow error (ArrowIOError is an OSError)
        reason = " ".join(_ARROW_OPEN.sub("", str(exc)).split()) or type(exc).__name__  # Arrow's lines, as one
        raise InputError(path, None, None, f"not a readable parquet file: {reason}") from None
    n = table.num_rows
    if n == 0:
        raise InputError(path, None, None, "no rows")
    for name in AV2_COLUMNS:
        col = table.column(name)
        if col.null_count:
            raise InputError(path, _first_row(np.asarray(col.is_null())), name, "null value")
    return table


def _av2_positions_and_steps(
    path: Source, table: pa.Table, num_steps: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """x [R] m, y [R] m, timestep [R] int64, checked finite and in [0, ``num_steps``); one scenario, focal track and
    city."""
    x = table.column("position_x").to_numpy().astype(np.float64)  # [R] m
    y = table.column("position_y").to_numpy().astype(np.float64)  # [R] m
    for name, values in (("position_x", x), ("position_y", y)):
        if not np.isfinite(values).all():
            raise InputError(path, _first_row(~np.isfinite(values)), name, "not a finite number")
    step = table.column("timestep").to_numpy().astype(np.int64)  # [R]
    if (step < 0).any():
        raise InputError(path, _first_row(step < 0), "timestep", "negative timestep")
    if (step >= num_steps).any():
        r = _first_row(step >= num_steps)
        raise InputError(
            path,
            r,
            "timestep",
            f"timestep {step[r - 1]} is past the scenario's {num_steps} steps (0 to {num_steps - 1})",
        )
    for name in ("scenario_id", "focal_track_id", "city"):
        col = table.column(name)
        if pc.count_distinct(col).as_py() != 1:
            first = col[0]
            raise InputError(path, _first_row(~np.asarray(pc.equal(col, first))), name, "differs between rows")
    return x, y, step


def _av2_tracks_and_types(path: Source, table: pa.Table, step: np.ndarray) -> tuple[np.ndarray, list[str], np.ndarray]:
    """(track code [R] int64, track ids, raw type [R] int16), with unknown types and duplicate rows refused."""
    track, track_ids = dictionary_codes(pc.dictionary_encode(table.column("track_id")))
    type_codes, type_names = dictionary_codes(pc.dictionary_encode(table.column("object_type")))
    lut = np.empty(len(type_names), dtype=np.int16)
    for j, v in enumerate(type_names):
        if v not in AV2_OBJECT_TYPES:
            raise InputError(path, _first_row(type_codes == j), "object_type", f"unknown value {shown(v)}")
        lut[j] = AV2_OBJECT_TYPES[v]
    track = track.astype(np.int64)
    dup = first_duplicate(step * len(track_ids) + track)
    if dup is not None:
        r = dup[1]
        raise InputError(path, r + 1, "track_id", f"duplicate row for track {track_ids[track[r]]} at this timestep")
    return track, track_ids, lut[type_codes]


def av2_map_path(scenario_path: str | Path | ArchiveMember) -> Source | None:
    """The ``log_map_archive_<id>.json`` beside a ``scenario_<id>.parquet`` (av2 directory layout).

    Args:
        scenario_path: the scenario parquet, a file or an archive member.

    Returns:
        The map path (it may not exist), or for a member the map member of the same archive folder (None when the
        archive has none).
    """
    p = as_source(scenario_path)
    name = f"log_map_archive_{p.stem.removeprefix('scenario_')}.json"
    return sibling(p, name) if isinstance(p, ArchiveMember) else p.with_name(name)
