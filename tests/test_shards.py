"""Parquet point-set shards (``data/shards.py``): schema, round trip, cache key, atomic and idempotent prepare.

Raw fixtures are tiny ApolloScape-format scenes written to ``tmp_path`` and read by the real reader.
"""

from __future__ import annotations

import json
import os
import time
from dataclasses import fields, replace
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow.parquet as pq
import pytest

from conftest import TIMING_FIELDS, manifest_without_timing, prepared_files, write_scene
from ust_bench.data.pool import can_fork
from ust_bench.data.schema import NUM_POINT_FIELDS, POINT_FIELDS, SCHEMA_VERSION, sample_schema
from ust_bench.data.shards import (
    MANIFEST,
    ROW_GROUP,
    SkipRecording,
    cache_dir,
    cache_key,
    manifest_text,
    prepare,
    read_split,
    to_table,
)
from ust_bench.data.spec import AgentType
from ust_bench.data.windows import Recording, SampleArrays, WindowParams, window_recording
from ust_bench.datasets.apolloscape import reader as apolloscape
from ust_bench.datasets.apolloscape.spec import APOLLOSCAPE
from ust_bench.errors import InputError


@pytest.fixture
def raw_dir(tmp_path: Path) -> Path:
    """Three raw files: sorted index 2 is the validation file."""
    d = tmp_path / "raw"
    d.mkdir()
    for i in range(3):
        write_scene(d / f"result_{i:04d}_1_frame.txt", seed=i)
    return d


def splits_of(raw: Path) -> dict[str, list[Path]]:
    return splits_of_files(apolloscape.discover(raw))


def splits_of_files(files: list[Path]) -> dict[str, list[Path]]:
    return apolloscape.split_files(files)


def windowed(path: Path, params: WindowParams | None = None) -> SampleArrays:
    out = SampleArrays()
    for rec in apolloscape.read(path):
        out.extend(window_recording(rec, APOLLOSCAPE, params or WindowParams()))
    return out


def test_schema_version_and_documented_fields(raw_dir: Path, tmp_path: Path) -> None:
    directory, manifest, _ = prepare(APOLLOSCAPE, apolloscape.read, splits_of(raw_dir), tmp_path / "c", WindowParams())
    assert directory.name.startswith(f"v{SCHEMA_VERSION}-")
    assert manifest["schema_version"] == SCHEMA_VERSION
    part = directory / "train" / "part-00000.parquet"
    schema = pq.read_schema(part)
    assert schema.metadata[b"schema_version"] == str(SCHEMA_VERSION).encode()
    expected = sample_schema(APOLLOSCAPE.hist_steps, APOLLOSCAPE.fut_steps)
    assert schema.names == expected.names
    for f in schema:
        assert f.metadata and f.metadata.get(b"doc"), f"column {f.name} has no doc"
    assert ",".join(POINT_FIELDS).encode() in schema.field("points").metadata[b"doc"]
    assert schema.field("hist").type.list_size == 2 * APOLLOSCAPE.hist_steps
    assert schema.field("fut_mask").type.list_size == APOLLOSCAPE.fut_steps


def test_decode_round_trip_equals_sample_arrays(raw_dir: Path, tmp_path: Path) -> None:
    path = sorted(raw_dir.iterdir())[0]
    arrays = windowed(path, WindowParams(min_future=0))
    assert len(arrays) > 50
    (tmp_path / "s").mkdir()
    pq.write_table(to_table(arrays, APOLLOSCAPE), tmp_path / "s" / "part-00000.parquet", row_group_size=ROW_GROUP)
    got = read_split(tmp_path / "s")
    n = len(arrays)
    assert len(got) == n
    points = np.concatenate(arrays.points)  # [Ptot, F]
    counts = np.concatenate(arrays.num_points)  # [N]
    np.testing.assert_array_equal(got.offsets, np.r_[0, np.cumsum(counts)])
    start = 0
    for i, c in enumerate(counts):  # per-sample slices through the offsets
        np.testing.assert_array_equal(got.points[got.offsets[i] : got.offsets[i + 1]], points[start : start + c])
        start += c
    assert got.points.shape == (int(counts.sum()), NUM_POINT_FIELDS)
    np.testing.assert_array_equal(got.hist, np.concatenate(arrays.hist).astype(np.float32))
    np.testing.assert_array_equal(got.hist_mask, np.concatenate(arrays.hist_mask))
    np.testing.assert_array_equal(got.fut, np.concatenate(arrays.fut).astype(np.float32))
    np.testing.assert_array_equal(got.fut_mask, np.concatenate(arrays.fut_mask))
    np.testing.assert_array_equal(got.agent_type, np.concatenate(arrays.agent_type))
    np.testing.assert_array_equal(got.origin, np.concatenate(arrays.origin))
    np.testing.assert_array_equal(got.heading, np.concatenate(arrays.heading))
    meta = got.meta.to_pydict()
    assert meta["sample_id"] == list(range(n))
    assert meta["recording"] == arrays.recording
    assert meta["track_id"] == np.concatenate(arrays.track_id).tolist()
    assert meta["frame"] == np.concatenate(arrays.frame).tolist()
    assert meta["raw_type"] == np.concatenate(arrays.raw_type).tolist()
    np.testing.assert_array_equal(meta["t0"], np.concatenate(arrays.t0))


def test_empty_samples_make_an_empty_table() -> None:
    table = to_table(SampleArrays(), APOLLOSCAPE)
    assert table.num_rows == 0
    assert table.schema.equals(sample_schema(APOLLOSCAPE.hist_steps, APOLLOSCAPE.fut_steps))


#: A changed value for every field of WindowParams; the test below fails when a field is added without one.
CHANGED: dict[str, Any] = {
    "context_range": 20.0,
    "context_types": (1, 2, 3, 4),
    "align_heading": True,
    "min_heading_disp": 2.0,
    "min_future": 0,
    "stride": 2,
    "full_history_span": False,
    "max_neighbours": 8,
}


def test_every_window_param_has_a_changed_value() -> None:
    assert set(CHANGED) == {f.name for f in fields(WindowParams)}
    for name, value in CHANGED.items():
        assert getattr(WindowParams(), name) != value


@pytest.mark.parametrize("name", sorted(CHANGED))
def test_cache_key_changes_with_every_window_param(raw_dir: Path, name: str) -> None:
    splits = splits_of(raw_dir)
    base = WindowParams()
    changed = replace(base, **{name: CHANGED[name]})
    assert cache_key(APOLLOSCAPE, changed, splits) != cache_key(APOLLOSCAPE, base, splits)
    assert cache_key(APOLLOSCAPE, base, splits) == cache_key(APOLLOSCAPE, WindowParams(), splits)  # deterministic


def test_changed_param_never_reuses_the_cache(raw_dir: Path, tmp_path: Path) -> None:
    root = tmp_path / "c"
    d1, m1, r1 = prepare(APOLLOSCAPE, apolloscape.read, splits_of(raw_dir), root, WindowParams())
    d2, m2, r2 = prepare(APOLLOSCAPE, apolloscape.read, splits_of(raw_dir), root, WindowParams(context_range=5.0))
    assert not r1 and not r2 and d1 != d2
    assert m2["params"]["context_range"] == 5.0
    assert m2["splits"]["train"]["points"] < m1["splits"]["train"]["points"]  # fewer neighbours in 5 m


def test_cache_key_changes_with_spec_and_source_files(raw_dir: Path, tmp_path: Path) -> None:
    splits = splits_of(raw_dir)
    files = apolloscape.discover(raw_dir)
    key = cache_key(APOLLOSCAPE, WindowParams(), splits)
    assert cache_key(replace(APOLLOSCAPE, fut_steps=5), WindowParams(), splits) != key
    assert cache_key(APOLLOSCAPE, WindowParams(), splits_of_files(files[:2])) != key
    assert cache_key(APOLLOSCAPE, WindowParams(), splits, extra={"reader": 2}) != key
    root = tmp_path / "c"
    d1, _, _ = prepare(APOLLOSCAPE, apolloscape.read, splits_of(raw_dir), root, WindowParams())
    # rewrite one source with other content (different size, later mtime)
    st = files[0].stat()
    write_scene(files[0], seed=99, n_frames=31)
    os.utime(files[0], ns=(st.st_atime_ns, st.st_mtime_ns + 10**9))
    assert cache_key(APOLLOSCAPE, WindowParams(), splits) != key
    d2, _, reused = prepare(APOLLOSCAPE, apolloscape.read, splits_of(raw_dir), root, WindowParams())
    assert not reused and d2 != d1


def test_the_same_content_with_a_new_mtime_or_an_edit_of_the_same_size(raw_dir: Path, tmp_path: Path) -> None:
    """The key follows content: files copied or mounted again (new mtimes) keep their prepared data, and an edit
    that keeps the size is a new cache."""
    splits = splits_of(raw_dir)
    files = apolloscape.discover(raw_dir)
    root = tmp_path / "c"
    d1, _, _ = prepare(APOLLOSCAPE, apolloscape.read, splits, root, WindowParams())
    key = cache_key(APOLLOSCAPE, WindowParams(), splits)
    for f in files:
        st = f.stat()
        os.utime(f, ns=(st.st_atime_ns, st.st_mtime_ns + 10**9))
    assert cache_key(APOLLOSCAPE, WindowParams(), splits) == key
    d2, _, reused = prepare(APOLLOSCAPE, apolloscape.read, splits, root, WindowParams())
    assert reused and d2 == d1
    text = files[0].read_text()
    files[0].write_text(text.replace("1", "2", 1))  # one digit: the same size, another content
    assert files[0].stat().st_size == len(text.encode()) and cache_key(APOLLOSCAPE, WindowParams(), splits) != key


def test_cache_key_changes_with_split_assignment(raw_dir: Path, tmp_path: Path) -> None:
    """The same files split differently are a different prepared dataset (the key hashes split -> files)."""
    files = apolloscape.discover(raw_dir)
    root = tmp_path / "c"
    d1, _, _ = prepare(APOLLOSCAPE, apolloscape.read, {"train": files, "val": []}, root, WindowParams())
    d2, m2, reused = prepare(
        APOLLOSCAPE, apolloscape.read, {"train": files[1:], "val": files[:1]}, root, WindowParams()
    )
    assert not reused and d2 != d1
    assert m2["splits"]["val"]["files"] == 1


class CountingReader:
    """The real ApolloScape reader, counting calls and optionally raising on the n-th file."""

    def __init__(self, fail_on: int | None = None, exc: BaseException | None = None) -> None:
        self.calls = 0
        self.fail_on = fail_on
        self.exc = exc

    def __call__(self, path: Path) -> list[Recording]:
        self.calls += 1
        if self.fail_on is not None and self.calls == self.fail_on:
            assert self.exc is not None
            raise self.exc
        return apolloscape.read(path)


def test_prepare_twice_is_a_no_op(raw_dir: Path, tmp_path: Path) -> None:
    root = tmp_path / "c"
    first = CountingReader()  # counts in this process: no pool workers
    d1, m1, r1 = prepare(APOLLOSCAPE, first, splits_of(raw_dir), root, WindowParams(), workers=1)
    assert not r1 and first.calls == 3
    part = d1 / "train" / "part-00000.parquet"
    mtime = part.stat().st_mtime_ns
    second = CountingReader()
    t0 = time.perf_counter()
    d2, m2, r2 = prepare(APOLLOSCAPE, second, splits_of(raw_dir), root, WindowParams())
    assert time.perf_counter() - t0 < 0.5
    assert r2 and d2 == d1 and m2 == m1
    assert second.calls == 0  # nothing was read, nothing rewritten
    assert part.stat().st_mtime_ns == mtime
    assert [p.name for p in (root / APOLLOSCAPE.name).iterdir()] == [d1.name]
    d3, _, r3 = prepare(APOLLOSCAPE, CountingReader(), splits_of(raw_dir), root, WindowParams(), force=True)
    assert d3 == d1 and not r3 and (d3 / MANIFEST).is_file()
    assert [p.name for p in (root / APOLLOSCAPE.name).iterdir()] == [d1.name]  # the old copy is gone


@pytest.mark.parametrize("exc", [RuntimeError("disk full"), KeyboardInterrupt()], ids=["error", "interrupt"])
def test_interrupted_prepare_leaves_nothing_complete_looking(raw_dir: Path, tmp_path: Path, exc: BaseException) -> None:
    root = tmp_path / "c"
    splits = splits_of(raw_dir)
    final = cache_dir(root, APOLLOSCAPE, cache_key(APOLLOSCAPE, WindowParams(), splits))
    with pytest.raises(type(exc)):
        prepare(APOLLOSCAPE, CountingReader(fail_on=2, exc=exc), splits, root, WindowParams())
    assert not final.exists()
    assert list(root.rglob(MANIFEST)) == []
    assert list(root.rglob("*.parquet")) == []
    assert [p for p in root.rglob("*") if "tmp" in p.name] == []  # the temporary directory is cleaned up
    # the next prepare starts from scratch and completes
    d, manifest, reused = prepare(APOLLOSCAPE, apolloscape.read, splits, root, WindowParams())
    assert d == final and not reused and manifest["totals"]["files"] == 3


def test_manifest_text_is_the_indented_json_with_one_line_per_source() -> None:
    m = {
        "dataset": "x",
        "splits": {"train": {"files": 2, "per_type": {"car": 3}}},
        "sources": [{"path": '/a \\ "b"\n', "rows": 4}, {"path": "/c", "skipped": "no target"}],
        "seconds": 1.5,
    }
    text = manifest_text(m)
    assert json.loads(text) == m
    lines = text.splitlines()
    assert [json.loads(line.strip().rstrip(",")) for line in lines if line.startswith('    {"path"')] == m["sources"]
    no_sources = {k: v for k, v in m.items() if k != "sources"}
    assert manifest_text(no_sources) == json.dumps(no_sources, indent=2)
    assert json.loads(manifest_text(m | {"sources": []})) == m | {"sources": []}


def test_manifest_counts_equal_decoded_rows(raw_dir: Path, tmp_path: Path) -> None:
    splits = splits_of(raw_dir)
    assert [p.name for p in splits["val"]] == ["result_0002_1_frame.txt"]
    d, m, _ = prepare(APOLLOSCAPE, apolloscape.read, splits, tmp_path / "c", WindowParams())
    assert json.loads((d / MANIFEST).read_text()) == m
    assert m["key"] == d.name.split("-", 1)[1]
    unset = {"max_neighbours"}  # an optional field left at None is not recorded (shards.params_payload)
    assert m["params"] == {f.name: getattr(WindowParams(), f.name) for f in fields(WindowParams) if f.name not in unset}
    for split, paths in splits.items():
        got = read_split(d / split)
        st = m["splits"][split]
        assert st["files"] == len(paths)
        assert st["samples"] == len(got) == pq.read_metadata(d / split / "part-00000.parquet").num_rows
        assert st["points"] == int(got.offsets[-1])
        counts = np.bincount(got.agent_type, minlength=len(AgentType))
        assert st["per_type"] == {t.name.lower(): int(counts[t]) for t in AgentType}
        assert st["per_type"]["other"] == 0  # type 5 is context only
        by_file = {s["path"]: s for s in m["sources"]}
        assert sum(by_file[str(p.resolve())]["samples"] for p in paths) == len(got)
        recs = set(got.meta.column("recording").to_pylist())
        assert recs == {p.stem for p in paths}
    lines = [len(p.read_text().splitlines()) for p in sorted(raw_dir.iterdir())]
    assert m["totals"]["rows"] == sum(lines)
    assert m["totals"]["files"] == 3
    frames = sum(len(np.unique(apolloscape.parse_file(p)[:, 0])) for p in raw_dir.iterdir())
    assert m["totals"]["frames"] == frames
    assert {s["path"] for s in m["sources"]} == {str(p.resolve()) for p in raw_dir.iterdir()}


def test_row_groups_are_row_group_samples(tmp_path: Path) -> None:
    raw = tmp_path / "raw"
    raw.mkdir()
    write_scene(raw / "result_0000_1_frame.txt", n_agents=32, n_frames=100, drop=0.0, seed=3)
    d, m, _ = prepare(APOLLOSCAPE, apolloscape.read, splits_of(raw), tmp_path / "c", WindowParams())
    n = m["splits"]["train"]["samples"]
    assert n > ROW_GROUP  # several row groups
    meta = pq.read_metadata(d / "train" / "part-00000.parquet")
    sizes = [meta.row_group(i).num_rows for i in range(meta.num_row_groups)]
    assert sizes[:-1] == [ROW_GROUP] * (len(sizes) - 1) and 0 < sizes[-1] <= ROW_GROUP
    assert sum(sizes) == n


def test_several_part_files_keep_sample_ids_contiguous(
    raw_dir: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from ust_bench.data import shards

    monkeypatch.setattr(shards, "ROWS_PER_FILE", 100)  # flush after every file's samples
    splits = {"train": apolloscape.discover(raw_dir), "val": []}
    d, m, _ = prepare(APOLLOSCAPE, apolloscape.read, splits, tmp_path / "c", WindowParams(min_future=0))
    parts = sorted((d / "train").glob("part-*.parquet"))
    assert len(parts) == m["splits"]["train"]["parts"] == 3
    got = read_split(d / "train")
    assert got.meta.column("sample_id").to_pylist() == list(range(m["splits"]["train"]["samples"]))
    one_file = read_split_via_table(parts[1])
    np.testing.assert_array_equal(got.points[got.offsets[one_file[0]] : got.offsets[one_file[1]]], one_file[2])
    assert m["splits"]["val"]["files"] == 0 and m["splits"]["val"]["samples"] == 0


def read_split_via_table(part: Path) -> tuple[int, int, np.ndarray]:
    """(first sample id, end sample id, [P, F] points) of one part file, decoded row by row (slow reference)."""
    table = pq.read_table(part)
    ids = table.column("sample_id").to_pylist()
    pts = [np.asarray(p, dtype=np.float32).reshape(-1, NUM_POINT_FIELDS) for p in table.column("points").to_pylist()]
    return ids[0], ids[-1] + 1, np.concatenate(pts)


def test_skipped_recordings_are_counted(raw_dir: Path, tmp_path: Path) -> None:
    files = apolloscape.discover(raw_dir)

    def read(path: Path) -> list[Recording]:
        if path == files[1]:
            raise SkipRecording("too short")
        return apolloscape.read(path)

    _, m, _ = prepare(APOLLOSCAPE, read, {"train": files, "val": []}, tmp_path / "c", WindowParams())
    assert m["skipped"] == {"too short": 1}
    assert [s.get("skipped") for s in m["sources"]] == [None, "too short", None]
    assert m["totals"]["files"] == 3


# ----------------------------------------------------------------------------------------------------------------
# Every core: the same shards for any number of workers; stale staging directories of killed prepares


@pytest.fixture
def many_raw(tmp_path: Path) -> Path:
    """Nine raw files, enough for both workers to get several (index 2 and 7 of the sorted names are validation)."""
    d = tmp_path / "many"
    d.mkdir()
    for i in range(9):
        write_scene(d / f"result_{i:04d}_1_frame.txt", seed=10 + i, n_frames=20 + 3 * i)
    return d


def test_workers_give_the_same_shards_byte_for_byte(many_raw: Path, tmp_path: Path) -> None:
    splits = splits_of(many_raw)
    seen: dict[int, list[str]] = {}
    out = {}
    for workers in (1, 2):
        seen[workers] = []
        out[workers], manifest, _ = prepare(
            APOLLOSCAPE,
            apolloscape.read,
            splits,
            tmp_path / f"w{workers}",
            WindowParams(),
            workers=workers,
            progress=lambda src, w=workers: seen[w].append(src.name),
        )
        assert set(TIMING_FIELDS) <= set(manifest)  # the only fields that may differ
    assert prepared_files(out[2]) == prepared_files(out[1]) and len(prepared_files(out[1])) == 2
    assert manifest_without_timing(out[2]) == manifest_without_timing(out[1])
    in_split_order = [p.name for paths in splits.values() for p in paths]  # each split in its reader's order
    assert seen[1] == seen[2] == in_split_order  # in the parent, in order
    assert sorted(in_split_order) == sorted(p.name for p in many_raw.glob("*.txt"))


def test_a_bad_file_fails_alike_with_workers(many_raw: Path, tmp_path: Path) -> None:
    bad = many_raw / "result_0005_1_frame.txt"
    lines = bad.read_text().splitlines()
    lines[3] = lines[3].replace(lines[3].split()[3], "nan?", 1)
    bad.write_text("\n".join(lines) + "\n")
    messages = []
    for workers in (1, 2):
        with pytest.raises(InputError) as err:
            prepare(APOLLOSCAPE, apolloscape.read, splits_of(many_raw), tmp_path / "c", WindowParams(), workers=workers)
        messages.append(str(err.value))
        assert list((tmp_path / "c").rglob("*")) == []  # nothing left behind
    assert messages[0] == messages[1] == f'{bad}:4 [position_x]: not a number: "nan?"'


_STAGER = """
import sys, time
from pathlib import Path
from ust_bench.data.shards import staged_dir
with staged_dir(Path(sys.argv[1])) as tmp:
    (tmp / "half-written.parquet").write_bytes(b"PAR1")
    print(tmp, flush=True)
    time.sleep(600)
"""


def test_staging_left_by_a_killed_prepare_is_swept_but_a_live_one_is_kept(raw_dir: Path, tmp_path: Path) -> None:
    import signal
    import subprocess
    import sys

    root = tmp_path / "c"
    splits = splits_of(raw_dir)
    final = cache_dir(root, APOLLOSCAPE, cache_key(APOLLOSCAPE, WindowParams(), splits))
    child = subprocess.Popen([sys.executable, "-c", _STAGER, str(final)], stdout=subprocess.PIPE, text=True)
    stale = Path(child.stdout.readline().strip())  # the child is inside staged_dir now
    os.kill(child.pid, signal.SIGKILL)  # kill -9: no cleanup runs
    child.wait()
    child.stdout.close()
    assert stale.is_dir() and stale.name.startswith(f".{final.name}.tmp-{child.pid}-")
    live = final.with_name(f".v{SCHEMA_VERSION}-0123456789abcdef.tmp-{os.getpid()}-1")  # a prepare running now
    live.mkdir()
    old = final.with_name(f".{final.name}.old-{child.pid}")  # a swapped-out copy of the killed prepare
    old.mkdir()
    d, _, reused = prepare(APOLLOSCAPE, apolloscape.read, splits, root, WindowParams(), workers=1)
    assert d == final and not reused
    assert not stale.exists() and not old.exists()
    assert live.is_dir()  # its pid is alive: never touched
    assert sorted(p.name for p in final.parent.iterdir()) == sorted([final.name, live.name])


_FAILING_POOL = """
import sys
from ust_bench.data.pool import ordered_map

def work(context, item):
    if item == 3:
        raise ValueError("bad item")
    return b"x" * (1 << 20)  # results big enough that a worker is often still writing one when item 3 fails

for attempt in range(int(sys.argv[1])):
    try:
        list(ordered_map(work, range(40), workers=2))
    except ValueError:
        pass
    else:
        raise SystemExit("no error")
print("ok")
"""


def test_a_failing_item_never_hangs_the_pool() -> None:
    """The first failing item ends the run with its error, however busy the other workers are.

    Fails on a pool that terminates its workers at once (``Pool.terminate`` in ``Pool.__exit__``): a worker killed
    while it writes its result keeps the result queue's lock, and ``terminate`` then waits forever (the fuzz tests of
    ``prepare`` hung that way now and then). Before the fix this script hung within ten attempts.
    """
    import subprocess
    import sys

    if not can_fork():
        pytest.skip("no fork: the work runs in this process")
    done = subprocess.run([sys.executable, "-c", _FAILING_POOL, "30"], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0 and done.stdout.strip() == "ok", done.stderr
