"""Map quality: how often the candidate centerlines of a prepared split reach the true endpoint (issue 17).

A sample's candidates (the lane table ``prepare`` writes, best first, in the target frame) *recall* its future when
the ground-truth final position lies within ``radius`` metres of a candidate polyline (point-to-segment distance).
``any`` counts a hit on any candidate, ``top`` only on the first; both are fractions of the samples with a valid
final position. This is the upper bound a centerline decoder's miss rate at the same radius can reach with its
candidate frames.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ust_bench.data.centerlines import LaneArrays
from ust_bench.geometry import segment_distance


@dataclass(frozen=True)
class Recall:
    """Candidate recall of one split.

    Attributes:
        samples: samples with a valid final position.
        with_candidates: of these, how many have at least one candidate.
        any: the fraction whose endpoint lies within ``radius`` of some candidate.
        top: the fraction whose endpoint lies within ``radius`` of the first candidate.
        mean_candidates: the mean number of candidates per sample.
        radius: metres.
    """

    samples: int
    with_candidates: int
    any: float
    top: float
    mean_candidates: float
    radius: float


def polyline_distance(points: np.ndarray, lanes: np.ndarray) -> np.ndarray:
    """Distance of each point to each polyline.

    Args:
        points: [N, 2] positions (m).
        lanes: [N, L, S, 2] polylines (m), S >= 2 samples each.

    Returns:
        [N, L] the smallest point-to-segment distance over each polyline's S - 1 segments.
    """
    return segment_distance(points[:, None, None, :], lanes[:, :, :-1], lanes[:, :, 1:]).min(-1)  # [N, L]


def candidate_recall(lanes: LaneArrays, fut: np.ndarray, fut_mask: np.ndarray, radius: float = 2.0) -> Recall:
    """Candidate recall of a split's lane table.

    Args:
        lanes: the split's candidates (``SplitArrays.lanes``), target frame.
        fut: [N, Tf, 2] ground-truth futures, target frame (m).
        fut_mask: [N, Tf] valid future steps.
        radius: the hit radius (m; Argoverse's miss threshold is 2 m).
    """
    valid = fut_mask[:, -1]  # [N]
    end = fut[valid, -1]  # [M, 2]
    dist = polyline_distance(end, lanes.lanes[valid].astype(np.float64))  # [M, L]
    n_lanes = lanes.num_lanes[valid]  # [M]
    exists = np.arange(dist.shape[1])[None, :] < n_lanes[:, None]  # [M, L]
    hit = (dist <= radius) & exists  # [M, L]
    m = int(valid.sum())
    return Recall(
        samples=m,
        with_candidates=int((n_lanes > 0).sum()),
        any=float(hit.any(1).mean()) if m else float("nan"),
        top=float(hit[:, 0].mean()) if m else float("nan"),
        mean_candidates=float(n_lanes.mean()) if m else float("nan"),
        radius=radius,
    )
