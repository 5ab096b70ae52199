"""Perturbed histories (``data/perturb.py``) and the robustness evaluation (``bench/robustness.py``), issue 12.

The references are independent of the code under test: the generic windowing itself, re-run on a recording from
which exactly the dropped observations were removed (or whose time stamps were moved), must give the perturbed
sample; and ``windows._history_velocity`` on a hand-made track with gaps gives the velocities of every thinning.
The end-to-end check scores constant velocity on a small synthetic ApolloScape split and on a synthetic test input.
"""

from __future__ import annotations

import itertools
from dataclasses import replace
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
import torch

from conftest import require_data
from ust_bench.bench import runner
from ust_bench.bench.records import read_records
from ust_bench.bench.robustness import (
    DEFAULT_DROPS,
    DEFAULT_JITTERS,
    PerturbedDataset,
    perturbation,
    plot_robustness,
    robustness_root,
    run_robustness,
)
from ust_bench.config import TrainConfig
from ust_bench.data.datamodule import PointSetDataModule
from ust_bench.data.dataset import PointSetDataset, gather_batch
from ust_bench.data.perturb import (
    augment_drop,
    drop_observations,
    drop_points,
    jitter_timestamps,
    select_samples,
    step_links,
)
from ust_bench.data.schema import F_HAS_VEL, F_IS_TARGET, F_T, F_TYPE, F_VX, F_VY, F_X, F_Y
from ust_bench.data.shards import SplitArrays, read_split, to_table
from ust_bench.data.spec import DatasetSpec
from ust_bench.data.windows import Recording, WindowParams, _history_velocity, window_recording
from ust_bench.datasets import DATASETS
from ust_bench.datasets.apolloscape.reader import read as read_apolloscape
from ust_bench.datasets.apolloscape.spec import APOLLOSCAPE
from ust_bench.datasets.apolloscape.synthetic import write_apolloscape, write_apolloscape_test
from ust_bench.datasets.argoverse.reader import read_av1
from ust_bench.datasets.argoverse.spec import ARGOVERSE1

DT = APOLLOSCAPE.dt
#: Every agent of a window is context, so a sample's points are all its window's observations, by track then step.
ALL_CONTEXT = WindowParams(context_range=1e9, min_future=0)


# ---------------------------------------------------------------------------------------------------------------
# helpers and fixtures
# ---------------------------------------------------------------------------------------------------------------
def decode(rec: Recording, spec: DatasetSpec, params: WindowParams, directory: Path) -> SplitArrays:
    """Window a recording and decode it as a split (through a real parquet shard)."""
    directory.mkdir(parents=True, exist_ok=True)
    pq.write_table(to_table(window_recording(rec, spec, params), spec), directory / "part-00000.parquet")
    return read_split(directory)


def sample_of(d: SplitArrays, i: int) -> SplitArrays:
    return select_samples(d, np.array([i]))


def owners(rec: Recording, d: SplitArrays, i: int, th: int) -> np.ndarray:
    """[P_i] recording rows of sample i's points, when every agent of the window is context (``ALL_CONTEXT``)."""
    frame = int(d.meta.column("frame")[i].as_py())
    rows = np.flatnonzero((rec.step > frame - th) & (rec.step <= frame))
    rows = rows[np.lexsort((rec.step[rows], rec.track[rows]))]  # the windowing's order: track, then step
    assert len(rows) == d.offsets[i + 1] - d.offsets[i]
    return rows


def rewindow(rec: Recording, d: SplitArrays, i: int, spec: DatasetSpec, keep: np.ndarray, t: np.ndarray) -> SplitArrays:
    """Sample i windowed again from the recording's rows ``keep`` [R] with times ``t`` [R]."""
    track, frame = int(d.meta.column("track_id")[i].as_py()), int(d.meta.column("frame")[i].as_py())
    thin = replace(
        rec,
        step=rec.step[keep],
        t=t[keep],
        track=rec.track[keep],
        raw_type=rec.raw_type[keep],
        x=rec.x[keep],
        y=rec.y[keep],
        targets=np.array([track]),
        anchors=np.array([frame]),
    )
    out = window_recording(thin, spec, ALL_CONTEXT)
    assert len(out) == 1
    points = out.points[0]
    return replace(
        sample_of(d, i),
        points=points,
        offsets=np.array([0, len(points)]),
        hist=out.hist[0],
        hist_mask=out.hist_mask[0],
    )


def assert_same(a: SplitArrays, b: SplitArrays) -> None:
    """Bit-identical decoded arrays (``meta`` as tables)."""
    for name in ("points", "offsets", "hist", "hist_mask", "fut", "fut_mask", "agent_type", "origin", "heading"):
        x, y = getattr(a, name), getattr(b, name)
        assert x.dtype == y.dtype and x.shape == y.shape, name
        assert x.tobytes() == y.tobytes(), name
    assert (a.meta is None) == (b.meta is None) and (a.meta is None or a.meta.equals(b.meta))
    assert (a.group is None and b.group is None) or np.array_equal(a.group, b.group)


def point_keys_list(d: SplitArrays) -> list[bytes]:
    """One key per point, in order: its sample row and its position, time and target flag (unique in a sample)."""
    sample = np.repeat(np.arange(len(d), dtype=np.int64), np.diff(d.offsets))
    fields = d.points[:, [F_X, F_Y, F_T, F_IS_TARGET]]
    return [s.tobytes() + f.tobytes() for s, f in zip(sample, fields, strict=True)]


def point_keys(d: SplitArrays) -> set[bytes]:
    return set(point_keys_list(d))


@pytest.fixture(scope="module")
def raw(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Synthetic ApolloScape training files (5 files of 40 frames: about 1.3k windows, one val file)."""
    root = tmp_path_factory.mktemp("raw") / "apollo"
    write_apolloscape(root, n_files=5, frames_per_file=40, seed=0)
    return root


@pytest.fixture(scope="module")
def dm(raw: Path, tmp_path_factory: pytest.TempPathFactory) -> PointSetDataModule:
    dm = PointSetDataModule(DATASETS["apolloscape"], raw=raw, cache_root=tmp_path_factory.mktemp("cache"), workers=1)
    dm.prepare_data()
    dm.setup()
    return dm


@pytest.fixture(scope="module")
def train(dm: PointSetDataModule) -> SplitArrays:
    return dm.dataset("train").data


@pytest.fixture(scope="module")
def recording(raw: Path) -> Recording:
    """One synthetic recording (it has missing observations and, the generator says, sometimes dropped frames)."""
    (rec,) = read_apolloscape(sorted(raw.iterdir())[0])
    return rec


# ---------------------------------------------------------------------------------------------------------------
# identities, the anchor, rates
# ---------------------------------------------------------------------------------------------------------------
def test_rate_zero_and_frac_zero_are_the_identity(train: SplitArrays) -> None:
    assert_same(drop_observations(train, 0.0, seed=3, dt=DT), train)
    assert_same(jitter_timestamps(train, 0.0, DT, seed=3), train)
    assert_same(augment_drop(train, 0.0, seed=3, epoch=2, dt=DT), train)
    assert_same(select_samples(train, np.arange(len(train))), train)


def test_the_targets_last_observation_is_never_dropped(train: SplitArrays) -> None:
    for rate in (0.5, 1.0):
        out = drop_observations(train, rate, seed=0, dt=DT)
        counts = np.diff(out.offsets)
        assert counts.min() >= 1
        sample = np.repeat(np.arange(len(out)), counts)
        anchor = (out.points[:, F_IS_TARGET] == 1) & (out.points[:, F_T] == 0)
        np.testing.assert_array_equal(np.bincount(sample[anchor], minlength=len(out)), np.ones(len(out)))
        np.testing.assert_array_equal(out.points[anchor][:, [F_X, F_Y]], 0.0)  # still the frame's origin
        assert out.hist_mask[:, -1].all()
    only = drop_observations(train, 1.0, seed=0, dt=DT)  # rate 1: the anchor alone is left
    np.testing.assert_array_equal(np.diff(only.offsets), np.ones(len(train)))
    assert only.hist_mask.sum() == len(train) and (only.points[:, F_HAS_VEL] == 0).all()


@pytest.mark.parametrize("rate", [0.1, 0.3, 0.5])
def test_the_dropped_fraction_is_the_rate(train: SplitArrays, rate: float) -> None:
    out = drop_observations(train, rate, seed=7, dt=DT)
    droppable = len(train.points) - len(train)  # every point but the anchors
    dropped = len(train.points) - len(out.points)
    assert droppable > 50_000
    sigma = np.sqrt(rate * (1 - rate) / droppable)
    assert abs(dropped / droppable - rate) < 4 * sigma
    # the target's history loses the same share of its observed steps (the anchor aside)
    hist_droppable = int(train.hist_mask[:, :-1].sum())
    hist_dropped = hist_droppable - int(out.hist_mask[:, :-1].sum())
    assert abs(hist_dropped / hist_droppable - rate) < 4 * np.sqrt(rate * (1 - rate) / hist_droppable)


def test_a_lower_rate_drops_a_subset_of_a_higher_rate(train: SplitArrays) -> None:
    kept = [point_keys(drop_observations(train, r, seed=1, dt=DT)) for r in (0.0, 0.1, 0.2, 0.3, 0.5, 1.0)]
    assert len(kept[0]) == len(train.points)  # keys are unique
    for lower, higher in itertools.pairwise(kept):
        assert higher < lower  # strictly fewer, and only from the lower rate's points
    other = point_keys(drop_observations(train, 0.3, seed=2, dt=DT))
    assert other != kept[3]  # another seed drops other points


def test_perturbations_do_not_depend_on_the_batch(train: SplitArrays) -> None:
    idx = np.random.default_rng(0).permutation(len(train))[:200]  # any rows, any order
    whole = drop_observations(train, 0.3, seed=5, dt=DT)
    assert_same(drop_observations(select_samples(train, idx), 0.3, 5, DT, sample_id=idx), select_samples(whole, idx))
    whole = jitter_timestamps(train, 0.3, DT, seed=5)
    assert_same(jitter_timestamps(select_samples(train, idx), 0.3, DT, 5, sample_id=idx), select_samples(whole, idx))
    # and through the dataset wrapper, in batches of other sizes and orders
    ds = PerturbedDataset(PointSetDataset(train), perturbation("drop", 0.3, 5, DT))
    a, b = ds.__getitems__([3, 10, 11]), ds.__getitems__([11, 40, 3, 2, 10])
    for i, j in ((0, 2), (1, 4), (2, 0)):
        torch.testing.assert_close(a.points[a.point_sample == i], b.points[b.point_sample == j], rtol=0, atol=0)
        torch.testing.assert_close(a.hist_mask[i], b.hist_mask[j], rtol=0, atol=0)


# ---------------------------------------------------------------------------------------------------------------
# velocities and the target's history after dropping
# ---------------------------------------------------------------------------------------------------------------
def hand_made(directory: Path) -> tuple[Recording, SplitArrays]:
    """Window steps 0..5: the target (track 1) at every step, a neighbour (track 2) at steps 0, 1, 3, 4 (step 2
    missing, none at the anchor), both speeding up so that every pair of steps has another velocity."""
    steps_1, steps_2 = np.arange(6), np.array([0, 1, 3, 4])
    step = np.concatenate([steps_1, steps_2])
    track = np.concatenate([np.full(6, 1), np.full(4, 2)])
    x = np.concatenate([0.3 * steps_1**2, 5.0 + 0.5 * steps_2**2 + steps_2])
    y = np.concatenate([0.1 * steps_1, 2.0 - 0.2 * steps_2**2])
    order = np.lexsort((track, step))
    rec = Recording(
        name="hand",
        source=directory / "hand.txt",
        step=step[order],
        t=step[order] * DT,
        track=track[order],
        raw_type=np.ones(10, dtype=np.int16),
        x=x[order],
        y=y[order],
        targets=np.array([1]),
        anchors=np.array([5]),
    )
    return rec, decode(rec, APOLLOSCAPE, ALL_CONTEXT, directory)


def test_velocities_of_a_track_with_gaps_follow_the_windowing_rule(tmp_path: Path) -> None:
    rec, d = hand_made(tmp_path / "hand")
    pts = d.points
    assert len(pts) == 10 and pts[:6, F_IS_TARGET].all() and not pts[6:, F_IS_TARGET].any()
    nb = pts[6:]  # the neighbour at steps 0, 1, 3, 4: forward, backward, forward (step 2 missing), backward
    v01, v34 = (nb[1, :2] - nb[0, :2]) / DT, (nb[3, :2] - nb[2, :2]) / DT
    np.testing.assert_allclose(nb[:, [F_VX, F_VY]], [v01, v01, v34, v34], rtol=1e-6)
    links = step_links(d, DT)
    np.testing.assert_array_equal(links.prev, [0, 1, 1, 1, 1, 1, 0, 1, 0, 1])
    np.testing.assert_array_equal(links.next, [1, 1, 1, 1, 1, 0, 1, 0, 1, 0])
    np.testing.assert_array_equal(links.anchor, np.arange(10) == 5)

    # every thinning of the 9 droppable points, against an independent recomputation of the velocities
    owner = owners(rec, d, 0, APOLLOSCAPE.hist_steps)  # recording row of each point
    droppable = np.flatnonzero(~links.anchor)
    for bits in itertools.product([False, True], repeat=len(droppable)):
        drop = np.zeros(10, dtype=bool)
        drop[droppable] = bits
        out = drop_points(d, drop, DT)
        # reference 1: _history_velocity on the dense (agent, step) grid of the thinned tracks
        hp = np.zeros((2, 6), dtype=bool)
        hpos = np.zeros((2, 6, 2))
        agent, step = (rec.track[owner] - 1), rec.step[owner]
        hp[agent[~drop], step[~drop]] = True
        hpos[agent, step] = pts[:, [F_X, F_Y]]
        vel, has_vel = _history_velocity(hpos, np.broadcast_to(np.arange(6) * DT, (2, 6)), hp)
        np.testing.assert_array_equal(out.points[:, F_HAS_VEL], has_vel[agent[~drop], step[~drop]])
        np.testing.assert_allclose(out.points[:, [F_VX, F_VY]], vel[agent[~drop], step[~drop]], rtol=1e-5, atol=1e-6)
        # reference 2: the windowing re-run on the recording without the dropped rows, bit for bit
        keep = np.ones(len(rec), dtype=bool)
        keep[owner[drop]] = False
        assert_same(out, rewindow(rec, d, 0, APOLLOSCAPE, keep, rec.t))
        # the target's history has exactly its remaining points
        np.testing.assert_array_equal(out.hist_mask[0], ~drop[:6])
        np.testing.assert_array_equal(out.hist[0][~drop[:6]], out.points[out.points[:, F_IS_TARGET] == 1][:, :2])
        assert (out.hist[0][drop[:6]] == 0).all()


def test_spelled_out_thinnings_of_the_hand_made_track(tmp_path: Path) -> None:
    _, d = hand_made(tmp_path / "hand")
    nb = slice(6, None)

    def neighbour_after(dropped: list[int]) -> np.ndarray:
        drop = np.zeros(10, dtype=bool)
        drop[[6 + [0, 1, 3, 4].index(s) for s in dropped]] = True
        out = drop_points(d, drop, DT)
        return out.points[out.points[:, F_IS_TARGET] == 0]

    v01, v34 = d.points[nb][0, [F_VX, F_VY]], d.points[nb][2, [F_VX, F_VY]]
    left = neighbour_after([1])  # steps 0, 3, 4: step 0 has no neighbour left; 3 -> 4 unchanged
    np.testing.assert_array_equal(left[:, F_HAS_VEL], [0, 1, 1])
    np.testing.assert_array_equal(left[:, [F_VX, F_VY]], [[0, 0], v34, v34])
    left = neighbour_after([0])  # steps 1, 3, 4: step 1 lost its backward and has no forward (step 2 missing)
    np.testing.assert_array_equal(left[:, F_HAS_VEL], [0, 1, 1])
    left = neighbour_after([4])  # steps 0, 1, 3: step 3 has no neighbour (never the future, step 2 missing)
    np.testing.assert_array_equal(left[:, F_HAS_VEL], [1, 1, 0])
    np.testing.assert_array_equal(left[:, [F_VX, F_VY]], [v01, v01, [0, 0]])
    drop = np.zeros(10, dtype=bool)
    drop[2] = True  # the target's step 2: step 3 switches to the forward difference 3 -> 4
    out = drop_points(d, drop, DT)
    tgt = out.points[out.points[:, F_IS_TARGET] == 1]
    np.testing.assert_array_equal(tgt[2, [F_VX, F_VY]], d.points[4, [F_VX, F_VY]])
    np.testing.assert_array_equal(out.hist_mask[0], [1, 1, 0, 1, 1, 1])
    np.testing.assert_array_equal(out.hist[0, 2], [0, 0])


def test_a_parked_agent_across_a_frame_nobody_was_seen_in(tmp_path: Path) -> None:
    """Step 1 is missing for every agent of the sample, and a parked neighbour (steps 0, 2, 3, same position) has
    the same zero velocity across the gap as after it: only the step grid tells that steps 0 and 2 are no pair."""
    step = np.array([0, 0, 2, 2, 3, 3, 4, 5])
    track = np.array([1, 2, 1, 2, 1, 2, 1, 1])
    x = np.where(track == 1, 1.5 * step, 7.0)
    rec = Recording(
        name="parked",
        source=tmp_path / "parked.txt",
        step=step,
        t=step * DT,
        track=track,
        raw_type=np.ones(len(step), dtype=np.int16),
        x=x,
        y=np.where(track == 1, 0.0, 3.0),
        targets=np.array([1]),
        anchors=np.array([5]),
    )
    d = decode(rec, APOLLOSCAPE, ALL_CONTEXT, tmp_path / "parked")
    np.testing.assert_array_equal(d.points[:, F_HAS_VEL], [0, 1, 1, 1, 1, 0, 1, 1])  # target 0, 2..5; parked 0, 2, 3
    owner = owners(rec, d, 0, APOLLOSCAPE.hist_steps)
    droppable = np.flatnonzero(~step_links(d, DT).anchor)
    for bits in itertools.product([False, True], repeat=len(droppable)):
        drop = np.zeros(len(step), dtype=bool)
        drop[droppable] = bits
        keep = np.ones(len(rec), dtype=bool)
        keep[owner[drop]] = False
        assert_same(drop_points(d, drop, DT), rewindow(rec, d, 0, APOLLOSCAPE, keep, rec.t))


@pytest.mark.parametrize("rate", [0.2, 0.5])
def test_dropping_equals_windowing_the_thinned_recording(recording: Recording, tmp_path: Path, rate: float) -> None:
    """On a synthetic recording: every sample's thinned point set is the windowing of its thinned recording."""
    d = decode(recording, APOLLOSCAPE, ALL_CONTEXT, tmp_path / "split")
    check_against_rewindowing(recording, d, APOLLOSCAPE, rate, samples=np.linspace(0, len(d) - 1, 12).astype(int))


def check_against_rewindowing(
    rec: Recording, d: SplitArrays, spec: DatasetSpec, rate: float, samples: np.ndarray
) -> None:
    """Samples ``samples`` of ``d`` dropped at ``rate`` are, bit for bit, the windowing of their thinned recording."""
    out = drop_observations(d, rate, seed=11, dt=spec.dt)
    assert len(out.points) < len(d.points)
    for i in samples.tolist():
        mine = sample_of(out, i)
        before = sample_of(d, i)
        left = point_keys(mine)
        kept = np.array([k in left for k in point_keys_list(before)])  # [P_i] which of its points remain
        keep = np.ones(len(rec), dtype=bool)
        keep[owners(rec, d, i, spec.hist_steps)[~kept]] = False
        assert_same(mine, rewindow(rec, d, i, spec, keep, rec.t))


def test_dropping_equals_windowing_on_real_apolloscape(tmp_path: Path) -> None:
    path = sorted(require_data("apolloscape", "prediction_train").glob("*.txt"))[0]
    (rec,) = read_apolloscape(path)
    d = decode(rec, APOLLOSCAPE, ALL_CONTEXT, tmp_path / "split")
    step_links(d, APOLLOSCAPE.dt)  # the whole recording's samples are in the windowing's form
    check_against_rewindowing(rec, d, APOLLOSCAPE, 0.3, samples=np.linspace(0, len(d) - 1, 8).astype(int))


def test_dropping_equals_windowing_on_real_argoverse(tmp_path: Path) -> None:
    """Argoverse 1's steps are time-stamp ranks, 0.03 to 0.5 s apart: the links follow the ranks."""
    root = require_data("argoverse1", "forecasting_sample")
    for path in sorted(root.glob("*.csv"), key=lambda p: int(p.stem))[:6]:
        (rec,) = read_av1(path)
        d = decode(rec, ARGOVERSE1, ALL_CONTEXT, tmp_path / path.stem)
        check_against_rewindowing(rec, d, ARGOVERSE1, 0.3, samples=np.array([0]))


def test_points_out_of_the_windowing_order_are_refused(train: SplitArrays) -> None:
    one = sample_of(train, 0)
    shuffled = replace(one, points=one.points[np.random.default_rng(0).permutation(len(one.points))])
    with pytest.raises(ValueError, match="velocity flags"):
        drop_observations(shuffled, 0.2, seed=0, dt=DT)
    with pytest.raises(ValueError, match="rate"):
        drop_observations(train, 1.5, seed=0, dt=DT)
    with pytest.raises(ValueError, match="frac"):
        jitter_timestamps(train, 0.5, DT, seed=0)


# ---------------------------------------------------------------------------------------------------------------
# jitter
# ---------------------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("frac", [0.1, 0.4])
def test_jitter_moves_only_times_within_bounds(train: SplitArrays, frac: float) -> None:
    out = jitter_timestamps(train, frac, DT, seed=2)
    assert_same(replace(out, points=train.points), train)  # nothing but the points changed
    same = [F_X, F_Y, F_TYPE, F_IS_TARGET, F_HAS_VEL]
    np.testing.assert_array_equal(out.points[:, same], train.points[:, same])
    shift = out.points[:, F_T].astype(np.float64) - train.points[:, F_T]
    assert np.abs(shift).max() <= frac * DT + 1e-6 and np.abs(shift).max() > 0.9 * frac * DT
    anchor = step_links(train, DT).anchor
    assert (out.points[anchor, F_T] == 0).all()  # the frame's origin time is exact
    assert (shift[~anchor] != 0).mean() > 0.999  # (a shift below float32 resolution of t is possible)
    moved = train.points[:, F_HAS_VEL] == 1
    assert (out.points[moved][:, [F_VX, F_VY]] != train.points[moved][:, [F_VX, F_VY]]).any(axis=1).mean() > 0.99
    assert (out.points[~moved][:, [F_VX, F_VY]] == 0).all()


def test_jittered_velocities_equal_windowing_the_jittered_recording(recording: Recording, tmp_path: Path) -> None:
    d = decode(recording, APOLLOSCAPE, ALL_CONTEXT, tmp_path / "split")
    out = jitter_timestamps(d, 0.4, DT, seed=4)
    for i in np.linspace(0, len(d) - 1, 10).astype(int).tolist():
        t = recording.t.copy()
        t0 = float(d.meta.column("t0")[i].as_py())
        t[owners(recording, d, i, APOLLOSCAPE.hist_steps)] = t0 + sample_of(out, i).points[:, F_T]
        ref = rewindow(recording, d, i, APOLLOSCAPE, np.ones(len(recording), dtype=bool), t)
        mine = sample_of(out, i)
        np.testing.assert_allclose(mine.points[:, F_T], ref.points[:, F_T], rtol=0, atol=1e-6)
        np.testing.assert_array_equal(mine.points[:, F_HAS_VEL], ref.points[:, F_HAS_VEL])
        np.testing.assert_allclose(mine.points[:, [F_VX, F_VY]], ref.points[:, [F_VX, F_VY]], rtol=1e-4, atol=1e-4)


# ---------------------------------------------------------------------------------------------------------------
# the training augmentation
# ---------------------------------------------------------------------------------------------------------------
def test_drop_augmentation_is_seeded_per_epoch_and_sample(train: SplitArrays) -> None:
    plain = PointSetDataset(train)
    ds = PointSetDataset(train, augment_drop=0.4, dt=DT, seed=1)
    idx = [5, 1, 9, 300]
    off = PointSetDataset(train, augment_drop=0.0, dt=DT).__getitems__(idx)  # off: the plain gathering, exactly
    torch.testing.assert_close(
        off.points, gather_batch(train, np.array(idx), np.array(idx), None).points, rtol=0, atol=0
    )
    ds.epoch = 2
    first = ds.__getitems__(idx)
    assert len(first.points) < len(plain.__getitems__(idx).points)
    ds.__getitems__([0, 2, 3])  # another batch in between changes nothing
    torch.testing.assert_close(ds.__getitems__(idx).points, first.points, rtol=0, atol=0)
    whole = augment_drop(train, 0.4, seed=1, epoch=2, dt=DT)  # the same draw for the whole split
    rows = np.array(idx)
    assert_same(select_samples(whole, rows), augment_drop(select_samples(train, rows), 0.4, 1, 2, DT, rows))
    torch.testing.assert_close(first.hist_mask, torch.from_numpy(whole.hist_mask[idx]), rtol=0, atol=0)
    ds.epoch = 3
    assert len(ds.__getitems__(idx).points) != len(first.points)
    # each sample has its own rate, uniform in [0, P]: the pooled dropped share is P / 2
    droppable = np.diff(train.offsets) - 1  # [N] all but the anchor
    dropped = np.diff(train.offsets) - np.diff(whole.offsets)  # [N]
    assert abs(dropped.sum() / droppable.sum() - 0.2) < 0.02
    share = dropped[droppable >= 50] / droppable[droppable >= 50]
    assert share.std() > 0.08 and share.min() < 0.05 and share.max() > 0.35
    with pytest.raises(ValueError, match="dt"):
        PointSetDataset(train, augment_drop=0.2)


def test_the_datamodule_augments_only_the_training_split(raw: Path, dm: PointSetDataModule) -> None:
    aug = PointSetDataModule(DATASETS["apolloscape"], raw=raw, cache_root=dm.cache_root, augment_drop=0.3, workers=1)
    aug.prepare_data()
    aug.setup()
    assert aug.dataset("train").augment_drop == 0.3 and aug.dataset("train").dt == DT
    assert aug.dataset("val").augment_drop == 0.0
    idx = list(range(64))
    assert len(aug.dataset("train").__getitems__(idx).points) < len(dm.dataset("train").__getitems__(idx).points)
    for a, b in zip(aug.val_dataloader(), dm.val_dataloader(), strict=True):  # validation is untouched
        torch.testing.assert_close(a.points, b.points, rtol=0, atol=0)
    with pytest.raises(ValueError, match="augment_drop"):
        PointSetDataModule(DATASETS["apolloscape"], raw=raw, augment_drop=1.5)


# ---------------------------------------------------------------------------------------------------------------
# run_robustness and the figure
# ---------------------------------------------------------------------------------------------------------------
def test_run_robustness_with_constant_velocity(dm: PointSetDataModule, isolated_home: Path, tmp_path: Path) -> None:
    records = run_robustness("apolloscape", baseline="cv", data=dm.resolve_dir(), seed=0, batch_size=dm.batch_size)
    assert [(r["perturbation"], r["level"]) for r in records] == [("drop", x) for x in DEFAULT_DROPS] + [
        ("jitter", x) for x in DEFAULT_JITTERS
    ]
    model, *_ = runner.load_predictor(None, "cv", APOLLOSCAPE.hist_steps, APOLLOSCAPE.fut_steps)
    plain, count = runner.evaluate(model, dm.loader("val"), list(APOLLOSCAPE.metrics))
    for r in records:
        assert r["model"] == "CV" and r["split"] == "val" and r["count"] == count and r["perturb_seed"] == 0
    drop, jitter = records[: len(DEFAULT_DROPS)], records[len(DEFAULT_DROPS) :]
    assert drop[0]["metrics"] == plain and jitter[0]["metrics"] == plain  # level 0 is the plain evaluation
    wsade = [r["metrics"]["wsade"] for r in drop]
    assert len(set(wsade)) == len(wsade) and wsade[-1] > wsade[0]  # missing history hurts CV
    assert all(r["metrics"] == plain for r in jitter)  # CV reads hist by step, never the time stamps
    # the records went to their own file, not to the paper tables'
    assert read_records("apolloscape", robustness_root()) == records
    assert read_records("apolloscape") == []
    again = run_robustness(
        "apolloscape", baseline="linear", data=dm.resolve_dir(), drops=(0.0, 0.5), jitters=(), record=False
    )
    assert again[1]["metrics"]["wsade"] != again[0]["metrics"]["wsade"]
    png = plot_robustness(records + again, tmp_path / "fig" / "robustness.png")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 10_000
    with pytest.raises(ValueError, match="metric"):
        plot_robustness(records, tmp_path / "x.png", metric="min_ade")
    with pytest.raises(ValueError, match="drop rate"):
        run_robustness("apolloscape", baseline="cv", data=dm.resolve_dir(), drops=(1.2,))


def test_ust_trained_with_drop_augmentation_feels_both_perturbations(
    raw: Path, dm: PointSetDataModule, tmp_path: Path
) -> None:
    """``train`` with ``augment_drop`` runs end to end, and UST, which reads times and velocities, moves with both."""
    aug = PointSetDataModule(DATASETS["apolloscape"], raw=raw, cache_root=dm.cache_root, augment_drop=0.3, workers=1)
    aug.prepare_data()
    aug.setup()
    cfg = TrainConfig(dataset="apolloscape", epochs=1, limit_train_batches=2, width=16, hidden=16)
    result = runner.train(aug, tmp_path / "run", cfg, progress=False)
    records = run_robustness(
        "apolloscape",
        checkpoint=result.best,
        data=dm.resolve_dir(),
        drops=(0.0, 0.3),
        jitters=(0.0, 0.3),
        batch_size=dm.batch_size,
        record=False,
    )
    model, *_ = runner.load_predictor(result.best, None, APOLLOSCAPE.hist_steps, APOLLOSCAPE.fut_steps)
    plain, _ = runner.evaluate(model, dm.loader("val"), list(APOLLOSCAPE.metrics))
    assert records[0]["metrics"] == plain and records[2]["metrics"] == plain
    assert records[1]["metrics"]["wsade"] != plain["wsade"] and records[3]["metrics"]["wsade"] != plain["wsade"]
    assert records[0]["checkpoint"] == str(result.best)


def test_run_robustness_on_the_test_input(tmp_path: Path) -> None:
    """With ``gt`` the test input is perturbed, predicted and scored by the official file scorer; level 0 is
    ``eval --gt``'s score."""
    test_input, gt, considered = write_apolloscape_test(tmp_path / "test", n_sequences=6, seed=1)
    records = run_robustness(
        "apolloscape", baseline="cv", raw=[test_input], gt=gt, drops=(0.0, 0.5), jitters=(0.3,), record=False
    )
    model, _, _, dm = runner.predictor_with_data("apolloscape", None, "cv", [test_input], None)
    plain, count = runner.score_submission(model, dm, test_input, gt, tmp_path / "plain")
    assert records[0]["metrics"] == plain and records[0]["count"] == count and records[0]["split"] == "test"
    assert records[1]["metrics"]["wsade"] != plain["wsade"]
    assert records[2]["metrics"] == plain  # CV ignores time stamps
    assert all(r["gt"] == str(gt) for r in records)


def test_runs_of_one_model_are_told_apart_in_the_table_and_the_figure(tmp_path: Path) -> None:
    """Two UST runs that differ in a setting are two rows (named by it), CV one; ``plot robustness --from`` draws
    the committed records."""
    from typer.testing import CliRunner

    from ust_bench.bench.records import append_record
    from ust_bench.bench.robustness import robustness_table, run_names
    from ust_bench.bench.tables import table_rows
    from ust_bench.cli import app

    def rec(model: str, hp: dict, kind: str, level: float, ade: float) -> dict:
        return {"dataset": "argoverse", "model": model, "split": "heldout", "data": "d", "perturbation": kind,
                "level": level, "perturb_seed": 0, "hparams": hp, "metrics": {"ade": ade}}  # fmt: skip

    plain, aug = {"augment_drop": 0.0, "seed": 0}, {"augment_drop": 0.3, "seed": 0}
    records = [
        rec(model, hp, kind, level, base + level)
        for model, hp, base in (("UST", plain, 3.0), ("UST", aug, 3.1), ("CV", {}, 3.3))
        for kind, level in (("drop", 0.0), ("drop", 0.5), ("jitter", 0.1))
    ]
    assert run_names(records)[::3] == ["UST (augment_drop=0)", "UST (augment_drop=0.3)", "CV"]
    header, rows = table_rows(robustness_table(records, metric="ade"))
    assert header == ["model", "drop 0", "drop 0.5", "jitter 0.1"]
    assert rows[1] == ["UST (augment_drop=0.3)", "3.100", "3.600", "3.200"] and len(rows) == 3
    for r in records:
        append_record(r, tmp_path / "records")
    out = tmp_path / "fig.png"
    res = CliRunner().invoke(app, ["plot", "robustness", "argoverse", "--from", str(tmp_path / "records"),
                                   "--metric", "ade", "--out", str(out)])  # fmt: skip
    assert res.exit_code == 0, res.output
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    res = CliRunner().invoke(app, ["plot", "robustness", "argoverse", "--from", str(tmp_path / "records"),
                                   "--split", "val", "--out", str(out)])  # fmt: skip
    assert res.exit_code == 2 and "no robustness records of argoverse on val" in res.output
