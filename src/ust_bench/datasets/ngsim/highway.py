"""Lane-box windowing for NGSIM: the conv-social-pooling sample rule with UST's point context (paper IV-A, "NGSIM").

Input is a :class:`~.reader.HighwayRecording` (one file, split and 5 Hz parity stream; rows sorted by
(segment, step)); output is the same :class:`~ust_bench.data.windows.SampleArrays` that the generic windowing
produces, so shards, collation and models are shared. Conventions, with the generic ones kept where they apply:

- **Targets** are the rows flagged ``sample`` by the reader (the reference's rule: 31st frame of the segment
  <= t < last frame - 1). Nothing else filters them.
- **History** is the target's 16 steps t-30..t (every 2nd frame) of its own segment; **future** the 25 steps
  t+2..t+50 of the same segment, missing ones masked (a segment that ends or jumps is never bridged).
- **Context** (UST; CS-LSTM's 13 x 3 grid region as raw points): every point of *another* vehicle of the same
  recording (so the same file and split, as in the reference, whose per-split ``tracks`` tables return no history
  for vehicles of other splits) at a history step, whose own Lane_ID at that step is within ``lane_offset`` of the
  target's Lane_ID at t and whose Local_Y at that step is strictly within ``context_range_ft`` of the target's
  Local_Y at t (the reference's ``abs(y) < 90``). Lane and range are tested per point, so a neighbour that enters
  the box during the history contributes only its points inside it. No lateral distance test: lanes are the
  lateral bound, as in the grid.
- **Target points**: all 16 history points of the target, whatever its lane, with ``is_target = 1``; they come first
  in each sample's point list, followed by the context points in (step, lane, Local_Y) order.
- **Coordinates** are the generic target frame without rotation: x lateral (Local_X), y longitudinal (Local_Y), in
  metres, relative to the target's position at t; ``heading`` 0; ``t`` in seconds relative to t (<= 0).
- **Velocity** is the generic finite difference inside the window: backward where the previous 5 Hz step of the
  same segment is in the window, else forward (never from the future), else ``has_vel = 0``.

Speed: all targets of a batch are windowed at once. Rows are sorted once by a composite key of (step, lane,
Local_Y) (:func:`build_highway_index`); each target's 16 x 3 (step, lane) boxes are then two ``searchsorted`` calls
each, and all points are one gather from a per-row feature table. No per-sample Python. Materialising every sample
is bound by memory traffic, not by the search: a busy NGSIM-like file has ~110 context points per sample (UST), i.e.
~3.5 KB of float32 points per raw row. So training keeps the recording and its index and cuts each batch with
``window_highway_recording(rec, rows=batch_rows, index=index)`` (:mod:`ust_bench.datasets.ngsim.store`), which gives the
same samples (tested).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ust_bench.data.schema import F_HAS_VEL, F_IS_TARGET, F_T, F_TYPE, F_VX, F_VY, F_X, F_Y, NUM_POINT_FIELDS
from ust_bench.data.spec import DatasetSpec
from ust_bench.data.windows import SampleArrays, _type_code_lut
from ust_bench.datasets.ngsim.reader import HighwayRecording
from ust_bench.datasets.ngsim.spec import CONTEXT_FT, FEET_TO_M, NGSIM

# Velocity variants of a point, by its slot in the history window (see module docstring).
_V_INNER, _V_FIRST, _V_LAST = 0, 1, 2

#: Margin (m) added around Local_Y in the composite key; any context range must stay below it.
_KEY_PAD = 1000.0

#: Slack (m) of the candidate search; candidates are then filtered with the exact ``|dy| < range`` test.
_SEARCH_EPS = 1e-6


@dataclass(frozen=True)
class HighwayWindowParams:
    """Context parameters of the NGSIM windowing; their hash can key a shard cache.

    Attributes:
        context_range_ft: longitudinal half-range of the context box in feet (the protocol states it in feet):
            90 is CS-LSTM's grid and UST, 180 is UST-180.
        lane_offset: lanes on each side of the target's lane that are context (1: own and adjacent lanes).
        min_future: valid future steps a target needs; None takes the spec's (1, which the sample rule implies).
        batch_size: targets windowed at once; bounds the temporaries (about 200 points per target).
    """

    context_range_ft: float = CONTEXT_FT
    lane_offset: int = 1
    min_future: int | None = None
    batch_size: int = 4096

    @property
    def context_range(self) -> float:
        """Half-range in metres."""
        return self.context_range_ft * FEET_TO_M


#: UST's context (paper Table III "UST") and its doubled range ("UST-180").
UST_CONTEXT = HighwayWindowParams(context_range_ft=CONTEXT_FT)
UST180_CONTEXT = HighwayWindowParams(context_range_ft=180.0)


@dataclass
class HighwayIndex:
    """Rows of one recording sorted for the context search, with their point features. Build once per recording.

    Attributes:
        order: [R] row of the recording at each sorted position (sorted by step, lane, Local_Y).
        inverse: [R] sorted position of each row.
        key: [R] float64 composite key at each sorted position, non-decreasing.
        vehicle: [R] int64 vehicle id at each sorted position.
        y: [R] float64 Local_Y (m) at each sorted position.
        features: [3 * R, F] float64 point features at each sorted position, one block per velocity variant
            (inner, first slot, current slot); x, y, t absolute (m, s), ``is_target`` 0.
        step_min: smallest step.
        lane_min: smallest lane id.
        lane_slots: lane slots per step: the recording's lanes plus one empty slot on each side.
        y_min: smallest Local_Y (m).
        width: key span of one (step, lane) block (m).
    """

    order: np.ndarray
    inverse: np.ndarray
    key: np.ndarray
    vehicle: np.ndarray
    y: np.ndarray
    features: np.ndarray
    step_min: int
    lane_min: int
    lane_slots: int
    y_min: float
    width: float

    def block_key(self, step: np.ndarray, lane: np.ndarray) -> np.ndarray:
        """Key offset of (step, lane) blocks. Lanes beyond the recording's map to an empty slot on either side;
        steps before the first give negative keys, below every row."""
        slot = np.clip(lane - self.lane_min + 1, 0, self.lane_slots - 1)
        return ((step - self.step_min) * self.lane_slots + slot) * self.width


def build_highway_index(rec: HighwayRecording, spec: DatasetSpec = NGSIM) -> HighwayIndex:
    """Sort a recording's rows for the context search and precompute per-row point features.

    Args:
        rec: one parity-stream recording, rows sorted by (segment, step).
        spec: dataset facts (type map).

    Returns:
        The index.

    Raises:
        ValueError: rows are not sorted by (segment, step).
    """
    n = len(rec)
    seg, step = rec.segment, rec.step
    dseg, dstep = np.diff(seg), np.diff(step)
    if not np.all((dseg > 0) | ((dseg == 0) & (dstep > 0))):
        raise ValueError(f"{rec.name}: rows must be sorted by (segment, step) with unique steps per segment")
    lut = _type_code_lut(spec)

    # Finite-difference velocities inside a segment (generic convention): backward, forward, per window slot.
    prev_ok = np.zeros(n, dtype=bool)  # [R] the previous row is this segment's previous step
    prev_ok[1:] = (dseg == 0) & (dstep == 1)
    next_ok = np.zeros(n, dtype=bool)
    next_ok[:-1] = prev_ok[1:]
    v_bwd = np.zeros((n, 2))  # [R, 2] m/s
    with np.errstate(divide="ignore", invalid="ignore"):
        dt = np.diff(rec.t)
        v_bwd[1:, 0] = np.diff(rec.x) / dt
        v_bwd[1:, 1] = np.diff(rec.y) / dt
    v_bwd[~prev_ok] = 0.0
    v_fwd = np.zeros((n, 2))
    v_fwd[:-1] = v_bwd[1:]
    v_fwd[~next_ok] = 0.0

    lane = rec.lane.astype(np.int64)
    lane_min = int(lane.min())
    lane_slots = int(lane.max()) - lane_min + 3
    step_min = int(step.min())
    y_min = float(rec.y.min())
    width = float(rec.y.max()) - y_min + 2 * _KEY_PAD + 1.0
    key = ((step - step_min) * lane_slots + (lane - lane_min + 1)) * width + (rec.y - y_min + _KEY_PAD)  # [R]
    order = np.argsort(key, kind="stable")
    inverse = np.empty(n, dtype=np.int64)
    inverse[order] = np.arange(n)

    features = np.zeros((3, n, NUM_POINT_FIELDS))  # [3, R, F]
    features[:, :, F_X] = rec.x[order]
    features[:, :, F_Y] = rec.y[order]
    features[:, :, F_T] = rec.t[order]
    features[:, :, F_TYPE] = lut[np.clip(rec.raw_type[order], 0, len(lut) - 1)]
    pb, nb = prev_ok[order], next_ok[order]
    vb, vf = v_bwd[order], v_fwd[order]
    features[_V_INNER, :, F_VX : F_VY + 1] = np.where(pb[:, None], vb, vf)
    features[_V_INNER, :, F_HAS_VEL] = pb | nb
    features[_V_FIRST, :, F_VX : F_VY + 1] = vf
    features[_V_FIRST, :, F_HAS_VEL] = nb
    features[_V_LAST, :, F_VX : F_VY + 1] = vb
    features[_V_LAST, :, F_HAS_VEL] = pb
    return HighwayIndex(
        order=order,
        inverse=inverse,
        key=key[order],
        vehicle=rec.track[order].astype(np.int64),
        y=rec.y[order],
        features=features.reshape(3 * n, NUM_POINT_FIELDS),
        step_min=step_min,
        lane_min=lane_min,
        lane_slots=lane_slots,
        y_min=y_min,
        width=width,
    )


def _concat_ranges(lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Concatenate the integer ranges [lo, hi) (flat [Q] arrays, hi >= lo) into one [sum(hi - lo)] array."""
    cnt = hi - lo
    total = int(cnt.sum())
    first = np.cumsum(cnt) - cnt  # output position of each range
    return np.arange(total, dtype=np.int64) + np.repeat(lo - first, cnt)


def _trim_exact(index: HighwayIndex, lo: np.ndarray, hi: np.ndarray, y0: np.ndarray, rng: float) -> None:
    """Shrink candidate ranges in place until both ends satisfy the exact test ``|y - y0| < rng``.

    The key search is padded by ``_SEARCH_EPS``, so the ranges contain every point of the box; within a (step, lane)
    block Local_Y is sorted, so only the ends can fail, and only within ``_SEARCH_EPS`` of the box edges.
    """
    n = len(index.y)
    for side_lo in (True, False):
        while True:
            end = np.clip(lo if side_lo else hi - 1, 0, n - 1)
            bad = (lo < hi) & ~(np.abs(index.y[end] - y0) < rng)
            if not bad.any():
                break
            if side_lo:
                lo[bad] += 1
            else:
                hi[bad] -= 1


def _window_batch(
    rec: HighwayRecording,
    index: HighwayIndex,
    tgt: np.ndarray,
    spec: DatasetSpec,
    params: HighwayWindowParams,
    out: SampleArrays,
) -> None:
    """Window one batch of target rows and append its samples to ``out``."""
    th, tf = spec.hist_steps, spec.fut_steps
    k = len(tgt)
    x0, y0, t0 = rec.x[tgt], rec.y[tgt], rec.t[tgt]  # [k]
    hr, hm, hist, fm, fut = _own_track(rec, tgt, th, tf)
    lo, hi = _context_boxes(rec, index, tgt, params, th)
    r_lo, r_hi = _point_ranges(index, hr, hm, lo, hi, len(rec))
    num = (r_hi - r_lo).sum(axis=1)  # [k]
    src = _concat_ranges(r_lo.ravel(), r_hi.ravel())  # [P]

    pts = index.features[src]  # [P, F] float64
    pts[:, F_X : F_Y + 1] -= np.repeat(np.stack([x0, y0], axis=1), num, axis=0)
    pts[:, F_T] -= np.repeat(t0, num)
    offset = np.cumsum(num) - num  # [k] first point of each sample
    h_dest = offset[:, None] + np.cumsum(hm, axis=1) - 1  # [k, Th]
    pts[h_dest[hm], F_IS_TARGET] = 1.0

    lut = _type_code_lut(spec)
    raw_type = rec.raw_type[tgt].astype(np.int16)
    out.recording.extend([rec.name] * k)
    out.track_id.append(rec.track[tgt].astype(np.int64))
    out.frame.append(rec.frame[tgt].astype(np.int64))
    out.agent_type.append(lut[np.clip(raw_type, 0, len(lut) - 1)].astype(np.int8))
    out.raw_type.append(raw_type)
    out.origin.append(np.stack([x0, y0], axis=1))
    out.heading.append(np.zeros(k, dtype=np.float32))
    out.t0.append(t0.astype(np.float64))
    out.num_points.append(num.astype(np.int32))
    out.points.append(pts.astype(np.float32))
    out.hist.append(hist.astype(np.float32))
    out.hist_mask.append(hm)
    out.fut.append(fut.astype(np.float32))
    out.fut_mask.append(fm)


def _own_track(
    rec: HighwayRecording, tgt: np.ndarray, th: int, tf: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Each target's own history and future in its segment, relative to its position at t.

    Rows are sorted by (segment, step), so step s-j of the segment is row r-j if present.

    Returns:
        (hr [k, Th] rows of the history slots, hm [k, Th] bool observed, hist [k, Th, 2] m,
        fm [k, Tf] bool observed, fut [k, Tf, 2] m); unobserved positions are 0.
    """
    n = len(rec)
    seg, step = rec.segment, rec.step
    x0, y0 = rec.x[tgt], rec.y[tgt]  # [k]
    s0 = step[tgt]
    back = np.arange(th - 1, -1, -1)  # [Th] steps before t, oldest first
    hr = np.clip(tgt[:, None] - back[None, :], 0, n - 1)  # [k, Th]
    hm = (tgt[:, None] >= back[None, :]) & (seg[hr] == seg[tgt][:, None]) & (step[hr] == s0[:, None] - back)  # [k, Th]
    ahead = np.arange(1, tf + 1)  # [Tf]
    fr = np.clip(tgt[:, None] + ahead[None, :], 0, n - 1)  # [k, Tf]
    fm = (tgt[:, None] + ahead < n) & (seg[fr] == seg[tgt][:, None]) & (step[fr] == s0[:, None] + ahead)  # [k, Tf]
    hist = np.stack([rec.x[hr] - x0[:, None], rec.y[hr] - y0[:, None]], axis=-1)  # [k, Th, 2]
    hist[~hm] = 0.0
    fut = np.stack([rec.x[fr] - x0[:, None], rec.y[fr] - y0[:, None]], axis=-1)  # [k, Tf, 2]
    fut[~fm] = 0.0
    return hr, hm, hist, fm, fut


def _context_boxes(
    rec: HighwayRecording, index: HighwayIndex, tgt: np.ndarray, params: HighwayWindowParams, th: int
) -> tuple[np.ndarray, np.ndarray]:
    """Sorted-position ranges of every target's context boxes, exact to ``|dy| < range``.

    For history slot j (step s-Th+1+j) and lane L+dl, the sorted positions whose Local_Y is in range. Queries are
    laid out [Th, D, k] with targets in key order, so each run of k is sorted (faster search).

    Returns:
        (lo, hi): [k, Th*D] int64 half-open ranges, slot-major then lane.
    """
    k = len(tgt)
    y0, s0 = rec.y[tgt], rec.step[tgt]  # [k]
    back = np.arange(th - 1, -1, -1)  # [Th] steps before t, oldest first
    rng = params.context_range
    dl = np.arange(-params.lane_offset, params.lane_offset + 1)  # [D]
    n_dl = len(dl)
    by_key = np.argsort(index.inverse[tgt], kind="stable")  # targets in (step, lane, y) order
    q_step = (s0[by_key] - back[:, None])[:, None, :]  # [Th, 1, k]
    q_lane = (rec.lane[tgt[by_key]].astype(np.int64)[None, :] + dl[:, None])[None, :, :]  # [1, D, k]
    base = index.block_key(q_step, q_lane) + (y0[by_key] - index.y_min + _KEY_PAD)[None, None, :]  # [Th, D, k]
    lo = np.searchsorted(index.key, (base - rng - _SEARCH_EPS).ravel(), side="left").reshape(th, n_dl, k)
    hi = np.searchsorted(index.key, (base + rng + _SEARCH_EPS).ravel(), side="right").reshape(th, n_dl, k)
    unsort = np.empty(k, dtype=np.int64)
    unsort[by_key] = np.arange(k)
    lo = np.ascontiguousarray(lo[:, :, unsort].transpose(2, 0, 1)).reshape(k, th * n_dl)  # [k, Th*D]
    hi = np.ascontiguousarray(hi[:, :, unsort].transpose(2, 0, 1)).reshape(k, th * n_dl)
    _trim_exact(index, lo, hi, np.repeat(y0, th * n_dl).reshape(k, th * n_dl), rng)
    return lo, hi


def _point_ranges(
    index: HighwayIndex, hr: np.ndarray, hm: np.ndarray, lo: np.ndarray, hi: np.ndarray, n: int
) -> tuple[np.ndarray, np.ndarray]:
    """Every sample's points as consecutive ranges of feature rows, already in output order when concatenated.

    First its history (Th ranges of length 0 or 1), then the context boxes, two ranges each: the target's own row
    at a step, if inside a box, is cut out of it.

    Returns:
        (r_lo, r_hi): [k, Th + 2*Th*D] int64 half-open ranges of rows of ``index.features``.
    """
    th = hr.shape[1]
    n_dl = lo.shape[1] // th
    own = np.where(hm, index.inverse[hr], -1)  # [k, Th] sorted position of the target's row per slot
    own = np.repeat(own, n_dl, axis=1)  # [k, Th*D]
    cut_lo, cut_hi = np.clip(own, lo, hi), np.clip(own + 1, lo, hi)
    # Velocity variant per slot: first slot forward only, current slot backward only.
    variant = np.full(th, _V_INNER)
    variant[0], variant[-1] = _V_FIRST, _V_LAST
    shift = variant * n  # [Th] offset of each slot's feature block
    c_shift = np.repeat(shift, n_dl)[None, :]  # [1, Th*D]
    h_lo = shift[None, :] + index.inverse[hr]  # [k, Th]
    r_lo = np.concatenate([h_lo, lo + c_shift, cut_hi + c_shift], axis=1)  # [k, Th + 2*Th*D]
    r_hi = np.concatenate([h_lo + hm, cut_lo + c_shift, hi + c_shift], axis=1)
    return r_lo, r_hi


def highway_targets(
    rec: HighwayRecording,
    spec: DatasetSpec = NGSIM,
    params: HighwayWindowParams = UST_CONTEXT,
    rows: np.ndarray | None = None,
) -> np.ndarray:
    """The target rows of a recording: rows flagged ``sample`` (or ``rows``) with at least ``min_future`` valid
    future steps in their own segment.

    Args:
        rec: the recording.
        spec: gives ``fut_steps`` and the default ``min_future``.
        params: may override ``min_future``.
        rows: candidate rows, ascending; None takes every row flagged ``sample``.

    Returns:
        [k] int64 rows of ``rec``, ascending.
    """
    tgt = np.flatnonzero(rec.sample) if rows is None else np.asarray(rows, dtype=np.int64)
    min_future = spec.min_future if params.min_future is None else params.min_future
    if min_future > 1 and len(tgt):
        ahead = tgt[:, None] + np.arange(1, spec.fut_steps + 1)[None, :]  # [k, Tf]
        ac = np.clip(ahead, 0, len(rec) - 1)
        ok = (ahead < len(rec)) & (rec.segment[ac] == rec.segment[tgt][:, None])
        ok &= rec.step[ac] == rec.step[tgt][:, None] + np.arange(1, spec.fut_steps + 1)[None, :]
        tgt = tgt[ok.sum(axis=1) >= min_future]
    return tgt


def window_highway_recording(
    rec: HighwayRecording,
    spec: DatasetSpec = NGSIM,
    params: HighwayWindowParams = UST_CONTEXT,
    *,
    rows: np.ndarray | None = None,
    index: HighwayIndex | None = None,
) -> SampleArrays:
    """Cut one NGSIM parity-stream recording into point-set samples.

    Args:
        rec: the recording (from :func:`ust_bench.datasets.ngsim.reader.iter_recordings`).
        spec: dataset facts (history/future steps, type map, min_future).
        params: context parameters (:data:`UST_CONTEXT` or :data:`UST180_CONTEXT`).
        rows: target rows of ``rec`` to window, ascending; None takes every row flagged ``sample``. Passing a
            subset (e.g. one batch) gives the same samples as windowing everything and selecting them.
        index: a prebuilt :func:`build_highway_index` of ``rec`` (e.g. when windowing it batch by batch).

    Returns:
        The samples in row order (segment, step), with fields as the generic windowing.
    """
    out = SampleArrays()
    if len(rec) == 0:
        return out
    if not 0 < params.context_range < _KEY_PAD:
        raise ValueError(f"context range must be in (0, {_KEY_PAD}) m, got {params.context_range}")
    tgt = highway_targets(rec, spec, params, rows)
    if len(tgt) == 0:
        return out
    if index is None:
        index = build_highway_index(rec, spec)
    for b in range(0, len(tgt), params.batch_size):
        _window_batch(rec, index, tgt[b : b + params.batch_size], spec, params, out)
    return out
