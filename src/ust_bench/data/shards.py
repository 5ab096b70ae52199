"""Parquet point-set shards: conversion, atomic writing, the cache directory and its manifest.

Layout of one prepared dataset (``<cache_root>/<dataset>/v<SCHEMA_VERSION>-<hash>/``)::

    manifest.json            counts, parameters, source files, seconds; written last
    <split>/part-00000.parquet   one row per sample (schema.sample_schema), row groups of ``ROW_GROUP`` samples

The hash covers the schema version, the dataset, every conversion parameter and the identity (path, size,
mtime) of every source file, so changing any of them never reuses a stale cache. Everything is first written
to a sibling temporary directory that is renamed into place only when complete: an interrupted prepare leaves
no directory that looks prepared, and preparing the same input again is a no-op.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import shutil
import time
from collections.abc import Callable, Iterable, Iterator
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Final

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from ust_bench.data.centerlines import LANE_TABLE_PREFIX, LaneArrays, read_lane_table
from ust_bench.data.schema import NUM_POINT_FIELDS, SCHEMA_VERSION, sample_schema
from ust_bench.data.spec import AgentType, DatasetSpec
from ust_bench.data.windows import Recording, SampleArrays, WindowParams, window_recording
from ust_bench.errors import SkipRecording

ROW_GROUP: Final[int] = 2048  # samples per parquet row group: large enough to decode at >10M points/s
ROWS_PER_FILE: Final[int] = 65536  # samples per part file; bounds the converter's memory
MANIFEST: Final[str] = "manifest.json"
#: Float columns do not repeat, so dictionary encoding only costs decode time; lz4 decodes faster than snappy.
WRITE_OPTIONS: Final[dict[str, Any]] = {
    "row_group_size": ROW_GROUP,
    "use_dictionary": ["recording"],
    "compression": "lz4",
}


def to_table(arrays: SampleArrays, spec: DatasetSpec, first_id: int = 0) -> pa.Table:
    """Pack windowed samples into one arrow table of the shard schema.

    Args:
        arrays: samples from :func:`~ust_bench.data.windows.window_recording`.
        spec: gives Th and Tf for the fixed-size columns.
        first_id: ``sample_id`` of the first row.
    """
    th, tf = spec.hist_steps, spec.fut_steps
    schema = sample_schema(th, tf)
    n = len(arrays)
    if n == 0:
        return schema.empty_table()

    def cat(xs: list[np.ndarray], dtype: Any, shape: tuple[int, ...] = ()) -> np.ndarray:
        return np.concatenate(xs).astype(dtype, copy=False) if xs else np.zeros((0, *shape), dtype=dtype)

    num_points = cat(arrays.num_points, np.int32)
    offsets = np.zeros(n + 1, dtype=np.int32)
    np.cumsum(num_points, out=offsets[1:])
    points = cat(arrays.points, np.float32, (NUM_POINT_FIELDS,)).reshape(-1)
    origin = cat(arrays.origin, np.float64, (2,))
    cols = {
        "sample_id": pa.array(np.arange(first_id, first_id + n, dtype=np.int64)),
        "recording": pa.array(arrays.recording, type=pa.string()),
        "track_id": pa.array(cat(arrays.track_id, np.int64)),
        "frame": pa.array(cat(arrays.frame, np.int64)),
        "agent_type": pa.array(cat(arrays.agent_type, np.int8)),
        "raw_type": pa.array(cat(arrays.raw_type, np.int16)),
        "origin_x": pa.array(origin[:, 0]),
        "origin_y": pa.array(origin[:, 1]),
        "heading": pa.array(cat(arrays.heading, np.float32)),
        "t0": pa.array(cat(arrays.t0, np.float64)),
        "num_points": pa.array(num_points),
        "points": pa.ListArray.from_arrays(pa.array(offsets * NUM_POINT_FIELDS), pa.array(points)),
        "hist": pa.FixedSizeListArray.from_arrays(pa.array(cat(arrays.hist, np.float32).reshape(-1)), 2 * th),
        "hist_mask": pa.FixedSizeListArray.from_arrays(pa.array(cat(arrays.hist_mask, bool).reshape(-1)), th),
        "fut": pa.FixedSizeListArray.from_arrays(pa.array(cat(arrays.fut, np.float32).reshape(-1)), 2 * tf),
        "fut_mask": pa.FixedSizeListArray.from_arrays(pa.array(cat(arrays.fut_mask, bool).reshape(-1)), tf),
    }
    return pa.Table.from_arrays([cols[f.name] for f in schema], schema=schema)


def source_identity(files: Iterable[Path]) -> list[dict[str, Any]]:
    """Path, size and mtime of each source file: what the cache key and the manifest record."""
    out = []
    for p in files:
        st = Path(p).stat()
        out.append({"path": str(Path(p).resolve()), "size": st.st_size, "mtime_ns": st.st_mtime_ns})
    return out


def cache_key(
    spec: DatasetSpec, params: WindowParams, splits: dict[str, list[Path]], extra: dict[str, Any] | None = None
) -> str:
    """A hash of everything a prepared dataset depends on: schema, spec, parameters, and which source file (with
    its size and mtime) goes to which split."""
    payload = {
        "schema_version": SCHEMA_VERSION,
        "spec": {k: (sorted(v) if isinstance(v, frozenset) else v) for k, v in asdict(spec).items() if k != "type_map"}
        | {"type_map": {str(k): int(v) for k, v in spec.type_map.items()}},
        "params": asdict(params),
        "extra": extra or {},
        "splits": {split: source_identity(sorted(paths)) for split, paths in sorted(splits.items())},
    }
    blob = json.dumps(payload, sort_keys=True, default=str).encode()
    return hashlib.sha256(blob).hexdigest()[:16]


def cache_dir(cache_root: Path, spec: DatasetSpec, key: str) -> Path:
    return Path(cache_root) / spec.name / f"v{SCHEMA_VERSION}-{key}"


@contextlib.contextmanager
def staged_dir(final: Path) -> Iterator[Path]:
    """A temporary sibling of ``final`` to write a prepared dataset into.

    On a normal exit it replaces ``final`` in one rename (an existing complete copy is swapped out first); on any
    error it is deleted, with ``final``'s parent if that is left empty, so a failed prepare leaves nothing that
    looks prepared.
    """
    final.parent.mkdir(parents=True, exist_ok=True)
    tmp = final.with_name(f".{final.name}.tmp-{os.getpid()}-{time.monotonic_ns()}")
    try:
        tmp.mkdir()
        yield tmp
        if final.exists():  # force: replace the old complete copy
            old = final.with_name(f".{final.name}.old-{os.getpid()}")
            os.replace(final, old)
            os.replace(tmp, final)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(tmp, final)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        with contextlib.suppress(OSError):
            final.parent.rmdir()  # only if empty: leave nothing behind from a failed first prepare
        raise


@dataclass
class _SplitWriter:
    """Streams one split's samples into part files of at most ROWS_PER_FILE rows."""

    root: Path
    spec: DatasetSpec
    pending: SampleArrays
    written: int = 0
    parts: int = 0
    points: int = 0
    per_type: dict[str, int] | None = None
    lane_tables: list[pa.Table] | None = None

    def add(self, arrays: SampleArrays, lanes: pa.Table | None = None) -> None:
        self.pending.extend(arrays)
        if lanes is not None:
            self.lane_tables = (self.lane_tables or []) + [lanes]
        if len(self.pending) >= ROWS_PER_FILE:
            self.flush()

    def flush(self) -> None:
        if len(self.pending) == 0 and self.parts > 0:
            return
        table = to_table(self.pending, self.spec, first_id=self.written)
        self.root.mkdir(parents=True, exist_ok=True)
        pq.write_table(table, self.root / f"part-{self.parts:05d}.parquet", **WRITE_OPTIONS)
        if self.lane_tables:
            lanes = pa.concat_tables(self.lane_tables)
            if lanes.num_rows != table.num_rows:
                raise RuntimeError(f"lane table has {lanes.num_rows} rows for {table.num_rows} samples")
            pq.write_table(lanes, self.root / f"{LANE_TABLE_PREFIX}-{self.parts:05d}.parquet", **WRITE_OPTIONS)
            self.lane_tables = []
        self.parts += 1
        self.written += table.num_rows
        self.points += int(np.sum(table.column("num_points").to_numpy())) if table.num_rows else 0
        counts = np.bincount(table.column("agent_type").to_numpy(), minlength=len(AgentType))
        self.per_type = self.per_type or {t.name.lower(): 0 for t in AgentType}
        for t in AgentType:
            self.per_type[t.name.lower()] += int(counts[int(t)])
        self.pending = SampleArrays()


def prepare(
    spec: DatasetSpec,
    read: Callable[[Path], Iterable[Recording]],
    splits: dict[str, list[Path]],
    cache_root: Path,
    params: WindowParams,
    *,
    progress: Callable[[Path], None] | None = None,
    extra: dict[str, Any] | None = None,
    force: bool = False,
    lanes: Callable[[Recording, SampleArrays, int], pa.Table] | None = None,
) -> tuple[Path, dict[str, Any], bool]:
    """Convert raw files into shards, once.

    Args:
        spec: dataset facts.
        read: the dataset reader: one raw file -> recordings, a list or an iterator (may raise ``SkipRecording``).
        splits: split name -> raw files, from the reader's split rule.
        cache_root: where prepared datasets live.
        params: windowing parameters (part of the cache key).
        progress: called after each file, for a progress bar.
        extra: further parameters that change the output (part of the cache key).
        force: rebuild even if a complete cache exists.
        lanes: map hook: (recording, its samples, first sample_id) -> lane table rows (``data/centerlines.py``);
            its parameters must be in ``extra``.

    Returns:
        (directory, manifest, reused): ``reused`` is True when a complete cache already existed.
    """
    key = cache_key(spec, params, splits, extra)
    final = cache_dir(cache_root, spec, key)
    if (final / MANIFEST).is_file() and not force:
        return final, json.loads((final / MANIFEST).read_text()), True
    t_start = time.perf_counter()
    sources: list[dict[str, Any]] = []
    skipped: dict[str, int] = {}
    split_stats: dict[str, Any] = {}
    with staged_dir(final) as tmp:
        writers: dict[str, _SplitWriter] = {}

        def writer_for(split: str) -> _SplitWriter:
            if split not in writers:
                writers[split] = _SplitWriter(
                    tmp / split, spec, SampleArrays(), lane_tables=[] if lanes is not None else None
                )
            return writers[split]

        for split in spec.splits:  # every split of the spec that is asked for exists, possibly empty
            if split in splits:
                writer_for(split)
        for split, paths in splits.items():
            writer = writer_for(split)
            for path in paths:
                ident = source_identity([path])[0]
                try:
                    recs = read(path)
                except SkipRecording as skip:
                    skipped[skip.reason] = skipped.get(skip.reason, 0) + 1
                    sources.append(ident | {"split": split, "skipped": skip.reason})
                    if progress:
                        progress(path)
                    continue
                n_samples = rows = n_recs = 0
                frames: set[int] = set()
                agents: set[int] = set()
                for rec in recs:
                    arrays = window_recording(rec, spec, params)
                    first = writer.written + len(writer.pending)
                    writer.add(arrays, lanes(rec, arrays, first) if lanes is not None else None)
                    n_samples += len(arrays)
                    n_recs += 1
                    rows += len(rec)
                    frames.update(np.unique(rec.step).tolist())
                    agents.update(np.unique(rec.track).tolist())
                sources.append(
                    ident
                    | {
                        "split": split,
                        "recordings": n_recs,
                        "rows": rows,
                        "frames": len(frames),
                        "agents": len(agents),
                        "samples": n_samples,
                    }
                )
                if progress:
                    progress(path)
        for split, writer in writers.items():
            writer.flush()
            split_stats[split] = {
                "files": len(splits.get(split, [])),
                "samples": writer.written,
                "points": writer.points,
                "per_type": writer.per_type or {},
                "parts": writer.parts,
            }
        manifest = {
            "dataset": spec.name,
            "schema_version": SCHEMA_VERSION,
            "key": key,
            "params": asdict(params),
            "extra": extra or {},
            "hist_steps": spec.hist_steps,
            "fut_steps": spec.fut_steps,
            "dt": spec.dt,
            "splits": split_stats,
            "skipped": skipped,
            "sources": sources,
            "totals": {
                "files": len(sources),
                "rows": sum(s.get("rows", 0) for s in sources),
                "frames": sum(s.get("frames", 0) for s in sources),
                "agents": sum(s.get("agents", 0) for s in sources),
            },
            "seconds": round(time.perf_counter() - t_start, 3),
            "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        }
        (tmp / MANIFEST).write_text(json.dumps(manifest, indent=2))
    return final, manifest, False


@dataclass
class SplitArrays:
    """One split held in memory as flat numpy arrays (decoded once; batches are gathered from these)."""

    points: np.ndarray  # [Ptot, F] float32
    offsets: np.ndarray  # [N+1] int64 point offsets per sample
    hist: np.ndarray  # [N, Th, 2] float32
    hist_mask: np.ndarray  # [N, Th] bool
    fut: np.ndarray  # [N, Tf, 2] float32
    fut_mask: np.ndarray  # [N, Tf] bool
    agent_type: np.ndarray  # [N] int64
    origin: np.ndarray  # [N, 2] float64
    heading: np.ndarray  # [N] float32
    meta: pa.Table | None  # sample_id, recording, track_id, frame, raw_type, t0 (None for one batch's samples)
    lanes: LaneArrays | None = None  # candidate centerlines, for datasets with maps

    def __len__(self) -> int:
        return len(self.agent_type)


def _fixed(col: pa.ChunkedArray, width: int, dtype: Any) -> np.ndarray:
    arr = col.combine_chunks() if isinstance(col, pa.ChunkedArray) else col
    return arr.flatten().to_numpy(zero_copy_only=False).astype(dtype, copy=False).reshape(len(arr), width)


def read_split(directory: Path, spec: DatasetSpec | None = None) -> SplitArrays:
    """Decode every part file of one split into :class:`SplitArrays`.

    Raises:
        FileNotFoundError: when the split directory holds no part file.
    """
    directory = Path(directory)
    parts = sorted(directory.glob("part-*.parquet"))
    if not parts:
        raise FileNotFoundError(f"{directory}: no shard part files (was the dataset prepared?)")
    table = pa.concat_tables([pq.read_table(p) for p in parts])
    lane_parts = sorted(directory.glob(f"{LANE_TABLE_PREFIX}-*.parquet"))
    lanes = read_lane_table([pq.read_table(p) for p in lane_parts]) if lane_parts else None
    if lanes is not None and len(lanes.num_lanes) != table.num_rows:
        raise ValueError(f"{directory}: lane tables have {len(lanes.num_lanes)} rows for {table.num_rows} samples")
    th = table.schema.field("hist_mask").type.list_size
    tf = table.schema.field("fut_mask").type.list_size
    n = table.num_rows
    pts_col = table.column("points").combine_chunks()
    points = pts_col.flatten().to_numpy(zero_copy_only=False).reshape(-1, NUM_POINT_FIELDS)
    counts = table.column("num_points").to_numpy().astype(np.int64)
    offsets = np.zeros(n + 1, dtype=np.int64)
    np.cumsum(counts, out=offsets[1:])
    return SplitArrays(
        points=points,
        offsets=offsets,
        hist=_fixed(table.column("hist"), 2 * th, np.float32).reshape(n, th, 2),
        hist_mask=_fixed(table.column("hist_mask"), th, bool),
        fut=_fixed(table.column("fut"), 2 * tf, np.float32).reshape(n, tf, 2),
        fut_mask=_fixed(table.column("fut_mask"), tf, bool),
        agent_type=table.column("agent_type").to_numpy().astype(np.int64),
        origin=np.stack([table.column("origin_x").to_numpy(), table.column("origin_y").to_numpy()], axis=1),
        heading=table.column("heading").to_numpy().astype(np.float32),
        meta=table.select(["sample_id", "recording", "track_id", "frame", "raw_type", "t0"]),
        lanes=lanes,
    )


def concat_splits(parts: list[SplitArrays]) -> SplitArrays:
    """Concatenate decoded splits (for ``--split all``)."""
    if len(parts) == 1:
        return parts[0]
    offsets = [parts[0].offsets]
    base = parts[0].offsets[-1]
    for p in parts[1:]:
        offsets.append(p.offsets[1:] + base)
        base += p.offsets[-1]
    return SplitArrays(
        points=np.concatenate([p.points for p in parts]),
        offsets=np.concatenate(offsets),
        hist=np.concatenate([p.hist for p in parts]),
        hist_mask=np.concatenate([p.hist_mask for p in parts]),
        fut=np.concatenate([p.fut for p in parts]),
        fut_mask=np.concatenate([p.fut_mask for p in parts]),
        agent_type=np.concatenate([p.agent_type for p in parts]),
        origin=np.concatenate([p.origin for p in parts]),
        heading=np.concatenate([p.heading for p in parts]),
        meta=pa.concat_tables([p.meta for p in parts]),
    )
