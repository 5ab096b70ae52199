"""Argoverse's candidate centerlines per sample: the lane-table rows (:mod:`ust_bench.data.centerlines`) from a map.

The candidates follow the official Argoverse baseline's approach (:func:`~ust_bench.datasets.argoverse.candidates.
candidate_lanes`: lanes near the last observed positions, extended along successors to cover the horizon, ranked
by fit to the history), resampled to ``S`` points and expressed in the sample's target frame. The *oracle* is the
training-mode candidate, ranked with history and future: the "most likely centerline" the paper trains in.
"""

from __future__ import annotations

from collections.abc import Callable
from functools import lru_cache

import numpy as np
import pyarrow as pa

from ust_bench.data.archives import Source, source_from_label
from ust_bench.data.centerlines import LaneParams, lane_schema
from ust_bench.data.spec import DatasetSpec
from ust_bench.data.windows import Recording, SampleArrays
from ust_bench.datasets.argoverse.candidates import candidate_lanes
from ust_bench.datasets.argoverse.lanes import LaneMap
from ust_bench.datasets.argoverse.maps import read_lane_map
from ust_bench.geometry import resample_polyline


@lru_cache(maxsize=16)
def _load_map(label: str) -> LaneMap:
    """The map a file path or an ``archive!member`` label names (cached per process: AV1 maps are per city)."""
    return read_lane_map(source_from_label(label))


def _to_world(xy: np.ndarray, origin: np.ndarray, heading: float) -> np.ndarray:
    c, s = np.cos(heading), np.sin(heading)
    return np.stack([c * xy[..., 0] - s * xy[..., 1], s * xy[..., 0] + c * xy[..., 1]], -1) + origin


def _to_frame(xy: np.ndarray, origin: np.ndarray, heading: float) -> np.ndarray:
    rel = xy - origin
    c, s = np.cos(heading), np.sin(heading)
    return np.stack([c * rel[..., 0] + s * rel[..., 1], -s * rel[..., 0] + c * rel[..., 1]], -1)


def lane_rows(
    arrays: SampleArrays, lane_map: LaneMap | None, spec: DatasetSpec, params: LaneParams, first_id: int
) -> pa.Table:
    """Candidate and oracle centerlines for the samples of one recording.

    Args:
        arrays: the recording's samples (target-frame history/future plus each frame's world pose).
        lane_map: the recording's map, or None (every sample then has no lane).
        spec: gives Tf and dt for the search horizon.
        params: L and S.
        first_id: ``sample_id`` of the first sample.
    """
    L, S = params.max_candidates, params.samples  # noqa: N806 - shape letters
    hist = np.concatenate(arrays.hist) if arrays.hist else np.zeros((0, spec.hist_steps, 2))
    hmask = np.concatenate(arrays.hist_mask) if arrays.hist_mask else np.zeros((0, spec.hist_steps), bool)
    fut = np.concatenate(arrays.fut) if arrays.fut else np.zeros((0, spec.fut_steps, 2))
    fmask = np.concatenate(arrays.fut_mask) if arrays.fut_mask else np.zeros((0, spec.fut_steps), bool)
    origin = np.concatenate(arrays.origin) if arrays.origin else np.zeros((0, 2))
    heading = np.concatenate(arrays.heading) if arrays.heading else np.zeros(0)
    n = len(hist)
    lanes = np.zeros((n, L, S, 2), dtype=np.float32)
    oracle = np.zeros((n, S, 2), dtype=np.float32)
    num = np.zeros(n, dtype=np.int8)
    has_oracle = np.zeros(n, dtype=bool)
    for i in range(n if lane_map is not None else 0):
        o, h = origin[i], float(heading[i])
        hist_w = _to_world(hist[i].astype(np.float64), o, h)  # [Th, 2]
        cands = candidate_lanes(lane_map, hist_w, spec.fut_steps, spec.dt, L, history_mask=hmask[i])
        for j, c in enumerate(cands[:L]):
            lanes[i, j] = _to_frame(resample_polyline(c.centerline, S), o, h)
        num[i] = min(len(cands), L)
        if fmask[i].any():
            full = np.concatenate([hist_w, _to_world(fut[i].astype(np.float64), o, h)])  # [Th+Tf, 2]
            full_mask = np.concatenate([hmask[i], fmask[i]])
            best = candidate_lanes(lane_map, full, 0, spec.dt, 1, history_mask=full_mask)
            if best:
                oracle[i] = _to_frame(resample_polyline(best[0].centerline, S), o, h)
                has_oracle[i] = True
    schema = lane_schema(params)
    return pa.Table.from_arrays(
        [
            pa.array(np.arange(first_id, first_id + n, dtype=np.int64)),
            pa.array(num),
            pa.FixedSizeListArray.from_arrays(pa.array(lanes.reshape(-1)), L * S * 2),
            pa.FixedSizeListArray.from_arrays(pa.array(oracle.reshape(-1)), S * 2),
            pa.array(has_oracle),
        ],
        schema=schema,
    )


def lane_provider(
    spec: DatasetSpec, params: LaneParams, map_path: Callable[[Recording], Source | None]
) -> Callable[[Recording, SampleArrays, int], pa.Table]:
    """A ``prepare`` hook computing the lane table of each recording's samples from its map file."""

    def provide(rec: Recording, arrays: SampleArrays, first_id: int) -> pa.Table:
        path = map_path(rec)
        lane_map = _load_map(str(path)) if path is not None else None
        return lane_rows(arrays, lane_map, spec, params, first_id)

    return provide
