"""Parquet point-set shards: conversion, atomic writing, the cache directory and its manifest.

Layout of one prepared dataset (``<cache_root>/<dataset>/v<SCHEMA_VERSION>-<hash>/``)::

    manifest.json            counts, parameters, source files, seconds; written last
    <split>/part-00000.parquet   one row per sample (schema.sample_schema), row groups of ``ROW_GROUP`` samples

The hash covers the schema version, the dataset, every conversion parameter and the identity (path, size,
content digest) of every source file (for an archive member: the archive's, plus the member's name and size), so
changing any of them never reuses a stale cache, and the same files mounted again with new mtimes keep theirs.
Everything is first written to a sibling temporary directory that is renamed into place only when complete: an
interrupted prepare leaves no directory that looks prepared, and preparing the same input again is a no-op. A
prepare killed outright (``kill -9``) cannot clean up its staging directory; the next prepare of the same dataset
removes it once its process is gone (:func:`sweep_stale`).

``prepare`` reads the sources on every core (:func:`~ust_bench.data.pool.ordered_map`): workers read and window
one source each, the parent writes their results in source order, so the shards are the same, byte for byte, for
any number of workers.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import re
import shutil
import time
from collections.abc import Callable, Iterable, Iterator, Mapping
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Final

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from ust_bench.data.archives import Source, identity, prefetch, sort_sources
from ust_bench.data.centerlines import LANE_TABLE_PREFIX, LaneArrays, read_lane_table
from ust_bench.data.pool import chunks, ordered_map, resolve_workers
from ust_bench.data.schema import NUM_POINT_FIELDS, SCHEMA_VERSION, sample_schema
from ust_bench.data.spec import AgentType, DatasetSpec
from ust_bench.data.windows import Recording, SampleArrays, WindowParams, dense_codes, window_recording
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


def source_identity(files: Iterable[Source]) -> list[dict[str, Any]]:
    """Path, size and content digest of each source (:func:`~ust_bench.data.archives.identity`): what the cache key
    and the manifest record."""
    dirs: dict[Path, Path] = {}
    return [identity(p, dirs) for p in files]


#: Windowing fields added after the first caches: recorded only when set.
_OPTIONAL_PARAMS: Final[tuple[str, ...]] = ("max_neighbours",)


def params_payload(params: Any) -> dict[str, Any]:
    """The windowing parameters as the cache key and the manifest record them: every field, except an optional
    one left at None (``max_neighbours``), so that adding such a field keeps the keys of every cache without it."""
    return {k: v for k, v in asdict(params).items() if not (k in _OPTIONAL_PARAMS and v is None)}


def cache_key(
    spec: DatasetSpec,
    params: WindowParams,
    splits: dict[str, list[Source]],
    extra: dict[str, Any] | None = None,
    *,
    identities: dict[Source, dict[str, Any]] | None = None,
) -> str:
    """A hash of everything a prepared dataset depends on: schema, spec, parameters, and which source file (with
    its size and content digest) goes to which split. ``identities`` may give the sources' identities already taken."""
    if identities is not None:
        ident: dict[str, Any] = {s: [identities[p] for p in sort_sources(ps)] for s, ps in sorted(splits.items())}
    else:
        ident = {split: source_identity(sort_sources(paths)) for split, paths in sorted(splits.items())}
    payload = {
        "schema_version": SCHEMA_VERSION,
        "spec": {k: (sorted(v) if isinstance(v, frozenset) else v) for k, v in asdict(spec).items() if k != "type_map"}
        | {"type_map": {str(k): int(v) for k, v in spec.type_map.items()}},
        "params": params_payload(params),
        "extra": extra or {},
        "splits": ident,
    }
    blob = json.dumps(payload, sort_keys=True, default=str).encode()
    return hashlib.sha256(blob).hexdigest()[:16]


def cache_dir(cache_root: Path, spec: DatasetSpec, key: str) -> Path:
    return Path(cache_root) / spec.name / f"v{SCHEMA_VERSION}-{key}"


#: Staging (``.<final>.tmp-<pid>-<ns>``) and swapped-out (``.<final>.old-<pid>``) directories of ``staged_dir``.
_STAGING = re.compile(r"^\..+\.(?:tmp-(?P<tmp>\d+)-\d+|old-(?P<old>\d+))$")


def _pid_alive(pid: int) -> bool:
    """Whether a process ``pid`` exists (signal 0 checks without signalling; another user's process exists too)."""
    if pid <= 0:
        return True  # not ours to judge
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def sweep_stale(dataset_dir: Path) -> list[Path]:
    """Remove the staging directories in ``dataset_dir`` that a killed prepare left, i.e. whose process is gone.

    A staging directory is named after the pid that writes it (:func:`staged_dir`); one whose pid is alive is never
    touched, whatever its age (it may be a prepare running now). The check is by pid on this machine, so a cache
    directory shared by several machines should not be prepared into from more than one at a time.

    Args:
        dataset_dir: ``<cache_root>/<dataset>``.

    Returns:
        The directories removed.
    """
    removed = []
    if not dataset_dir.is_dir():
        return removed
    for entry in dataset_dir.iterdir():
        m = _STAGING.match(entry.name)
        if m is None or not entry.is_dir():
            continue
        pid = int(m.group("tmp") or m.group("old"))
        if not _pid_alive(pid):
            shutil.rmtree(entry, ignore_errors=True)
            removed.append(entry)
    return removed


@contextlib.contextmanager
def staged_dir(final: Path) -> Iterator[Path]:
    """A temporary sibling of ``final`` to write a prepared dataset into.

    On a normal exit it replaces ``final`` in one rename (an existing complete copy is swapped out first); on any
    error it is deleted, with ``final``'s parent if that is left empty, so a failed prepare leaves nothing that
    looks prepared. Staging directories of killed prepares in the same dataset directory are swept first
    (:func:`sweep_stale`).
    """
    final.parent.mkdir(parents=True, exist_ok=True)
    sweep_stale(final.parent)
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


#: A reader's batch form (``Reader.read_many``): sources -> for each, its recordings or the ``SkipRecording`` it raised.
ReadMany = Callable[[list[Source]], list[Iterable[Recording] | SkipRecording]]


@dataclass(frozen=True)
class _Work:
    """What every worker needs to convert one source (inherited by forked workers, never pickled)."""

    spec: DatasetSpec
    read: Callable[..., Iterable[Recording]]
    params: WindowParams
    lanes: Callable[[Recording, SampleArrays, int], pa.Table] | None
    split_aware: bool = False
    train_full_tracks: bool = False
    read_many: ReadMany | None = None


@dataclass
class _Converted:
    """One source, read and windowed by a worker: its samples (and lane rows) per recording, and its counts."""

    skipped: str | None = None
    parts: list[tuple[SampleArrays, pa.Table | None]] = field(default_factory=list)
    recordings: int = 0
    rows: int = 0
    frames: int = 0
    agents: int = 0
    samples: int = 0


def _convert_chunk(work: _Work, tasks: list[tuple[Source, str]]) -> list[_Converted]:
    """Read some (source, split) tasks and window their recordings (in a pool worker, or in the parent with one
    worker): all at once when the reader can (``read_many``), else one by one. Lane rows are numbered from sample 0
    here; the parent shifts them to the split's ``sample_id`` (:func:`_rebase`)."""
    if work.read_many is not None and not work.split_aware:
        read = work.read_many([src for src, _ in tasks])
        return [_window(work, r, split) for r, (_, split) in zip(read, tasks, strict=True)]
    return [_convert(work, task) for task in tasks]


def _convert(work: _Work, task: tuple[Source, str]) -> _Converted:
    """Read one (source, split) and window its recordings."""
    src, split = task
    try:
        recs = work.read(src, split) if work.split_aware else work.read(src)
    except SkipRecording as skip:
        return _Converted(skipped=skip.reason)
    return _window(work, recs, split)


def _window(work: _Work, recs: Iterable[Recording] | SkipRecording, split: str) -> _Converted:
    """One source's recordings (or the reason it was skipped), windowed."""
    if isinstance(recs, SkipRecording):
        return _Converted(skipped=recs.reason)
    out = _Converted()
    frames: set[int] = set()
    agents: set[int] = set()
    full = work.train_full_tracks and split == "train"
    for rec in recs:
        arrays = window_recording(rec, work.spec, work.params, full_tracks=full)
        out.parts.append((arrays, work.lanes(rec, arrays, 0) if work.lanes is not None else None))
        out.samples += len(arrays)
        out.recordings += 1
        out.rows += len(rec)
        frames.update(dense_codes(rec.step)[0].tolist())
        agents.update(dense_codes(rec.track)[0].tolist())
    out.frames, out.agents = len(frames), len(agents)
    return out


def _rebase(lanes: pa.Table | None, first: int) -> pa.Table | None:
    """Lane rows numbered from 0, renumbered from ``first`` (the ``sample_id`` of the recording's first sample)."""
    if lanes is None:
        return None
    i = lanes.schema.get_field_index("sample_id")
    ids = lanes.column(i).to_numpy() + np.int64(first)
    return lanes.set_column(i, lanes.schema.field(i), pa.array(ids, type=pa.int64()))


def prepare(
    spec: DatasetSpec,
    read: Callable[..., Iterable[Recording]],
    splits: dict[str, list[Source]],
    cache_root: Path,
    params: WindowParams,
    *,
    progress: Callable[[Source], None] | None = None,
    extra: dict[str, Any] | None = None,
    force: bool = False,
    lanes: Callable[[Recording, SampleArrays, int], pa.Table] | None = None,
    split_aware: bool = False,
    workers: int | None = None,
    train_full_tracks: bool = False,
    read_many: ReadMany | None = None,
    origins: Mapping[Source, str] | None = None,
) -> tuple[Path, dict[str, Any], bool]:
    """Convert raw sources into shards, once, on every core.

    Sources are read split by split, each split in the order its reader's split rule gives (Argoverse 1: numeric
    sequence order), each by a pool worker (read + window + lane rows), and written by this process in that order,
    so each split's shards hold its sources' samples in that order whatever the number of workers. A compressed tar
    is streamed forward, holding members met out of order (:func:`~ust_bench.data.archives.prefetch`).

    Args:
        spec: dataset facts.
        read: the dataset reader: one raw source -> recordings, a list or an iterator (may raise ``SkipRecording``).
        splits: split name -> raw sources, from the reader's split rule.
        cache_root: where prepared datasets live.
        params: windowing parameters (part of the cache key).
        progress: called in this process after each source, in order, for a progress bar.
        extra: further parameters that change the output (part of the cache key).
        force: rebuild even if a complete cache exists.
        lanes: map hook: (recording, its samples, first sample_id) -> lane table rows (``data/centerlines.py``);
            its parameters must be in ``extra``. It runs in the workers, called with first sample_id 0.
        split_aware: ``read`` takes ``(source, split)`` (a file that gives different recordings to each split).
        workers: processes reading sources; None: every core (``os.cpu_count()``); 1 starts no process.
        train_full_tracks: the ``train`` split also targets every track fully observed over a window
            (:func:`~ust_bench.data.windows.window_recording`); must be in ``extra`` too (the cache key).
        read_many: the reader's batch form (``Reader.read_many``): several sources -> for each, what ``read`` gives
            or the ``SkipRecording`` it raises; each pool task's sources are then read by one call.

    Returns:
        (directory, manifest, reused): ``reused`` is True when a complete cache already existed.
    """
    tasks = [(src, split) for split, paths in splits.items() for src in paths]  # each split in its reader's order
    identities = dict(zip((src for src, _ in tasks), source_identity(src for src, _ in tasks), strict=True))
    key = cache_key(spec, params, splits, extra, identities=identities)
    final = cache_dir(cache_root, spec, key)
    if (final / MANIFEST).is_file() and not force:
        return final, json.loads((final / MANIFEST).read_text()), True
    t_start = time.perf_counter()
    n_workers = min(resolve_workers(workers), max(1, len(tasks)))
    chunk = max(1, min(8, len(tasks) // (16 * n_workers)))  # sources per task (and per read_many); same output
    with staged_dir(final) as tmp:
        # every split asked for exists, possibly empty: the spec's splits first, in its order
        order = [s for s in spec.splits if s in splits] + [s for s in splits if s not in spec.splits]
        writers = {}
        for s in order:
            writers[s] = _SplitWriter(tmp / s, spec, SampleArrays(), lane_tables=[] if lanes is not None else None)
        work = _Work(spec, read, params, lanes, split_aware, train_full_tracks, read_many)
        fetched = prefetch(src for src, _ in tasks)
        items = zip(fetched, (split for _, split in tasks), strict=True)
        converted = ordered_map(_convert_chunk, chunks(items, chunk), workers=n_workers, context=work)
        results = (c for per_chunk in converted for c in per_chunk)
        with contextlib.closing(converted), contextlib.closing(fetched):
            sources, skipped = _write_results(tasks, results, writers, identities, progress, origins)
        split_stats = {}
        for split, writer in writers.items():
            writer.flush()
            split_stats[split] = {
                "files": len(splits.get(split, [])),
                "samples": writer.written,
                "points": writer.points,
                "per_type": writer.per_type or {},
                "parts": writer.parts,
            }
        manifest = _manifest(spec, key, params, extra, split_stats, skipped, sources, time.perf_counter() - t_start)
        (tmp / MANIFEST).write_text(manifest_text(manifest))
    return final, manifest, False


def _write_results(
    tasks: list[tuple[Source, str]],
    results: Iterable[_Converted],
    writers: dict[str, _SplitWriter],
    identities: dict[Source, dict[str, Any]],
    progress: Callable[[Source], None] | None,
    origins: Mapping[Source, str] | None = None,
) -> tuple[list[dict[str, Any]], dict[str, int]]:
    """Write each source's converted samples to its split, in task order, their recordings named
    ``<origin>/<name>`` where ``origins`` gives one; returns the manifest's per-source entries and the skip counts."""
    sources: list[dict[str, Any]] = []
    skipped: dict[str, int] = {}
    for (src, split), res in zip(tasks, results, strict=True):
        ident = identities[src]
        if res.skipped is not None:
            skipped[res.skipped] = skipped.get(res.skipped, 0) + 1
            sources.append(ident | {"split": split, "skipped": res.skipped})
        else:
            writer = writers[split]
            origin = origins.get(src) if origins else None
            for arrays, lane_rows in res.parts:
                if origin is not None:
                    arrays.recording = [f"{origin}/{r}" for r in arrays.recording]
                writer.add(arrays, _rebase(lane_rows, writer.written + len(writer.pending)))
            counts = ("recordings", "rows", "frames", "agents", "samples")
            sources.append(ident | {"split": split} | {k: getattr(res, k) for k in counts})
        if progress:
            progress(src)
    return sources, skipped


def manifest_text(manifest: dict[str, Any]) -> str:
    """The manifest as JSON text: ``json.dumps(manifest, indent=2)``, except that each per-source entry takes one
    line, written by json's C encoder. (The indenting encoder is pure Python, ~65 us per source here: 13 s for
    Argoverse 1's 205,942 training sequences, against ~1 s.) ``json.loads`` of it is the manifest."""
    parts = []
    for key, value in manifest.items():
        if key == "sources" and value:
            rows = ",\n    ".join(json.dumps(s) for s in value)
            parts.append(f"  {json.dumps(key)}: [\n    {rows}\n  ]")
        else:
            parts.append(f"  {json.dumps(key)}: " + json.dumps(value, indent=2).replace("\n", "\n  "))
    return "{\n" + ",\n".join(parts) + "\n}"


def _manifest(
    spec: DatasetSpec,
    key: str,
    params: WindowParams,
    extra: dict[str, Any] | None,
    split_stats: dict[str, Any],
    skipped: dict[str, int],
    sources: list[dict[str, Any]],
    seconds: float,
) -> dict[str, Any]:
    return {
        "dataset": spec.name,
        "schema_version": SCHEMA_VERSION,
        "key": key,
        "params": params_payload(params),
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
        "seconds": round(seconds, 3),
        "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
    }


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
    group: np.ndarray | None = None  # [N] int64 scene id: samples sharing recording and last observed frame

    def __len__(self) -> int:
        return len(self.agent_type)


def _fixed(col: pa.ChunkedArray, width: int, dtype: Any) -> np.ndarray:
    arr = col.combine_chunks() if isinstance(col, pa.ChunkedArray) else col
    return arr.flatten().to_numpy(zero_copy_only=False).astype(dtype, copy=False).reshape(len(arr), width)


def scene_groups(recording: pa.ChunkedArray | pa.Array, frame: np.ndarray) -> np.ndarray:
    """[N] int64 dense scene ids: samples with the same recording and last observed frame share one (a window
    of several targets, e.g. one Social-GAN sequence of ETH/UCY).

    Args:
        recording: [N] recording names.
        frame: [N] frame of each sample's last observed step.
    """
    import pyarrow.compute as pc

    if len(frame) == 0:
        return np.zeros(0, dtype=np.int64)
    rec = recording.combine_chunks() if isinstance(recording, pa.ChunkedArray) else recording
    code = pc.dictionary_encode(rec).indices.to_numpy().astype(np.int64)  # [N]
    frame = np.asarray(frame, dtype=np.int64)
    span = int(frame.max() - frame.min()) + 1
    return np.unique(code * span + (frame - frame.min()), return_inverse=True)[1].astype(np.int64).reshape(-1)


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
        group=scene_groups(table.column("recording"), table.column("frame").to_numpy()),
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
        lanes=_concat_lanes([p.lanes for p in parts]),
        group=_concat_groups([p.group for p in parts]),
    )


def _concat_lanes(parts: list[LaneArrays | None]) -> LaneArrays | None:
    """The lane tables of concatenated splits, each padded to the widest candidate count (None if any lacks one)."""
    if any(p is None for p in parts):
        return None
    width = max(p.lanes.shape[1] for p in parts)  # L
    padded = [np.pad(p.lanes, ((0, 0), (0, width - p.lanes.shape[1]), (0, 0), (0, 0))) for p in parts]  # [N, L, S, 2]
    return LaneArrays(
        lanes=np.concatenate(padded),
        num_lanes=np.concatenate([p.num_lanes for p in parts]),
        oracle=np.concatenate([p.oracle for p in parts]),
        has_oracle=np.concatenate([p.has_oracle for p in parts]),
    )


def _concat_groups(groups: list[np.ndarray | None]) -> np.ndarray | None:
    """Scene ids of concatenated splits, each split's shifted past the previous ones (None if any lacks them)."""
    if any(g is None for g in groups):
        return None
    out, base = [], 0
    for g in groups:
        out.append(g + base)
        base += int(g.max()) + 1 if len(g) else 0
    return np.concatenate(out)
