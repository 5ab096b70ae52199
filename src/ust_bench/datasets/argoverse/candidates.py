"""Candidate centerlines for one agent: lane sequences from a :class:`~.lanes.LaneMap`, ranked by fit to the history.

They follow the official Argoverse baseline (jagjeet-singh/argoverse-forecasting
``utils/map_features_utils.py::get_candidate_centerlines_for_trajectory`` and argoverse-api
``map_api.get_candidate_centerlines_for_traj``), see :func:`candidate_lanes` for the steps and where we differ.
"""

from __future__ import annotations

from collections.abc import Callable, Collection
from dataclasses import dataclass
from typing import Any

import numpy as np

from ust_bench.datasets.argoverse.lanes import LaneMap
from ust_bench.geometry import (
    crop_polyline,
    cumulative_length,
    dedupe_polyline,
    interpolate_polyline,
    to_frenet,
)


@dataclass(frozen=True)
class LaneCandidate:
    """One candidate lane sequence for an agent, with how well it fits the observed history.

    Attributes:
        lane_ids: lane ids in the direction of travel.
        centerline: [S, 2] float64 concatenated centerline, m, cropped to the history and the horizon.
        score: history points within ``lane_half_width`` of the centerline and inside its extent (the baseline's
            point-in-polygon score with hallucinated lane polygons of constant width).
        mean_offset: m, mean absolute lateral offset of the history from the centerline.
        aligned: whether the agent moves forward along the centerline over the history (or is nearly static).
        lookahead_offset: m, lateral offset of the constant-velocity extrapolation ``lookahead`` s ahead.
    """

    lane_ids: tuple[int, ...]
    centerline: np.ndarray
    score: int
    mean_offset: float
    aligned: bool
    lookahead_offset: float


def _walk(
    lane_map: LaneMap, start: int, start_dist: float, threshold: float, forward: bool, max_paths: int
) -> list[list[int]]:
    """Depth-first search along successors (or predecessors) until the path covers ``threshold`` metres.

    Lanes missing from the map (local AV2 maps reference their outside neighbours) end a path; a lane is never
    revisited within one path; at most ``max_paths`` paths are returned (the branching is small on real maps).
    """
    out: list[list[int]] = []
    stack: list[tuple[list[int], float]] = [([start], start_dist)]
    while stack and len(out) < max_paths:
        path, dist = stack.pop()
        lane = lane_map.lanes[path[-1]]
        nxt = [c for c in (lane.successors if forward else lane.predecessors) if c in lane_map.lanes and c not in path]
        if dist >= threshold or not nxt:
            out.append(path)
            continue
        for c in reversed(nxt):  # reversed: pop in the map's order
            stack.append((path + [c], dist + lane_map.lanes[c].length))
    return out


def _remove_overlapping(seqs: list[tuple[int, ...]]) -> list[tuple[int, ...]]:
    """Drop duplicates and sequences contained (contiguously) in another.

    As argoverse-api ``centerline_utils.remove_overlapping_lane_seq``.
    """
    uniq = list(dict.fromkeys(seqs))
    keep = []
    for i, a in enumerate(uniq):
        contained = any(
            j != i and len(b) > len(a) and any(b[k : k + len(a)] == a for k in range(len(b) - len(a) + 1))
            for j, b in enumerate(uniq)
        )
        if not contained:
            keep.append(a)
    return keep


def candidate_lanes(
    lane_map: LaneMap,
    history_xy: np.ndarray,
    fut_steps: int,
    dt: float,
    max_candidates: int = 6,
    *,
    history_mask: np.ndarray | None = None,
    search_radius: float = 2.5,
    max_search_radius: float = 50.0,
    lane_half_width: float = 1.9,
    horizon_scale: float = 1.5,
    min_front: float = 10.0,
    back_margin: float = 5.0,
    duplicate_tol: float = 1.0,
    lookahead: float = 1.0,
    lane_types: Collection[str] | None = None,
    max_paths: int = 64,
) -> list[LaneCandidate]:
    """Candidate lane sequences for one agent, best first (the official Argoverse baseline's approach).

    Steps (jagjeet-singh/argoverse-forecasting ``get_candidate_centerlines_for_trajectory``):

    1. Lanes whose centerline passes within ``search_radius`` of the last observed position; the radius doubles
       until some lane is found or it exceeds ``max_search_radius`` (the baseline's Manhattan bubble of 2.5 m).
    2. From each, a depth-first search along successors covers the horizon at the agent's speed:
       ``max(min_front, horizon_scale * speed * fut_steps * dt)`` metres beyond the agent (the baseline assumes a
       fixed speed instead), and along predecessors the history's path length plus ``back_margin``. Past and
       future paths are joined; sequences contained in another are dropped.
    3. Ranking by fit to the observed history: first candidates the agent moves forward along (``aligned``), then
       the point-in-polygon score (history points within ``lane_half_width``; Argoverse 1 hallucinates 3.8 m wide
       lanes), then the mean lateral offset, then the offset of a ``lookahead`` s constant-velocity extrapolation.
       This is a deterministic replacement for the baseline's test-time heuristic, which keeps the first half of
       the aligned candidates by score and draws the rest at random weighted by score.
    4. Near-duplicates (future parts within ``duplicate_tol`` everywhere, e.g. the same path through two
       overlapping lane segments) are dropped and the top ``max_candidates`` kept.

    Training frame: the baseline's train mode ranks with the *whole* trajectory (history and future) and keeps the
    first candidate (the "oracle" centerline). Call this with the full trajectory as ``history_xy`` and
    ``fut_steps=0`` to get it.

    Args:
        lane_map: the lane graph.
        history_xy: [Th, 2] observed positions, m, map frame, oldest first.
        fut_steps: Tf, predicted steps.
        dt: s per step.
        max_candidates: N, candidates returned at most.
        history_mask: [Th] bool, observed steps (None: all).
        search_radius: m, initial search radius around the last observed position.
        max_search_radius: m, the radius is doubled up to this.
        lane_half_width: m, half width of the lane polygon used by the score.
        horizon_scale: margin on the distance covered at constant speed over the horizon.
        min_front: m, minimum distance searched ahead (covers a stopped agent that pulls away).
        back_margin: m, kept behind the first history point.
        duplicate_tol: m, two candidates closer than this at every sampled future point are duplicates.
        lookahead: s, horizon of the tie-breaking constant-velocity extrapolation.
        lane_types: lane types allowed (None: all; e.g. ``{"VEHICLE", "BUS"}`` for vehicles on AV2 maps).
        max_paths: cap on the paths of one depth-first search.

    Returns:
        Up to ``max_candidates`` candidates, best first; empty when no lane lies within ``max_search_radius``
        (the baseline asserts instead; callers fall back to map-free prediction).
    """
    seen = _observed_motion(history_xy, history_mask, dt)
    front = max(min_front, horizon_scale * seen.speed * fut_steps * dt)
    back = seen.path_len + back_margin

    def allowed(lane_id: int) -> bool:
        return lane_types is None or lane_map.lanes[lane_id].lane_type in lane_types

    start_lanes = _start_lanes(lane_map, seen.last, search_radius, max_search_radius, allowed)
    if not start_lanes:
        return []
    seqs = _lane_sequences(lane_map, start_lanes, seen.last, front, back, max_paths, allowed)
    ranked = _rank_sequences(lane_map, seqs, seen, front, back_margin, lane_half_width, lookahead)
    return _drop_duplicates(ranked, duplicate_tol, max_candidates)


@dataclass(frozen=True)
class _ObservedMotion:
    """What :func:`candidate_lanes` uses of an observed history.

    Attributes:
        obs: [n, 2] m, the observed positions, oldest first.
        last: [2] m, the last observed position.
        disp: m, straight-line displacement from the first to the last observed position.
        speed: m/s, that displacement over the elapsed time (0 for a single observation).
        vel: [2] m/s, the most recent finite-difference velocity (0 for a single observation).
        path_len: m, length of the observed path.
    """

    obs: np.ndarray
    last: np.ndarray
    disp: float
    speed: float
    vel: np.ndarray
    path_len: float


def _observed_motion(history_xy: np.ndarray, history_mask: np.ndarray | None, dt: float) -> _ObservedMotion:
    """Observed positions, speed, recent velocity and path length of a history (raises if nothing is observed)."""
    hist = np.asarray(history_xy, dtype=np.float64)
    mask = np.ones(len(hist), dtype=bool) if history_mask is None else np.asarray(history_mask, dtype=bool)
    steps = np.flatnonzero(mask)
    if len(steps) == 0:
        raise ValueError("history has no observed step")
    obs = hist[steps]  # [n, 2]
    last = obs[-1]
    elapsed = (steps[-1] - steps[0]) * dt
    disp = float(np.hypot(*(obs[-1] - obs[0])))
    speed = disp / elapsed if elapsed > 0 else 0.0  # m/s
    if len(steps) >= 2:
        vel = (obs[-1] - obs[-2]) / ((steps[-1] - steps[-2]) * dt)  # m/s, most recent
    else:
        vel = np.zeros(2)
    path_len = float(np.hypot(*np.diff(obs, axis=0).T).sum()) if len(obs) > 1 else 0.0
    return _ObservedMotion(obs=obs, last=last, disp=disp, speed=speed, vel=vel, path_len=path_len)


def _start_lanes(
    lane_map: LaneMap, last: np.ndarray, search_radius: float, max_search_radius: float, allowed: Callable[[int], bool]
) -> list[int]:
    """Allowed lanes near the last observed position, the radius doubling until some lane is found or it is maxed."""
    radius, start_lanes = search_radius, []
    while True:
        start_lanes = [i for i in lane_map.lanes_near(last, radius) if allowed(i)]
        if start_lanes or radius >= max_search_radius:
            break
        radius = min(2.0 * radius, max_search_radius)
    return start_lanes


def _lane_sequences(
    lane_map: LaneMap,
    start_lanes: list[int],
    last: np.ndarray,
    front: float,
    back: float,
    max_paths: int,
    allowed: Callable[[int], bool],
) -> list[tuple[int, ...]]:
    """Past and future lane paths through each start lane, joined; contained and disallowed sequences dropped."""
    seqs: list[tuple[int, ...]] = []
    for lane_id in start_lanes:
        cl = dedupe_polyline(lane_map.lanes[lane_id].centerline)
        if len(cl) < 2:
            continue
        s_here = float(np.clip(to_frenet(last[None], cl)[0, 0], 0.0, cumulative_length(cl)[-1]))
        length = float(cumulative_length(cl)[-1])
        fut = _walk(lane_map, lane_id, length - s_here, front, True, max_paths)
        past = _walk(lane_map, lane_id, s_here, back, False, max_paths)
        seqs.extend(tuple(p[::-1][:-1] + f) for p in past for f in fut)
    return [s for s in _remove_overlapping(seqs) if all(allowed(i) for i in s)]


def _rank_sequences(
    lane_map: LaneMap,
    seqs: list[tuple[int, ...]],
    seen: _ObservedMotion,
    front: float,
    back_margin: float,
    lane_half_width: float,
    lookahead: float,
) -> list[tuple[tuple, LaneCandidate, np.ndarray]]:
    """Score each sequence against the history and sort best first.

    Returns:
        (sort key, candidate, [16, 2] sampled future part of its centerline for the duplicate test), sorted by key.
    """
    obs, last = seen.obs, seen.last
    cands: list[tuple[tuple, LaneCandidate, np.ndarray]] = []
    probe = np.concatenate([obs, (last + seen.vel * lookahead)[None]])  # [n+1, 2]
    for seq in seqs:
        full = dedupe_polyline(np.concatenate([lane_map.lanes[i].centerline for i in seq]))
        if len(full) < 2:
            continue
        sd = to_frenet(probe, full)  # [n+1, 2]
        length = float(cumulative_length(full)[-1])
        s_first, s_last = float(sd[0, 0]), float(sd[-2, 0])
        s_lo, s_hi = min(s_first, s_last) - back_margin, s_last + front
        if s_hi <= 0.0 or s_lo >= length:
            continue
        crop = crop_polyline(full, s_lo, s_hi)
        sd_h = sd[:-1]
        inside = (np.abs(sd_h[:, 1]) <= lane_half_width) & (sd_h[:, 0] >= 0.0) & (sd_h[:, 0] <= length)
        aligned = bool(s_last - s_first > 0.0 or seen.disp < 1.0)
        cand = LaneCandidate(
            lane_ids=seq,
            centerline=crop,
            score=int(inside.sum()),
            mean_offset=float(np.abs(sd_h[:, 1]).mean()),
            aligned=aligned,
            lookahead_offset=float(abs(sd[-1, 1])),
        )
        key = (not cand.aligned, -cand.score, round(cand.mean_offset, 6), cand.lookahead_offset, seq)
        future = interpolate_polyline(full, s_last + np.linspace(0.0, front, 16))  # [16, 2] for duplicate tests
        cands.append((key, cand, future))
    cands.sort(key=lambda c: c[0])
    return cands


def _drop_duplicates(
    ranked: list[tuple[tuple, LaneCandidate, np.ndarray]], duplicate_tol: float, max_candidates: int
) -> list[LaneCandidate]:
    """The best ``max_candidates`` candidates whose future parts differ by ``duplicate_tol`` somewhere."""
    kept: list[LaneCandidate] = []
    kept_future: list[np.ndarray] = []
    for _, cand, future in ranked:
        if any(np.hypot(*(future - f).T).max() < duplicate_tol for f in kept_future):
            continue
        kept.append(cand)
        kept_future.append(future)
        if len(kept) == max_candidates:
            break
    return kept


def candidate_centerlines(
    lane_map: LaneMap,
    history_xy: np.ndarray,
    fut_steps: int,
    dt: float,
    max_candidates: int = 6,
    **kwargs: Any,
) -> list[np.ndarray]:
    """Candidate centerlines for one agent, best first: the polylines of :func:`candidate_lanes`.

    Args:
        lane_map: the lane graph.
        history_xy: [Th, 2] observed positions, m, map frame, oldest first.
        fut_steps: Tf, predicted steps.
        dt: s per step.
        max_candidates: N, centerlines returned at most.
        **kwargs: keyword options of :func:`candidate_lanes` (``history_mask``, ``lane_types`` ...).

    Returns:
        Up to N float64 polylines [S_i, 2] in map metres, in the direction of travel; empty when no lane is near.
    """
    return [c.centerline for c in candidate_lanes(lane_map, history_xy, fut_steps, dt, max_candidates, **kwargs)]
