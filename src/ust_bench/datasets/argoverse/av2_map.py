"""The Argoverse 2 log map: ``log_map_archive_<id>.json`` (av2-api ``map_api.py``) -> :class:`~.lanes.LaneMap`.

Top-level ``lane_segments`` keyed by id; each has ``centerline`` (list of ``{x, y, z}``, m), ``predecessors``,
``successors``, ``left_neighbor_id``, ``right_neighbor_id`` (id or null), ``is_intersection`` and ``lane_type``
(VEHICLE/BIKE/BUS). Drivable areas and crossings are not read; heights are dropped (the task is 2-D).
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any, Final

import numpy as np

from ust_bench.data.archives import ArchiveMember, Source, as_source, read_bytes
from ust_bench.datasets.argoverse.lanes import LANE_TYPES, LaneMap, LaneSegment
from ust_bench.errors import InputError, one_of, shown

#: Lane ids are int64 (the lane graph's index holds them in a numpy array).
MAX_LANE_ID: Final[int] = 2**63 - 1


def _num(path: Source, where: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise InputError(path, None, where, f"expected a finite number, got {shown(value)}")
    return float(value)


def _lane_id(path: Source, where: str, value: Any, nullable: bool = False) -> int | None:
    """An integer lane id (a JSON number or a string of digits, as av2-api writes keys), or None where allowed."""
    if value is None and nullable:
        return None
    try:
        if isinstance(value, bool) or (isinstance(value, float) and not value.is_integer()):
            raise ValueError
        out = int(value)
    except (TypeError, ValueError, OverflowError):  # OverflowError: an infinite float (JSON ``Infinity``)
        raise InputError(path, None, where, f"expected a lane id, got {shown(value)}") from None
    if abs(out) > MAX_LANE_ID:
        raise InputError(path, None, where, f"lane id {out} is beyond int64")
    return out


def _document(path: Source) -> dict[str, Any]:
    """The JSON object of the file; errors name the line of invalid JSON or of a byte that is not UTF-8."""
    data = read_bytes(path)
    try:
        doc = json.loads(data.decode("utf-8"))
    except UnicodeDecodeError as exc:
        line = data.count(b"\n", 0, exc.start) + 1
        raise InputError(path, line, None, f"not UTF-8 text ({exc.reason} at byte {exc.start})") from None
    except json.JSONDecodeError as exc:
        raise InputError(path, exc.lineno, None, f"invalid JSON: {exc.msg} (column {exc.colno})") from None
    except RecursionError:
        raise InputError(path, None, None, "invalid JSON: nested too deeply") from None
    if not isinstance(doc, dict) or not isinstance(doc.get("lane_segments"), dict):
        raise InputError(path, None, "lane_segments", "missing or not an object keyed by lane id")
    return doc


def read_av2_map(path: str | Path | ArchiveMember) -> LaneMap:
    """Read the lane segments of an Argoverse 2 ``log_map_archive_<id>.json``.

    Args:
        path: the map JSON (a file, or a member of the scenario's archive).

    Returns:
        The lane map (``city`` is None: AV2 names the city in the scenario, not the map).

    Raises:
        InputError: text that is not UTF-8 or invalid JSON (with its line), no ``lane_segments``, a lane with a
            missing or ill-typed field (named ``lane_segments.<id>.<field>``), a centerline of fewer than 2 points,
            or two lanes with one id.
    """
    path = as_source(path)
    doc = _document(path)
    lanes: dict[int, LaneSegment] = {}
    for key, raw in doc["lane_segments"].items():
        where = f"lane_segments.{key}"
        if not isinstance(raw, dict):
            raise InputError(path, None, where, "not an object")
        for name in ("centerline", "predecessors", "successors", "is_intersection"):
            if name not in raw:
                raise InputError(path, None, f"{where}.{name}", "missing field")
        lane_id = _lane_id(path, f"{where}.id", raw.get("id", key))
        if lane_id in lanes:
            raise InputError(path, None, f"{where}.id", f"duplicate lane id {lane_id}")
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
                path, None, f"{where}.is_intersection", f"expected true or false, got {shown(raw['is_intersection'])}"
            )
        lane_type = raw.get("lane_type", "VEHICLE")
        if not isinstance(lane_type, str) or lane_type not in LANE_TYPES:
            raise InputError(
                path, None, f"{where}.lane_type", f"unknown lane type {shown(lane_type)}; expected {one_of(LANE_TYPES)}"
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
