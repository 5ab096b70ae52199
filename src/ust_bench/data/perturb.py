"""Seeded perturbations of decoded samples: missing and jittered history observations (issue 12, "Robustness").

The transforms act on :class:`~ust_bench.data.shards.SplitArrays` (a split, or one batch's samples taken with
:func:`select_samples`) and return new arrays in the same form, so the result goes through the normal batching
path (:func:`~ust_bench.data.dataset.gather_batch`) unchanged. They only touch the *history*: the point set and the
target's ``hist``/``hist_mask``; the ground-truth future, the frame (origin, heading) and the lanes are untouched.

- :func:`drop_observations`: every history point of every agent is dropped with probability ``rate``, except the
  target's last observation (the anchor, the origin of the target frame). The target's dropped points also leave
  ``hist``/``hist_mask``, so history-only baselines (CV, LSTM) lose the same data as the point-set encoder. The
  velocities of the remaining points are then those the windowing (``windows._history_velocity``) would compute
  from the thinned tracks: backward difference where the agent's previous step remains, else forward difference
  where its next step remains, else ``has_vel = 0``. Both differences are the stored velocity of a pair of
  consecutive steps, so they are copied bit for bit, never recomputed.
- :func:`jitter_timestamps`: every history time stamp but the target's anchor (``t = 0``, kept exact) moves by
  uniform noise in ``[-frac * dt, +frac * dt]``, and every velocity is recomputed from the same pair of positions
  over the jittered time difference (an unstable speed estimate); which points have a velocity does not change.
  A neighbour observed in the anchor's frame may so get a small positive ``t``.
- :func:`augment_drop`: the training form of the drop, a new draw every epoch with a per-sample rate uniform in
  ``[0, max_rate]``.

Randomness is a hash of (seed, sample id, point index within the sample), like
:func:`~ust_bench.data.dataset.rotation_angles`: a sample is perturbed the same way whatever the batch it comes in,
and each point gets one uniform draw that is compared with the rate, so the points dropped at a lower rate are a
subset of those dropped at a higher one (curves over rates are smooth).

Agents are not labelled in a point set. The windowing orders a sample's points by track, then time, and stores at
each point the difference over the pair of steps it was computed on, so :func:`step_links` recovers, from the
points alone, which neighbouring points are one agent at consecutive steps (see there). The stored ``has_vel``
flags must then agree with those links; samples that do not (another point order, as NGSIM's lane-box samples
have, or samples already jittered) are refused with a ``ValueError`` rather than perturbed wrongly. A transform
applies to samples as the windowing wrote them (or as :func:`drop_observations` leaves them), one at a time.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Final

import numpy as np

from ust_bench.data.hashing import MASK64, splitmix64
from ust_bench.data.schema import F_HAS_VEL, F_IS_TARGET, F_T, F_TYPE, F_VX, F_VY, F_X, F_Y
from ust_bench.data.shards import SplitArrays

__all__ = ["augment_drop", "drop_observations", "drop_points", "jitter_timestamps", "select_samples", "step_links"]

# Independent hash streams: a sample's drop draws, its training drop rate and its jitter never share a draw.
_DROP_STREAM: Final[int] = 0xD5E0_90B5_17A4_33C1
_RATE_STREAM: Final[int] = 0x4A7E_2F61_C0D8_9B05
_JITTER_STREAM: Final[int] = 0x71E7_7E85_3C2B_A6D9
#: Bound on the jitter, as a fraction of a step: below 1/2, consecutive time stamps of a regular track stay in
#: order (differences of at least (1 - 2 frac) dt), so no velocity divides by zero or flips sign.
MAX_JITTER: Final[float] = 0.5


def _key(seed: int, stream: int, epoch: int) -> np.ndarray:
    """[1] uint64 key of one (seed, stream, epoch)."""
    return splitmix64(np.array([((seed & MASK64) ^ ((epoch & 0xFFFFFFFF) << 32)) ^ stream], dtype=np.uint64))


def _to_unit(h: np.ndarray) -> np.ndarray:
    """Hashes [...] uint64 -> uniforms in [0, 1) (their top 53 bits)."""
    return (h >> np.uint64(11)).astype(np.float64) * (1.0 / float(1 << 53))


def sample_uniforms(seed: int, stream: int, sample_id: np.ndarray, epoch: int = 0) -> np.ndarray:
    """One uniform draw in [0, 1) per sample, a hash of (seed, stream, epoch, sample id).

    Args:
        seed: the perturbation's seed.
        stream: which draw (a module constant), so different uses are independent.
        sample_id: [N] sample ids.
        epoch: the training epoch (0 at test time).

    Returns:
        [N] float64 uniforms.
    """
    return _to_unit(splitmix64(np.asarray(sample_id, dtype=np.int64).astype(np.uint64) ^ _key(seed, stream, epoch)))


def point_uniforms(seed: int, stream: int, sample_id: np.ndarray, offsets: np.ndarray, epoch: int = 0) -> np.ndarray:
    """One uniform draw in [0, 1) per point, a hash of (seed, stream, epoch, sample id, index within the sample).

    Args:
        seed: the perturbation's seed.
        stream: which draw (a module constant).
        sample_id: [N] sample ids.
        offsets: [N+1] point offsets of the samples.
        epoch: the training epoch (0 at test time).

    Returns:
        [P] float64 uniforms, P = ``offsets[-1] - offsets[0]``.
    """
    counts = np.diff(offsets)  # [N]
    per_sample = splitmix64(np.asarray(sample_id, dtype=np.int64).astype(np.uint64) ^ _key(seed, stream, epoch))
    within = np.arange(int(counts.sum()), dtype=np.int64) - np.repeat(offsets[:-1] - offsets[0], counts)  # [P]
    return _to_unit(splitmix64(np.repeat(per_sample, counts) ^ within.astype(np.uint64)))


def select_samples(d: SplitArrays, idx: np.ndarray) -> SplitArrays:
    """Samples ``idx`` of decoded arrays, in that order, as arrays of their own (one batch's samples).

    Args:
        d: decoded samples.
        idx: [B] rows of ``d``.

    Returns:
        Arrays of B samples (copies; ``meta``, lanes and scene ids follow when ``d`` has them).
    """
    idx = np.asarray(idx, dtype=np.int64)
    starts = d.offsets[idx]  # [B]
    counts = d.offsets[idx + 1] - starts  # [B]
    offsets = np.zeros(len(idx) + 1, dtype=np.int64)
    np.cumsum(counts, out=offsets[1:])
    gather = np.repeat(starts - offsets[:-1], counts) + np.arange(int(offsets[-1]))  # [P] rows of d.points
    lanes = None
    if d.lanes is not None:
        lanes = replace(
            d.lanes,
            lanes=d.lanes.lanes[idx],
            num_lanes=d.lanes.num_lanes[idx],
            oracle=d.lanes.oracle[idx],
            has_oracle=d.lanes.has_oracle[idx],
        )
    return SplitArrays(
        points=d.points[gather],
        offsets=offsets,
        hist=d.hist[idx],
        hist_mask=d.hist_mask[idx],
        fut=d.fut[idx],
        fut_mask=d.fut_mask[idx],
        agent_type=d.agent_type[idx],
        origin=d.origin[idx],
        heading=d.heading[idx],
        meta=None if d.meta is None else d.meta.take(idx),
        lanes=lanes,
        group=None if d.group is None else d.group[idx],
    )


@dataclass(frozen=True)
class StepLinks:
    """How the points of decoded samples chain into tracks (see the module docstring).

    Attributes:
        sample: [P] int64 row of each point's sample.
        prev: [P] bool, the point before is the same agent at the previous step (its backward neighbour).
        next: [P] bool, the point after is the same agent at the next step (its forward neighbour).
        anchor: [P] bool, the target's last observation (never dropped, its time never jittered).
        hist_row: [Pt] int64 sample rows of the target's points, in point order.
        hist_slot: [Pt] int64 their history slots (into ``hist``/``hist_mask``).
        target: [Pt] int64 indices of the target's points in the point table.
    """

    sample: np.ndarray
    prev: np.ndarray
    next: np.ndarray
    anchor: np.ndarray
    hist_row: np.ndarray
    hist_slot: np.ndarray
    target: np.ndarray


def _time_ranks(t: np.ndarray, sample: np.ndarray) -> np.ndarray:
    """[P] int64 dense rank of each point's time among all points' times (ties share a rank), samples apart: two
    points of one sample have consecutive ranks exactly when no point of that sample lies at a time between them."""
    order = np.lexsort((t, sample))  # by sample, then time
    ts, ss = t[order], sample[order]
    new = np.ones(len(t), dtype=bool)
    new[1:] = (ts[1:] != ts[:-1]) | (ss[1:] != ss[:-1])
    rank = np.empty(len(t), dtype=np.int64)
    rank[order] = np.cumsum(new) - 1
    return rank


def step_links(d: SplitArrays, dt: float) -> StepLinks:
    """Recover, for every point, whether the same agent's previous and next steps are the neighbouring points.

    Two consecutive points ``a, b`` of a sample are one agent at consecutive steps when they have the same type and
    target flag, no point of the sample lies at a time between them, ``b`` holds a velocity equal to the backward
    difference from ``a`` (to float32 precision; another agent's first point, or the point after a gap, holds a
    forward difference or none) and, where the sample's times lie on the step grid (within 1 % of ``dt``), they are
    one step apart. Off the grid (Argoverse 1's jittered time stamps, where a step is the rank of a time stamp and
    steps can be 0.03 to 0.5 s apart) the order of the times is what counts.

    Args:
        d: decoded samples from the generic windowing (points ordered by track, then time), not already jittered.
        dt: seconds between steps (``DatasetSpec.dt``).

    Returns:
        The links; the target's points are matched to the observed slots of ``hist_mask`` in order.

    Raises:
        ValueError: ``dt`` is not positive, the target's points do not match ``hist_mask``, or the stored
            ``has_vel`` flags disagree with the recovered consecutive steps (points not ordered by track then time).
    """
    if not dt > 0:
        raise ValueError(f"dt must be positive, got {dt}")
    pts = d.points
    n, p = len(d), len(pts)
    sample = np.repeat(np.arange(n, dtype=np.int64), np.diff(d.offsets))  # [P]
    x, y, t = (pts[:, f].astype(np.float64) for f in (F_X, F_Y, F_T))  # [P] each: m, m, s
    rank = _time_ranks(t, sample)  # [P]
    steps = t / dt  # [P]
    off_grid = np.bincount(sample, weights=np.abs(steps - np.rint(steps)) > 0.01, minlength=n) > 0  # [N]
    kind, own, has_vel = pts[:, F_TYPE], pts[:, F_IS_TARGET], pts[:, F_HAS_VEL] > 0.5  # [P] each
    same = np.zeros(p, dtype=bool)  # [P] point i-1 is the same agent's previous step
    if p > 1:
        gap = t[1:] - t[:-1]  # [P-1] s
        same[1:] = (
            (sample[1:] == sample[:-1])
            & (rank[1:] == rank[:-1] + 1)
            & (kind[1:] == kind[:-1])
            & (own[1:] == own[:-1])
            & has_vel[1:]
            & (off_grid[sample[1:]] | (np.rint(gap / dt) == 1))
        )
        safe = np.where(gap > 0, gap, 1.0)  # [P-1] s
        vx = (x[1:] - x[:-1]) / safe  # [P-1] m/s, the backward difference i-1 -> i
        vy = (y[1:] - y[:-1]) / safe
        speed = np.hypot(vx, vy)  # [P-1]
        # float32 rounding of the stored positions, times and velocity, with a 16x margin
        span = np.abs(x[1:]) + np.abs(y[1:]) + np.abs(x[:-1]) + np.abs(y[:-1])  # [P-1] m
        tol = 1e-6 * ((span + speed * (np.abs(t[1:]) + np.abs(t[:-1]))) / safe + speed) + 1e-9  # [P-1] m/s
        same[1:] &= np.hypot(pts[1:, F_VX] - vx, pts[1:, F_VY] - vy) <= tol
    nxt = np.zeros(p, dtype=bool)  # [P] point i+1 is the same agent's next step
    nxt[:-1] = same[1:]
    bad = np.flatnonzero(has_vel != (same | nxt))
    if len(bad):
        raise ValueError(
            f"sample row {int(sample[bad[0]])}: the points' velocity flags do not match consecutive steps of one "
            "agent; perturbations need samples as the generic windowing writes them (points ordered by track, then "
            "time), not already jittered"
        )
    target = np.flatnonzero(pts[:, F_IS_TARGET] > 0.5)  # [Pt]
    hist_row, hist_slot = np.nonzero(d.hist_mask)  # [Pt] each, ordered by sample then slot
    if len(hist_row) != len(target) or (sample[target] != hist_row).any():
        raise ValueError("the target's points do not match hist_mask (one point per observed history step)")
    anchor = np.zeros(p, dtype=bool)  # [P]
    anchor[target[hist_slot == d.hist_mask.shape[1] - 1]] = True  # observed at the last history step: t = 0
    return StepLinks(sample, same, nxt, anchor, hist_row, hist_slot, target)


def drop_points(d: SplitArrays, drop: np.ndarray, dt: float) -> SplitArrays:
    """Remove the points flagged in ``drop`` (never the target's anchor) and fix everything that depends on them.

    Args:
        d: decoded samples.
        drop: [P] bool, points to remove.
        dt: seconds between steps.

    Returns:
        New arrays: the remaining points with the windowing's velocities of the thinned tracks, the target's
        dropped steps masked (and zeroed) in ``hist``/``hist_mask``; everything else as in ``d``.
    """
    links = step_links(d, dt)
    keep = ~np.asarray(drop, dtype=bool) | links.anchor  # [P]
    has_prev = links.prev.copy()  # [P] backward neighbour still there
    has_prev[1:] &= keep[:-1]
    has_next = links.next.copy()  # [P] forward neighbour still there
    has_next[:-1] &= keep[1:]
    vel = d.points[:, [F_VX, F_VY]]  # [P, 2] m/s; a point with a backward neighbour holds that pair's difference
    fwd = np.zeros_like(vel)  # [P, 2] the forward pair's difference is the next point's backward one
    fwd[:-1] = vel[1:]
    new_vel = np.where(has_prev[:, None], vel, np.where(has_next[:, None], fwd, np.float32(0.0)))  # [P, 2]
    points = d.points.copy()  # [P, F]
    points[:, F_VX] = new_vel[:, 0]
    points[:, F_VY] = new_vel[:, 1]
    points[:, F_HAS_VEL] = (has_prev | has_next).astype(points.dtype)
    offsets = np.zeros(len(d) + 1, dtype=np.int64)
    np.cumsum(np.bincount(links.sample[keep], minlength=len(d)), out=offsets[1:])
    gone = ~keep[links.target]  # [Pt] the target's dropped points
    hist, hist_mask = d.hist.copy(), d.hist_mask.copy()
    hist_mask[links.hist_row[gone], links.hist_slot[gone]] = False
    hist[links.hist_row[gone], links.hist_slot[gone]] = 0.0  # masked steps are 0 (Batch convention)
    return replace(d, points=points[keep], offsets=offsets, hist=hist, hist_mask=hist_mask)


def _check_rate(name: str, rate: float) -> None:
    if not 0.0 <= rate <= 1.0:
        raise ValueError(f"{name} must lie in [0, 1], got {rate}")


def _ids(d: SplitArrays, sample_id: np.ndarray | None) -> np.ndarray:
    ids = np.arange(len(d), dtype=np.int64) if sample_id is None else np.asarray(sample_id, dtype=np.int64)
    if ids.shape != (len(d),):
        raise ValueError(f"sample_id must have one id per sample ({len(d)}), got shape {ids.shape}")
    return ids


def drop_observations(
    d: SplitArrays, rate: float, seed: int, dt: float, sample_id: np.ndarray | None = None
) -> SplitArrays:
    """Drop each history observation of each agent independently with probability ``rate`` (test time).

    Args:
        d: decoded samples (a split, or one batch's samples).
        rate: drop probability in [0, 1]; 0 returns arrays equal to ``d`` bit for bit.
        seed: the perturbation's seed.
        dt: seconds between steps (``DatasetSpec.dt``).
        sample_id: [N] ids that key each sample's draws (default: the rows, ``0..N-1``, the ids a split's
            dataset gives its samples); pass the split rows when ``d`` holds one batch's samples.

    Returns:
        The thinned samples (:func:`drop_points`).

    Raises:
        ValueError: a rate outside [0, 1], or samples not in the windowing's form (:func:`step_links`).
    """
    _check_rate("rate", rate)
    u = point_uniforms(seed, _DROP_STREAM, _ids(d, sample_id), d.offsets)  # [P]
    return drop_points(d, u < rate, dt)


def augment_drop(
    d: SplitArrays, max_rate: float, seed: int, epoch: int, dt: float, sample_id: np.ndarray | None = None
) -> SplitArrays:
    """The training form: each sample drops points at its own rate, uniform in [0, ``max_rate``], redrawn every epoch.

    Args:
        d: one batch's samples.
        max_rate: the largest rate (``--augment-drop P``), in [0, 1].
        seed: the run's seed.
        epoch: the training epoch; rates and drops are a hash of (seed, epoch, sample id).
        dt: seconds between steps.
        sample_id: [N] the samples' ids in the split (default ``0..N-1``).

    Returns:
        The thinned samples.
    """
    _check_rate("max_rate", max_rate)
    ids = _ids(d, sample_id)
    rate = max_rate * sample_uniforms(seed, _RATE_STREAM, ids, epoch)  # [N]
    u = point_uniforms(seed, _DROP_STREAM, ids, d.offsets, epoch)  # [P]
    return drop_points(d, u < np.repeat(rate, np.diff(d.offsets)), dt)


def jitter_timestamps(
    d: SplitArrays, frac: float, dt: float, seed: int, sample_id: np.ndarray | None = None
) -> SplitArrays:
    """Move every history time stamp but the target's anchor by uniform noise in [-frac * dt, +frac * dt].

    Velocities are recomputed from the same pairs of positions as before (backward, else forward) over the jittered
    time differences; ``has_vel`` and positions do not change, nor do ``hist``/``hist_mask`` (which carry no time).

    Args:
        d: decoded samples.
        frac: noise amplitude as a fraction of a step, in [0, 0.5); 0 returns arrays equal to ``d`` bit for bit.
        dt: seconds between steps (``DatasetSpec.dt``).
        seed: the perturbation's seed.
        sample_id: [N] ids that key each sample's draws (see :func:`drop_observations`).

    Returns:
        The jittered samples.

    Raises:
        ValueError: ``frac`` outside [0, 0.5), or samples not in the windowing's form (:func:`step_links`).
    """
    if not 0.0 <= frac < MAX_JITTER:
        raise ValueError(f"frac must lie in [0, {MAX_JITTER}), got {frac}")
    links = step_links(d, dt)
    if frac == 0.0:  # no noise: the stored velocities, not a float32 recomputation of them
        return replace(d, points=d.points.copy())
    u = point_uniforms(seed, _JITTER_STREAM, _ids(d, sample_id), d.offsets)  # [P]
    noise = np.where(links.anchor, 0.0, (2.0 * u - 1.0) * frac * dt)  # [P] s
    t = d.points[:, F_T].astype(np.float64) + noise  # [P] s
    xy = d.points[:, [F_X, F_Y]].astype(np.float64)  # [P, 2] m
    pair = np.zeros((len(t), 2))  # [P, 2] m/s, difference of point i-1 -> i
    pair[1:] = (xy[1:] - xy[:-1]) / np.where(links.prev[1:], t[1:] - t[:-1], 1.0)[:, None]
    fwd = np.zeros_like(pair)  # [P, 2] difference of point i -> i+1
    fwd[:-1] = pair[1:]
    vel = np.where(links.prev[:, None], pair, np.where(links.next[:, None], fwd, 0.0))  # [P, 2]
    points = d.points.copy()  # [P, F]
    points[:, F_T] = t
    points[:, F_VX] = vel[:, 0]
    points[:, F_VY] = vel[:, 1]
    return replace(d, points=points)
