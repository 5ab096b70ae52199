"""Synthetic Argoverse 1 forecasting sequences with a matching lane map in both map formats (paper section IV-A,
Argoverse; the embedded default of ``make demo`` for the centerline multimodal decoder).

Formats written (argoverse-api's forecasting loader and map API, av2-api's ``data_schema.py``):

- one argoverse-api forecasting CSV ``<n>.csv`` per sequence, header ``TIMESTAMP,TRACK_ID,OBJECT_TYPE,X,Y,CITY_NAME``:
  50 timestamps (nominally 10 Hz, jittered by a few ms, an occasional missed sweep of 0.2 s), exactly one ``AGENT``
  track of 50 rows (a vehicle), one ``AV`` track of 50 rows (another vehicle, id all zeros), and ``OTHERS`` that
  are seen only within the AV's sensor range and come and go (occlusions, a new track id after some gaps), with
  UUID-like ids, in city-frame metres far from 0 (the extent of the real sample's coordinates of that city);
- the lane map as an Argoverse 1 vector map ``pruned_argoverse_<CITY>_<id>_vector_map.xml`` (argoverse-api
  ``vector_map_loader.py``; :func:`~.av1_map.write_av1_vector_map`) and the same lanes as an Argoverse 2
  ``log_map_archive_<CITY>_<id>.json`` (av2-api ``map_api.py``; :func:`write_av2_map_json`).

The traffic is the urban street of :mod:`ust_bench.datasets.traffic` (:func:`~ust_bench.datasets.traffic.simulate`, IDM
vehicles, bikes, pedestrians, crossings). That street has no junction, so a candidate-centerline decoder would have
nothing to choose between. Each scene therefore gets a four-way **junction** with side streets on both sides:

- every vehicle lane forks at the junction entry: it goes straight on through an intersection lane, or turns
  (the outer lane right with radius R, the inner lane left with radius R + lane width, so that both forks of one
  direction start at the same station); the turns lead into the outbound lane of a side street;
- a vehicle that reaches the junction while recorded decides to turn with probability 0.7 (right) or 0.6 (left).
  A turner keeps its simulated speed until it must brake for the bend: its speed is capped by a braking curve
  (1.5-2.5 m/s^2) down to the comfortable speed of the bend ``sqrt(a_lat R)`` (a_lat 1.8-2.8 m/s^2), held through
  the bend, then it accelerates (1.0-1.8 m/s^2) back towards the highest speed it had. Its position is the
  simulated lateral sway applied along the turn path. A turn is cancelled (the vehicle goes straight on, as
  simulated) when, with each of 3 draws of those driver parameters, the turner's box would overlap another road
  user's (its follower before the fork, oncoming traffic, bikes, pedestrians, kerb-side objects; a separating-axis
  test on the turner's axes with margins of 0.5 m / 0.3 m). About half of the decisions survive, left turns less
  often (they cross oncoming traffic): with the default seed 32% of the vehicles that reach a fork turn, 82% of
  those to the right;
- limitation: the simulator does not know about turns, so a follower keeps following the turner's simulated
  position (a car that behaves like a normal leader) rather than speeding up once the turner has left its lane.

Sequences are 5 s windows of a 40 s scene; a vehicle is the AGENT of at most one sequence. Up to 16 per scene
are *junction* sequences: a vehicle that passes a fork while recorded, observed until 0.3-3 s before it reaches the
fork, with a future that goes at least 6 m past it, so that the future shows the branch taken. Up to 10 more are
*regular* sequences of a random vehicle in windows started every 2.5 s. The AV is another vehicle, 5-60 m from the
AGENT at the last observed step, present over the whole window. The files are numbered in time order, scene by
scene (300 sequences use 12 scenes; with the default seed 70% of the AGENTs have two candidate centerlines and
about 20% end on a turn or side-street lane).

The map is city-wide, as Argoverse 1 maps are: each scene's street lies in its own 450 m tile of the city. Lane
segments have 10 points each, as the official maps' centerlines, and are 30-34 m long on the main road, 16-30 m
inside the junction (the straight-through lanes, the turns) and 30 m on the side streets; they are linked by
successors/predecessors and same-direction neighbours. Only vehicle lanes are mapped (Argoverse 1 maps have no
bike lanes), and side streets carry only their outbound lane.

Everything is driven by one seed: the same seed gives byte-identical files.
"""

from __future__ import annotations

import dataclasses
import json
import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Final

import numpy as np

from ust_bench.atomic import atomic_write_text
from ust_bench.datasets.argoverse.av1_map import av1_city_id, write_av1_vector_map
from ust_bench.datasets.argoverse.lanes import LaneMap, LaneSegment
from ust_bench.datasets.argoverse.spec import ARGOVERSE1
from ust_bench.datasets.traffic import (
    KIND_FOLLOWER,
    SIM_DT,
    RoadNetwork,
    SceneTracks,
    build_road,
    random_scene_config,
    simulate,
)

__all__ = [
    "AV_TRACK_ID",
    "CSV_HEADER",
    "SEQ_STEPS",
    "Junction",
    "av2_map_json_name",
    "write_argoverse",
    "write_av2_map_json",
]

#: Timestamps per sequence: 20 observed + 30 future (argoverse-api README).
SEQ_STEPS: Final[int] = ARGOVERSE1.hist_steps + ARGOVERSE1.fut_steps
CSV_HEADER: Final[str] = "TIMESTAMP,TRACK_ID,OBJECT_TYPE,X,Y,CITY_NAME"
#: The ego vehicle's track id in every Argoverse 1 file.
AV_TRACK_ID: Final[str] = "00000000-0000-0000-0000-000000000000"

# City layout: south-west corner of the first scene tile, inside the extent of the real sample's coordinates
# (PIT x 2185-4564, y 727-2585; MIA x 16-883, y 1615-4049), so positions are far from 0 as in the real data.
_CITY_ORIGIN: Final[dict[str, tuple[float, float]]] = {"PIT": (2300.0, 750.0), "MIA": (100.0, 1650.0)}
_TILE: Final[float] = 450.0  # m; a 220 m street plus 80 m side streets fits with room to spare
_TILE_COLUMNS: Final[int] = 5
_T_EPOCH: Final[float] = 315_960_000.0  # s; real Argoverse 1 timestamps are ~3.1597e8 s
_ROAD_LENGTH: Final[float] = 220.0  # m; the simulator's street
_SCENE_DURATION: Final[float] = 40.0  # s simulated per scene (after the simulator's warm-up)
_WINDOW_STRIDE: Final[float] = 2.5  # s between the starts of a scene's regular sequence windows
_JUNCTION_PER_SCENE: Final[int] = 16  # sequences of vehicles approaching a fork, per scene (at most)
_REGULAR_PER_SCENE: Final[int] = 10  # sequences of vehicles anywhere, per scene
_SEGMENT_TARGET: Final[float] = 32.0  # m; main-road lane segments are split to about this length
_LANE_POINTS: Final[int] = 10  # points per map centerline (the official AV1 maps use 10)
_SIDE_STREET: Final[float] = 60.0  # m of mapped outbound side street, in two segments
_P_TURN: Final[dict[str, float]] = {"RIGHT": 0.7, "LEFT": 0.6}  # before conflicts cancel some turns
_TURN_ATTEMPTS: Final[int] = 3  # driver parameters tried per turner (another speed may find the gap)
_NOISE: Final[float] = 0.02  # m; tracker noise of AGENT/OTHERS positions (the AV's pose is better: a quarter)
_VEHICLE_TYPES: Final[tuple[int, ...]] = (1, 2)  # simulator (ApolloScape) codes of cars and trucks/buses
_SEQ_NAME = re.compile(r"^\d+\.csv$")


# --------------------------------------------------------------------------------------------------- junction
@dataclass(frozen=True)
class Junction:
    """A four-way junction across the simulator's street, in road coordinates (station s, lateral d, left +).

    Side streets leave perpendicular to the street at ``station``; the outbound lane of the north (d > 0) side street
    lies at station ``station + w/2``, the south one at ``station - w/2`` (w the lane width, right-hand traffic).

    Attributes:
        station: m, centreline station of the side streets' axis.
        radius: m, radius of the right turns; left turns use ``radius + lane_width``.
        lane_width: m, width of the simulator's vehicle lanes.
    """

    station: float
    radius: float
    lane_width: float

    @property
    def entry(self) -> float:
        """Station where the +s direction's lanes fork (its side of the intersection box)."""
        return self.station - self.lane_width / 2 - self.radius

    @property
    def exit(self) -> float:
        """Station where the -s direction's lanes fork."""
        return self.station + self.lane_width / 2 + self.radius


@dataclass(frozen=True)
class _Turn:
    """The turn branch of one simulator lane: geometry in road coordinates (s, d)."""

    lane: int  # simulator lane index
    direction: int  # +1: the lane runs with increasing station
    offset: float  # m, the lane's lateral offset
    kind: str  # "RIGHT" or "LEFT"
    fork_station: float  # m, station of the fork
    fork_u: float  # m, the same point in the lane's own coordinate u (along its driving direction)
    radius: float  # m
    arc: np.ndarray  # [A, 2] (s, d) dense arc from the fork, then any straight piece up to the side street
    side: int  # +1 north side street (d > 0), -1 south
    side_station: float  # m, station of that side street's outbound lane
    side_start: float  # m, |d| where the outbound lane begins

    @property
    def arc_length(self) -> float:
        return self.radius * math.pi / 2


def _arc(start: np.ndarray, heading: np.ndarray, radius: float, turn: int, n: int) -> np.ndarray:
    """[n, 2] points of a quarter circle in the (s, d) plane from ``start`` with unit ``heading``; turn +1 = left."""
    normal = np.array([-heading[1], heading[0]])  # left normal
    centre = start + turn * radius * normal
    rel = start - centre
    phi = turn * np.linspace(0.0, math.pi / 2, n)  # [n]
    c, s = np.cos(phi), np.sin(phi)
    pts = centre + np.stack([c * rel[0] - s * rel[1], s * rel[0] + c * rel[1]], axis=1)  # [n, 2]
    pts[0] = start  # exact shared end point with the approach lane
    return pts


def _turns(road: RoadNetwork, junction: Junction) -> list[_Turn]:
    """The turn branch of every vehicle lane: outer lanes turn right, inner lanes left."""
    w = junction.lane_width
    out = []
    for lane in road.lanes:
        if lane.kind != "vehicle":
            continue
        sigma = lane.direction
        outer = abs(lane.offset) > w
        kind = "RIGHT" if outer else "LEFT"
        turn = -1 if outer else 1
        radius = junction.radius + (0.0 if outer else w)
        fork = junction.entry if sigma > 0 else junction.exit
        start = np.array([fork, lane.offset])
        heading = np.array([float(sigma), 0.0])
        n = max(12, int(math.ceil(radius * math.pi / 2 / 0.5)))
        arc = _arc(start, heading, radius, turn, n)
        side = turn * sigma
        side_start = 1.5 * w + junction.radius  # where the right turn into this side street ends
        end = np.array([arc[-1, 0], side * side_start])
        if abs(arc[-1, 1] - end[1]) > 1e-9:  # a left turn ends one lane short: straight on to the outbound lane
            arc = np.concatenate([arc, end[None]])
        else:
            arc[-1] = end
        out.append(
            _Turn(
                lane=lane.lane_id,
                direction=sigma,
                offset=lane.offset,
                kind=kind,
                fork_station=fork,
                fork_u=fork if sigma > 0 else road.length - fork,
                radius=radius,
                arc=arc,
                side=side,
                side_station=float(arc[-1, 0]),
                side_start=side_start,
            )
        )
    return out


def _path_sd(road: RoadNetwork, turn: _Turn, beyond: float = 250.0) -> np.ndarray:
    """[P, 2] (s, d) path of a turning vehicle from lane coordinate u = 0: approach, arc, side street."""
    u0 = np.array([0.0 if turn.direction > 0 else road.length, turn.offset])
    far = np.array([turn.side_station, turn.side * (turn.side_start + beyond)])
    return np.concatenate([u0[None], turn.arc, far[None]])


# --------------------------------------------------------------------------------------------------- lane map
def _sd_to_world(road: RoadNetwork, sd: np.ndarray) -> np.ndarray:
    x, y, _ = road.to_world(sd[:, 0], sd[:, 1])
    return np.stack([x, y], axis=1)


def _resample_sd(sd: np.ndarray, n: int) -> np.ndarray:
    """[n, 2] points equally spaced in arc length along an (s, d) polyline, end points kept exactly."""
    cum = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(sd, axis=0).T))])
    t = np.linspace(0.0, cum[-1], n)
    out = np.stack([np.interp(t, cum, sd[:, 0]), np.interp(t, cum, sd[:, 1])], axis=1)
    out[0], out[-1] = sd[0], sd[-1]
    return out


def _breaks(lo: float, hi: float) -> list[float]:
    n = max(1, round((hi - lo) / _SEGMENT_TARGET))
    return np.linspace(lo, hi, n + 1).tolist()


def _scene_lanes(road: RoadNetwork, junction: Junction, turns: list[_Turn], base: int) -> dict[int, LaneSegment]:
    """The lane segments of one scene: main lanes split around the junction, the turns and the side streets."""
    stations = _breaks(0.0, junction.entry) + _breaks(junction.exit, road.length)  # the box is one segment
    lanes: dict[int, LaneSegment] = {}
    main = _main_lanes(road, junction, stations, base, lanes)
    _link_neighbours(road, junction, main, lanes)
    side_ids = _side_streets(road, turns, base, lanes)
    _turn_lanes(road, turns, stations, base, main, side_ids, lanes)
    return lanes


def _main_lanes(
    road: RoadNetwork, junction: Junction, stations: list[float], base: int, lanes: dict[int, LaneSegment]
) -> dict[int, list[int]]:
    """Add the main vehicle lanes, split at ``stations``; returns simulator lane -> segment ids in driving order."""
    box = (junction.entry, junction.exit)
    main: dict[int, list[int]] = {}
    for lane in road.lanes:
        if lane.kind != "vehicle":
            continue
        order = stations if lane.direction > 0 else stations[::-1]
        ids = [base + 100 * lane.lane_id + k for k in range(len(order) - 1)]
        main[lane.lane_id] = ids
        for k, (a, b) in enumerate(zip(order[:-1], order[1:], strict=True)):
            s = np.linspace(a, b, _LANE_POINTS)
            s[0], s[-1] = a, b
            cl = _sd_to_world(road, np.stack([s, np.full_like(s, lane.offset)], axis=1))
            inside = min(a, b) >= box[0] - 1e-9 and max(a, b) <= box[1] + 1e-9
            lanes[ids[k]] = LaneSegment(
                id=ids[k],
                centerline=cl,
                predecessors=(ids[k - 1],) if k > 0 else (),
                successors=(ids[k + 1],) if k + 1 < len(ids) else (),
                is_intersection=inside,
                has_traffic_control=inside,
            )
    return main


def _link_neighbours(
    road: RoadNetwork, junction: Junction, main: dict[int, list[int]], lanes: dict[int, LaneSegment]
) -> None:
    """Same-direction neighbours: in right-hand traffic the inner lane is left of the outer one in both directions."""
    w = junction.lane_width
    for inner in road.lanes:
        for outer in road.lanes:
            if (
                inner.kind == outer.kind == "vehicle"
                and inner.direction == outer.direction
                and abs(inner.offset) < w < abs(outer.offset)
            ):
                for a, b in zip(main[inner.lane_id], main[outer.lane_id], strict=True):
                    lanes[a].right_neighbor = b
                    lanes[b].left_neighbor = a


def _side_streets(
    road: RoadNetwork, turns: list[_Turn], base: int, lanes: dict[int, LaneSegment]
) -> dict[int, list[int]]:
    """Add the side streets, one outbound lane each in two segments; returns side -> its segment ids."""
    side_ids: dict[int, list[int]] = {}
    for side in (1, -1):
        t = next(t for t in turns if t.side == side)
        ids = [base + 600 + (10 if side > 0 else 0) + k for k in range(2)]
        side_ids[side] = ids
        edges = t.side_start + np.linspace(0.0, _SIDE_STREET, 3)
        for k in range(2):
            d = side * np.linspace(edges[k], edges[k + 1], _LANE_POINTS)
            cl = _sd_to_world(road, np.stack([np.full_like(d, t.side_station), d], axis=1))
            lanes[ids[k]] = LaneSegment(
                id=ids[k],
                centerline=cl,
                predecessors=(ids[0],) if k == 1 else (),
                successors=(ids[1],) if k == 0 else (),
            )
    return side_ids


def _turn_lanes(
    road: RoadNetwork,
    turns: list[_Turn],
    stations: list[float],
    base: int,
    main: dict[int, list[int]],
    side_ids: dict[int, list[int]],
    lanes: dict[int, LaneSegment],
) -> None:
    """Add the turns: the fork's approach segment gains a second successor, the side street a predecessor."""
    turn_of = {t.lane: t for t in turns}
    for lane_id, t in sorted(turn_of.items()):
        tid = base + 500 + lane_id
        seq = main[lane_id]
        ends = np.asarray((stations if t.direction > 0 else stations[::-1])[1:])  # end station of each segment
        k = int(np.argmin(np.abs(ends - t.fork_station)))  # the approach segment, ending at the fork
        approach = lanes[seq[k]]
        approach.successors = approach.successors + (tid,)
        first_side = side_ids[t.side][0]
        lanes[first_side].predecessors = lanes[first_side].predecessors + (tid,)
        lanes[tid] = LaneSegment(
            id=tid,
            centerline=_sd_to_world(road, _resample_sd(t.arc, _LANE_POINTS)),
            predecessors=(seq[k],),
            successors=(first_side,),
            is_intersection=True,
            turn_direction=t.kind,
            has_traffic_control=True,
        )


# --------------------------------------------------------------------------------------------------- turning
@dataclass
class _Motion:
    """World motion of a scene after the turns are applied ([N, T] arrays as in SceneTracks)."""

    x: np.ndarray
    y: np.ndarray
    heading: np.ndarray
    u: np.ndarray  # m, path coordinate of followers along their driving direction (NaN for others)
    choice: np.ndarray  # [N] 0 none/straight, 1 right turn, 2 left turn


def _along(path: np.ndarray, a: np.ndarray, lat: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Points at arc length ``a`` [C] and left offset ``lat`` [C] along a dense polyline ``path`` [P, 2].

    The normal is interpolated between vertex normals (smooth on a densely sampled arc); beyond the ends the first
    and last segments extend linearly. Returns the points [C, 2] and the unit tangents [C, 2] there.
    """
    seg = np.diff(path, axis=0)  # [P-1, 2]
    length = np.hypot(*seg.T)  # [P-1]
    tan = seg / length[:, None]
    cum = np.concatenate([[0.0], np.cumsum(length)])  # [P]
    i = np.clip(np.searchsorted(cum, a, side="right") - 1, 0, len(seg) - 1)  # [C]
    u = (a - cum[i]) / length[i]  # [C], unclamped beyond the ends
    vt = np.concatenate([tan[:1], tan[:-1] + tan[1:], tan[-1:]])  # [P, 2] vertex tangents
    vt /= np.hypot(*vt.T)[:, None]
    w = np.clip(u, 0.0, 1.0)[:, None]
    t = (1 - w) * vt[i] + w * vt[i + 1]
    t /= np.hypot(*t.T)[:, None]
    normal = np.stack([-t[:, 1], t[:, 0]], axis=1)
    return path[i] + u[:, None] * seg[i] + lat[:, None] * normal, t


def _lane_u(tracks: SceneTracks, lane_dir: np.ndarray) -> np.ndarray:
    """[N, T] lane coordinate u of followers (station along the driving direction); NaN for others."""
    road = tracks.road
    fol = (tracks.kind == KIND_FOLLOWER) & (tracks.lane >= 0)
    sigma = np.where(fol, lane_dir[np.maximum(tracks.lane, 0)], 0.0)[:, None]  # [N, 1]
    u = np.where(sigma > 0, tracks.station, road.length - tracks.station)
    return np.where(fol[:, None], u, np.nan)


def _conflicts(
    i: int,
    own: np.ndarray,
    cols: np.ndarray,
    x: np.ndarray,
    y: np.ndarray,
    heading: np.ndarray,
    present: np.ndarray,
    size: np.ndarray,
) -> bool:
    """Whether agent ``i`` at poses ``own`` [C, 3] (x, y, yaw) overlaps another agent present at ``cols`` [C].

    A separating-axis test on the axes of ``i``'s box only (conservative: it may flag a near miss at a crossing
    angle), with margins of 0.5 m along and 0.3 m across.
    """
    others = np.ones(len(x), dtype=bool)
    others[i] = False
    pres = present[others][:, cols]  # [K, C]
    if not pres.any():
        return False
    dx = x[others][:, cols] - own[:, 0]  # [K, C]
    dy = y[others][:, cols] - own[:, 1]
    c, s = np.cos(own[:, 2]), np.sin(own[:, 2])  # [C]
    lon = dx * c + dy * s
    lat = -dx * s + dy * c
    dth = heading[others][:, cols] - own[:, 2]
    lk, wk = size[others, 0][:, None], size[others, 1][:, None]  # [K, 1]
    ext_lon = np.abs(np.cos(dth)) * lk + np.abs(np.sin(dth)) * wk
    ext_lat = np.abs(np.sin(dth)) * lk + np.abs(np.cos(dth)) * wk
    hit = (np.abs(lon) < 0.5 * (size[i, 0] + ext_lon) + 0.5) & (np.abs(lat) < 0.5 * (size[i, 1] + ext_lat) + 0.3)
    return bool((hit & pres).any())


def _turn_motion(
    road: RoadNetwork, t: _Turn, u0: float, v_sim: np.ndarray, offset: np.ndarray, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """Path coordinate [C] and world poses [C, 3] (x, y, yaw) of one vehicle taking turn ``t``.

    Args:
        road: the street.
        t: the turn.
        u0: m, lane coordinate at the first present column.
        v_sim: [C] m/s, simulated speed at the present columns.
        offset: [C] m, simulated lateral offset from the road centreline.
        rng: draws the driver's lateral acceleration, braking and acceleration.
    """
    a_lat, brake, accel = rng.uniform(1.8, 2.8), rng.uniform(1.5, 2.5), rng.uniform(1.0, 1.8)
    v_turn = math.sqrt(a_lat * t.radius)  # m/s, comfortable speed through the bend
    v_free = float(np.nanmax(v_sim))  # m/s, proxy of the driver's desired speed
    arc0, arc1 = t.fork_u, t.fork_u + t.arc_length
    a = np.empty(len(v_sim))
    a[0] = u0
    for j in range(len(v_sim) - 1):
        if a[j] < arc0:
            v = min(v_sim[j], math.sqrt(v_turn**2 + 2 * brake * (arc0 - a[j])))
        elif a[j] <= arc1:
            v = min(v_sim[j], v_turn)
        else:
            v = min(v_free, math.sqrt(v_turn**2 + 2 * accel * (a[j] - arc1)))
        a[j + 1] = a[j] + v * SIM_DT
    lat = t.direction * (offset - t.offset)  # left-positive offset along the path
    sd, tangent = _along(_path_sd(road, t), a, lat)  # [C, 2] each
    xy = _sd_to_world(road, sd)
    d_xy = _sd_to_world(road, sd + 0.1 * tangent) - xy  # the heading, through the road's slight curvature
    return a, np.concatenate([xy, np.arctan2(d_xy[:, 1], d_xy[:, 0])[:, None]], axis=1)


def _apply_turns(tracks: SceneTracks, turns: list[_Turn], rng: np.random.Generator) -> _Motion:
    """Let vehicles that reach the junction turn at random; see the module docstring for the speed model."""
    road = tracks.road
    lane_dir = np.array([ln.direction for ln in road.lanes], dtype=float)
    x, y, heading = tracks.x.copy(), tracks.y.copy(), tracks.heading.copy()
    u = _lane_u(tracks, lane_dir)  # [N, T]
    choice = np.zeros(tracks.num_agents, dtype=np.int64)
    turn_of = {t.lane: t for t in turns}
    present = tracks.present
    cand: list[tuple[int, int]] = []  # (column reaching the fork, agent)
    for i in range(tracks.num_agents):
        t = turn_of.get(int(tracks.lane[i]))
        if t is None or tracks.kind[i] != KIND_FOLLOWER or tracks.agent_type[i] not in _VEHICLE_TYPES:
            continue
        cols = np.flatnonzero(present[i])
        ui = u[i, cols]
        if ui[0] >= t.fork_u - 5.0 or ui[-1] < t.fork_u:
            continue  # first seen too close to or past the fork, or never reaches it while recorded
        if rng.random() < _P_TURN[t.kind]:
            cand.append((int(cols[np.argmax(ui >= t.fork_u)]), i))
    for _, i in sorted(cand):
        t = turn_of[int(tracks.lane[i])]
        cols = np.flatnonzero(present[i])
        for _attempt in range(_TURN_ATTEMPTS):
            a, pose = _turn_motion(road, t, u[i, cols[0]], tracks.speed[i, cols], tracks.offset[i, cols], rng)
            moved = np.hypot(pose[:, 0] - tracks.x[i, cols], pose[:, 1] - tracks.y[i, cols]) > 0.3  # [C]
            if not _conflicts(i, pose[moved], cols[moved], x, y, heading, present, tracks.size):
                x[i, cols], y[i, cols], heading[i, cols] = pose[:, 0], pose[:, 1], pose[:, 2]
                u[i, cols] = a
                choice[i] = 1 if t.kind == "RIGHT" else 2
                break
        # else: every try would collide, so the vehicle goes straight on, as simulated
    return _Motion(x=x, y=y, heading=heading, u=u, choice=choice)


# --------------------------------------------------------------------------------------------------- sequences
@dataclass
class _Scene:
    index: int
    road: RoadNetwork
    junction: Junction
    turns: list[_Turn]
    tracks: SceneTracks
    motion: _Motion
    t_origin: float  # s, absolute time of the scene's first recorded step


def _make_scene(index: int, city: str, rng: np.random.Generator) -> _Scene:
    cfg = random_scene_config(rng)
    curvature = float((cfg.road.tangent[-1] - cfg.road.tangent[0]) / cfg.road.length)
    heading = float(rng.uniform(-math.pi, math.pi))
    ox, oy = _CITY_ORIGIN[city]
    centre = np.array(
        [ox + _TILE * (index % _TILE_COLUMNS + 0.5), oy + _TILE * (index // _TILE_COLUMNS + 0.5)]
    ) + rng.uniform(-30.0, 30.0, 2)
    origin = centre - _ROAD_LENGTH / 2 * np.array([math.cos(heading), math.sin(heading)])
    road = build_road(
        length=_ROAD_LENGTH,
        curvature=curvature,
        origin=(float(origin[0]), float(origin[1])),
        heading=heading,
        crosswalk_stations=tuple(c.station for c in cfg.road.crosswalks),
        ground_z=cfg.road.ground_z,
    )
    cfg = dataclasses.replace(cfg, road=road)
    junction = Junction(
        station=float(rng.uniform(106.0, 114.0)), radius=float(rng.uniform(10.0, 13.0)), lane_width=road.lanes[0].width
    )
    turns = _turns(road, junction)
    tracks = simulate(cfg, duration=_SCENE_DURATION, rng=rng)
    motion = _apply_turns(tracks, turns, rng)
    t_origin = _T_EPOCH + 3600.0 * index + float(rng.uniform(0.0, 600.0))
    return _Scene(index, road, junction, turns, tracks, motion, t_origin)


def _timestamps(rng: np.random.Generator) -> np.ndarray:
    """[50] s relative times of one sequence: 0.1 s with a few ms of jitter, an occasional missed sweep."""
    gaps = np.clip(0.1 + 0.004 * rng.standard_normal(SEQ_STEPS - 1), 0.085, 0.115)
    gaps[rng.random(SEQ_STEPS - 1) < 0.01] = 0.2
    return np.concatenate([[0.0], np.cumsum(gaps)])


def _track_id(n: int) -> str:
    return f"00000000-0000-0000-0000-{n:012d}"


@dataclass
class _Window:
    """The scene resampled at one sequence's 50 timestamps ([N, 50] arrays, NaN where absent)."""

    tau0: float  # s, scene time of the first timestamp
    rel: np.ndarray  # [50] s, timestamps relative to the first
    valid: np.ndarray  # [N, 50] bool, the agent exists at both simulator steps around the timestamp
    x: np.ndarray
    y: np.ndarray
    u: np.ndarray  # path coordinate of followers, m


def _window(scene: _Scene, tau0: float, rel: np.ndarray) -> _Window | None:
    """Linear interpolation of the scene's motion at ``tau0 + rel`` (None when it runs off the recording)."""
    n_cols = scene.tracks.num_steps
    col = (tau0 + rel) / SIM_DT
    if tau0 < 0.0 or col[-1] >= n_cols - 1:
        return None
    j0 = np.floor(col).astype(np.int64)  # [50]
    w = col - j0
    mo = scene.motion

    def at(arr: np.ndarray) -> np.ndarray:
        return arr[:, j0] * (1 - w) + arr[:, j0 + 1] * w

    valid = scene.tracks.present[:, j0] & scene.tracks.present[:, j0 + 1]
    return _Window(tau0, rel, valid, at(mo.x), at(mo.y), at(mo.u))


def _scene_sequences(scene: _Scene, city: str, rng: np.random.Generator, limit: int) -> list[list[str]]:
    """CSV lines (without header) of up to ``limit`` sequences cut from one scene.

    First the *junction* sequences: for vehicles that pass a fork while recorded, the last observed step falls
    0.3-3 s before the fork and the future goes at least 6 m past it, so the future shows the branch taken. Then
    *regular* sequences of vehicles anywhere, in windows started every 2.5 s. Each vehicle is an AGENT at most
    once; the sequences are returned in time order.
    """
    tr, mo = scene.tracks, scene.motion
    fork_u = {t.lane: t.fork_u for t in scene.turns}
    is_vehicle = (tr.kind == KIND_FOLLOWER) & np.isin(tr.agent_type, _VEHICLE_TYPES) & np.isin(tr.lane, list(fork_u))
    used = np.zeros(tr.num_agents, dtype=bool)
    last_obs = ARGOVERSE1.hist_steps - 1
    picks: list[tuple[float, int, _Window, int, int]] = []  # (tau0, order, window, agent, av)

    def add(win: _Window, agent: int) -> bool:
        full = win.valid.all(axis=1) & is_vehicle
        dist = np.hypot(win.x[:, last_obs] - win.x[agent, last_obs], win.y[:, last_obs] - win.y[agent, last_obs])
        pool = np.flatnonzero(full & (dist >= 5.0) & (dist <= 60.0))
        pool = pool[pool != agent]
        used[agent] = True  # used, or no ego car could have recorded it here: not tried again
        if len(pool) == 0:
            return False
        picks.append((win.tau0, len(picks), win, agent, int(rng.choice(pool))))
        return True

    junction = 0
    for i in rng.permutation(np.flatnonzero(is_vehicle)).tolist():
        if junction == _JUNCTION_PER_SCENE:
            break
        cols = np.flatnonzero(tr.present[i])
        ui = mo.u[i, cols]
        fu = fork_u[int(tr.lane[i])]
        if ui[0] >= fu or ui[-1] < fu + 6.0:
            continue
        tau_fork = cols[np.argmax(ui >= fu)] * SIM_DT
        rel = _timestamps(rng)
        for lead in (rng.uniform(0.3, 3.0), rng.uniform(0.3, 1.0)):
            win = _window(scene, tau_fork - lead - rel[last_obs], rel)
            if win is not None and win.valid[i].all() and win.u[i, -1] >= fu + 6.0:
                junction += add(win, i)
                break
    regular, tau0 = 0, 0.0
    while regular < _REGULAR_PER_SCENE:
        rel = _timestamps(rng)
        win = _window(scene, tau0, rel)
        if win is None:
            break
        pool = np.flatnonzero(win.valid.all(axis=1) & is_vehicle & ~used)
        if len(pool):
            regular += add(win, int(rng.choice(pool)))
        tau0 += _WINDOW_STRIDE
    picks.sort(key=lambda p: (p[0], p[1]))
    id_base = 100_000 * (scene.index + 1)
    return [_sequence_lines(scene, city, rng, win, agent, av, id_base) for _, _, win, agent, av in picks[:limit]]


def _sequence_lines(
    scene: _Scene, city: str, rng: np.random.Generator, win: _Window, agent: int, av: int, id_base: int
) -> list[str]:
    """The CSV lines of one sequence, sorted by timestamp then track id (as the real files)."""
    valid, px, py = win.valid, win.x, win.y
    n, steps = valid.shape
    r_obs = rng.uniform(45.0, 75.0)  # m, this drive's effective tracking range
    near = np.hypot(px - px[av], py - py[av]) <= r_obs  # [N, 50]
    # Occlusions: a two-state Markov chain per track (about 2% per step to lose it, 25% to find it again).
    seen = np.empty((n, steps), dtype=bool)
    state = rng.random(n) < 0.92
    draws = rng.random((n, steps))
    for k in range(steps):
        if k:
            state = np.where(state, draws[:, k] >= 0.02, draws[:, k] < 0.25)
        seen[:, k] = state
    obs = valid & near & seen
    obs[agent] = True
    obs[av] = True
    noise = _NOISE * rng.standard_normal((n, steps, 2))
    noise[av] *= 0.25
    t_abs = scene.t_origin + win.tau0 + win.rel  # [50]
    rows: list[tuple[int, str, str, float, float]] = []
    fragment = 0
    restart = rng.random((n, steps)) < 0.5  # after a gap of >= 3 steps the tracker may issue a new id
    for i in np.flatnonzero(obs.any(axis=1)).tolist():
        role = "AGENT" if i == agent else "AV" if i == av else "OTHERS"
        tid = AV_TRACK_ID if role == "AV" else _track_id(id_base + i)
        ks = np.flatnonzero(obs[i])
        xs = (px[i, ks] + noise[i, ks, 0]).tolist()
        ys = (py[i, ks] + noise[i, ks, 1]).tolist()
        prev = -10
        for k, xv, yv in zip(ks.tolist(), xs, ys, strict=True):
            if role == "OTHERS" and prev >= 0 and k - prev > 3 and restart[i, k]:
                fragment += 1
                tid = _track_id(id_base + 50_000 + 1000 * (i % 50) + fragment)
            prev = k
            rows.append((k, tid, role, xv, yv))
    rows.sort(key=lambda r: (r[0], r[1]))
    ts = t_abs.tolist()
    return [f"{ts[k]!r},{tid},{role},{xv!r},{yv!r},{city}" for k, tid, role, xv, yv in rows]


# --------------------------------------------------------------------------------------------------- writers
def av2_map_json_name(city: str) -> str:
    """File name of the synthetic city map in the AV2 format, e.g. ``log_map_archive_PIT_10314.json``.

    Args:
        city: ``PIT`` or ``MIA``.

    Returns:
        The file name.
    """
    return f"log_map_archive_{city}_{av1_city_id(city)}.json"


def _offset_line(cl: np.ndarray, d: float) -> np.ndarray:
    """[S, 2] polyline offset by ``d`` m to the left along vertex normals (lane boundaries)."""
    seg = np.diff(cl, axis=0)
    seg /= np.hypot(*seg.T)[:, None]
    tan = np.concatenate([seg[:1], seg[:-1] + seg[1:], seg[-1:]])
    tan /= np.maximum(np.hypot(*tan.T), 1e-12)[:, None]
    return cl + d * np.stack([-tan[:, 1], tan[:, 0]], axis=1)


def _points(xy: np.ndarray, z: float) -> list[dict[str, float]]:
    return [{"x": px, "y": py, "z": z} for px, py in np.asarray(xy, dtype=np.float64).tolist()]


def write_av2_map_json(path: str | Path, lane_map: LaneMap, *, z: float = 0.0, lane_width: float = 3.5) -> Path:
    """Write a lane map as an Argoverse 2 ``log_map_archive_<id>.json`` (av2-api ``map_api.py`` layout).

    Each lane segment gets its ``centerline``, lane boundaries offset by half ``lane_width`` (lists of ``{x, y, z}``,
    m), ``predecessors``, ``successors``, ``left_neighbor_id``/``right_neighbor_id`` (id or null),
    ``is_intersection``, ``lane_type`` and lane-mark types derived from the neighbours. ``drivable_areas`` and
    ``pedestrian_crossings`` are written empty. Floats are written in full precision, so
    :func:`~ust_bench.datasets.argoverse.av2_map.read_av2_map` gives back the same centerlines. The AV1-only fields
    ``turn_direction`` and ``has_traffic_control`` have no place in the format and are not written.

    Args:
        path: the JSON file to write (parent directories are created; the write is atomic).
        lane_map: the lanes.
        z: m, height given to every point (the task is 2-D).
        lane_width: m, distance between a lane's two boundaries.

    Returns:
        The path written.
    """
    path = Path(path)
    segments: dict[str, dict[str, object]] = {}
    for lane_id, lane in lane_map.lanes.items():
        cl = np.asarray(lane.centerline, dtype=np.float64)
        inter = bool(lane.is_intersection)
        segments[str(int(lane_id))] = {
            "centerline": _points(cl, z),
            "id": int(lane_id),
            "is_intersection": inter,
            "lane_type": lane.lane_type,
            "left_lane_boundary": _points(_offset_line(cl, lane_width / 2), z),
            "left_lane_mark_type": "NONE" if inter else "DASHED_WHITE" if lane.left_neighbor else "SOLID_YELLOW",
            "left_neighbor_id": None if lane.left_neighbor is None else int(lane.left_neighbor),
            "predecessors": [int(p) for p in lane.predecessors],
            "right_lane_boundary": _points(_offset_line(cl, -lane_width / 2), z),
            "right_lane_mark_type": "NONE" if inter else "DASHED_WHITE" if lane.right_neighbor else "SOLID_WHITE",
            "right_neighbor_id": None if lane.right_neighbor is None else int(lane.right_neighbor),
            "successors": [int(s) for s in lane.successors],
        }
    doc = {"drivable_areas": {}, "lane_segments": segments, "pedestrian_crossings": {}}
    atomic_write_text(path, json.dumps(doc))
    return path


def write_argoverse(out_dir: Path, *, n_sequences: int = 300, seed: int = 0, city: str = "PIT") -> tuple[Path, Path]:
    """Write synthetic Argoverse 1 forecasting sequences and their city lane map (both formats).

    Layout (as the argoverse-api download): ``out_dir/data/<n>.csv`` for n = 1..``n_sequences`` and
    ``out_dir/map_files/`` holding ``pruned_argoverse_<CITY>_<id>_vector_map.xml`` and
    ``log_map_archive_<CITY>_<id>.json`` (the same lanes). Numbered CSVs left in ``data/`` by an earlier, larger
    run are removed, so the directory always holds exactly this run's sequences.

    Args:
        out_dir: directory to write into (created).
        n_sequences: sequences to write (about 25 per simulated 40 s scene).
        seed: random seed; the same seed gives byte-identical files.
        city: ``PIT`` or ``MIA``: the CITY_NAME column, the map's file names and where the streets lie.

    Returns:
        (csv_dir, map_dir): pass them as ``DATAMODULES["argoverse"](raw=csv_dir, map_dir=map_dir, ...)``.
    """
    if n_sequences < 1:
        raise ValueError(f"n_sequences must be >= 1, got {n_sequences}")
    if seed < 0:
        raise ValueError(f"seed must be >= 0, got {seed}")
    if city not in _CITY_ORIGIN:
        raise ValueError(f"unknown Argoverse 1 city {city!r}; expected one of {sorted(_CITY_ORIGIN)}")
    out_dir = Path(out_dir)
    csv_dir, map_dir = out_dir / "data", out_dir / "map_files"
    csv_dir.mkdir(parents=True, exist_ok=True)
    map_dir.mkdir(parents=True, exist_ok=True)
    scenes = np.random.SeedSequence([seed, 0xA7A1])
    lanes: dict[int, LaneSegment] = {}
    written: set[str] = set()
    index, barren = 0, 0
    while len(written) < n_sequences:
        rng = np.random.default_rng(scenes.spawn(1)[0])
        scene = _make_scene(index, city, rng)
        seqs = _scene_sequences(scene, city, rng, n_sequences - len(written))
        barren = 0 if seqs else barren + 1
        if barren >= 20:
            raise RuntimeError("20 scenes in a row gave no sequence; the scene parameters are broken")
        if seqs:  # only scenes that gave sequences are mapped
            lanes.update(_scene_lanes(scene.road, scene.junction, scene.turns, 9_600_000 + 1000 * index))
        for lines in seqs:
            name = f"{len(written) + 1}.csv"
            atomic_write_text(csv_dir / name, CSV_HEADER + "\n" + "\n".join(lines) + "\n")
            written.add(name)
        index += 1
    for stale in csv_dir.iterdir():
        if _SEQ_NAME.match(stale.name) and stale.name not in written:
            stale.unlink()
    lane_map = LaneMap(lanes=lanes, city=city)
    write_av1_vector_map(map_dir, lane_map, city)
    write_av2_map_json(map_dir / av2_map_json_name(city), lane_map)
    return csv_dir, map_dir
