"""Generic windowing: canonical observation rows -> point-set samples (paper section III-A).

A reader turns one raw file into one or more :class:`Recording` s: flat arrays of observations in metres and
seconds, with integer step indices. This module, which knows no raw format, cuts them into samples: one per
(target agent, window), where a window is ``hist_steps`` observed steps ending at an *anchor* step and the
``fut_steps`` that follow. All lengths come from :class:`~ust_bench.data.spec.DatasetSpec`.

Conventions (docs/datasets.md states them for users):
- Steps are integer indices. A gap in the step ids is a run of missing steps, never bridged: a window that
  spans it simply has fewer points, and masked future steps.
- Missing observations stay missing: no interpolation and no padding points.
- Velocity is a finite difference of observed positions inside the window: backward where the previous step was
  observed, else forward (never from the future), else absent (``has_vel = 0``).
- Neighbours are the agents observed in the history window whose closest history point lies within
  ``context_range`` metres of the target's last observed position; all their history points are kept.
- Coordinates are relative to the target's last observed position; ``align_heading`` also rotates them so that
  +x is the target's direction of travel over the history (when it moved at least ``min_heading_disp``).
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ust_bench.data.schema import NUM_POINT_FIELDS
from ust_bench.data.spec import DatasetSpec


@dataclass
class Recording:
    """Canonical observations of one recording (one raw file, or one sequence of a multi-sequence file).

    Attributes:
        name: recording name, usually the file stem (plus a sequence suffix).
        source: the raw file it came from.
        step: [R] int64 step index (raw frame id after any stride).
        t: [R] float64 seconds.
        track: [R] int64 agent id.
        raw_type: [R] int16 type code as in the raw file.
        x, y: [R] float64 metres, world frame.
        targets: track ids that are prediction targets; None means every track of a target type.
        anchors: step ids that end a history window; None means every step (sliding windows).
        map_key: which map the recording lies on (a city, or a map file), for datasets with maps.
    """

    name: str
    source: Path
    step: np.ndarray
    t: np.ndarray
    track: np.ndarray
    raw_type: np.ndarray
    x: np.ndarray
    y: np.ndarray
    targets: np.ndarray | None = None
    anchors: np.ndarray | None = None
    map_key: str | None = None

    def __len__(self) -> int:
        return len(self.step)


@dataclass(frozen=True)
class WindowParams:
    """Conversion parameters; their hash keys the shard cache, so every one of them is a judgement call."""

    context_range: float = 50.0  # m; neighbours whose closest history point is this near the target
    context_types: tuple[int, ...] | None = None  # raw type codes kept as context (None: all)
    align_heading: bool = False  # the paper says "current reference frame": translation only by default
    min_heading_disp: float = 1.0  # m of history displacement needed to define a heading
    min_future: int | None = None  # None: the spec's min_future; 0 keeps targets with no future (test input)
    stride: int = 1  # anchors every `stride` steps in sliding mode
    # Sliding windows whose history would start before the recording's first step are skipped: before it the
    # scene was not recorded at all, which is not the same as an agent missing from a recorded step.
    full_history_span: bool = True
    # None: every agent within range is context. N: only the N other agents nearest the target (by their closest
    # history point) are (beyond the paper; a cap the field uses to bound the scene). Left out of the cache key
    # when None, so the caches of every run without it keep their keys.
    max_neighbours: int | None = None


@dataclass
class SampleArrays:
    """Column arrays of many samples, ready for :func:`ust_bench.data.shards.to_table`."""

    recording: list[str] = field(default_factory=list)
    track_id: list[np.ndarray] = field(default_factory=list)
    frame: list[np.ndarray] = field(default_factory=list)
    agent_type: list[np.ndarray] = field(default_factory=list)
    raw_type: list[np.ndarray] = field(default_factory=list)
    origin: list[np.ndarray] = field(default_factory=list)
    heading: list[np.ndarray] = field(default_factory=list)
    t0: list[np.ndarray] = field(default_factory=list)
    num_points: list[np.ndarray] = field(default_factory=list)
    points: list[np.ndarray] = field(default_factory=list)
    hist: list[np.ndarray] = field(default_factory=list)
    hist_mask: list[np.ndarray] = field(default_factory=list)
    fut: list[np.ndarray] = field(default_factory=list)
    fut_mask: list[np.ndarray] = field(default_factory=list)

    def __len__(self) -> int:
        return len(self.recording)

    def extend(self, other: SampleArrays) -> None:
        for name in self.__dataclass_fields__:
            getattr(self, name).extend(getattr(other, name))


def _type_code_lut(spec: DatasetSpec) -> np.ndarray:
    lut = np.zeros(max(spec.type_map, default=0) + 1, dtype=np.int8)
    for code, agent_type in spec.type_map.items():
        lut[code] = int(agent_type)
    return lut


def _rotate(v: np.ndarray, cos: np.ndarray, sin: np.ndarray) -> np.ndarray:
    """World vectors [..., 2] into frames rotated by angles with the given cos/sin (broadcast over [...])."""
    x, y = v[..., 0], v[..., 1]
    out = np.empty(np.broadcast_shapes(x.shape, np.shape(cos)) + (2,), dtype=np.result_type(v, cos))  # [..., 2]
    out[..., 0] = cos * x + sin * y
    out[..., 1] = -sin * x + cos * y
    return out


def _to_frame(xy: np.ndarray, origin: np.ndarray, cos: np.ndarray, sin: np.ndarray) -> np.ndarray:
    """World positions [..., 2] into target frames with the given origins [..., 2] and rotations."""
    return _rotate(xy - origin, cos, sin)


@dataclass
class _Grid:
    """Dense (track, step) arrays of one recording, and copies padded so that every window slices in range.

    Attributes:
        th: history steps of a window; the padded arrays have ``th - 1`` missing steps before the first step.
        tf: future steps of a window; the padded arrays have ``tf`` missing steps after the last step.
        tracks: [N] int64 track ids, ascending.
        s0: step id of slot 0.
        n_steps: S, slots from the first step to the last.
        present: [N, S] bool, observed.
        pos: [N, S, 2] float64 m, world positions (0 where not observed).
        tim: [N, S] float64 s (0 where not observed).
        track_type: [N] int16, a track's most recent raw type.
        present_p: [N, Th-1+S+Tf] ``present`` padded.
        pos_p: [N, Th-1+S+Tf, 2] ``pos`` padded.
        tim_p: [N, Th-1+S+Tf] ``tim`` padded.
    """

    th: int
    tf: int
    tracks: np.ndarray
    s0: int
    n_steps: int
    present: np.ndarray
    pos: np.ndarray
    tim: np.ndarray
    track_type: np.ndarray
    present_p: np.ndarray
    pos_p: np.ndarray
    tim_p: np.ndarray


def window_recording(
    rec: Recording, spec: DatasetSpec, params: WindowParams, *, full_tracks: bool = False
) -> SampleArrays:
    """Cut one recording into samples.

    Args:
        rec: canonical observations; (step, track) pairs must be unique (readers enforce it).
        spec: dataset facts (history/future lengths, target types, window mode).
        params: conversion parameters.
        full_tracks: also make a target of every other track observed at every step of the window (history and
            future), as HiVT and QCNet train on Argoverse; for a training split whose recordings name their
            scored targets (Argoverse's AGENT). Other recordings already target every eligible track.

    Returns:
        The samples, in anchor order then track order; each sample's arrays are appended to the lists.
    """
    out = SampleArrays()
    if len(rec) == 0:
        return out
    min_future = spec.min_future if params.min_future is None else params.min_future
    lut = _type_code_lut(spec)
    grid = _dense_grid(rec, spec.hist_steps, spec.fut_steps)
    agent_type = lut[np.clip(grid.track_type, 0, len(lut) - 1)]  # [N] int8 AgentType of each track
    context_ok, target_ok = _eligible_tracks(rec, spec, params, grid)
    with np.errstate(divide="ignore", invalid="ignore"):  # velocities of same-time pairs (no reader makes them)
        for a in _anchor_slots(rec, spec, params, grid).tolist():
            tgt, fut_present = _window_targets(grid, a, target_ok, min_future, full_tracks)
            if len(tgt) == 0:
                continue
            _cut_window(out, rec.name, grid, a, tgt, fut_present, agent_type, context_ok, params)
    return out


def dense_codes(values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``np.unique(values, return_inverse=True)`` for integer ids [R]: (sorted distinct ids [U], code of each row [R]).

    Ids within a small range (every reader's track ids and steps) take a counting pass instead of a sort; the
    result is the same.
    """
    if len(values) == 0:
        return values[:0], np.zeros(0, dtype=np.int64)
    lo, hi = int(values.min()), int(values.max())
    span = hi - lo + 1
    if span > 4 * len(values) + 1024:
        uniq, inverse = np.unique(values, return_inverse=True)
        return uniq, inverse.reshape(-1).astype(np.int64, copy=False)
    off = values - lo  # [R]
    seen = np.zeros(span, dtype=bool)  # [span]
    seen[off] = True
    code = np.cumsum(seen, dtype=np.int64) - 1  # [span] code of each id present
    return (np.flatnonzero(seen) + lo).astype(values.dtype, copy=False), code[off]


def _dense_grid(rec: Recording, th: int, tf: int) -> _Grid:
    """Scatter the observations onto a dense (track, step) grid; small for every windowed dataset.

    The padded arrays are filled directly (``th - 1`` missing steps before, ``tf`` after, so every window slices in
    range) and the unpadded ones are views of them. NGSIM, the one long dataset, is chunked upstream.
    """
    tracks, track_idx = dense_codes(rec.track)
    s0 = int(rec.step.min())
    n_steps = int(rec.step.max()) - s0 + 1
    slot = rec.step - s0 + (th - 1)  # [R] padded slot
    n, width = len(tracks), th - 1 + n_steps + tf
    inner = slice(th - 1, th - 1 + n_steps)
    present_p = np.zeros((n, width), dtype=bool)  # [N, Th-1+S+Tf]
    present_p[track_idx, slot] = True
    pos_p = np.zeros((n, width, 2), dtype=np.float64)  # [N, Th-1+S+Tf, 2]
    pos_p[track_idx, slot, 0] = rec.x
    pos_p[track_idx, slot, 1] = rec.y
    tim_p = np.zeros((n, width), dtype=np.float64)  # [N, Th-1+S+Tf]
    tim_p[track_idx, slot] = rec.t
    track_type = np.zeros(n, dtype=np.int16)  # [N] a track's raw type is its most recent one
    track_type[track_idx] = rec.raw_type
    return _Grid(
        th=th,
        tf=tf,
        tracks=tracks,
        s0=s0,
        n_steps=n_steps,
        present=present_p[:, inner],  # [N, S]
        pos=pos_p[:, inner],  # [N, S, 2]
        tim=tim_p[:, inner],  # [N, S]
        track_type=track_type,
        present_p=present_p,
        pos_p=pos_p,
        tim_p=tim_p,
    )


def _eligible_tracks(
    rec: Recording, spec: DatasetSpec, params: WindowParams, grid: _Grid
) -> tuple[np.ndarray, np.ndarray]:
    """[N] bool masks of the tracks that may be context and of the tracks that are prediction targets."""
    if params.context_types is None:
        context_ok = np.ones(len(grid.tracks), dtype=bool)
    else:
        context_ok = _member(grid.track_type, params.context_types)
    if rec.targets is None:
        target_ok = _member(grid.track_type, spec.target_types)
    elif len(rec.targets) == 1:
        target_ok = grid.tracks == rec.targets[0]
    else:
        target_ok = np.isin(grid.tracks, rec.targets)
    return context_ok, target_ok


def _member(codes: np.ndarray, allowed: Iterable[int]) -> np.ndarray:
    """[N] bool: ``np.isin(codes, allowed)`` for small non-negative type codes, by a lookup table."""
    allowed = [int(a) for a in allowed if int(a) >= 0]
    lut = np.zeros(max([*allowed, int(codes.max(initial=0))]) + 1, dtype=bool)
    lut[allowed] = True
    return lut[codes] if codes.min(initial=0) >= 0 else np.isin(codes, allowed)


def _anchor_slots(rec: Recording, spec: DatasetSpec, params: WindowParams, grid: _Grid) -> np.ndarray:
    """[A] int64 grid slots that end a history window: the recording's anchors, the fixed window, or sliding."""
    th, n_steps = grid.th, grid.n_steps
    if rec.anchors is not None:
        anchor_slots = np.asarray(rec.anchors, dtype=np.int64) - grid.s0
        return anchor_slots[(anchor_slots >= 0) & (anchor_slots < n_steps)]
    if spec.window == "fixed":
        return np.array([th - 1], dtype=np.int64)
    first = th - 1 if params.full_history_span else 0
    return np.arange(first, n_steps, params.stride, dtype=np.int64)


def _window_targets(
    grid: _Grid, a: int, target_ok: np.ndarray, min_future: int, full_tracks: bool = False
) -> tuple[np.ndarray, np.ndarray]:
    """Targets observed at anchor slot ``a`` with at least ``min_future`` observed future steps (and, with
    ``full_tracks``, every track observed at all ``Th + Tf`` steps of the window).

    Returns:
        ([k] track rows, [k, Tf] bool future masks); k may be 0.
    """
    th, tf = grid.th, grid.tf
    ok = target_ok
    if full_tracks:
        ok = target_ok | grid.present_p[:, a : a + th + tf].all(axis=1)  # [N] window slots a .. a+Th+Tf-1
    tgt = np.flatnonzero(grid.present[:, a] & ok)
    if len(tgt) == 0:
        return tgt, np.zeros((0, tf), dtype=bool)
    f = slice(a + th, a + th + tf)
    fut_present = grid.present_p[tgt, f]  # [k, Tf]
    keep = fut_present.sum(axis=1) >= min_future
    return tgt[keep], fut_present[keep]


def _cut_window(
    out: SampleArrays,
    name: str,
    grid: _Grid,
    a: int,
    tgt: np.ndarray,
    fut_present: np.ndarray,
    agent_type: np.ndarray,
    context_ok: np.ndarray,
    params: WindowParams,
) -> None:
    """Append the samples of the window ending at anchor slot ``a``, one per target in ``tgt``; ``agent_type`` [N]
    gives each track's AgentType code."""
    th, tf = grid.th, grid.tf
    k = len(tgt)
    h = slice(a, a + th)  # history slots in padded coordinates (original a-th+1 .. a)
    f = slice(a + th, a + th + tf)
    hp = grid.present_p[:, h]  # [N, Th]
    hpos = grid.pos_p[:, h]  # [N, Th, 2]
    ht = grid.tim_p[:, h]  # [N, Th]
    origin = grid.pos[tgt, a]  # [k, 2]
    t_now = grid.tim[tgt, a]  # [k]
    track_type = grid.track_type

    vel, has_vel = _history_velocity(hpos, ht, hp)
    si, ni, ti = _select_points(hpos, hp, origin, tgt, context_ok, params.context_range**2, params.max_neighbours)
    heading = _frame_heading(hpos, hp, origin, tgt, params)  # [k]
    cos, sin = np.cos(heading), np.sin(heading)

    pts = np.empty((len(si), NUM_POINT_FIELDS), dtype=np.float32)  # [P, F]
    pts[:, 0:2] = _to_frame(hpos[ni, ti], origin[si], cos[si], sin[si])
    pts[:, 2:4] = _rotate(vel[ni, ti], cos[si], sin[si])
    pts[:, 4] = ht[ni, ti] - t_now[si]
    pts[:, 5] = agent_type[ni]
    pts[:, 6] = ni == tgt[si]
    pts[:, 7] = has_vel[ni, ti]
    counts = np.bincount(si, minlength=k)

    th_xy = _to_frame(hpos[tgt], origin[:, None], cos[:, None], sin[:, None])  # [k, Th, 2]
    hm = hp[tgt]  # [k, Th]
    th_xy[~hm] = 0.0
    fut_xy = _to_frame(grid.pos_p[tgt, f], origin[:, None], cos[:, None], sin[:, None])  # [k, Tf, 2]
    fut_xy[~fut_present] = 0.0

    out.recording.extend([name] * k)
    out.track_id.append(grid.tracks[tgt].astype(np.int64))
    out.frame.append(np.full(k, a + grid.s0, dtype=np.int64))
    out.raw_type.append(track_type[tgt].astype(np.int16))
    out.agent_type.append(agent_type[tgt])
    out.origin.append(origin)
    out.heading.append(heading.astype(np.float32))
    out.t0.append(t_now)
    out.num_points.append(counts.astype(np.int32))
    out.points.append(pts)
    out.hist.append(th_xy.astype(np.float32))
    out.hist_mask.append(hm)
    out.fut.append(fut_xy.astype(np.float32))
    out.fut_mask.append(fut_present)


def _history_velocity(hpos: np.ndarray, ht: np.ndarray, hp: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Velocity inside the window: backward difference, else forward (never using the future).

    Args:
        hpos: [N, Th, 2] m, history positions.
        ht: [N, Th] s, history times.
        hp: [N, Th] bool, observed.

    Returns:
        (vel [N, Th, 2] m/s, has_vel [N, Th] bool).
    """
    pair = hp[:, 1:] & hp[:, :-1]  # [N, Th-1]
    dtt = np.where(pair, ht[:, 1:] - ht[:, :-1], 1.0)  # [N, Th-1] s (1 where no pair)
    vel_pair = (hpos[:, 1:] - hpos[:, :-1]) / dtt[..., None]  # [N, Th-1, 2]
    vel_pair[~pair] = 0.0
    vel = np.zeros_like(hpos)  # [N, Th, 2]
    has_vel = np.zeros(hp.shape, dtype=bool)  # [N, Th]
    vel[:, 1:] = vel_pair
    has_vel[:, 1:] = pair
    fwd = ~has_vel[:, :-1] & pair  # forward difference where no backward one exists
    vel[:, :-1][fwd] = vel_pair[fwd]
    has_vel[:, :-1] |= fwd
    return vel, has_vel


def _select_points(
    hpos: np.ndarray,
    hp: np.ndarray,
    origin: np.ndarray,
    tgt: np.ndarray,
    context_ok: np.ndarray,
    range2: float,
    max_neighbours: int | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Neighbour selection: closest history point within range of the target's current position, and with
    ``max_neighbours`` only that many of the nearest such tracks (ties by track order).

    Returns:
        (sample, track, slot) indices [P] of the selected points, ordered by sample, track, time.
    """
    k = len(tgt)
    d2 = ((hpos[None, :, :, :] - origin[:, None, None, :]) ** 2).sum(-1)  # [k, N, Th]
    d2 = np.where(hp[None], d2, np.inf)
    closest = d2.min(axis=2)  # [k, N]
    near = closest <= range2  # [k, N]
    near &= context_ok[None, :]
    near[np.arange(k), tgt] = False
    if max_neighbours is not None:
        rank = np.argsort(np.argsort(np.where(near, closest, np.inf), axis=1, kind="stable"), axis=1)  # [k, N]
        near &= rank < max_neighbours
    near[np.arange(k), tgt] = True  # the target is always in its own point set
    sel = near[:, :, None] & hp[None]  # [k, N, Th]
    return np.nonzero(sel)


def _frame_heading(
    hpos: np.ndarray, hp: np.ndarray, origin: np.ndarray, tgt: np.ndarray, params: WindowParams
) -> np.ndarray:
    """[k] rad, rotation of each target frame: the direction of travel over the history, or 0."""
    if not params.align_heading:
        return np.zeros(len(tgt))
    tgt_hp = hp[tgt]  # [k, Th]
    first = np.argmax(tgt_hp, axis=1)  # earliest observed history slot
    disp = origin - hpos[tgt, first]  # [k, 2]
    moved = np.hypot(disp[:, 0], disp[:, 1]) >= params.min_heading_disp
    return np.where(moved, np.arctan2(disp[:, 1], disp[:, 0]), 0.0)  # [k]
