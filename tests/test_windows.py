"""Generic windowing (``data/windows.py``, paper section III-A "Input Representation").

Hand-written recordings on a small toy spec (Th = 3, Tf = 2) so every expected point can be written down: missing
observations stay missing, velocity is a finite difference inside the window, frame gaps are never bridged,
irregular time stamps carry through, the neighbour rule, the target frame and the anchor modes.
"""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
import torch

from ust_bench.data.dataset import PointSetDataset
from ust_bench.data.schema import F_HAS_VEL, F_IS_TARGET, F_T, F_TYPE, F_VX, F_VY, F_X, F_Y, NUM_POINT_FIELDS
from ust_bench.data.shards import to_table
from ust_bench.data.spec import AgentType, DatasetSpec
from ust_bench.data.windows import Recording, SampleArrays, WindowParams, window_recording
from ust_bench.datasets.apolloscape import reader as apolloscape
from ust_bench.datasets.apolloscape.spec import APOLLOSCAPE

#: A toy dataset: 3 observed steps, 2 future steps, 0.5 s apart; types 1 and 3 are targets, 5 is context only.
TOY = DatasetSpec(
    name="toy",
    dt=0.5,
    hist_steps=3,
    fut_steps=2,
    type_map={1: AgentType.CAR, 3: AgentType.PEDESTRIAN, 5: AgentType.OTHER},
    target_types=frozenset({1, 3}),
    splits=("train",),
    min_future=0,
)
ALL = WindowParams(min_future=0)


def make_rec(
    rows: list[tuple[int, int, int, float, float]],
    t: list[float] | None = None,
    *,
    targets: list[int] | None = None,
    anchors: list[int] | None = None,
) -> Recording:
    """A recording from ``(step, track, raw_type, x, y)`` rows; ``t`` defaults to ``step * 0.5`` s."""
    arr = np.array(rows, dtype=np.float64).reshape(-1, 5)
    return Recording(
        name="rec",
        source=Path("rec.txt"),
        step=arr[:, 0].astype(np.int64),
        t=arr[:, 0] * TOY.dt if t is None else np.asarray(t, dtype=np.float64),
        track=arr[:, 1].astype(np.int64),
        raw_type=arr[:, 2].astype(np.int16),
        x=arr[:, 3].copy(),
        y=arr[:, 4].copy(),
        targets=None if targets is None else np.asarray(targets),
        anchors=None if anchors is None else np.asarray(anchors),
    )


def samples(arrays: SampleArrays) -> list[dict[str, object]]:
    """Split the per-window lists of :class:`SampleArrays` into one dict per sample (slow, for checking)."""
    out: list[dict[str, object]] = []
    if len(arrays) == 0:
        return out
    cat = {name: np.concatenate(getattr(arrays, name)) for name in arrays.__dataclass_fields__ if name != "recording"}
    offsets = np.r_[0, np.cumsum(cat["num_points"])]
    for i in range(len(arrays)):
        d: dict[str, object] = {k: v[i] for k, v in cat.items() if k != "points"}
        d["points"] = cat["points"][offsets[i] : offsets[i + 1]]  # [P_i, F]
        out.append(d)
    return out


def one(arrays: SampleArrays, track: int, frame: int) -> dict[str, object]:
    """The unique sample of ``track`` whose history ends at ``frame``."""
    found = [s for s in samples(arrays) if s["track_id"] == track and s["frame"] == frame]
    assert len(found) == 1, f"expected one sample of track {track} at frame {frame}, got {len(found)}"
    return found[0]


def track_points(sample: dict[str, object], raw_xy0: np.ndarray) -> np.ndarray:
    """Rows of a sample whose position (translation-only frame) equals ``raw_xy0`` relative to the origin."""
    pts = sample["points"]
    assert isinstance(pts, np.ndarray)
    hit = np.all(np.isclose(pts[:, [F_X, F_Y]], raw_xy0[None, :], atol=1e-5), axis=1)
    return pts[hit]


def test_missing_observations_stay_missing_no_padding_points() -> None:
    # Target 1 observed at 0, 1, 2; neighbour 2 absent at step 1.
    rec = make_rec(
        [(0, 1, 1, 0.0, 0.0), (1, 1, 1, 1.0, 0.0), (2, 1, 1, 2.0, 0.0), (0, 2, 3, 2.0, 5.0), (2, 2, 3, 3.0, 5.0)]
    )
    s = one(window_recording(rec, TOY, ALL), track=1, frame=2)
    pts = s["points"]
    assert pts.shape == (5, NUM_POINT_FIELDS)  # 3 target points + 2 neighbour points, nothing invented
    assert s["num_points"] == 5
    nb = pts[pts[:, F_IS_TARGET] == 0]
    np.testing.assert_allclose(np.sort(nb[:, F_T]), [-1.0, 0.0])  # no point at t = -0.5
    # both neighbour points are isolated inside the window: no velocity
    np.testing.assert_array_equal(nb[:, F_HAS_VEL], [0.0, 0.0])
    np.testing.assert_array_equal(nb[:, [F_VX, F_VY]], np.zeros((2, 2)))
    # positions are the raw ones, not interpolated (origin = target's last position (2, 0))
    np.testing.assert_allclose(nb[np.argsort(nb[:, F_T])][:, [F_X, F_Y]], [[0.0, 5.0], [1.0, 5.0]])


def test_velocity_is_backward_else_forward_difference_never_from_the_future() -> None:
    rec = make_rec(
        [
            (0, 1, 1, 0.0, 0.0),
            (1, 1, 1, 1.0, 0.0),
            (2, 1, 1, 3.0, 0.0),
            # neighbour 2: missing at 0, so step 1 has only a forward difference
            (1, 2, 3, 10.0, 0.0),
            (2, 2, 3, 10.0, 2.0),
            # neighbour 3: observed at the last history step and in the future only -> no velocity
            (2, 3, 3, 20.0, 0.0),
            (3, 3, 3, 25.0, 0.0),
        ]
    )
    s = one(window_recording(rec, TOY, ALL), track=1, frame=2)
    pts = s["points"]
    tgt = pts[pts[:, F_IS_TARGET] == 1]
    tgt = tgt[np.argsort(tgt[:, F_T])]
    # x = 0, 1, 3 every 0.5 s: forward 2 m/s at the first point, backward 2 and 4 m/s after
    np.testing.assert_allclose(tgt[:, F_VX], [2.0, 2.0, 4.0])
    np.testing.assert_allclose(tgt[:, F_VY], [0.0, 0.0, 0.0])
    np.testing.assert_array_equal(tgt[:, F_HAS_VEL], [1.0, 1.0, 1.0])

    n2 = track_points(s, np.array([10.0 - 3.0, 0.0]))
    np.testing.assert_allclose(n2[0, [F_VX, F_VY, F_HAS_VEL]], [0.0, 4.0, 1.0])  # forward (10,0)->(10,2)
    n2b = track_points(s, np.array([10.0 - 3.0, 2.0]))
    np.testing.assert_allclose(n2b[0, [F_VX, F_VY, F_HAS_VEL]], [0.0, 4.0, 1.0])  # backward, same pair

    n3 = track_points(s, np.array([20.0 - 3.0, 0.0]))
    assert len(n3) == 1
    np.testing.assert_allclose(n3[0, [F_VX, F_VY, F_HAS_VEL]], [0.0, 0.0, 0.0])  # the future is never used
    assert len(pts) == 3 + 2 + 1  # neighbour 3's future observation is not a point


def test_frame_gap_is_missing_frames_not_bridged() -> None:
    # Frames 0, 1, 2 then 5, 6, 7: frames 3 and 4 are missing for every agent.
    frames = [0, 1, 2, 5, 6, 7]
    rec = make_rec([(f, 1, 1, float(f), 0.0) for f in frames])
    arrays = window_recording(rec, TOY, ALL)
    by_frame = {int(s["frame"]): s for s in samples(arrays)}
    assert sorted(by_frame) == frames[2:]  # anchors are the observed steps from s0 + Th - 1 on

    s2 = by_frame[2]  # future frames 3, 4 do not exist
    np.testing.assert_array_equal(s2["fut_mask"], [False, False])
    np.testing.assert_array_equal(s2["fut"], np.zeros((2, 2)))

    s5 = by_frame[5]  # history = frames 3, 4, 5: one point only, never frames 1, 2 shifted in
    np.testing.assert_array_equal(s5["hist_mask"], [False, False, True])
    assert s5["num_points"] == 1
    np.testing.assert_allclose(s5["points"][:, [F_X, F_T, F_HAS_VEL]], [[0.0, 0.0, 0.0]])

    s6 = by_frame[6]  # history = frames 4, 5, 6: velocity at 5 is forward (5 -> 6), not backward from 2
    pts = s6["points"][np.argsort(s6["points"][:, F_T])]
    np.testing.assert_allclose(pts[:, F_T], [-0.5, 0.0])
    np.testing.assert_allclose(pts[:, F_VX], [2.0, 2.0])
    np.testing.assert_array_equal(s6["hist_mask"], [False, True, True])

    s7 = by_frame[7]  # the last frame: nothing after it exists
    np.testing.assert_array_equal(s7["fut_mask"], [False, False])


def test_apolloscape_reader_gap_reaches_windows_as_missing_frames(tmp_path: Path) -> None:
    # The real reader + the real spec: frames 1..6 then 9..24 (frames 7, 8 dropped by the recorder).
    frames = [*range(1, 7), *range(9, 25)]
    lines = [f"{f} 7 3 {0.5 * f:.3f} 2.0 0 0.5 0.5 1.7 0" for f in frames]
    path = tmp_path / "result_0001_1_frame.txt"
    path.write_text("\n".join(lines) + "\n")
    (rec,) = apolloscape.read_train_file(path)
    np.testing.assert_array_equal(rec.step, frames)
    np.testing.assert_allclose(rec.t, np.asarray(frames) * APOLLOSCAPE.dt)
    got = samples(window_recording(rec, APOLLOSCAPE, WindowParams(min_future=0)))
    s = {int(x["frame"]): x for x in got}[6]  # future = frames 7..12, of which 7 and 8 are missing
    np.testing.assert_array_equal(s["fut_mask"], [False, False, True, True, True, True])
    # with the spec's min_future = 6 a future may not contain the gap; a history may, with its true times
    strict = {int(x["frame"]): x for x in samples(window_recording(rec, APOLLOSCAPE, WindowParams()))}
    assert sorted(strict) == list(range(9, 19))
    np.testing.assert_array_equal(strict[9]["hist_mask"], [True, True, True, False, False, True])
    np.testing.assert_allclose(np.sort(strict[9]["points"][:, F_T]), [-2.5, -2.0, -1.5, 0.0])
    np.testing.assert_array_equal(np.sort(strict[9]["points"][:, F_HAS_VEL]), [0.0, 1.0, 1.0, 1.0])


def test_irregular_float_timestamps_carry_through() -> None:
    t = [0.0, 0.37, 1.1, 1.6]
    rec = make_rec([(0, 1, 1, 0.0, 0.0), (1, 1, 1, 0.74, 0.0), (2, 1, 1, 2.2, 0.0), (3, 1, 1, 3.0, 0.0)], t=t)
    s = one(window_recording(rec, TOY, ALL), track=1, frame=2)
    pts = s["points"][np.argsort(s["points"][:, F_T])]
    np.testing.assert_allclose(pts[:, F_T], [-1.1, -0.73, 0.0], rtol=0, atol=1e-6)
    np.testing.assert_allclose(pts[:, F_VX], [0.74 / 0.37, 0.74 / 0.37, 1.46 / 0.73], rtol=1e-6)
    assert s["t0"] == pytest.approx(1.1)


def test_neighbours_within_range_by_closest_history_point() -> None:
    rows = [(s, 1, 1, 0.0, 0.0) for s in range(3)]  # the target sits at the origin
    rows += [(s, 2, 1, 9.9, 0.0) for s in range(3)]  # inside 10 m
    rows += [(s, 3, 1, 10.1, 0.0) for s in range(3)]  # outside at every step
    rows += [(0, 4, 3, 5.0, 0.0), (1, 4, 3, 20.0, 0.0), (2, 4, 3, 30.0, 0.0)]  # closest history point inside
    rows += [(3, 5, 1, 1.0, 1.0)]  # near, but only observed in the future
    rec = make_rec(rows)
    s = one(window_recording(rec, TOY, WindowParams(context_range=10.0, min_future=0)), track=1, frame=2)
    pts = s["points"]
    xs = sorted({round(float(x), 3) for x in pts[:, F_X]})
    assert xs == [0.0, 5.0, 9.9, 20.0, 30.0]  # track 4 keeps all 3 of its history points
    assert s["num_points"] == 3 + 3 + 3
    wide = one(window_recording(rec, TOY, WindowParams(context_range=11.0, min_future=0)), track=1, frame=2)
    assert wide["num_points"] == 3 + 3 + 3 + 3  # track 3 enters at 11 m; track 5 (future only) never does


def test_max_neighbours_keeps_the_nearest_agents_and_the_target() -> None:
    rows = [(s, 1, 1, 0.0, 0.0) for s in range(3)]  # the target at the origin
    rows += [(s, 2, 1, 8.0, 0.0) for s in range(3)]  # third nearest
    rows += [(s, 3, 1, 2.0, 0.0) for s in range(3)]  # nearest
    rows += [(0, 4, 1, 4.0, 0.0), (1, 4, 1, 40.0, 0.0), (2, 4, 1, 40.0, 0.0)]  # second: its closest point counts
    rows += [(s, 5, 1, 60.0, 0.0) for s in range(3)]  # out of range: never context
    rec = make_rec(rows)

    def tracks(n: int | None) -> list[float]:
        s = one(window_recording(rec, TOY, WindowParams(context_range=50.0, min_future=0, max_neighbours=n)), 1, 2)
        return sorted({round(float(x), 3) for x in s["points"][:, F_X] if x not in (40.0,)})

    assert tracks(None) == [0.0, 2.0, 4.0, 8.0]
    assert tracks(2) == [0.0, 2.0, 4.0]
    assert tracks(0) == [0.0]  # the target's own points only, as the context control
    assert tracks(10) == tracks(None)


def test_max_neighbours_left_at_none_keeps_the_cache_key() -> None:
    from ust_bench.data.shards import cache_key

    files = {"train": [], "val": []}
    assert cache_key(TOY, WindowParams(), files) == cache_key(TOY, WindowParams(max_neighbours=None), files)
    assert cache_key(TOY, WindowParams(), files) != cache_key(TOY, WindowParams(max_neighbours=8), files)
    from dataclasses import asdict

    from ust_bench.data.shards import params_payload

    assert (
        "max_neighbours" not in params_payload(WindowParams())
        and len(params_payload(WindowParams())) == len(asdict(WindowParams())) - 1
    )


def test_context_types_filter_keeps_the_target() -> None:
    rows = [(s, 1, 3, 0.0, 0.0) for s in range(3)]  # a pedestrian target
    rows += [(s, 2, 1, 1.0, 0.0) for s in range(3)]  # a car
    rows += [(s, 3, 5, 2.0, 0.0) for s in range(3)]  # an "other"
    rec = make_rec(rows)
    full = one(window_recording(rec, TOY, ALL), track=1, frame=2)
    assert sorted(set(full["points"][:, F_TYPE].tolist())) == [AgentType.CAR, AgentType.PEDESTRIAN, AgentType.OTHER]
    cars = one(window_recording(rec, TOY, replace(ALL, context_types=(1,))), track=1, frame=2)
    # the pedestrian target is not a context type, yet its own points are always in its set
    assert sorted(set(cars["points"][:, F_TYPE].tolist())) == [AgentType.CAR, AgentType.PEDESTRIAN]
    assert cars["num_points"] == 6
    np.testing.assert_array_equal(cars["points"][cars["points"][:, F_TYPE] == AgentType.PEDESTRIAN][:, F_IS_TARGET], 1)
    assert cars["raw_type"] == 3 and cars["agent_type"] == AgentType.PEDESTRIAN


def test_type_five_is_never_a_target_but_is_context() -> None:
    rows = [(s, 1, 1, float(s), 0.0) for s in range(3)] + [(s, 9, 5, 0.0, 1.0) for s in range(3)]
    arrays = window_recording(make_rec(rows), TOY, ALL)
    assert [int(s["track_id"]) for s in samples(arrays)] == [1]
    assert samples(arrays)[0]["num_points"] == 6
    listed = window_recording(make_rec(rows, targets=[9]), TOY, ALL)  # an explicit target list overrides types
    assert [int(s["track_id"]) for s in samples(listed)] == [9]


def straight_line(direction: np.ndarray, start: np.ndarray, steps: int = 5, track: int = 1) -> list[tuple]:
    return [(s, track, 1, *(start + s * direction)) for s in range(steps)]


def test_target_frame_origin_is_last_observed_position() -> None:
    rows = straight_line(np.array([3.0, 4.0]), np.array([100.0, -50.0]))
    rows += [(s, 2, 3, 110.0, -40.0) for s in range(5)]
    s = one(window_recording(make_rec(rows), TOY, ALL), track=1, frame=2)
    np.testing.assert_allclose(s["origin"], [106.0, -42.0])
    assert s["heading"] == 0.0  # translation only by default
    pts = s["points"]
    last = pts[(pts[:, F_IS_TARGET] == 1) & (pts[:, F_T] == 0)]
    np.testing.assert_allclose(last[:, [F_X, F_Y]], [[0.0, 0.0]])
    np.testing.assert_allclose(s["hist"], [[-6.0, -8.0], [-3.0, -4.0], [0.0, 0.0]], atol=1e-5)
    np.testing.assert_allclose(s["fut"], [[3.0, 4.0], [6.0, 8.0]], atol=1e-5)
    np.testing.assert_array_equal(s["hist_mask"], [True, True, True])
    assert int((pts[:, F_IS_TARGET] == 1).sum()) == 3  # the target's own points, and only those, are flagged


def write_split(arrays: SampleArrays, spec: DatasetSpec, directory: Path) -> Path:
    """Write samples as one part file, the way ``shards.prepare`` lays a split out."""
    directory.mkdir(parents=True, exist_ok=True)
    pq.write_table(to_table(arrays, spec), directory / "part-00000.parquet")
    return directory


@pytest.mark.parametrize("align", [False, True])
def test_align_heading_and_round_trip_to_world(tmp_path: Path, align: bool) -> None:
    direction = np.array([3.0, 4.0]) / 5.0
    rows = straight_line(2.0 * direction, np.array([100.0, -50.0]))
    rows += [(s, 2, 3, 90.0 + s, -45.0 + 0.5 * s) for s in range(5)]
    rec = make_rec(rows)
    arrays = window_recording(rec, TOY, replace(ALL, align_heading=align))
    s = one(arrays, track=1, frame=2)
    if align:
        assert s["heading"] == pytest.approx(math.atan2(4.0, 3.0), abs=1e-6)
        np.testing.assert_allclose(s["hist"], [[-4.0, 0.0], [-2.0, 0.0], [0.0, 0.0]], atol=1e-4)  # motion is +x
        np.testing.assert_allclose(s["fut"], [[2.0, 0.0], [4.0, 0.0]], atol=1e-4)
        tgt = s["points"][s["points"][:, F_IS_TARGET] == 1]
        np.testing.assert_allclose(tgt[:, [F_VX, F_VY]], np.tile([4.0, 0.0], (3, 1)), atol=1e-4)  # 2 m / 0.5 s
    ds = PointSetDataset(write_split(arrays, TOY, tmp_path / "train"))
    batch = ds.__getitems__(list(range(len(ds))))
    world_hist = batch.to_world(batch.hist)  # [B, Th, 2]
    world_fut = batch.to_world(batch.fut)  # [B, Tf, 2]
    for b, row in enumerate(samples(arrays)):
        tid, frame = int(row["track_id"]), int(row["frame"])
        truth = {(int(st), int(tr)): (x, y) for st, tr, _, x, y in rows}
        hist_truth = [truth[(f, tid)] for f in range(frame - 2, frame + 1)]
        np.testing.assert_allclose(world_hist[b].numpy(), hist_truth, atol=1e-4)
        fut_mask = batch.fut_mask[b].numpy()  # [Tf]
        fut_truth = [truth[(f, tid)] for f in range(frame + 1, frame + 1 + TOY.fut_steps) if (f, tid) in truth]
        np.testing.assert_allclose(
            world_fut[b][fut_mask].numpy().reshape(-1, 2), np.reshape(fut_truth, (-1, 2)), atol=1e-4
        )
    # points: pad each sample's points to [B, Pmax, 2], map through Batch.to_world, look them up in the raw rows
    counts = torch.bincount(batch.point_sample, minlength=batch.batch_size)  # [B]
    slot = torch.arange(len(batch.points)) - torch.repeat_interleave(torch.cumsum(counts, 0) - counts, counts)  # [P]
    padded = torch.zeros(batch.batch_size, int(counts.max()), 2)  # [B, Pmax, 2]
    padded[batch.point_sample, slot] = batch.points[:, F_X : F_Y + 1]
    world_pts = batch.to_world(padded)[batch.point_sample, slot].numpy()  # [P, 2]
    raw_xy = np.array([(x, y) for *_, x, y in rows])  # [R, 2]
    d = np.hypot(world_pts[:, None, 0] - raw_xy[None, :, 0], world_pts[:, None, 1] - raw_xy[None, :, 1]).min(axis=1)
    assert d.max() < 1e-4


def test_heading_needs_min_displacement() -> None:
    rows = straight_line(np.array([0.1, 0.1]), np.array([0.0, 0.0]))  # 0.28 m over the history
    s = one(window_recording(make_rec(rows), TOY, replace(ALL, align_heading=True)), track=1, frame=2)
    assert s["heading"] == 0.0
    s = one(
        window_recording(make_rec(rows), TOY, replace(ALL, align_heading=True, min_heading_disp=0.2)), track=1, frame=2
    )
    assert s["heading"] == pytest.approx(math.pi / 4, abs=1e-6)


def test_min_future() -> None:
    # track 1 has both future steps, track 2 only the first
    rows = [(s, 1, 1, float(s), 0.0) for s in range(5)] + [(s, 2, 1, float(s), 3.0) for s in range(4)]
    rec = make_rec(rows)

    def at2(params: WindowParams, spec: DatasetSpec = TOY) -> list[int]:
        return sorted(int(s["track_id"]) for s in samples(window_recording(rec, spec, params)) if s["frame"] == 2)

    assert at2(WindowParams(min_future=2)) == [1]
    assert at2(WindowParams(min_future=1)) == [1, 2]
    assert at2(WindowParams(min_future=None), replace(TOY, min_future=2)) == [1]  # None reads the spec
    s = one(window_recording(rec, TOY, WindowParams(min_future=0)), track=2, frame=2)
    np.testing.assert_array_equal(s["fut_mask"], [True, False])
    np.testing.assert_allclose(s["fut"], [[1.0, 0.0], [0.0, 0.0]])  # masked steps are zero


def test_full_history_span_and_stride() -> None:
    rec = make_rec([(s, 1, 1, float(s), 0.0) for s in range(10, 16)])  # steps 10..15
    frames = sorted(int(s["frame"]) for s in samples(window_recording(rec, TOY, ALL)))
    assert frames == [12, 13, 14, 15]  # no history reaching before the first recorded step
    loose = samples(window_recording(rec, TOY, replace(ALL, full_history_span=False)))
    assert sorted(int(s["frame"]) for s in loose) == list(range(10, 16))
    first = [s for s in loose if s["frame"] == 10][0]
    np.testing.assert_array_equal(first["hist_mask"], [False, False, True])
    strided = samples(window_recording(rec, TOY, replace(ALL, stride=2)))
    assert sorted(int(s["frame"]) for s in strided) == [12, 14]


def test_fixed_window_and_explicit_anchors() -> None:
    rows = [(s, 1, 1, float(s), 0.0) for s in range(4, 12)]  # steps 4..11
    fixed = replace(TOY, window="fixed")
    got = samples(window_recording(make_rec(rows), fixed, ALL))
    assert [int(s["frame"]) for s in got] == [4 + TOY.hist_steps - 1]  # one window, ending at step Th - 1
    anchored = samples(window_recording(make_rec(rows, anchors=[7, 11, 99, 0]), TOY, ALL))
    assert sorted(int(s["frame"]) for s in anchored) == [7, 11]  # anchors outside the recording are dropped
    # anchors override full_history_span: an anchor at the first step gives a one-point history
    early = samples(window_recording(make_rec(rows, anchors=[4]), TOY, ALL))
    assert len(early) == 1
    np.testing.assert_array_equal(early[0]["hist_mask"], [False, False, True])


def test_empty_recording_and_anchor_without_target() -> None:
    assert len(window_recording(make_rec([]), TOY, ALL)) == 0
    only_context = make_rec([(s, 1, 5, 0.0, 0.0) for s in range(5)])
    assert len(window_recording(only_context, TOY, ALL)) == 0


@pytest.mark.parametrize("spread", [5, 10**9])
def test_dense_codes_equal_np_unique(spread: int) -> None:
    """The counting path (small id range) and the sorting path (wide range) both give np.unique's answer."""
    from ust_bench.data.windows import dense_codes

    rng = np.random.default_rng(spread % 97)
    values = rng.integers(-3, spread, 200).astype(np.int64)
    uniq, code = dense_codes(values)
    ref_u, ref_c = np.unique(values, return_inverse=True)
    np.testing.assert_array_equal(uniq, ref_u)
    np.testing.assert_array_equal(code, ref_c.reshape(-1))
    np.testing.assert_array_equal(uniq[code], values)
