"""The Argoverse 1 vector map: ``pruned_argoverse_{PIT,MIA}_{10314,10316}_vector_map.xml`` (argoverse-api
``data_loading/vector_map_loader.py``) <-> :class:`~.lanes.LaneMap`.

A modified OpenStreetMap file with root ``<ArgoverseVectorMap>`` whose children are ``<node id x y [height]/>`` and
``<way lane_id>`` elements. A way lists its centerline as ``<nd ref>`` node references and its attributes as
``<tag k v>`` children: ``has_traffic_control``, ``is_intersection`` (``True``/``False``), ``turn_direction``
(``NONE``/``LEFT``/``RIGHT``), ``l_neighbor_id``, ``r_neighbor_id`` (an id or ``None``) and any number of
``predecessor``/``successor`` tags. The format has no lane type (all Argoverse 1 lanes are vehicle lanes) and heights
are dropped here (the task is 2-D). Maps are per city; a sequence's ``CITY_NAME`` picks one by :data:`AV1_CITY_IDS`.
"""

from __future__ import annotations

import math
import re
import xml.parsers.expat
from pathlib import Path
from typing import Any, Final
from xml.sax.saxutils import quoteattr

import numpy as np

from ust_bench.atomic import atomic_write_text
from ust_bench.datasets.argoverse.lanes import LaneMap, LaneSegment
from ust_bench.errors import InputError, one_of, shown

#: Argoverse 1 city ids used in the vector-map file names (argoverse-api ``map_api.py``).
AV1_CITY_IDS: Final[dict[str, int]] = {"PIT": 10314, "MIA": 10316}
_AV1_MAP_NAME = re.compile(r"pruned_argoverse_([A-Z]+)_(\d+)_vector_map\.xml$")
TURN_DIRECTIONS: Final[tuple[str, ...]] = ("NONE", "LEFT", "RIGHT")
#: Lane ids are int64 (the lane graph's index holds them in a numpy array).
MAX_LANE_ID: Final[int] = 2**63 - 1


def av1_city_id(city: str) -> int:
    """The map id of an Argoverse 1 city (``PIT`` 10314, ``MIA`` 10316), which its map file names carry.

    Raises:
        ValueError: an unknown city.
    """
    if city not in AV1_CITY_IDS:
        raise ValueError(f"unknown Argoverse 1 city {shown(city)}; expected {one_of(sorted(AV1_CITY_IDS))}")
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
        raise InputError(path, line, f"tag {key}", f"expected True or False, got {shown(value)}")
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
        except IsADirectoryError:
            raise InputError(path, None, None, "not a file") from None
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
                f"not a{'n integer' if kind is int else ' number'}: {shown(value)}",
            ) from None
        if kind is float and not math.isfinite(out):
            raise InputError(self.path, self._line(), f"{elem}.{name}", f"not a finite number: {shown(value)}")
        if kind is int and abs(out) > MAX_LANE_ID:
            raise InputError(self.path, self._line(), f"{elem}.{name}", f"id {shown(value)} is beyond int64")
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
                raise InputError(self.path, self._line(), f"tag {key}", f"not a lane id: {shown(value)}") from None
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
        raise InputError(
            path, turn_line, "tag turn_direction", f"expected {one_of(TURN_DIRECTIONS)}, got {shown(turn)}"
        )
    neighbours = []
    for key in ("l_neighbor_id", "r_neighbor_id"):
        value, ln = tags[key]
        try:
            neighbours.append(None if value == "None" else int(value))
        except ValueError:
            raise InputError(path, ln, f"tag {key}", f"expected a lane id or None, got {shown(value)}") from None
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
