"""The lane graph both Argoverse map formats are read into: lane segments and a grid index over their centerlines.

The readers are :mod:`~ust_bench.datasets.argoverse.av1_map` (vector-map XML) and
:mod:`~ust_bench.datasets.argoverse.av2_map` (log-map JSON); the candidate search that walks the graph is
:mod:`~ust_bench.datasets.argoverse.candidates`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Final

import numpy as np

from ust_bench.geometry import cumulative_length, segment_distance

#: Lane types of Argoverse 2 (av2-api ``LaneType``); Argoverse 1 lanes are all vehicle lanes.
LANE_TYPES: Final[tuple[str, ...]] = ("VEHICLE", "BIKE", "BUS")
#: Grid cells one centerline segment may be listed in. Real segments are metres long against 20 m cells, so they
#: touch a handful; a longer one (a damaged map's far-off point) is checked at every query instead of being listed,
#: which gives the same answers and keeps the index small.
MAX_SEGMENT_CELLS: Final[int] = 4096
#: Cell coordinates the index keys hold (``_cell_key`` packs two of them into an int64).
_MAX_CELL: Final[float] = float(2**31 - 1)


@dataclass
class LaneSegment:
    """One lane segment of a lane graph.

    Attributes:
        id: lane id, unique within its map.
        centerline: [S, 2] float64 centerline in map metres, in the direction of travel (S >= 2).
        predecessors: ids of the lanes that lead into this one (some may lie outside a local map).
        successors: ids of the lanes this one leads into.
        left_neighbor: id of the adjacent lane on the left, or None.
        right_neighbor: id of the adjacent lane on the right, or None.
        is_intersection: whether the lane lies inside an intersection.
        lane_type: ``VEHICLE``, ``BIKE`` or ``BUS`` (Argoverse 1: always ``VEHICLE``).
        turn_direction: ``NONE``, ``LEFT`` or ``RIGHT`` (Argoverse 1 only; ``NONE`` for Argoverse 2).
        has_traffic_control: Argoverse 1 only; False for Argoverse 2.
    """

    id: int
    centerline: np.ndarray
    predecessors: tuple[int, ...] = ()
    successors: tuple[int, ...] = ()
    left_neighbor: int | None = None
    right_neighbor: int | None = None
    is_intersection: bool = False
    lane_type: str = "VEHICLE"
    turn_direction: str = "NONE"
    has_traffic_control: bool = False

    @property
    def length(self) -> float:
        """Centerline length, m."""
        return float(cumulative_length(self.centerline)[-1])


@dataclass
class LaneMap:
    """A lane graph with a uniform-grid spatial index over its centerline segments.

    The index is built once, at construction: build a new LaneMap after changing ``lanes``.

    Attributes:
        lanes: lane id -> segment.
        city: city name, if known.
        source: file it was read from, if any.
        cell: m, grid cell size of the spatial index (a segment is listed in every cell its bounding box touches, up
            to :data:`MAX_SEGMENT_CELLS`; a larger one is checked at every query).
    """

    lanes: dict[int, LaneSegment]
    city: str | None = None
    source: Path | None = None
    cell: float = 20.0
    _seg_a: np.ndarray = field(init=False, repr=False)
    _seg_b: np.ndarray = field(init=False, repr=False)
    _seg_lane: np.ndarray = field(init=False, repr=False)
    _lane_ids: np.ndarray = field(init=False, repr=False)
    _keys: np.ndarray = field(init=False, repr=False)
    _key_seg: np.ndarray = field(init=False, repr=False)
    _unlisted: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        self._build_index()

    def _build_index(self) -> None:
        ids = list(self.lanes)
        self._lane_ids = np.asarray(ids, dtype=np.int64)  # [L]
        if not ids:
            self._seg_a = self._seg_b = np.zeros((0, 2))
            self._seg_lane = self._keys = self._key_seg = self._unlisted = np.zeros(0, dtype=np.int64)
            return
        cls = [np.asarray(self.lanes[i].centerline, dtype=np.float64) for i in ids]
        self._seg_a = np.concatenate([c[:-1] for c in cls])  # [M, 2]
        self._seg_b = np.concatenate([c[1:] for c in cls])  # [M, 2]
        self._seg_lane = np.repeat(np.arange(len(ids)), [len(c) - 1 for c in cls])  # [M]
        with np.errstate(invalid="ignore", over="ignore"):
            lo_f = np.floor(np.minimum(self._seg_a, self._seg_b) / self.cell)  # [M, 2] float cell coordinates
            hi_f = np.floor(np.maximum(self._seg_a, self._seg_b) / self.cell)
            cells_f = (hi_f[:, 0] - lo_f[:, 0] + 1) * (hi_f[:, 1] - lo_f[:, 1] + 1)  # [M]
            listed = (cells_f <= MAX_SEGMENT_CELLS) & (np.abs(lo_f) <= _MAX_CELL).all(1) & (hi_f <= _MAX_CELL).all(1)
        self._unlisted = np.flatnonzero(~listed)  # [M'] segments checked at every query (none on a sound map)
        rows = np.flatnonzero(listed)
        lo = lo_f[rows].astype(np.int64)  # [m, 2]
        hi = hi_f[rows].astype(np.int64)  # [m, 2]
        span = hi - lo + 1  # [m, 2]
        count = span[:, 0] * span[:, 1]  # [m] cells per segment
        at = np.repeat(np.arange(len(lo)), count)  # [C] row of each (segment, cell) pair
        within = np.arange(len(at)) - np.repeat(np.cumsum(count) - count, count)  # [C] index inside the box
        cx = lo[at, 0] + within // span[at, 1]
        cy = lo[at, 1] + within % span[at, 1]
        keys = self._cell_key(cx, cy)
        order = np.argsort(keys, kind="stable")
        self._keys, self._key_seg = keys[order], rows[at][order]

    @staticmethod
    def _cell_key(cx: np.ndarray, cy: np.ndarray) -> np.ndarray:
        return (cx + (1 << 31)) * (1 << 32) + (cy + (1 << 31))

    def _candidate_segments(self, p: np.ndarray, radius: float) -> np.ndarray:
        """Sorted ids of the segments listed in the cells within ``radius`` of ``p``, and the unlisted ones (a
        superset of the segments within ``radius``: the distances decide)."""
        with np.errstate(invalid="ignore", over="ignore"):
            lo_f = np.floor((p - radius) / self.cell)
            hi_f = np.floor((p + radius) / self.cell)
        cells = float(np.prod(hi_f - lo_f + 1))  # nan for a non-finite point
        if not (np.abs(lo_f) <= _MAX_CELL).all() or not (np.abs(hi_f) <= _MAX_CELL).all() or cells > len(self._keys):
            return np.arange(len(self._seg_lane))  # beyond the grid's range, or more cells than it lists: every one
        lo, hi = lo_f.astype(np.int64), hi_f.astype(np.int64)
        gx, gy = np.meshgrid(np.arange(lo[0], hi[0] + 1), np.arange(lo[1], hi[1] + 1), indexing="ij")
        keys = self._cell_key(gx.ravel(), gy.ravel())
        start = np.searchsorted(self._keys, keys, side="left")
        stop = np.searchsorted(self._keys, keys, side="right")
        hit = start < stop
        found = [self._key_seg[a:b] for a, b in zip(start[hit], stop[hit], strict=True)]
        return np.unique(np.concatenate([*found, self._unlisted])) if found or len(self._unlisted) else self._unlisted

    def lane_distances(self, point: np.ndarray, radius: float) -> tuple[np.ndarray, np.ndarray]:
        """Lanes whose centerline passes within ``radius`` of a point.

        Args:
            point: [2] query position, m.
            radius: m.

        Returns:
            (ids [L'] int64, distances [L'] float64 m), sorted by distance (ties by id).
        """
        p = np.asarray(point, dtype=np.float64).reshape(2)
        segs = self._candidate_segments(p, radius)
        if not len(segs):
            return np.zeros(0, dtype=np.int64), np.zeros(0)
        dist = segment_distance(p, self._seg_a[segs], self._seg_b[segs])  # [m]
        lane = self._seg_lane[segs]
        best = np.full(len(self._lane_ids), np.inf)
        np.minimum.at(best, lane, dist)
        near = np.flatnonzero(best <= radius)
        ids, dists = self._lane_ids[near], best[near]
        order = np.lexsort((ids, dists))
        return ids[order], dists[order]

    def lanes_near(self, point: np.ndarray, radius: float) -> list[int]:
        """Ids of the lanes whose centerline passes within ``radius`` of a point, nearest first.

        Args:
            point: [2] query position, m.
            radius: m.

        Returns:
            Lane ids sorted by distance.
        """
        return self.lane_distances(point, radius)[0].tolist()
