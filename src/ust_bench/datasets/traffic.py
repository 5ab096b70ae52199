"""The built-in synthetic traffic generator, format-free: the embedded default data of ``make demo``.

It simulates an urban street scene in world metres at 10 Hz; the dataset writers that share it
(``datasets/apolloscape/synthetic.py``, ``datasets/argoverse/synthetic.py``) write it in their raw formats
(ApolloScape's text files, Argoverse's CSVs and vector maps), so it sits beside them. The point of the
scene is the paper's claim (section I and III): agents interact, so a model that sees the whole spatio-temporal
context can predict what a constant-velocity extrapolation, or a model of the target's own history, cannot.

The scene (one :class:`RoadNetwork`, simulated by :func:`simulate` at 10 Hz):

- a gently curved two-way street, two vehicle lanes per direction, a bike lane at each road edge and a sidewalk
  on each side; every lane is an explicit polyline (:attr:`Lane.polyline`), so a lane map can be exported;
- vehicles (types 1 and 2) follow their lane with the Intelligent Driver Model (Treiber, Hennecke & Helbing
  2000, free-road term of the "improved" IDM above the desired speed), applied through a first-order driver
  reaction lag of 0.5-1.1 s. Each vehicle occasionally slows down or brakes to a stop and waits (a random event
  unseen by others), so a follower's coming deceleration shows in its leader's history, not in its own. There
  is no overtaking: a fast car that closes on a slow truck or a braking leader has to brake;
- bicycles and motorcyclists (type 4) follow the bike lanes with their own IDM parameters, slower;
- pedestrians (type 3) walk the sidewalks and step aside for oncoming ones; some walk to a zebra crossing, wait
  at the kerb for a gap in the traffic (gap acceptance), and cross; vehicles and bikes yield to a pedestrian on
  the crossing, and a crossing pedestrian waits at a lane edge for a vehicle that can no longer stop;
- "others" (type 5): static cones and barriers at the kerb and a few slow carts on the sidewalk.

Everything is driven by one seed: the same seed gives the same tracks.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Final

import numpy as np

SIM_DT: Final[float] = 0.1  # s; 10 Hz, the Argoverse rate, so a later Argoverse writer can use every step

# Agent kinds of the simulator (how an agent moves), distinct from its ApolloScape type code (what it is).
KIND_FOLLOWER: Final[int] = 0  # follows a lane with IDM (vehicles, bicycles)
KIND_WALKER: Final[int] = 1  # moves freely on the sidewalks and crossings (pedestrians, carts)
KIND_STATIC: Final[int] = 2  # never moves (cones, barriers)

# Walker modes.
_WALK, _APPROACH, _WAIT, _CROSS, _STAND = range(5)


# --------------------------------------------------------------------------------------------------- road network
@dataclass(frozen=True)
class Lane:
    """One lane of the road network.

    Attributes:
        lane_id: index into :attr:`RoadNetwork.lanes`.
        kind: "vehicle" or "bike".
        offset: m, lateral offset of the lane centre from the road centreline (left of increasing station > 0).
        direction: +1 if traffic moves with increasing station, -1 against it.
        width: m.
        polyline: [S, 2] world metres, the lane centre in driving order.
    """

    lane_id: int
    kind: str
    offset: float
    direction: int
    width: float
    polyline: np.ndarray


@dataclass(frozen=True)
class Crosswalk:
    """A zebra crossing across the whole street.

    Attributes:
        station: m, centreline station of the crossing's middle.
        width: m, extent along the street.
        polygon: [4, 2] world metres, corners in order.
    """

    station: float
    width: float
    polygon: np.ndarray


@dataclass(frozen=True)
class RoadNetwork:
    """A street in world coordinates: a centreline polyline, lanes offset from it, crossings and sidewalks.

    Positions inside the simulator are (station s along the centreline, lateral offset d, left positive);
    :meth:`to_world` maps them to world metres. Lane ``u`` coordinates run in the lane's driving direction:
    ``u = s`` for direction +1 and ``u = length - s`` for -1.

    Attributes:
        stations: [S] m, centreline sample stations, from 0 to ``length``.
        centerline: [S, 2] world metres.
        tangent: [S] rad, unwrapped world heading of the centreline.
        length: m.
        lanes: vehicle lanes first, then bike lanes.
        crosswalks: zebra crossings, by station.
        kerb_offset: m, |d| of the kerb line where pedestrians wait.
        sidewalk_offset: m, |d| of the sidewalk walking line.
        view: (s_min, s_max) m, the stretch the ego sensor observes.
        ground_z: m, world height of the road surface (ApolloScape's z is absolute).
    """

    stations: np.ndarray
    centerline: np.ndarray
    tangent: np.ndarray
    length: float
    lanes: tuple[Lane, ...]
    crosswalks: tuple[Crosswalk, ...]
    kerb_offset: float
    sidewalk_offset: float
    view: tuple[float, float]
    ground_z: float

    def to_world(self, s: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Map road coordinates to world coordinates.

        Args:
            s: [...] m, station along the centreline.
            d: [...] m, lateral offset, left positive.

        Returns:
            x, y in world metres and the centreline heading at ``s`` in radians, each shaped like ``s``.
        """
        cx = np.interp(s, self.stations, self.centerline[:, 0])
        cy = np.interp(s, self.stations, self.centerline[:, 1])
        th = np.interp(s, self.stations, self.tangent)
        return cx - d * np.sin(th), cy + d * np.cos(th), th

    def lane_u(self, lane: int, s: float) -> float:
        """Lane coordinate ``u`` (m, along the driving direction) of centreline station ``s``."""
        return s if self.lanes[lane].direction > 0 else self.length - s


def build_road(
    *,
    length: float = 220.0,
    curvature: float = 0.0,
    origin: tuple[float, float] = (0.0, 0.0),
    heading: float = 0.0,
    crosswalk_stations: Sequence[float] = (80.0, 140.0),
    view_margin: float = 60.0,
    ground_z: float = 38.5,
) -> RoadNetwork:
    """Build the two-way street.

    Layout (lateral offsets from the centreline, metres): vehicle lanes 3.5 m wide at +-1.75 and +-5.25, bike
    lanes 1.5 m wide at +-7.75, kerb at +-8.5 (pedestrians wait at +-9.0), sidewalk line at +-10.5. Traffic
    keeps right: the lanes at negative offset run with increasing station.

    Args:
        length: m, centreline length.
        curvature: 1/m, constant centreline curvature (0 is straight); keep |curvature| * 11 m small.
        origin: world metres of station 0.
        heading: rad, world heading of the centreline at station 0.
        crosswalk_stations: m, station of each zebra crossing's middle.
        view_margin: m cut from each end for the ego sensor's view (agents enter and leave out of view).
        ground_z: m, road surface height.

    Returns:
        The road network.
    """
    if length <= 2 * view_margin:
        raise ValueError(f"road length {length} m must exceed twice the view margin {view_margin} m")
    stations = np.linspace(0.0, length, int(math.ceil(length / 0.5)) + 1)  # [S] 0.5 m samples
    tangent = heading + curvature * stations  # [S]
    # Exact integral of a constant-curvature arc (a circle), straight line in the limit.
    if abs(curvature) < 1e-9:
        cx = origin[0] + stations * math.cos(heading)
        cy = origin[1] + stations * math.sin(heading)
    else:
        cx = origin[0] + (np.sin(tangent) - math.sin(heading)) / curvature
        cy = origin[1] - (np.cos(tangent) - math.cos(heading)) / curvature
    centerline = np.stack([cx, cy], axis=1)  # [S, 2]
    specs = [("vehicle", -1.75, +1, 3.5), ("vehicle", -5.25, +1, 3.5), ("vehicle", 1.75, -1, 3.5)]
    specs += [("vehicle", 5.25, -1, 3.5), ("bike", -7.75, +1, 1.5), ("bike", 7.75, -1, 1.5)]
    partial = RoadNetwork(stations, centerline, tangent, length, (), (), 9.0, 10.5, (0.0, length), ground_z)
    lanes = []
    for i, (kind, off, direction, width) in enumerate(specs):
        s = stations if direction > 0 else stations[::-1]
        x, y, _ = partial.to_world(s, np.full_like(s, off))
        lanes.append(Lane(i, kind, off, direction, width, np.stack([x, y], axis=1)))
    crosswalks = []
    for sc in sorted(crosswalk_stations):
        if not 0.0 < sc < length:
            raise ValueError(f"crosswalk station {sc} m lies outside the road [0, {length}] m")
        cs = np.array([sc - 2.0, sc + 2.0, sc + 2.0, sc - 2.0])
        cd = np.array([-8.5, -8.5, 8.5, 8.5])
        x, y, _ = partial.to_world(cs, cd)
        crosswalks.append(Crosswalk(float(sc), 4.0, np.stack([x, y], axis=1)))
    return RoadNetwork(
        stations=stations,
        centerline=centerline,
        tangent=tangent,
        length=length,
        lanes=tuple(lanes),
        crosswalks=tuple(crosswalks),
        kerb_offset=9.0,
        sidewalk_offset=10.5,
        view=(view_margin, length - view_margin),
        ground_z=ground_z,
    )


# --------------------------------------------------------------------------------------------------- scene config
@dataclass(frozen=True)
class SceneConfig:
    """Traffic parameters of one scene. :func:`random_scene_config` draws a varied one per file.

    Attributes:
        road: the street.
        vehicle_flow: veh/s entering each vehicle lane (urban arterial: 0.1-0.25).
        bike_flow: bikes/s entering each bike lane.
        truck_share: fraction of vehicles that are big (type 2).
        n_walkers: pedestrians kept on the sidewalks (new ones appear as others leave).
        cross_prob: probability that a pedestrian heading for a crossing crosses.
        n_static: cones/barriers (type 5) at the kerb.
        n_carts: slow moving "others" (type 5) on the sidewalks.
        event_rate: 1/s per vehicle; rate of random slow-downs and stops (the unobservable leader behaviour).
        stop_share: fraction of events that are a brake-to-stop (the rest are slow-downs).
        stop_decel: m/s^2, range of the deceleration a brake-to-stop event aims for.
        speed_scale: multiplies every desired speed (street speed limit).
    """

    road: RoadNetwork
    vehicle_flow: float = 0.18
    bike_flow: float = 0.05
    truck_share: float = 0.15
    n_walkers: int = 10
    cross_prob: float = 0.8
    n_static: int = 4
    n_carts: int = 1
    event_rate: float = 1.0 / 18.0
    stop_share: float = 0.45
    stop_decel: tuple[float, float] = (1.5, 3.0)
    speed_scale: float = 1.0


def random_scene_config(rng: np.random.Generator) -> SceneConfig:
    """Draw a scene: street shape, pose in the world, crossings and traffic density.

    Args:
        rng: the random generator (consumed).

    Returns:
        A scene configuration; densities vary so files range from quiet to busy.
    """
    length = 220.0
    c1 = float(rng.uniform(65.0, 90.0))
    c2 = float(rng.uniform(130.0, 155.0))
    road = build_road(
        length=length,
        curvature=float(rng.uniform(-1.0, 1.0) / 1200.0),
        origin=(float(rng.uniform(0.0, 600.0)), float(rng.uniform(0.0, 600.0))),
        heading=float(rng.uniform(-math.pi, math.pi)),
        crosswalk_stations=(c1, c2),
        ground_z=float(rng.uniform(37.5, 39.5)),
    )
    return SceneConfig(
        road=road,
        vehicle_flow=float(rng.uniform(0.12, 0.24)),
        bike_flow=float(rng.uniform(0.02, 0.07)),
        truck_share=float(rng.uniform(0.08, 0.25)),
        n_walkers=int(rng.integers(4, 11)),
        cross_prob=float(rng.uniform(0.6, 0.95)),
        n_static=int(rng.integers(2, 7)),
        n_carts=int(rng.integers(0, 3)),
        event_rate=float(rng.uniform(1.0 / 120.0, 1.0 / 60.0)),
        stop_share=float(rng.uniform(0.4, 0.7)),
        speed_scale=float(rng.uniform(0.85, 1.1)),
    )


# --------------------------------------------------------------------------------------------------- scene output
@dataclass
class SceneTracks:
    """Per-agent time series of one simulated scene, every simulator step (10 Hz), noise free.

    Agent ``i`` is row ``i``; an agent exists on the columns where ``present[i]`` is true (values elsewhere NaN).

    Attributes:
        road: the street the scene was simulated on.
        dt: s between columns.
        agent_type: [N] ApolloScape type code 1..5.
        kind: [N] simulator kind (KIND_FOLLOWER, KIND_WALKER, KIND_STATIC).
        lane: [N] lane index of a follower, -1 otherwise.
        size: [N, 3] m, box length, width, height.
        present: [N, T] bool.
        x, y: [N, T] world metres of the box centre.
        heading: [N, T] rad, world yaw of the box.
        station: [N, T] m, centreline station.
        offset: [N, T] m, lateral offset from the centreline.
        speed: [N, T] m/s.
    """

    road: RoadNetwork
    dt: float
    agent_type: np.ndarray
    kind: np.ndarray
    lane: np.ndarray
    size: np.ndarray
    present: np.ndarray
    x: np.ndarray
    y: np.ndarray
    heading: np.ndarray
    station: np.ndarray
    offset: np.ndarray
    speed: np.ndarray

    @property
    def num_agents(self) -> int:
        return len(self.agent_type)

    @property
    def num_steps(self) -> int:
        return self.present.shape[1]

    def in_view(self) -> np.ndarray:
        """[N, T] bool: present and inside the ego sensor's stretch of street."""
        lo, hi = self.road.view
        with np.errstate(invalid="ignore"):
            return self.present & (self.station >= lo) & (self.station <= hi)


# --------------------------------------------------------------------------------------------------- simulator
#: Per-agent simulator state: name -> (dtype, initial value).
_AGENT_FIELDS: Final[dict[str, tuple[type, float]]] = {
    "active": (bool, False),
    "type": (np.int16, 0),
    "kind": (np.int8, 0),
    "lane": (np.int16, -1),
    "length": (float, 0.0),
    "width": (float, 0.0),
    "height": (float, 0.0),
    # followers: IDM state and parameters
    "u": (float, 0.0),
    "v": (float, 0.0),
    "v0": (float, 0.0),
    "v0_base": (float, 0.0),
    "a": (float, 1.0),
    "b": (float, 2.0),
    "T": (float, 1.2),
    "s0": (float, 2.0),
    "ev_until": (float, -1.0),
    "stop_u": (float, np.nan),
    "dev": (float, 0.0),
    "dev_sigma": (float, 0.0),
    "acc": (float, 0.0),
    "tau": (float, 0.8),
    # walkers
    "s": (float, 0.0),
    "d": (float, 0.0),
    "dir": (float, 1.0),
    "side": (float, 1.0),
    "cw": (np.int16, -1),
    "mode": (np.int8, _WALK),
    "pspeed": (float, 1.3),
    "tacc": (float, 5.0),
    "timer": (float, 0.0),
    "fluct": (float, 0.0),
    "yaw": (float, 0.0),
    "vs": (float, 0.0),
    "vd": (float, 0.0),
}


class _Agents:
    """Growable per-agent state arrays of the simulator (one row per agent ever spawned).

    Every name of ``_AGENT_FIELDS`` is a plain attribute holding a [cap] array (plain attributes keep the
    per-step access cheap).
    """

    def __init__(self, cap: int = 256) -> None:
        self.cap = cap
        self.n = 0
        for name, (dtype, fill) in _AGENT_FIELDS.items():
            setattr(self, name, np.full(cap, fill, dtype=dtype))

    def add(self, **values: float) -> int:
        """Append one agent with the given field values (others keep their initial value); returns its row."""
        if self.n == self.cap:
            for name, (dtype, fill) in _AGENT_FIELDS.items():
                grown = np.full(2 * self.cap, fill, dtype=dtype)
                grown[: self.cap] = getattr(self, name)
                setattr(self, name, grown)
            self.cap *= 2
        i = self.n
        self.n += 1
        for name, value in values.items():
            getattr(self, name)[i] = value
        self.active[i] = True
        return i


@dataclass
class _Followers:
    """The active followers of one step, sorted by (lane, u), and what each one follows.

    Attributes:
        row: [F] agent rows.
        lane: [F] lane index.
        u: [F] m, lane coordinate of the box centre at the start of the step.
        v: [F] m/s, speed at the start of the step.
        length: [F] m, box length.
        front: [F] m, lane coordinate of the front bumper.
        gap: [F] m to what the follower follows (leader, yielded-to crossing, event stop); inf for a free road.
        vlead: [F] m/s, speed of what it follows.
    """

    row: np.ndarray
    lane: np.ndarray
    u: np.ndarray
    v: np.ndarray
    length: np.ndarray
    front: np.ndarray
    gap: np.ndarray
    vlead: np.ndarray


@dataclass
class _Walkers:
    """The active walkers of one step: their state at its start and the velocities the modes decide.

    The mode and velocity arrays are updated in place by the mode stages, in the order WALK, APPROACH, WAIT,
    CROSS, STAND (a walker that switches mode is handled by the later stage in the same step).

    Attributes:
        row: [W] agent rows.
        mode: [W] walker mode.
        s, d: [W] m, station and lateral offset.
        side: [W] +1 on the left sidewalk (d > 0), -1 on the right.
        direction: [W] +1 walking with increasing station, -1 against it.
        cw: [W] crossing the walker heads for, -1 for none.
        cw_s: [W] m, station of that crossing, NaN for none.
        sp: [W] m/s, walking speed this step.
        vs, vd: [W] m/s, velocity along and across the street.
    """

    row: np.ndarray
    mode: np.ndarray
    s: np.ndarray
    d: np.ndarray
    side: np.ndarray
    direction: np.ndarray
    cw: np.ndarray
    cw_s: np.ndarray
    sp: np.ndarray
    vs: np.ndarray
    vd: np.ndarray


class _Simulator:
    """One scene's simulation state; :func:`simulate` is the public entry point."""

    def __init__(self, config: SceneConfig, rng: np.random.Generator) -> None:
        self.cfg = config
        self.road = config.road
        self.rng = rng
        self.ag = _Agents()
        self.t = 0.0
        road = self.road
        self.n_lanes = len(road.lanes)
        self.lane_off = np.array([ln.offset for ln in road.lanes])  # [L]
        self.lane_dir = np.array([ln.direction for ln in road.lanes], dtype=float)  # [L]
        self.lane_w = np.array([ln.width for ln in road.lanes])  # [L]
        self.lane_bike = np.array([ln.kind == "bike" for ln in road.lanes])  # [L]
        self.cw_s = np.array([c.station for c in road.crosswalks])  # [C]
        # Lane coordinate of each crossing's near edge, per lane: u of station s_c -/+ half width.
        half = np.array([c.width / 2 for c in road.crosswalks])  # [C]
        u_mid = np.where(self.lane_dir[None] > 0, self.cw_s[:, None], road.length - self.cw_s[:, None])  # [C, L]
        self.cw_u0 = u_mid - half[:, None]  # [C, L] near edge in driving direction
        self.pending = np.zeros(self.n_lanes)
        self.lane_flow = np.where(self.lane_bike, config.bike_flow, config.vehicle_flow)  # [L]
        self.history: list[dict[str, np.ndarray]] = []

    # ---------------------------------------------------------------- spawning
    def _new_follower(self, lane: int, u: float, v: float | None) -> int:
        rng, cfg = self.rng, self.cfg
        # Sizes are typical box dimensions (m); speeds are urban (v0 of cars 38-56 km/h before speed_scale).
        # IDM: a max acceleration, b comfortable deceleration (m/s^2), T time headway (s), s0 jam gap (m). Cars
        # brake firmly and late (b 2.5-3.5) as urban drivers do, which keeps braking out of their own history
        # until their leader forces it.
        if self.lane_bike[lane]:
            motor = rng.random() < 0.3  # motor scooters share the bike lane (ApolloScape type 4 covers both)
            length = rng.uniform(1.7, 2.0)
            width = rng.uniform(0.6, 0.8)
            height = rng.uniform(1.5, 1.8)
            v0 = (rng.uniform(6.0, 8.5) if motor else rng.uniform(3.0, 5.5)) * cfg.speed_scale
            params = dict(a=rng.uniform(0.8, 1.5), b=2.0, T=1.0, s0=1.5, dev_sigma=0.15, type=4)
        elif rng.random() < cfg.truck_share:
            length = rng.uniform(8.0, 12.0)
            width = rng.uniform(2.4, 2.6)
            height = rng.uniform(2.9, 3.6)
            v0 = rng.uniform(7.5, 11.0) * cfg.speed_scale
            params = dict(a=rng.uniform(0.6, 1.0), b=2.2, T=rng.uniform(1.4, 1.9), s0=2.5, dev_sigma=0.08, type=2)
        else:
            length = rng.uniform(4.2, 4.9)
            width = rng.uniform(1.75, 1.95)
            height = rng.uniform(1.4, 1.7)
            v0 = rng.uniform(10.5, 15.5) * cfg.speed_scale
            params = dict(
                a=rng.uniform(1.2, 2.0), b=rng.uniform(2.5, 3.5), T=rng.uniform(0.9, 1.5), s0=2.0, dev_sigma=0.1, type=1
            )
        v_init = v0 if v is None else min(v0, v)
        params["tau"] = rng.uniform(0.5, 1.1)  # s; driver reaction lag (human reaction times are 0.5-1.5 s)
        return self.ag.add(
            kind=KIND_FOLLOWER, lane=lane, u=u, v=v_init, v0=v0, v0_base=v0, length=length, width=width,
            height=height, **params,
        )  # fmt: skip

    def _new_walker(self, *, anywhere: bool, cart: bool = False) -> int:
        rng, road = self.rng, self.road
        side = 1.0 if rng.random() < 0.5 else -1.0
        direction = 1.0 if rng.random() < 0.5 else -1.0
        cw = -1
        if cart:
            s = rng.uniform(road.view[0], road.view[1])
            speed = rng.uniform(0.4, 0.9)
        elif len(self.cw_s) and rng.random() < 0.65:
            # Appear within 35 m of a crossing, walking towards it (a bus stop, a shop door).
            c = int(rng.integers(len(self.cw_s)))
            s = self.cw_s[c] - direction * rng.uniform(3.0, 35.0)
            cw = c if rng.random() < self.cfg.cross_prob else -1
            speed = rng.uniform(1.0, 1.6)
        else:
            s = rng.uniform(0.0, road.length) if anywhere else (0.0 if direction > 0 else road.length)
            speed = rng.uniform(1.0, 1.6)
        d = side * (road.sidewalk_offset + rng.uniform(-0.8, 0.8))
        i = self.ag.add(
            kind=KIND_WALKER, type=5 if cart else 3, s=s, d=d, side=side, dir=direction, cw=cw, pspeed=speed,
            tacc=rng.uniform(4.0, 7.0), length=rng.uniform(0.8, 1.4) if cart else rng.uniform(0.35, 0.6),
            width=rng.uniform(0.6, 0.9) if cart else rng.uniform(0.45, 0.7),
            height=rng.uniform(0.9, 1.3) if cart else rng.uniform(1.55, 1.85),
            yaw=0.0 if direction > 0 else math.pi,
        )  # fmt: skip
        if not cart and rng.random() < 0.15:
            self.ag.mode[i] = _STAND
            self.ag.timer[i] = rng.uniform(2.0, 15.0)
        return i

    def populate(self) -> None:
        """Fill the street at t = 0 at roughly the configured densities (warm-up then mixes it)."""
        rng, road, cfg = self.rng, self.road, self.cfg
        for lane in range(self.n_lanes):
            flow = self.lane_flow[lane]
            u = road.length - rng.uniform(0.0, 20.0)
            while u > 0.0:
                i = self._new_follower(lane, u, None)
                u -= self.ag.length[i] + self.ag.v0[i] / max(flow, 1e-3) * rng.uniform(0.5, 1.5)
        for _ in range(cfg.n_walkers):
            self._new_walker(anywhere=True)
        for _ in range(cfg.n_carts):
            self._new_walker(anywhere=True, cart=True)
        for _ in range(cfg.n_static):
            side = 1.0 if rng.random() < 0.5 else -1.0
            cone = rng.random() < 0.6
            self.ag.add(
                kind=KIND_STATIC, type=5, s=rng.uniform(road.view[0], road.view[1]),
                d=side * rng.uniform(8.7, 9.6), length=rng.uniform(0.3, 0.5) if cone else rng.uniform(1.2, 2.0),
                width=rng.uniform(0.3, 0.5), height=rng.uniform(0.5, 0.8) if cone else rng.uniform(0.8, 1.1),
                yaw=rng.uniform(-math.pi, math.pi),
            )  # fmt: skip

    # ---------------------------------------------------------------- one step
    def step(self) -> None:
        """Advance the scene by SIM_DT."""
        ag = self.ag
        n = ag.n
        active = ag.active[:n]
        kind = ag.kind[:n]
        fol = np.flatnonzero(active & (kind == KIND_FOLLOWER))  # [F]
        wal = np.flatnonzero(active & (kind == KIND_WALKER))  # [W]
        q = self._lane_order(fol)
        dist, tta_cl = self._crossing_arrivals(q)
        self._yield_to_crossers(q, wal, dist)
        self._random_events(q)
        self._drive(q)
        self._spawn_followers(q)
        self._step_walkers(wal, tta_cl)
        self.t += SIM_DT

    def _lane_order(self, fol: np.ndarray) -> _Followers:
        """Sort the followers by lane and position; each one's leader is the next one in its lane."""
        ag = self.ag
        lane = ag.lane[fol].astype(np.int64)
        u, v, length = ag.u[fol], ag.v[fol], ag.length[fol]
        order = np.lexsort((u, lane))
        fo, lo, uo, vo, Lo = fol[order], lane[order], u[order], v[order], length[order]
        nf = len(fo)
        gap = np.full(nf, np.inf)
        vlead = np.zeros(nf)
        if nf > 1:
            same = lo[1:] == lo[:-1]
            g = uo[1:] - Lo[1:] / 2 - uo[:-1] - Lo[:-1] / 2
            gap[:-1] = np.where(same, g, np.inf)
            vlead[:-1] = np.where(same, vo[1:], 0.0)
        front = uo + Lo / 2
        return _Followers(row=fo, lane=lo, u=uo, v=vo, length=Lo, front=front, gap=gap, vlead=vlead)

    def _crossing_arrivals(self, q: _Followers) -> tuple[np.ndarray, np.ndarray]:
        """Distance of each follower to each crossing and the soonest arrival per crossing and lane.

        Returns:
            ``dist`` [C, F] m from each front bumper to each crossing's near edge, and ``tta_cl`` [C, L] s, the
            soonest arrival of a follower at each crossing per lane (what the pedestrians judge gaps by).
        """
        n_cw = len(self.cw_s)
        lo, vo, Lo = q.lane, q.v, q.length
        nf = len(q.row)
        if n_cw:
            dist = self.cw_u0[:, lo] - q.front[None]  # [C, F] m from the front bumper to the near edge
            inside = (dist < 0) & (dist > -(Lo[None] + 4.0))
            tta = np.where(inside, 0.0, np.where(dist >= 0, dist / np.maximum(vo[None], 0.1), np.inf))  # [C, F]
            tta_cl = np.full((n_cw, self.n_lanes), np.inf)  # [C, L] soonest arrival per crossing and lane
            if nf:
                starts = np.flatnonzero(np.r_[True, lo[1:] != lo[:-1]])  # followers are sorted by lane
                tta_cl[:, lo[starts]] = np.minimum.reduceat(tta, starts, axis=1)
        else:
            dist = np.zeros((0, nf))
            tta_cl = np.zeros((0, self.n_lanes))
        return dist, tta_cl

    def _yield_to_crossers(self, q: _Followers, wal: np.ndarray, dist: np.ndarray) -> None:
        """Pedestrians on a crossing block the lanes they are in or about to enter; followers stop for them."""
        ag = self.ag
        n_cw = len(self.cw_s)
        lo, vo = q.lane, q.v
        mode = ag.mode[wal]
        crossing = wal[(mode == _CROSS) & (ag.cw[wal] >= 0)]
        blocked = np.zeros((n_cw, self.n_lanes), dtype=bool)  # [C, L]
        if len(crossing):
            sigma = -ag.side[crossing]  # direction of travel in d
            r = (ag.d[crossing][:, None] - self.lane_off[None]) * sigma[:, None]  # [X, L] <0: not reached yet
            half = self.lane_w[None] / 2
            blk = (r > -(half + 3.0)) & (r < half + 0.8)  # [X, L]
            for c in range(n_cw):
                here = ag.cw[crossing] == c
                if here.any():
                    blocked[c] = blk[here].any(axis=0)
        if n_cw and blocked.any():
            b_f = blocked[:, lo]  # [C, F]
            # Yield only where the stop is physically possible (<= 6 m/s^2); otherwise drive on.
            stop_gap = dist - 1.0
            can_stop = vo[None] ** 2 / (2 * np.maximum(stop_gap, 0.1)) < 6.0
            use = b_f & (stop_gap > -1.0) & can_stop
            g_cw = np.where(use, np.maximum(stop_gap, 0.05), np.inf).min(axis=0)  # [F]
            closer = g_cw < q.gap
            q.gap = np.where(closer, g_cw, q.gap)
            q.vlead = np.where(closer, 0.0, q.vlead)

    def _random_events(self, q: _Followers) -> None:
        """End and start random slow-downs and brake-to-stop events; a stop is a virtual stationary obstacle."""
        ag, rng, road, dt = self.ag, self.rng, self.road, SIM_DT
        fo, uo, vo, Lo = q.row, q.u, q.v, q.length
        nf = len(fo)
        t = self.t
        ev_over = (ag.ev_until[fo] >= 0) & (ag.ev_until[fo] < t)
        if ev_over.any():
            done = fo[ev_over]
            ag.v0[done] = ag.v0_base[done]
            ag.stop_u[done] = np.nan
            ag.ev_until[done] = -1.0
        idle = ag.ev_until[fo] < 0
        start = idle & (rng.random(nf) < self.cfg.event_rate * dt) & (uo > 10.0) & (uo < road.length - 60.0)
        for k in np.flatnonzero(start):
            i = fo[k]
            if rng.random() < self.cfg.stop_share and vo[k] > 2.0:
                b_stop = rng.uniform(*self.cfg.stop_decel)
                d_stop = max(vo[k] ** 2 / (2 * b_stop), 4.0)
                ag.stop_u[i] = uo[k] + Lo[k] / 2 + d_stop
                ag.ev_until[i] = t + 2 * d_stop / max(vo[k], 1.0) + rng.uniform(1.5, 6.0)
            else:
                ag.v0[i] = ag.v0_base[i] * rng.uniform(0.2, 0.55)
                ag.ev_until[i] = t + rng.uniform(3.0, 8.0)
        stop_u = ag.stop_u[fo]
        has_stop = ~np.isnan(stop_u)
        if has_stop.any():
            g_stop = np.where(has_stop, stop_u - q.front, np.inf)
            closer = g_stop < q.gap
            q.gap = np.where(closer, np.maximum(g_stop, 0.05), q.gap)
            q.vlead = np.where(closer, 0.0, q.vlead)

    def _drive(self, q: _Followers) -> None:
        """Move the followers: IDM through the driver's reaction lag, lateral wander, exit at the road's end."""
        ag, rng, road, dt = self.ag, self.rng, self.road, SIM_DT
        fo, uo, vo = q.row, q.u, q.v
        nf = len(fo)
        gap, vlead = q.gap, q.vlead
        # IDM acceleration (free-road term of the improved IDM above the desired speed).
        a, b, T, s0, v0 = ag.a[fo], ag.b[fo], ag.T[fo], ag.s0[fo], ag.v0[fo]
        s_star = s0 + np.maximum(0.0, vo * T + vo * (vo - vlead) / (2 * np.sqrt(a * b)))
        ratio = vo / v0
        free = np.where(
            ratio <= 1.0, a * (1 - ratio**4), -b * (1 - np.minimum(1 / np.maximum(ratio, 1e-6), 1.0) ** (4 * a / b))
        )
        acc_idm = np.clip(free - a * (s_star / np.maximum(gap, 0.05)) ** 2, -9.0, a)
        # Driver reaction: the applied acceleration follows the IDM's with a first-order lag (tau ~ 0.5-1 s),
        # except that a needed emergency stop (beyond -4 m/s^2) is applied at once.
        lag = ag.acc[fo] + (acc_idm - ag.acc[fo]) * (dt / ag.tau[fo])
        acc = np.where(acc_idm < -4.0, np.minimum(acc_idm, lag), lag)
        v_new = np.maximum(vo + acc * dt, 0.0)
        ag.acc[fo] = np.where(v_new > 0.0, acc, np.maximum(acc, 0.0))  # a stopped car holds no braking "memory"
        ag.u[fo] = uo + 0.5 * (vo + v_new) * dt
        ag.v[fo] = v_new
        # Lateral wander inside the lane (Ornstein-Uhlenbeck, 3 s time constant).
        tau = 3.0
        ag.dev[fo] += -ag.dev[fo] / tau * dt + ag.dev_sigma[fo] * math.sqrt(2 * dt / tau) * rng.standard_normal(nf)
        gone = fo[ag.u[fo] > road.length]
        ag.active[gone] = False

    def _spawn_followers(self, q: _Followers) -> None:
        """Spawn at the lane entries: Poisson arrivals, queued until the entry is free."""
        ag, rng, dt = self.ag, self.rng, SIM_DT
        lo, uo, vo, Lo = q.lane, q.u, q.v, q.length
        nf = len(q.row)
        self.pending += rng.random(self.n_lanes) < self.lane_flow * dt
        waiting = np.flatnonzero(self.pending > 0).tolist()
        entry_u: dict[int, float] = {}
        entry_v: dict[int, float] = {}
        if waiting and nf:
            first_of_lane = np.r_[True, lo[1:] != lo[:-1]]
            entry_u = dict(zip(lo[first_of_lane].tolist(), (uo - Lo / 2)[first_of_lane].tolist(), strict=True))
            entry_v = dict(zip(lo[first_of_lane].tolist(), vo[first_of_lane].tolist(), strict=True))
        for ln in waiting:
            back = entry_u.get(ln, np.inf)
            v_last = entry_v.get(ln, np.inf)
            v_spawn = v_last if back < 60.0 else None  # join the back of a platoon at its speed
            need = 0.0 if v_spawn is None else 14.0 + 1.2 * v_spawn
            if back > need:
                i = self._new_follower(ln, 0.0, v_spawn)
                ag.u[i] = ag.length[i] / 2
                self.pending[ln] -= 1

    # ---------------------------------------------------------------- walkers
    def _step_walkers(self, wal: np.ndarray, tta_cl: np.ndarray) -> None:
        """Move the pedestrians and carts one step, mode by mode, and keep the sidewalks populated."""
        if len(wal) == 0:
            return
        w = self._walker_state(wal)
        self._walk(w)
        self._approach_kerb(w)
        self._wait_for_gap(w, tta_cl)
        self._cross(w, tta_cl)
        self._stand(w)
        self._move_walkers(w)

    def _walker_state(self, wal: np.ndarray) -> _Walkers:
        """The walkers' state at the start of the step, with this step's fluctuating walking speed."""
        ag, rng, dt = self.ag, self.rng, SIM_DT
        n_w = len(wal)
        mode = ag.mode[wal].copy()
        s, d = ag.s[wal].copy(), ag.d[wal].copy()
        side, direction, cw = ag.side[wal], ag.dir[wal], ag.cw[wal].astype(np.int64)
        speed = ag.pspeed[wal]
        # Speed fluctuation (OU, 4 s) so walkers are not perfectly constant.
        ag.fluct[wal] += -ag.fluct[wal] / 4.0 * dt + 0.12 * math.sqrt(2 * dt / 4.0) * rng.standard_normal(n_w)
        sp = speed * np.clip(1.0 + ag.fluct[wal], 0.5, 1.5)
        cw_s = np.where(cw >= 0, self.cw_s[np.maximum(cw, 0)] if len(self.cw_s) else 0.0, np.nan)
        return _Walkers(
            row=wal, mode=mode, s=s, d=d, side=side, direction=direction, cw=cw, cw_s=cw_s, sp=sp,
            vs=np.zeros(n_w), vd=np.zeros(n_w),
        )  # fmt: skip

    def _walk(self, w: _Walkers) -> None:
        """WALK along the sidewalk; lateral position relaxes to a personal line with a little wander."""
        rng, road = self.rng, self.road
        mode, s, d, side, direction, cw = w.mode, w.s, w.d, w.side, w.direction, w.cw
        sp, vs, vd = w.sp, w.vs, w.vd
        n_w = len(w.row)
        walk = mode == _WALK
        vs[walk] = direction[walk] * sp[walk]
        target_d = side * road.sidewalk_offset
        vd[walk] = 0.3 * (target_d[walk] - d[walk]) + 0.15 * rng.standard_normal(int(walk.sum()))
        # Oncoming walkers on the same sidewalk, less than 6 m ahead and 1 m aside, both step to their right.
        wi = np.flatnonzero(walk)
        if len(wi) > 1:
            ahead = (s[wi][None] - s[wi][:, None]) * direction[wi][:, None]  # [k, k] m along my walking direction
            aside = np.abs(d[wi][None] - d[wi][:, None])  # [k, k]
            oncoming = (direction[wi][None] != direction[wi][:, None]) & (side[wi][None] == side[wi][:, None])
            oncoming &= (ahead > 0.0) & (ahead < 6.0) & (aside < 1.0)
            dodge = wi[oncoming.any(axis=1)]
            vd[dodge] -= direction[dodge] * 0.7  # d is left-positive, so "right" is -direction
        with np.errstate(invalid="ignore"):
            arrive = walk & (cw >= 0) & (direction * (w.cw_s - s) < 1.0 + rng.uniform(-0.5, 0.5, n_w))
        mode[arrive] = _APPROACH

    def _approach_kerb(self, w: _Walkers) -> None:
        """APPROACH the kerb at the crossing; WAIT once there."""
        road, dt = self.road, SIM_DT
        mode, s, d, side, sp, vs, vd, cw_s = w.mode, w.s, w.d, w.side, w.sp, w.vs, w.vd, w.cw_s
        appr = mode == _APPROACH
        kerb = side * road.kerb_offset
        to_kerb = kerb - d
        vd[appr] = np.clip(to_kerb[appr] / dt, -sp[appr], sp[appr])
        vs[appr] = np.clip((cw_s[appr] - s[appr]) * 0.8, -0.6, 0.6)
        at_kerb = appr & (np.abs(to_kerb) < 0.05)
        mode[at_kerb] = _WAIT

    def _wait_for_gap(self, w: _Walkers, tta_cl: np.ndarray) -> None:
        """WAIT for a gap: the lanes on the own side clear for the personal acceptance time, the far side 1.5 s."""
        ag = self.ag
        mode, side, cw = w.mode, w.side, w.cw
        wait = mode == _WAIT
        if wait.any() and len(self.cw_s):
            near_side = np.sign(self.lane_off)[None] == side[:, None]  # [W, L]
            need = np.where(near_side, ag.tacc[w.row][:, None], 1.5)  # [W, L] s
            soonest = tta_cl[np.maximum(cw, 0)]  # [W, L]
            safe = (soonest > need).all(axis=1)
            go = wait & safe
            mode[go] = _CROSS
        w.vs[wait] = 0.0
        w.vd[wait] = 0.0

    def _cross(self, w: _Walkers, tta_cl: np.ndarray) -> None:
        """CROSS to the other kerb; pause at a lane edge when a vehicle in that lane arrives within 2.5 s."""
        ag, rng, road = self.ag, self.rng, self.road
        wal, mode, s, d, side, cw, sp, vs, vd = w.row, w.mode, w.s, w.d, w.side, w.cw, w.sp, w.vs, w.vd
        cw_s = w.cw_s
        cross = mode == _CROSS
        if cross.any():
            sigma = -side  # direction of travel in d
            r = (d[:, None] - self.lane_off[None]) * sigma[:, None]  # [W, L]
            half = self.lane_w[None] / 2
            entering = (r > -(half + 1.2)) & (r < -half + 0.2)
            danger = tta_cl[np.maximum(cw, 0)] < 2.5 if len(self.cw_s) else np.zeros_like(entering)
            pause = (entering & danger).any(axis=1)
            vd[cross] = np.where(pause[cross], 0.0, sigma[cross] * sp[cross] * 1.1)
            vs[cross] = np.clip((cw_s[cross] - s[cross]) * 0.3, -0.3, 0.3) + 0.05 * rng.standard_normal(
                int(cross.sum())
            )
            over = cross & (sigma * d >= road.kerb_offset)
            if over.any():
                idx = wal[over]
                ag.side[idx] = -ag.side[idx]
                ag.cw[idx] = -1
                mode[over] = _WALK

    def _stand(self, w: _Walkers) -> None:
        """STAND still for a while, then walk on."""
        ag, dt = self.ag, SIM_DT
        mode, wal = w.mode, w.row
        stand = mode == _STAND
        timer = ag.timer[wal] - dt
        mode[stand & (timer <= 0)] = _WALK
        ag.timer[wal] = timer
        w.vs[stand] = 0.0
        w.vd[stand] = 0.0

    def _move_walkers(self, w: _Walkers) -> None:
        """Integrate the chosen velocities, retire walkers off the road and keep the sidewalks populated."""
        ag, rng, road, dt = self.ag, self.rng, self.road, SIM_DT
        wal, mode, s, d, side, vs, vd = w.row, w.mode, w.s, w.d, w.side, w.vs, w.vd
        s_new = s + vs * dt
        d_new = d + vd * dt
        on_walk = mode == _WALK  # walkers stay on their sidewalk, between the kerb and the building line
        d_new[on_walk] = side[on_walk] * np.clip(side[on_walk] * d_new[on_walk], road.kerb_offset + 0.3, 12.3)
        ag.s[wal], ag.d[wal], ag.mode[wal] = s_new, d_new, mode
        ag.vs[wal], ag.vd[wal] = vs, vd
        gone = wal[(s_new < -2.0) | (s_new > road.length + 2.0)]
        ag.active[gone] = False
        # Keep the sidewalks populated.
        n_ped = int((ag.active[: ag.n] & (ag.type[: ag.n] == 3)).sum())
        if n_ped < self.cfg.n_walkers and rng.random() < 0.3 * dt * (self.cfg.n_walkers - n_ped):
            self._new_walker(anywhere=False)

    # ---------------------------------------------------------------- recording
    def record(self) -> None:
        """Append the current state of every active agent to the history."""
        ag, road = self.ag, self.road
        n = ag.n
        idx = np.flatnonzero(ag.active[:n])
        kind = ag.kind[idx]
        fol = kind == KIND_FOLLOWER
        lane = np.maximum(ag.lane[idx], 0)
        dirn = self.lane_dir[lane]
        s = np.where(fol, np.where(dirn > 0, ag.u[idx], road.length - ag.u[idx]), ag.s[idx])
        d = np.where(fol, self.lane_off[lane] + ag.dev[idx], ag.d[idx])
        x, y, th = road.to_world(s, d)
        v = np.where(fol, ag.v[idx], np.hypot(ag.vs[idx], ag.vd[idx]))
        yaw_f = th + np.where(dirn > 0, 0.0, math.pi)
        walker = kind == KIND_WALKER
        moving = walker & (v > 0.2)
        wi = idx[moving]
        ag.yaw[wi] = th[moving] + np.arctan2(ag.vd[wi], ag.vs[wi])
        yaw = np.where(fol, yaw_f, ag.yaw[idx])
        yaw = (yaw + math.pi) % (2 * math.pi) - math.pi
        self.history.append({"idx": idx, "x": x, "y": y, "yaw": yaw, "s": s, "d": d, "v": v})

    def tracks(self) -> SceneTracks:
        ag = self.ag
        n, n_t = ag.n, len(self.history)
        present = np.zeros((n, n_t), dtype=bool)
        arrays = {key: np.full((n, n_t), np.nan) for key in ("x", "y", "yaw", "s", "d", "v")}
        for j, h in enumerate(self.history):
            present[h["idx"], j] = True
            for key, arr in arrays.items():
                arr[h["idx"], j] = h[key]
        seen = present.any(axis=1)
        rows = np.flatnonzero(seen)
        return SceneTracks(
            road=self.road,
            dt=SIM_DT,
            agent_type=ag.type[rows].astype(np.int64),
            kind=ag.kind[rows].astype(np.int64),
            lane=np.where(ag.kind[rows] == KIND_FOLLOWER, ag.lane[rows], -1).astype(np.int64),
            size=np.stack([ag.length[rows], ag.width[rows], ag.height[rows]], axis=1),
            present=present[rows],
            x=arrays["x"][rows],
            y=arrays["y"][rows],
            heading=arrays["yaw"][rows],
            station=arrays["s"][rows],
            offset=arrays["d"][rows],
            speed=arrays["v"][rows],
        )


def simulate(config: SceneConfig, *, duration: float, rng: np.random.Generator, warmup: float = 15.0) -> SceneTracks:
    """Simulate one scene at 10 Hz.

    Args:
        config: street and traffic parameters.
        duration: s of recorded scene after the warm-up.
        rng: the random generator (consumed; same state gives the same scene).
        warmup: s simulated before recording, so traffic has mixed from the initial placement.

    Returns:
        Per-agent time series, ``round(duration / SIM_DT)`` columns; agents never present are dropped.
    """
    if duration <= 0:
        raise ValueError(f"duration must be positive, got {duration} s")
    sim = _Simulator(config, rng)
    sim.populate()
    for _ in range(round(warmup / SIM_DT)):
        sim.step()
    for _ in range(round(duration / SIM_DT)):
        sim.record()
        sim.step()
    return sim.tracks()
