"""NGSIM reader (datasets/ngsim/reader.py) and Lane_ID-box windowing (datasets/ngsim/highway.py): hand-written
fixtures, brute-force references, the synthetic highway and the derived I-80 extract."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
import torch

from conftest import manifest_without_timing, prepared_files, require_data
from ust_bench.data.schema import F_HAS_VEL, F_IS_TARGET, F_T, F_TYPE, F_VX, F_VY, F_X, F_Y
from ust_bench.data.windows import SampleArrays, WindowParams, window_recording
from ust_bench.datasets.ngsim.highway import UST180_CONTEXT, UST_CONTEXT, HighwayWindowParams, window_highway_recording
from ust_bench.datasets.ngsim.reader import (
    COLUMNS,
    FEET_TO_M,
    OFFICIAL_NAMES,
    PROTOCOL_FILES,
    SPLITS,
    HighwayRecording,
    NgsimTable,
    dataset_ids,
    iter_recordings,
    read_ngsim,
    read_table,
    split_bounds,
)
from ust_bench.datasets.ngsim.spec import NGSIM
from ust_bench.datasets.ngsim.store import HighwaySampleDataset, prepare_highway, read_highway_split
from ust_bench.datasets.ngsim.synthetic import convert_derived_i80, simulate, write_ngsim, write_raw
from ust_bench.errors import InputError


def _row(veh: int, frame: int, x_ft: float, y_ft: float, lane: int = 2, cls: int = 2) -> list[float]:
    """One raw line's 18 values; only the kept columns matter to the reader."""
    vals = [0.0] * 18
    vals[COLUMNS.index("Vehicle_ID")] = veh
    vals[COLUMNS.index("Frame_ID")] = frame
    vals[COLUMNS.index("Local_X")] = x_ft
    vals[COLUMNS.index("Local_Y")] = y_ft
    vals[COLUMNS.index("Lane_ID")] = lane
    vals[COLUMNS.index("v_Class")] = cls
    return vals


def _write(path: Path, rows: list[list[float]], sep: str = "   ", newline: str = "\n") -> Path:
    lines = [" " + sep.join(f"{v:g}" if v != int(v) else str(int(v)) for v in r) for r in rows]
    path.write_text(newline.join(lines) + newline)
    return path


def _track(veh: int, frames: range, lane: int = 2, y0: float = 0.0, speed_ft: float = 5.0) -> list[list[float]]:
    return [_row(veh, f, 6.0 * lane - 3.0, y0 + speed_ft * (f - frames.start), lane) for f in frames]


def _concat(sa: SampleArrays) -> dict[str, np.ndarray]:
    names = [n for n in SampleArrays.__dataclass_fields__ if n != "recording"]
    return {n: np.concatenate(getattr(sa, n)) if getattr(sa, n) else np.zeros(0) for n in names}


def _window_all(recs: list[HighwayRecording], params: HighwayWindowParams = UST_CONTEXT) -> dict[str, np.ndarray]:
    """Window every recording; returns concatenated columns sorted by (track, frame), plus per-sample points."""
    out = SampleArrays()
    for r in recs:
        out.extend(window_highway_recording(r, params=params))
    cols = _concat(out)
    off = np.concatenate([[0], np.cumsum(cols["num_points"])])
    pts = [cols["points"][off[i] : off[i + 1]] for i in range(len(cols["num_points"]))]
    order = np.lexsort((cols["frame"], cols["track_id"]))
    res = {k: v[order] for k, v in cols.items() if k != "points"}
    res["points"] = [pts[i] for i in order]
    return res


# ----------------------------------------------------------------------------------------------- reader


def test_feet_become_metres_exactly_once(tmp_path: Path) -> None:
    rows = _track(1, range(1, 41), y0=0.0, speed_ft=10.0)  # 10 ft per frame
    rows[0][COLUMNS.index("Local_X")] = 10.0
    t = read_table(_write(tmp_path / "i80-1600-1615.txt", rows))
    assert t.x[0] == pytest.approx(3.048, abs=1e-12)
    assert np.allclose(np.diff(t.y), 10 * FEET_TO_M)
    # Windowed: the first future point (2 frames = 20 ft ahead) is 6.096 m, not converted twice.
    res = _window_all(list(iter_recordings(t)))
    assert len(res["frame"]) > 0
    assert np.allclose(res["fut"][:, 0, 1], 20 * FEET_TO_M, atol=1e-5)
    assert np.allclose(res["hist"][:, 0, 1], -300 * FEET_TO_M, atol=1e-4)  # 30 frames back


def test_whitespace_variants_parse_alike(tmp_path: Path) -> None:
    rows = _track(1, range(1, 35)) + _track(2, range(3, 40), lane=3)
    a = read_table(_write(tmp_path / "a.txt", rows, sep=" "))
    b = read_table(_write(tmp_path / "b.txt", rows, sep=" \t  ", newline="\r\n"))
    text = (tmp_path / "a.txt").read_text().split("\n")
    (tmp_path / "c.txt").write_text("\n\n".join(text))  # blank lines between rows
    c = read_table(tmp_path / "c.txt", block_bytes=64)  # tiny blocks: many block boundaries
    for other in (b, c):
        for f in ("vehicle", "frame", "x", "y", "lane", "v_class", "sample", "split", "segment"):
            assert np.array_equal(getattr(a, f), getattr(other, f)), f
    assert np.array_equal(c.line, 1 + 2 * np.arange(len(c)))  # lines counted with the blanks


def test_unsorted_rows_are_sorted(tmp_path: Path) -> None:
    rows = _track(1, range(1, 35)) + _track(2, range(3, 40), lane=3)
    rng = np.random.default_rng(0)
    shuffled = [rows[i] for i in rng.permutation(len(rows))]
    a = read_table(_write(tmp_path / "a.txt", rows))
    b = read_table(_write(tmp_path / "b.txt", shuffled))
    assert np.array_equal(a.frame, b.frame) and np.array_equal(a.y, b.y) and np.array_equal(a.sample, b.sample)


def test_us101_lanes_clamped_to_6(tmp_path: Path) -> None:
    rows = [_row(1, f, 70.0, f, lane=lane) for f, lane in zip(range(1, 9), (1, 5, 6, 7, 8, 6, 9, 2), strict=True)]
    us = read_table(_write(tmp_path / "us101-0750-0805.txt", rows))
    i80 = read_table(_write(tmp_path / "i80-1600-1615.txt", rows))
    assert us.lane.tolist() == [1, 5, 6, 6, 6, 6, 6, 2]
    assert i80.lane.tolist() == [1, 5, 6, 7, 8, 6, 9, 2]


def test_dataset_ids() -> None:
    paths = [Path(f"/raw/{s}.txt") for s in reversed(PROTOCOL_FILES)] + [Path("/raw/zz.txt"), Path("/raw/aa.txt")]
    ids = dataset_ids(paths)
    assert [ids[Path(f"/raw/{s}.txt")] for s in PROTOCOL_FILES] == [1, 2, 3, 4, 5, 6]
    assert ids[Path("/raw/aa.txt")] == 7 and ids[Path("/raw/zz.txt")] == 8
    official = [Path(f"/dl/{name}.txt") for name in OFFICIAL_NAMES]  # NGSIM's own names, same ids
    assert [dataset_ids(official)[p] for p in official] == [1, 2, 3, 4, 5, 6]
    with pytest.raises(InputError, match='is protocol file "us101-0750-0805" again'):
        dataset_ids([Path("/raw/us101-0750-0805.txt"), Path("/dl/trajectories-0750am-0805am.txt")])


def test_official_us101_name_gets_lane_clamping(tmp_path: Path) -> None:
    rows = [_row(1, f, 70.0, f, lane=lane) for f, lane in zip(range(1, 5), (5, 7, 8, 6), strict=True)]
    official = read_table(_write(tmp_path / "trajectories-0820am-0835am.txt", rows))
    i80 = read_table(_write(tmp_path / "trajectories-0400-0415.txt", rows))
    assert official.dataset_id == 3 and official.lane.tolist() == [5, 6, 6, 6]
    assert i80.dataset_id == 4 and i80.lane.tolist() == [5, 7, 8, 6]


@pytest.mark.parametrize(
    ("max_id", "bounds"),
    [
        (5, (4, 4)),  # round(3.5) = 4 (half away from zero), round(4.0) = 4
        (10, (7, 8)),
        (45, (32, 36)),  # single precision: 0.7f * 45 = 31.5 exactly -> 32 (double gives 31.4999... -> 31)
        (2169, (1518, 1735)),
    ],
)
def test_split_bounds_matlab_rounding(max_id: int, bounds: tuple[int, int]) -> None:
    assert split_bounds(max_id) == bounds


def test_split_by_vehicle_id(tmp_path: Path) -> None:
    rows = [r for v in range(1, 6) for r in _track(v, range(10 * v, 10 * v + 40), lane=1 + v % 3)]
    t = read_table(_write(tmp_path / "x.txt", rows))
    split_of = {int(v): SPLITS[int(s)] for v, s in zip(t.vehicle, t.split, strict=True)}
    assert split_of == {1: "train", 2: "train", 3: "train", 4: "train", 5: "test"}  # max 5 -> bounds (4, 4)
    recs = list(iter_recordings(t))
    assert {r.split for r in recs} == {"train", "test"}
    assert all(set(np.unique(r.track).tolist()) <= ({1, 2, 3, 4} if r.split == "train" else {5}) for r in recs)


def test_frame_jump_splits_segments_and_is_never_bridged(tmp_path: Path) -> None:
    rows = _track(1, range(1, 41)) + [_row(1, f, 3.0, 5.0 * (f - 1)) for f in range(45, 101)]
    t = read_table(_write(tmp_path / "x.txt", rows))
    assert t.segment.tolist() == [0] * 40 + [1] * 56
    # Segment 1 = frames 1..40: samples t with 31 <= t and 40 > t+1; segment 2 = 45..100: 75 <= t <= 98.
    assert t.frame[t.sample].tolist() == list(range(31, 39)) + list(range(75, 99))
    res = _window_all(list(iter_recordings(t)))
    i = int(np.flatnonzero(res["frame"] == 38)[0])
    assert res["fut_mask"][i].tolist() == [True] + [False] * 24  # frame 40 only; 46.. belong to the next segment
    j = int(np.flatnonzero(res["frame"] == 98)[0])
    assert res["fut_mask"][j].tolist() == [True] + [False] * 24
    assert res["hist_mask"].all()


def _expect_error(path: Path, line: int | None, field: str | None, fragment: str) -> None:
    with pytest.raises(InputError) as err:
        read_table(path)
    e = err.value
    assert e.path == path and e.line == line and e.field == field, str(e)
    assert fragment in str(e) and str(path) in str(e)


def test_bad_input_errors(tmp_path: Path) -> None:
    good = _track(1, range(1, 5))
    lines = [" ".join(str(int(v)) if v == int(v) else str(v) for v in r) for r in good]

    def case(name: str, text: str) -> Path:
        p = tmp_path / name
        p.write_text(text)
        return p

    _expect_error(case("short.txt", "\n".join(lines[:2] + [" ".join(lines[2].split()[:17])] + lines[3:])), 3,
                  "Time_Headway", "expected 18")  # fmt: skip
    _expect_error(case("long.txt", "\n".join(lines[:1] + [lines[1] + " 7"])), 2, "column 19", "found 19")
    bad = lines[2].split()
    bad[5] = "12,5"
    _expect_error(case("nonnum.txt", "\n".join(lines[:2] + [" ".join(bad)])), 3, "Local_Y", "not a number")
    bad = lines[1].split()
    bad[4] = "nan"
    _expect_error(case("nan.txt", "\n".join(lines[:1] + [" ".join(bad)])), 2, "Local_X", "not a finite")
    bad[4], bad[16] = "1", "inf"
    _expect_error(case("inf.txt", "\n".join([" ".join(bad)])), 1, "Space_Headway", "not a finite")
    bad = lines[0].split()
    bad[0] = "1.5"
    _expect_error(case("frac.txt", " ".join(bad)), 1, "Vehicle_ID", "integer vehicle id, found 1.5")
    bad = lines[0].split()
    bad[10] = "4"
    _expect_error(case("cls.txt", " ".join(bad)), 1, "v_Class", "truck")
    _expect_error(
        case("dup.txt", "\n".join([*lines, "", lines[1]])), 6, "Frame_ID", "duplicate row for vehicle 1 frame 2"
    )
    _expect_error(case("empty.txt", ""), None, None, "empty file")
    _expect_error(case("blank.txt", "\n  \n\t\n"), None, None, "empty file")
    _expect_error(tmp_path / "missing.txt", None, None, "no such file")
    with pytest.raises(InputError, match="no such directory"):
        list(read_ngsim(tmp_path / "nodir"))
    (tmp_path / "emptydir").mkdir()
    with pytest.raises(InputError, match=r"no NGSIM trajectory files"):
        list(read_ngsim(tmp_path / "emptydir"))
    # An error deep in a large file names the right line across block boundaries.
    many = [r for v in range(1, 40) for r in _track(v, range(1, 60))]
    p = _write(tmp_path / "deep.txt", many)
    text = p.read_text().split("\n")
    text[2000] = text[2000].replace(" ", " x ", 1)
    p.write_text("\n".join(text))
    with pytest.raises(InputError) as err:
        read_table(p, block_bytes=4096)
    assert err.value.line == 2001


# ----------------------------------------------------------------------------------------------- samples


@pytest.fixture(scope="module")
def small_highway(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A small synthetic US-101 file with frame gaps punched into some vehicles."""
    cols = simulate(n_vehicles=90, duration_s=60.0, seed=3)
    veh, frame = cols["Vehicle_ID"], cols["Frame_ID"]
    rng = np.random.default_rng(1)
    drop = np.zeros(len(veh), dtype=bool)
    for v in rng.choice(np.unique(veh), 15, replace=False):
        rows = np.flatnonzero(veh == v)
        if len(rows) > 80:
            start = rows[rng.integers(20, len(rows) - 30)]
            drop[start : start + rng.integers(1, 4)] = True  # a 1-3 frame hole
    kept = {k: c[~drop] for k, c in cols.items()}
    assert drop.sum() > 0 and len(np.unique(frame)) > 100
    return write_raw(kept, tmp_path_factory.mktemp("hw") / "us101-0750-0805.txt")


def _reference_samples(path: Path) -> set[tuple[int, int]]:
    """preprocess_data.m's edge filter, on contiguous segments, by plain Python over the text file."""
    tracks: dict[int, list[int]] = {}
    for line in path.read_text().split("\n"):
        if line.strip():
            v = line.split()
            tracks.setdefault(int(v[0]), []).append(int(v[1]))
    out = set()
    for veh, frames in tracks.items():
        frames.sort()
        segs: list[list[int]] = [[frames[0]]]
        for f in frames[1:]:
            if f == segs[-1][-1] + 1:
                segs[-1].append(f)
            else:
                segs.append([f])
        for seg in segs:
            for t in seg:
                if len(seg) >= 31 and seg[30] <= t and seg[-1] > t + 1:
                    out.add((veh, t))
    return out


def test_sample_rule_matches_reference(small_highway: Path) -> None:
    t = read_table(small_highway)
    got = set(zip(t.vehicle[t.sample].tolist(), t.frame[t.sample].tolist(), strict=True))
    assert got == _reference_samples(small_highway)
    res = _window_all(list(iter_recordings(t, chunk_frames=57)))
    assert set(zip(res["track_id"].tolist(), res["frame"].tolist(), strict=True)) == got
    assert res["hist_mask"].all() and res["fut_mask"][:, 0].all()


def _reference_context(t: NgsimTable, i_rows: np.ndarray, rng_m: float) -> list[np.ndarray]:
    """Brute-force context of table rows: other vehicles of the same split, same parity, in the history window,
    own or adjacent lane (per point), |dy| < range. Returns per-sample [n, 7] (t, x, y, vx, vy, has_vel, type)."""
    by_vf = {(int(v), int(f)): r for r, (v, f) in enumerate(zip(t.vehicle, t.frame, strict=True))}
    type_of = {1: 4.0, 2: 1.0, 3: 2.0}

    def vel(r: int, slot: int) -> tuple[float, float, float]:
        v, f, s = int(t.vehicle[r]), int(t.frame[r]), int(t.segment[r])
        prev, nxt = by_vf.get((v, f - 2)), by_vf.get((v, f + 2))
        prev = prev if prev is not None and int(t.segment[prev]) == s and slot > 0 else None
        nxt = nxt if nxt is not None and int(t.segment[nxt]) == s and slot < 15 else None
        a, b = (prev, r) if prev is not None else (r, nxt) if nxt is not None else (None, None)
        if a is None:
            return 0.0, 0.0, 0.0
        dt = t.frame[b] * 0.1 - t.frame[a] * 0.1
        return (t.x[b] - t.x[a]) / dt, (t.y[b] - t.y[a]) / dt, 1.0

    out = []
    for i in i_rows:
        v0, f0, lane0, x0, y0, sp = t.vehicle[i], t.frame[i], int(t.lane[i]), t.x[i], t.y[i], t.split[i]
        pts = []
        for r in range(len(t)):
            f = t.frame[r]
            if t.vehicle[r] == v0 or t.split[r] != sp or (f0 - f) % 2 or not 0 <= f0 - f <= 30:
                continue
            if abs(int(t.lane[r]) - lane0) > 1 or not abs(t.y[r] - y0) < rng_m:
                continue
            vx, vy, hv = vel(r, 15 - (f0 - f) // 2)
            pts.append((f * 0.1 - f0 * 0.1, t.x[r] - x0, t.y[r] - y0, vx, vy, hv, type_of[int(t.v_class[r])]))
        out.append(np.array(sorted(pts), dtype=np.float32).reshape(-1, 7))
    return out


@pytest.mark.parametrize("params", [UST_CONTEXT, UST180_CONTEXT], ids=["ust90", "ust180"])
def test_context_matches_brute_force(small_highway: Path, params: HighwayWindowParams) -> None:
    t = read_table(small_highway)
    res = _window_all(list(iter_recordings(t, chunk_frames=61)), params)
    row_of = {(int(v), int(f)): r for r, (v, f) in enumerate(zip(t.vehicle, t.frame, strict=True))}
    pick = np.random.default_rng(0).choice(len(res["frame"]), 60, replace=False)
    rows = np.array([row_of[(int(res["track_id"][j]), int(res["frame"][j]))] for j in pick])
    ref = _reference_context(t, rows, params.context_range)
    n_ctx = 0
    for j, want in zip(pick, ref, strict=True):
        pts = res["points"][j]
        ctx = pts[pts[:, F_IS_TARGET] == 0]
        got = ctx[:, [F_T, F_X, F_Y, F_VX, F_VY, F_HAS_VEL, F_TYPE]]
        got = got[np.lexsort(got.T[::-1])]
        assert got.shape == want.shape
        assert np.allclose(got, want, atol=1e-4), j
        n_ctx += len(got)
        tgt = pts[pts[:, F_IS_TARGET] == 1]
        assert len(tgt) == 16 and np.allclose(tgt[-1, [F_X, F_Y, F_T]], 0.0) and np.all(np.diff(tgt[:, F_T]) > 0)
        assert np.allclose(tgt[:, [F_X, F_Y]], res["hist"][j])
    assert n_ctx > 100


def test_wider_range_is_a_superset(small_highway: Path) -> None:
    recs = list(iter_recordings(read_table(small_highway)))
    a, b = _window_all(recs, UST_CONTEXT), _window_all(recs, UST180_CONTEXT)
    assert np.array_equal(a["frame"], b["frame"])
    assert np.all(b["num_points"] >= a["num_points"]) and b["num_points"].sum() > 1.3 * a["num_points"].sum()
    far = np.concatenate(
        [p[(np.abs(p[:, F_Y]) >= UST_CONTEXT.context_range) & (p[:, F_IS_TARGET] == 0)] for p in b["points"]]
    )
    assert len(far) > 0 and np.all(np.abs(far[:, F_Y]) < UST180_CONTEXT.context_range + 1e-5)  # float32


def test_chunking_and_row_subsets_do_not_change_samples(small_highway: Path) -> None:
    t = read_table(small_highway)
    a = _window_all(list(iter_recordings(t, chunk_frames=33)))
    b = _window_all(list(iter_recordings(t, chunk_frames=100000)))
    for k in ("track_id", "frame", "num_points", "hist", "fut", "fut_mask", "origin"):
        assert np.array_equal(a[k], b[k]), k
    assert all(np.array_equal(p, q) for p, q in zip(a["points"], b["points"], strict=True))
    rec = next(iter_recordings(t, chunk_frames=100000))
    rows = np.flatnonzero(rec.sample)[::7]
    whole = _concat(window_highway_recording(rec))
    part = _concat(window_highway_recording(rec, rows=rows, params=HighwayWindowParams(batch_size=5)))
    sel = np.isin(np.flatnonzero(rec.sample), rows)
    assert np.array_equal(whole["frame"][sel], part["frame"]) and np.array_equal(whole["fut"][sel], part["fut"])


def test_target_history_matches_generic_windowing(tmp_path: Path) -> None:
    """Without frame holes, the target's own points equal those of the generic windows.py on the same rows."""
    path = write_ngsim(tmp_path, n_vehicles=60, duration_s=40.0, seed=5)
    rec = next(r for r in read_ngsim(path, chunk_frames=100000) if r.split == "train")
    mine = _concat(window_highway_recording(rec))
    gen = window_recording(rec, NGSIM, WindowParams(context_range=0.0))
    g = _concat(gen)
    key_g = {(int(v), int(s)): i for i, (v, s) in enumerate(zip(g["track_id"], g["frame"], strict=True))}
    g_off = np.concatenate([[0], np.cumsum(g["num_points"])])
    m_off = np.concatenate([[0], np.cumsum(mine["num_points"])])
    assert len(mine["frame"]) > 100
    for i in range(0, len(mine["frame"]), 13):
        j = key_g[(int(mine["track_id"][i]), int(mine["frame"][i]) // 2)]
        assert np.allclose(mine["hist"][i], g["hist"][j], atol=1e-5)
        assert np.array_equal(mine["fut_mask"][i], g["fut_mask"][j])
        assert np.allclose(mine["fut"][i], g["fut"][j], atol=1e-5)
        pm = mine["points"][m_off[i] : m_off[i + 1]]
        pg = g["points"][g_off[j] : g_off[j + 1]]
        pg = pg[pg[:, F_IS_TARGET] == 1]
        assert np.allclose(pm[pm[:, F_IS_TARGET] == 1], pg, atol=1e-5)


def test_default_synthetic_file_end_to_end(tmp_path: Path) -> None:
    path = write_ngsim(tmp_path)
    recs = list(read_ngsim(tmp_path))
    assert {r.split for r in recs} == set(SPLITS) and {r.parity for r in recs} == {0, 1}
    assert all(r.dataset_id == 1 and r.source == path for r in recs)
    assert max(int(r.lane.max()) for r in recs) == 6  # ramp lane 7 clamped
    res = _window_all(recs)
    assert len(res["frame"]) > 50_000
    assert np.all(res["heading"] == 0) and np.all(res["num_points"] >= 16)
    assert set(np.unique(res["agent_type"]).tolist()) == {1, 2, 4}  # car, truck, cyclist (motorcycle)


# ----------------------------------------------------------------------------------------------- derived I-80


def test_derived_i80_extract_converts_and_windows(tmp_path: Path) -> None:
    src = require_data("ngsim", "derived_i80_0400-0415_carfollowing", "df.parquet")
    out = convert_derived_i80(src, tmp_path / "i80-0400-0415.txt")
    t = read_table(out)
    assert t.dataset_id == 7 and len(t) == 68_339 and set(np.unique(t.lane).tolist()) == {1, 2, 3}
    df = pq.read_table(src, columns=["vehicle_id", "frame_id", "local_y"])
    veh = df.column("vehicle_id").cast("string").to_numpy().astype(np.int64)
    o = np.lexsort((df.column("frame_id").to_numpy(), veh))
    assert np.allclose(t.y, df.column("local_y").to_numpy()[o], atol=1e-3)  # metres -> feet -> metres
    recs = list(iter_recordings(t))
    res = _window_all(recs)
    assert len(res["frame"]) > 10_000 and res["fut_mask"][:, 0].all()
    assert {r.split for r in recs} == set(SPLITS)


# ----------------------------------------------------------------------------------------------- prepared form


def test_padded_and_mixed_layouts_parse_alike(tmp_path: Path) -> None:
    """NGSIM's own files pad columns with runs of spaces; the fast path must normalise them, also when only a line
    deep in a block is padded (the first line decides the fast path; the rest falls back)."""
    cols = simulate(n_vehicles=30, duration_s=20.0, seed=2)
    a = read_table(write_raw(cols, tmp_path / "a.txt"))
    b = read_table(write_raw(cols, tmp_path / "b.txt", padded=True))
    assert (tmp_path / "b.txt").read_bytes().startswith(b"  1   ")
    lines = (tmp_path / "a.txt").read_bytes().split(b"\n")
    lines[len(lines) // 2] = b"\t" + lines[len(lines) // 2].replace(b" ", b"  ") + b"  \r"
    (tmp_path / "c.txt").write_bytes(b"\n".join(lines))
    c = read_table(tmp_path / "c.txt")
    for other in (b, c):
        for f in ("vehicle", "frame", "x", "y", "lane", "v_class", "line", "sample", "split", "segment"):
            assert np.array_equal(getattr(a, f), getattr(other, f)), f


def test_empty_field_is_a_column_count_error(tmp_path: Path) -> None:
    """A doubled separator must not parse as a missing (NaN) value: 17 values are reported as 17 columns."""
    lines = [" ".join(str(int(v)) for v in r) for r in _track(1, range(1, 5))]
    toks = lines[1].split()
    lines[1] = " ".join(toks[:5]) + "  " + " ".join(toks[6:])  # 17 values, one double space
    p = tmp_path / "gap.txt"
    p.write_text("\n".join(lines) + "\n")
    _expect_error(p, 2, "Time_Headway", "found 17")


def _lazy(directory: Path, split: str | list[str], params: HighwayWindowParams, **kw: object) -> HighwaySampleDataset:
    names = [split] if isinstance(split, str) else split
    return HighwaySampleDataset([read_highway_split(directory, s) for s in names], params, **kw)


@pytest.mark.parametrize("params", [UST_CONTEXT, UST180_CONTEXT], ids=["ust90", "ust180"])
def test_lazy_batches_equal_windowing_everything(
    small_highway: Path, tmp_path: Path, params: HighwayWindowParams
) -> None:
    """Per-batch windowing from the prepared rows gives exactly the samples of windowing whole recordings."""
    directory, manifest, _ = prepare_highway([small_highway], tmp_path, params)
    want = _window_all(list(iter_recordings(read_table(small_highway), splits=["train"], chunk_frames=47)), params)
    key = {(int(v), int(f)): i for i, (v, f) in enumerate(zip(want["track_id"], want["frame"], strict=True))}
    ds = _lazy(directory, "train", params)
    assert len(ds) == len(key) == manifest["splits"]["train"]["samples"]
    idx = np.random.default_rng(0).permutation(len(ds))[:700]  # random order, both parity recordings
    assert len(np.unique(ds.sample_rec[idx])) == 2
    batch = ds.__getitems__(idx)
    assert np.array_equal(batch.sample_id.numpy(), idx)
    meta = ds.meta.take(idx)
    for j, (v, f) in enumerate(zip(meta["track_id"].to_pylist(), meta["frame"].to_pylist(), strict=True)):
        i = key[(v, f)]
        assert np.array_equal(batch.points[batch.point_sample == j].numpy(), want["points"][i]), (v, f)
        for name, field in (("hist", "hist"), ("fut", "fut"), ("fut_mask", "fut_mask"), ("hist_mask", "hist_mask")):
            assert np.array_equal(getattr(batch, name)[j].numpy(), want[field][i]), name
        assert np.array_equal(batch.origin[j].numpy(), want["origin"][i])
        assert int(batch.agent_type[j]) == int(want["agent_type"][i])


def test_prepared_directory_is_shared_counted_once_and_reused(small_highway: Path, tmp_path: Path) -> None:
    table = read_table(small_highway)
    d90, m90, reused = prepare_highway([small_highway], tmp_path, UST_CONTEXT)
    d180, _, reused180 = prepare_highway([small_highway], tmp_path, UST180_CONTEXT)
    assert not reused and reused180 and d90 == d180  # the context box is applied per batch, not stored
    assert m90["totals"]["rows"] == len(table) == sum(m90["splits"][s]["rows"] for s in SPLITS)  # no overlap
    for code, s in enumerate(SPLITS):
        st = m90["splits"][s]
        assert st["samples"] == int(table.sample[table.split == code].sum()) == sum(st["per_type"].values())
        assert {r["parity"] for r in st["recordings"]} == {0, 1}
    other = prepare_highway([small_highway], tmp_path, HighwayWindowParams(min_future=25))[0]
    assert other != d90  # min_future does change which samples are stored
    assert _lazy(other, "test", UST_CONTEXT).__getitems__(np.arange(5)).fut_mask.all()
    every = _lazy(d90, list(SPLITS), UST_CONTEXT)
    assert len(every) == sum(m90["splits"][s]["samples"] for s in SPLITS)
    assert every.meta["sample_id"].to_pylist()[:3] == [0, 1, 2]


def test_prepare_error_leaves_nothing_behind(small_highway: Path, tmp_path: Path) -> None:
    bad = tmp_path / "raw" / "i80-1600-1615.txt"
    bad.parent.mkdir()
    bad.write_text("1 2 3\n")
    cache = tmp_path / "cache"
    with pytest.raises(InputError) as err:
        prepare_highway([small_highway, bad], cache, UST_CONTEXT)
    assert err.value.path == bad and err.value.line == 1
    assert not cache.exists() or not any(cache.rglob("*"))


def test_lazy_rotation_is_a_rigid_scene_rotation(small_highway: Path, tmp_path: Path) -> None:
    directory, _, _ = prepare_highway([small_highway], tmp_path, UST_CONTEXT)
    plain = _lazy(directory, "val", UST_CONTEXT)
    rot = _lazy(directory, "val", UST_CONTEXT, augment_rotation=True, seed=3)
    idx = np.arange(0, len(plain), 5)
    a, b = plain.__getitems__(idx), rot.__getitems__(idx)
    assert not torch.allclose(a.points, b.points)
    assert torch.allclose(a.points[:, [F_X, F_Y]].norm(dim=1), b.points[:, [F_X, F_Y]].norm(dim=1), atol=1e-4)
    fa, fb = a.to_world(a.fut), b.to_world(b.fut)  # to_world undoes the rotation exactly
    m = a.fut_mask
    assert torch.allclose(fa[m], fb[m], atol=1e-4)


def test_prepare_on_workers_gives_the_same_directory_byte_for_byte(small_highway: Path, tmp_path: Path) -> None:
    """Text blocks parsed on two processes (many small blocks, two files) give the one-process output exactly."""
    second = tmp_path / "raw" / "i80-1600-1615.txt"
    second.parent.mkdir()
    second.write_bytes(small_highway.read_bytes())
    files = [small_highway, second]
    seen: dict[int, list[str]] = {1: [], 2: []}
    out = {}
    for workers in (1, 2):
        out[workers], _, _ = prepare_highway(
            files,
            tmp_path / f"w{workers}",
            UST_CONTEXT,
            workers=workers,
            block_bytes=1 << 15,
            progress=lambda src, w=workers: seen[w].append(src.name),
        )
    assert prepared_files(out[2]) == prepared_files(out[1]) and len(prepared_files(out[1])) == 6
    assert manifest_without_timing(out[2]) == manifest_without_timing(out[1])
    assert seen[1] == seen[2] == [small_highway.name, second.name]


def test_a_bad_line_in_a_later_block_is_numbered_alike_by_workers(small_highway: Path, tmp_path: Path) -> None:
    lines = small_highway.read_text().splitlines()
    fields = lines[1999].split()
    fields[COLUMNS.index("Local_Y")] = "12,5"
    lines[1999] = " ".join(fields)
    bad = tmp_path / "us101-0805-0820.txt"
    bad.write_text("\n".join(lines) + "\n")
    messages = set()
    for workers in (1, 2):
        with pytest.raises(InputError) as err:
            read_table(bad, block_bytes=4096, workers=workers)
        messages.add(str(err.value))
    assert messages == {f'{bad}:2000 [Local_Y]: not a number: "12,5"'}
