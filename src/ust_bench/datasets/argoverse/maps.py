"""Lane maps: readers for the Argoverse 1 and 2 map formats and candidate centerlines (paper section IV-A, Argoverse).

Formats:

- **Argoverse 2** ``log_map_archive_<id>.json`` (av2-api ``map_api.py``): top-level ``lane_segments`` keyed by id;
  each has ``centerline`` (list of ``{x, y, z}``, m), ``predecessors``, ``successors``, ``left_neighbor_id``,
  ``right_neighbor_id`` (id or null), ``is_intersection`` and ``lane_type`` (VEHICLE/BIKE/BUS). Drivable areas and
  crossings are not read.
- **Argoverse 1** ``pruned_argoverse_{PIT,MIA}_{10314,10316}_vector_map.xml`` (argoverse-api
  ``data_loading/vector_map_loader.py``): a modified OpenStreetMap file with root ``<ArgoverseVectorMap>`` whose
  children are ``<node id x y [height]/>`` and ``<way lane_id>`` elements. A way lists its centerline as
  ``<nd ref>`` node references and its attributes as ``<tag k v>`` children: ``has_traffic_control``,
  ``is_intersection`` (``True``/``False``), ``turn_direction`` (``NONE``/``LEFT``/``RIGHT``), ``l_neighbor_id``,
  ``r_neighbor_id`` (an id or ``None``) and any number of ``predecessor``/``successor`` tags. The format has no
  lane type (all Argoverse 1 lanes are vehicle lanes) and heights are dropped here (the task is 2-D).

Candidate centerlines follow the official Argoverse baseline (jagjeet-singh/argoverse-forecasting
``utils/map_features_utils.py::get_candidate_centerlines_for_trajectory`` and argoverse-api
``map_api.get_candidate_centerlines_for_traj``), see :func:`candidate_lanes` for the steps and where we differ.
"""

from __future__ import annotations

import json
import math
import re
import xml.parsers.expat
from collections.abc import Callable, Collection
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Final
from xml.sax.saxutils import quoteattr

import numpy as np

from ust_bench.atomic import atomic_write_text
from ust_bench.data.archives import ArchiveMember, as_source, read_bytes
from ust_bench.errors import InputError
from ust_bench.geometry import (
    crop_polyline,
    cumulative_length,
    dedupe_polyline,
    interpolate_polyline,
    to_frenet,
)

#: Argoverse 1 city ids used in the vector-map file names (argoverse-api ``map_api.py``).
AV1_CITY_IDS: Final[dict[str, int]] = {"PIT": 10314, "MIA": 10316}
_AV1_MAP_NAME = re.compile(r"pruned_argoverse_([A-Z]+)_(\d+)_vector_map\.xml$")
#: Lane types of Argoverse 2 (av2-api ``LaneType``); Argoverse 1 lanes are all vehicle lanes.
LANE_TYPES: Final[tuple[str, ...]] = ("VEHICLE", "BIKE", "BUS")
TURN_DIRECTIONS: Final[tuple[str, ...]] = ("NONE", "LEFT", "RIGHT")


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
        cell: m, grid cell size of the spatial index (a segment is listed in every cell its bounding box touches).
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

    def __post_init__(self) -> None:
        self._build_index()

    def _build_index(self) -> None:
        ids = list(self.lanes)
        self._lane_ids = np.asarray(ids, dtype=np.int64)  # [L]
        if not ids:
            self._seg_a = self._seg_b = np.zeros((0, 2))
            self._seg_lane = self._keys = self._key_seg = np.zeros(0, dtype=np.int64)
            return
        cls = [np.asarray(self.lanes[i].centerline, dtype=np.float64) for i in ids]
        self._seg_a = np.concatenate([c[:-1] for c in cls])  # [M, 2]
        self._seg_b = np.concatenate([c[1:] for c in cls])  # [M, 2]
        self._seg_lane = np.repeat(np.arange(len(ids)), [len(c) - 1 for c in cls])  # [M]
        lo = np.floor(np.minimum(self._seg_a, self._seg_b) / self.cell).astype(np.int64)  # [M, 2]
        hi = np.floor(np.maximum(self._seg_a, self._seg_b) / self.cell).astype(np.int64)  # [M, 2]
        span = hi - lo + 1  # [M, 2]
        count = span[:, 0] * span[:, 1]  # [M] cells per segment
        seg = np.repeat(np.arange(len(lo)), count)  # [C]
        within = np.arange(len(seg)) - np.repeat(np.cumsum(count) - count, count)  # [C] index inside the box
        cx = lo[seg, 0] + within // span[seg, 1]
        cy = lo[seg, 1] + within % span[seg, 1]
        keys = self._cell_key(cx, cy)
        order = np.argsort(keys, kind="stable")
        self._keys, self._key_seg = keys[order], seg[order]

    @staticmethod
    def _cell_key(cx: np.ndarray, cy: np.ndarray) -> np.ndarray:
        return (cx + (1 << 31)) * (1 << 32) + (cy + (1 << 31))

    def lane_distances(self, point: np.ndarray, radius: float) -> tuple[np.ndarray, np.ndarray]:
        """Lanes whose centerline passes within ``radius`` of a point.

        Args:
            point: [2] query position, m.
            radius: m.

        Returns:
            (ids [L'] int64, distances [L'] float64 m), sorted by distance (ties by id).
        """
        p = np.asarray(point, dtype=np.float64).reshape(2)
        lo = np.floor((p - radius) / self.cell).astype(np.int64)
        hi = np.floor((p + radius) / self.cell).astype(np.int64)
        gx, gy = np.meshgrid(np.arange(lo[0], hi[0] + 1), np.arange(lo[1], hi[1] + 1), indexing="ij")
        keys = self._cell_key(gx.ravel(), gy.ravel())
        start = np.searchsorted(self._keys, keys, side="left")
        stop = np.searchsorted(self._keys, keys, side="right")
        hit = start < stop
        if not hit.any():
            return np.zeros(0, dtype=np.int64), np.zeros(0)
        segs = np.unique(np.concatenate([self._key_seg[a:b] for a, b in zip(start[hit], stop[hit], strict=True)]))
        a, b = self._seg_a[segs], self._seg_b[segs]  # [m, 2]
        ab = b - a
        len2 = (ab**2).sum(-1)
        u = np.clip(((p - a) * ab).sum(-1) / np.where(len2 > 0, len2, 1.0), 0.0, 1.0)  # [m]
        dist = np.hypot(*(a + u[:, None] * ab - p).T)  # [m]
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


# ----------------------------------------------------------------------------------------------------------------
# Argoverse 2 map JSON


def _num(path: Path, where: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise InputError(path, None, where, f"expected a finite number, got {value!r}")
    return float(value)


def _lane_id(path: Path, where: str, value: Any, nullable: bool = False) -> int | None:
    if value is None and nullable:
        return None
    if isinstance(value, bool):
        raise InputError(path, None, where, f"expected a lane id, got {value!r}")
    try:
        return int(value)
    except (TypeError, ValueError):
        raise InputError(path, None, where, f"expected a lane id, got {value!r}") from None


def read_av2_map(path: str | Path | ArchiveMember) -> LaneMap:
    """Read the lane segments of an Argoverse 2 ``log_map_archive_<id>.json``.

    Args:
        path: the map JSON (a file, or a member of the scenario's archive).

    Returns:
        The lane map (``city`` is None: AV2 names the city in the scenario, not the map).

    Raises:
        InputError: invalid JSON (with its line), no ``lane_segments``, or a lane with a missing/ill-typed field
            (the field is named as ``lane_segments.<id>.<field>``), or a centerline of fewer than 2 points.
    """
    path = as_source(path)
    try:
        doc = json.loads(read_bytes(path).decode("utf-8"))
    except json.JSONDecodeError as exc:
        raise InputError(path, exc.lineno, None, f"invalid JSON: {exc.msg}") from None
    except UnicodeDecodeError as exc:
        raise InputError(path, None, None, f"not UTF-8 text: {exc}") from None
    if not isinstance(doc, dict) or not isinstance(doc.get("lane_segments"), dict):
        raise InputError(path, None, "lane_segments", "missing or not an object keyed by lane id")
    lanes: dict[int, LaneSegment] = {}
    for key, raw in doc["lane_segments"].items():
        where = f"lane_segments.{key}"
        if not isinstance(raw, dict):
            raise InputError(path, None, where, "not an object")
        for name in ("centerline", "predecessors", "successors", "is_intersection"):
            if name not in raw:
                raise InputError(path, None, f"{where}.{name}", "missing field")
        lane_id = _lane_id(path, f"{where}.id", raw.get("id", key))
        pts = raw["centerline"]
        if not isinstance(pts, list) or len(pts) < 2:
            raise InputError(path, None, f"{where}.centerline", "expected a list of at least 2 points")
        cl = np.empty((len(pts), 2))
        for j, pt in enumerate(pts):
            if not isinstance(pt, dict) or "x" not in pt or "y" not in pt:
                raise InputError(path, None, f"{where}.centerline[{j}]", "expected an object with x and y")
            cl[j, 0] = _num(path, f"{where}.centerline[{j}].x", pt["x"])
            cl[j, 1] = _num(path, f"{where}.centerline[{j}].y", pt["y"])
        links = {}
        for name in ("predecessors", "successors"):
            if not isinstance(raw[name], list):
                raise InputError(path, None, f"{where}.{name}", "expected a list of lane ids")
            links[name] = tuple(_lane_id(path, f"{where}.{name}", v) for v in raw[name])
        if not isinstance(raw["is_intersection"], bool):
            raise InputError(
                path, None, f"{where}.is_intersection", f"expected true/false, got {raw['is_intersection']!r}"
            )
        lane_type = raw.get("lane_type", "VEHICLE")
        if lane_type not in LANE_TYPES:
            raise InputError(
                path, None, f"{where}.lane_type", f"unknown lane type {lane_type!r}; expected {LANE_TYPES}"
            )
        lanes[lane_id] = LaneSegment(
            id=lane_id,
            centerline=cl,
            predecessors=links["predecessors"],  # type: ignore[arg-type]
            successors=links["successors"],  # type: ignore[arg-type]
            left_neighbor=_lane_id(path, f"{where}.left_neighbor_id", raw.get("left_neighbor_id"), nullable=True),
            right_neighbor=_lane_id(path, f"{where}.right_neighbor_id", raw.get("right_neighbor_id"), nullable=True),
            is_intersection=raw["is_intersection"],
            lane_type=lane_type,
        )
    return LaneMap(lanes=lanes, source=path)


# ----------------------------------------------------------------------------------------------------------------
# Argoverse 1 vector map XML


def av1_city_id(city: str) -> int:
    """The map id of an Argoverse 1 city (``PIT`` 10314, ``MIA`` 10316), which its map file names carry.

    Raises:
        ValueError: an unknown city.
    """
    if city not in AV1_CITY_IDS:
        raise ValueError(f"unknown Argoverse 1 city {city!r}; expected one of {sorted(AV1_CITY_IDS)}")
    return AV1_CITY_IDS[city]


def av1_vector_map_name(city: str) -> str:
    """File name of a city's vector map, e.g. ``pruned_argoverse_PIT_10314_vector_map.xml``.

    Args:
        city: ``PIT`` or ``MIA``.

    Returns:
        The file name.
    """
    return f"pruned_argoverse_{city}_{av1_city_id(city)}_vector_map.xml"


def _parse_bool(path: Path, line: int, key: str, value: str) -> bool:
    if value not in ("True", "False"):
        raise InputError(path, line, f"tag {key}", f"expected True or False, got {value!r}")
    return value == "True"


def read_av1_vector_map(path: str | Path) -> LaneMap:
    """Read an Argoverse 1 ``pruned_argoverse_<CITY>_<id>_vector_map.xml``.

    Nodes may be defined before or after the ways that reference them (the official files list nodes first).

    Args:
        path: the vector map XML.

    Returns:
        The lane map; ``city`` comes from the file name when it follows the official pattern.

    Raises:
        InputError: malformed XML, an unknown element, a missing or non-numeric attribute, an invalid tag value, a
            reference to an undefined node, or a way with fewer than 2 nodes; the line of the element is named.
    """
    path = Path(path)
    parsed = _Av1Parser(path)
    parsed.parse()
    lanes: dict[int, LaneSegment] = {}
    for way in parsed.ways:
        if way["id"] in lanes:
            raise InputError(path, way["line"], "way.lane_id", f"duplicate lane id {way['id']}")
        lanes[way["id"]] = _av1_lane(path, way, parsed.nodes)
    m = _AV1_MAP_NAME.search(path.name)
    return LaneMap(lanes=lanes, city=m.group(1) if m else None, source=path)


class _Av1Parser:
    """Streaming (expat) reader of an Argoverse 1 vector map's nodes and ways, checking each element as it comes.

    Attributes:
        path: the file, named in errors.
        nodes: node id -> (x, y) m.
        ways: one dict per ``<way>`` in file order: ``id``, ``line``, ``nd`` [(ref, line)], ``tags``
            {key: (value, line)}, ``pred`` and ``succ`` lane ids.
    """

    def __init__(self, path: Path) -> None:
        self.path = path
        self.nodes: dict[int, tuple[float, float]] = {}
        self.ways: list[dict[str, Any]] = []
        self._stack: list[str] = []
        self._parser = xml.parsers.expat.ParserCreate()
        self._parser.StartElementHandler = self._start
        self._parser.EndElementHandler = self._end

    def parse(self) -> None:
        """Parse the whole file; a missing file and malformed XML become :class:`InputError`."""
        path = self.path
        try:
            with path.open("rb") as fh:
                self._parser.ParseFile(fh)
        except FileNotFoundError:
            raise InputError(path, None, None, "no such file") from None
        except xml.parsers.expat.ExpatError as exc:
            raise InputError(
                path, exc.lineno, None, f"malformed XML: {xml.parsers.expat.ErrorString(exc.code)}"
            ) from None

    def _line(self) -> int:
        """Line of the element being parsed."""
        return self._parser.CurrentLineNumber

    def _attr(self, elem: str, attrs: dict[str, str], name: str) -> str:
        """A required attribute of an element."""
        if name not in attrs:
            raise InputError(self.path, self._line(), f"{elem}.{name}", "missing attribute")
        return attrs[name]

    def _number(self, elem: str, attrs: dict[str, str], name: str, kind: type) -> Any:
        """A required integer (``kind`` int) or finite float (``kind`` float) attribute."""
        value = self._attr(elem, attrs, name)
        try:
            out = kind(value)
        except ValueError:
            raise InputError(
                self.path,
                self._line(),
                f"{elem}.{name}",
                f"not a{'n integer' if kind is int else ' number'}: {value!r}",
            ) from None
        if kind is float and not math.isfinite(out):
            raise InputError(self.path, self._line(), f"{elem}.{name}", f"not a finite number: {value!r}")
        return out

    def _start(self, name: str, attrs: dict[str, str]) -> None:
        """Dispatch one opening tag by its depth and parent: root, node, way, a way's nd or tag, a node's tag."""
        stack = self._stack
        depth = len(stack)
        stack.append(name)
        if depth == 0:
            return  # root element (``ArgoverseVectorMap``)
        if depth == 1 and name == "node":
            self._add_node(attrs)
        elif depth == 1 and name == "way":
            self._add_way(attrs)
        elif depth == 2 and stack[1] == "way" and name == "nd":
            self.ways[-1]["nd"].append((self._number("nd", attrs, "ref", int), self._line()))
        elif depth == 2 and stack[1] == "way" and name == "tag":
            self._add_way_tag(attrs)
        elif depth == 2 and stack[1] == "node" and name == "tag":
            pass  # OSM node tags carry nothing we use
        else:
            raise InputError(self.path, self._line(), name, f"unknown element <{name}> inside <{stack[-2]}>")

    def _end(self, name: str) -> None:
        """Close the current element."""
        self._stack.pop()

    def _add_node(self, attrs: dict[str, str]) -> None:
        """A ``<node id x y>``; ids are unique."""
        node_id = self._number("node", attrs, "id", int)
        if node_id in self.nodes:
            raise InputError(self.path, self._line(), "node.id", f"duplicate node id {node_id}")
        self.nodes[node_id] = (self._number("node", attrs, "x", float), self._number("node", attrs, "y", float))

    def _add_way(self, attrs: dict[str, str]) -> None:
        """A ``<way lane_id>``: starts a lane whose nodes and tags follow."""
        self.ways.append(
            {
                "id": self._number("way", attrs, "lane_id", int),
                "line": self._line(),
                "nd": [],
                "tags": {},
                "pred": [],
                "succ": [],
            }
        )

    def _add_way_tag(self, attrs: dict[str, str]) -> None:
        """A way's ``<tag k v>``: a predecessor or successor id, or an attribute kept with its line."""
        key, value = self._attr("tag", attrs, "k"), self._attr("tag", attrs, "v")
        if key in ("predecessor", "successor"):
            try:
                self.ways[-1]["pred" if key == "predecessor" else "succ"].append(int(value))
            except ValueError:
                raise InputError(self.path, self._line(), f"tag {key}", f"not a lane id: {value!r}") from None
        else:
            self.ways[-1]["tags"][key] = (value, self._line())


def _av1_lane(path: Path, way: dict[str, Any], nodes: dict[int, tuple[float, float]]) -> LaneSegment:
    """The lane segment of one parsed ``<way>``: its nodes resolved and its tags checked."""
    if len(way["nd"]) < 2:
        raise InputError(path, way["line"], "way.nd", f"lane {way['id']} has {len(way['nd'])} nodes; need >= 2")
    pts = []
    for ref, ln in way["nd"]:
        if ref not in nodes:
            raise InputError(path, ln, "nd.ref", f"undefined node {ref}")
        pts.append(nodes[ref])
    tags = way["tags"]
    for key in ("has_traffic_control", "turn_direction", "is_intersection", "l_neighbor_id", "r_neighbor_id"):
        if key not in tags:
            raise InputError(path, way["line"], f"tag {key}", f"lane {way['id']} lacks this tag")
    turn, turn_line = tags["turn_direction"]
    if turn not in TURN_DIRECTIONS:
        raise InputError(path, turn_line, "tag turn_direction", f"expected one of {TURN_DIRECTIONS}, got {turn!r}")
    neighbours = []
    for key in ("l_neighbor_id", "r_neighbor_id"):
        value, ln = tags[key]
        try:
            neighbours.append(None if value == "None" else int(value))
        except ValueError:
            raise InputError(path, ln, f"tag {key}", f"expected a lane id or None, got {value!r}") from None
    return LaneSegment(
        id=way["id"],
        centerline=np.asarray(pts, dtype=np.float64),
        predecessors=tuple(way["pred"]),
        successors=tuple(way["succ"]),
        left_neighbor=neighbours[0],
        right_neighbor=neighbours[1],
        is_intersection=_parse_bool(path, tags["is_intersection"][1], "is_intersection", tags["is_intersection"][0]),
        lane_type="VEHICLE",
        turn_direction=turn,
        has_traffic_control=_parse_bool(
            path, tags["has_traffic_control"][1], "has_traffic_control", tags["has_traffic_control"][0]
        ),
    )


def write_av1_vector_map(path: str | Path, lane_map: LaneMap, city: str) -> Path:
    """Write a lane map in the Argoverse 1 vector-map XML format (for synthetic scenes and tests).

    Every lane gets its own nodes (ids are sequential). Coordinates are written with ``repr`` so that reading the
    file back gives the same float64 values. ``lane_type`` is not part of the format and is not written.

    Args:
        path: a file path, or an existing directory (then the official file name for ``city`` is used).
        lane_map: the lanes to write.
        city: ``PIT`` or ``MIA`` (Argoverse 1 maps are per city).

    Returns:
        The path written.
    """
    name = av1_vector_map_name(city)
    path = Path(path)
    if path.is_dir():
        path = path / name
    out = ["<?xml version='1.0' encoding='UTF-8'?>", "<ArgoverseVectorMap>"]
    refs: dict[int, list[int]] = {}
    next_node = 0
    for lane_id, lane in lane_map.lanes.items():
        cl = np.asarray(lane.centerline, dtype=np.float64)
        refs[lane_id] = list(range(next_node, next_node + len(cl)))
        for node_id, (x, y) in zip(refs[lane_id], cl.tolist(), strict=True):
            out.append(f'  <node id="{node_id}" x="{x!r}" y="{y!r}" />')
        next_node += len(cl)
    for lane_id, lane in lane_map.lanes.items():
        out.append(f'  <way lane_id="{int(lane_id)}">')
        tags = [
            ("has_traffic_control", str(bool(lane.has_traffic_control))),
            ("turn_direction", lane.turn_direction),
            ("is_intersection", str(bool(lane.is_intersection))),
            ("l_neighbor_id", str(lane.left_neighbor)),
            ("r_neighbor_id", str(lane.right_neighbor)),
        ]
        out.extend(f"    <tag k={quoteattr(k)} v={quoteattr(v)} />" for k, v in tags)
        out.extend(f'    <nd ref="{ref}" />' for ref in refs[lane_id])
        out.extend(f'    <tag k="predecessor" v="{int(p)}" />' for p in lane.predecessors)
        out.extend(f'    <tag k="successor" v="{int(s)}" />' for s in lane.successors)
        out.append("  </way>")
    out.append("</ArgoverseVectorMap>")
    atomic_write_text(path, "\n".join(out) + "\n")
    return path


def read_lane_map(path: str | Path | ArchiveMember) -> LaneMap:
    """Read a lane map in either supported format, chosen by file suffix (``.json`` AV2, ``.xml`` AV1).

    Args:
        path: the map file (an AV2 map may be a member of its scenario's archive).

    Returns:
        The lane map.
    """
    path = as_source(path)
    if path.suffix == ".json":
        return read_av2_map(path)
    if path.suffix == ".xml":
        return read_av1_vector_map(path)
    raise InputError(path, None, None, "unknown map format: expected an AV2 .json or an AV1 vector map .xml")


# ----------------------------------------------------------------------------------------------------------------
# Candidate centerlines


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
