"""Synthetic NGSIM-like highway: writes raw NGSIM trajectory text files (the US-101 / I-80 layout).

This is the embedded default and the reader-test fixture for the NGSIM benchmark (issue 5; paper section IV-A,
"NGSIM"). It writes exactly the raw format that :mod:`ust_bench.datasets.ngsim.reader` reads: 18 whitespace-separated
columns, feet, 10 Hz (the column list of the NGSIM trajectory data documentation, FHWA). It cannot reproduce the paper's
numbers: the traffic is simulated, not NGSIM's.

The simulation, in metres and seconds internally (converted to feet only when the file is written):

- ``n_lanes`` main lanes (1 = left-most, as NGSIM numbers them), plus an on-ramp that joins an auxiliary lane on
  the right. Lane ids follow US-101: main lanes ``1..n``, auxiliary lane ``n + 1``, on-ramp ``n + 2`` (for
  ``n = 5`` that is 6 and 7; the reader clamps US-101 ids of 6 and above to 6). Auxiliary traffic must merge into
  lane ``n`` before the auxiliary lane ends (a stopped virtual obstacle sits at its end).
- Car following is the Intelligent Driver Model (Treiber, Hennecke and Helbing 2000) with per-class parameters.
- Lane changes are MOBIL-like (Kesting, Treiber and Helbing 2007): safe when the new follower need not brake
  harder than ``b_safe``, wanted when the own gain plus a politeness share of the new follower's gain exceeds a
  threshold. Merges from the auxiliary lane are mandatory (no incentive test, a relaxed safety limit). A change
  moves the vehicle laterally along a half-cosine over a few seconds; for car following it belongs to the
  target lane from the start.
- ``Lane_ID`` is read from the lateral position, as NGSIM assigns it; ``Preceding``/``Following`` are the
  nearest vehicles ahead/behind with the same ``Lane_ID`` in the same frame (0 = none); ``Space_Headway`` is the
  front-to-front distance to the preceding vehicle (ft) and ``Time_Headway`` that distance over the own speed
  (s; 0 without a preceding vehicle, 9999.99 at standstill, as NGSIM writes it).
- ``Local_Y`` is the front centre of the vehicle (NGSIM's convention); ``Local_X`` its lateral centre from the
  left edge. ``Global_X/Y`` are the local coordinates rotated by a fixed azimuth and shifted to a state-plane-like
  origin; ``Global_Time`` is a fixed epoch plus 100 ms per frame. Vehicle ids are given in order of entry.

Everything is seeded (``numpy.random.default_rng(seed)``), so a given call writes byte-identical files.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Final

import numpy as np
import pyarrow as pa
import pyarrow.csv as pacsv
import pyarrow.parquet as pq

from ust_bench.atomic import atomic_open
from ust_bench.datasets.ngsim.reader import COLUMNS, FRAME_DT
from ust_bench.datasets.ngsim.spec import FEET_TO_M

FT: Final[float] = FEET_TO_M  # m per ft; the reader multiplies by the same constant
RAW_COLUMNS: Final[tuple[str, ...]] = COLUMNS  # the 18 raw columns, in file order

#: NGSIM writes this time headway when the vehicle stands still behind a preceding vehicle.
NO_TIME_HEADWAY: Final[float] = 9999.99

#: 2005-06-15 07:50 PDT in ms since 1970, roughly the start of the first US-101 period; only used as an offset.
EPOCH_MS: Final[int] = 1118847000000


@dataclass(frozen=True)
class HighwayConfig:
    """Road and traffic parameters (metres, seconds). Defaults mimic the US-101 study area.

    Attributes:
        n_lanes: main lanes (US-101 has 5, I-80 6).
        lane_width: m; 12 ft, the US standard.
        length: m; 2100 ft, the length of the US-101 study area.
        ramp_junction: m; where the on-ramp joins the auxiliary lane.
        ramp_taper: m; length over which the ramp moves laterally into the auxiliary lane.
        aux_end: m; end of the auxiliary lane, where unmerged vehicles would stop.
        merge_start: m; auxiliary vehicles start trying to merge this far past the junction.
        ramp_share: fraction of the demand that enters from the on-ramp.
        p_motorcycle: share of motorcycles (NGSIM v_Class 1); NGSIM has about 1 %.
        p_truck: share of trucks (v_Class 3); a few % on US-101.
        lc_every: s; each vehicle considers a discretionary lane change this often.
        politeness: MOBIL politeness factor.
        lc_threshold: m/s^2; MOBIL incentive threshold.
        b_safe: m/s^2; the new follower may have to brake at most this hard (mandatory merges: 1.5 x).
        wander: m; amplitude of a slow lateral sway inside the lane, so Local_X is not constant.
        first_frame: Frame_ID of the first simulated frame.
    """

    n_lanes: int = 5
    lane_width: float = 12 * FT
    length: float = 2100 * FT
    ramp_junction: float = 400 * FT
    ramp_taper: float = 150 * FT
    aux_end: float = 1100 * FT
    merge_start: float = 20.0
    ramp_share: float = 0.12
    p_motorcycle: float = 0.02
    p_truck: float = 0.05
    lc_every: float = 1.0
    politeness: float = 0.2
    lc_threshold: float = 0.25
    b_safe: float = 3.0
    wander: float = 0.15
    first_frame: int = 1


# IDM parameters per NGSIM class (1 motorcycle, 2 auto, 3 truck): desired speed mean and sd (m/s), time gap (s),
# maximum acceleration and comfortable deceleration (m/s^2), jam distance (m), lane-change duration (s).
_V0: Final = {1: (30.0, 2.5), 2: (28.0, 2.5), 3: (24.0, 1.5)}
_T_GAP: Final = {1: 1.0, 2: 1.4, 3: 1.8}
_A_MAX: Final = {1: 1.8, 2: 1.3, 3: 0.8}
_B_COMF: Final = {1: 2.5, 2: 2.0, 3: 1.5}
_S0: Final = {1: 1.5, 2: 2.0, 3: 3.0}
_LC_DUR: Final = {1: 2.5, 2: 4.0, 3: 5.0}


def _sizes(rng: np.random.Generator, cls: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Vehicle length and width in metres, by class (NGSIM-like: autos ~15 ft x 6 ft, trucks 30-60 ft long)."""
    n = len(cls)
    length = np.clip(rng.normal(15.0, 1.5, n), 12.0, 20.0)  # ft
    width = np.clip(rng.normal(6.0, 0.4, n), 5.0, 7.0)  # ft
    moto, truck = cls == 1, cls == 3
    length[moto], width[moto] = rng.uniform(6.0, 8.0, moto.sum()), rng.uniform(2.5, 3.5, moto.sum())
    length[truck], width[truck] = rng.uniform(30.0, 60.0, truck.sum()), 8.5
    return length * FT, width * FT


def _idm(v: np.ndarray, v0: np.ndarray, t_gap: np.ndarray, a: np.ndarray, b: np.ndarray, s0: np.ndarray,
         gap: np.ndarray, dv: np.ndarray) -> np.ndarray:  # fmt: skip
    """IDM acceleration (m/s^2) for speed v, desired speed v0, bumper gap ``gap`` (m) and approach rate dv."""
    s_star = s0 + np.maximum(0.0, v * t_gap + v * dv / (2.0 * np.sqrt(a * b)))
    s = np.maximum(gap, 0.1)
    return a * (1.0 - (v / v0) ** 4 - (s_star / s) ** 2)


@dataclass
class _Fleet:
    """Per-vehicle constants of every vehicle that may enter (index = arrival order)."""

    arrival: np.ndarray  # s
    entry_lane: np.ndarray  # internal lane: 0..n-1 main, n ramp/auxiliary
    cls: np.ndarray  # NGSIM v_Class
    length: np.ndarray  # m
    width: np.ndarray  # m
    v0: np.ndarray  # m/s
    t_gap: np.ndarray
    a: np.ndarray
    b: np.ndarray
    s0: np.ndarray
    lc_frames: np.ndarray  # frames a lane change takes
    phase: np.ndarray  # frame offset of the lane-change decision clock
    wander_period: np.ndarray  # s
    wander_phase: np.ndarray  # rad


def _make_fleet(rng: np.random.Generator, n: int, duration_s: float, cfg: HighwayConfig) -> _Fleet:
    # Arrivals: a Poisson process over the first 85 % of the run, so most vehicles still cross the section.
    rate = n / max(0.85 * duration_s, 1e-9)
    arrival = np.cumsum(rng.exponential(1.0 / rate, n))
    ramp = rng.random(n) < cfg.ramp_share
    entry_lane = np.where(ramp, cfg.n_lanes, rng.integers(0, cfg.n_lanes, n))
    u = rng.random(n)
    cls = np.where(u < cfg.p_motorcycle, 1, np.where(u < cfg.p_motorcycle + cfg.p_truck, 3, 2))
    length, width = _sizes(rng, cls)
    v0_mean = np.array([_V0[c][0] for c in cls])
    v0_sd = np.array([_V0[c][1] for c in cls])
    # Faster desired speeds on the left lanes, as on a real freeway.
    v0 = np.maximum(
        v0_mean
        + v0_sd * rng.standard_normal(n)
        + 0.8 * (cfg.n_lanes - 1 - np.minimum(entry_lane, cfg.n_lanes - 1)) / 2,
        15.0,
    )
    lut = lambda d: np.array([d[c] for c in cls], dtype=np.float64)  # noqa: E731
    return _Fleet(
        arrival=arrival,
        entry_lane=entry_lane.astype(np.int64),
        cls=cls.astype(np.int64),
        length=length,
        width=width,
        v0=v0,
        t_gap=lut(_T_GAP) * rng.uniform(0.85, 1.15, n),
        a=lut(_A_MAX),
        b=lut(_B_COMF),
        s0=lut(_S0),
        lc_frames=np.round(lut(_LC_DUR) / FRAME_DT).astype(np.int64),
        phase=rng.integers(0, max(1, round(cfg.lc_every / FRAME_DT)), n),
        wander_period=rng.uniform(8.0, 20.0, n),
        wander_phase=rng.uniform(0.0, 2 * np.pi, n),
    )


def _centre(lane: np.ndarray, y: np.ndarray, cfg: HighwayConfig) -> np.ndarray:
    """Lateral lane centre (m from the left edge) of internal lanes; the ramp tapers into the auxiliary lane."""
    w = cfg.lane_width
    c = (lane + 0.5) * w
    on_ramp = lane == cfg.n_lanes
    # Before the taper the ramp runs one lane width further right; over the taper it slides onto the aux lane.
    frac = np.clip((cfg.ramp_junction - y) / cfg.ramp_taper, 0.0, 1.0)
    return np.where(on_ramp, c + w * frac, c)


def simulate(n_vehicles: int, duration_s: float, seed: int, cfg: HighwayConfig | None = None) -> dict[str, np.ndarray]:
    """Run the highway simulation and return its rows in NGSIM units (feet, ft/s, ms), sorted by vehicle, frame.

    Args:
        n_vehicles: vehicles that arrive (a Poisson process over 85 % of the run); fewer enter if queues form.
        duration_s: simulated seconds (10 frames per second).
        seed: random seed; the output is a deterministic function of all arguments.
        cfg: road and traffic parameters.

    Returns:
        One [R] array per raw column name (``RAW_COLUMNS``).
    """
    cfg = cfg or HighwayConfig()
    rng = np.random.default_rng(seed)
    fleet = _make_fleet(rng, n_vehicles, duration_s, cfg)
    n_frames = int(round(duration_s / FRAME_DT))
    lc_every = max(1, round(cfg.lc_every / FRAME_DT))
    st = _initial_traffic(fleet, n_vehicles, cfg.n_lanes)
    out: list[tuple[np.ndarray, ...]] = []
    for f in range(n_frames):
        now = f * FRAME_DT
        _insert_arrivals(st, fleet, cfg, now)
        idx = np.flatnonzero(st.on)
        if len(idx) == 0:
            continue
        order = _car_following(st, fleet, cfg, idx)
        _lane_changes(st, fleet, cfg, idx, order, f, lc_every)
        _kinematics(st, fleet, cfg, idx, f, now)
        _leave_and_record(st, cfg, idx, f, out)
    return _to_columns(out, st.vid, fleet, cfg)


@dataclass
class _Traffic:
    """State of every vehicle (index = arrival order) while the simulation runs; ``on`` marks those on the road."""

    y: np.ndarray  # m, front bumper along the road
    v: np.ndarray  # m/s
    acc: np.ndarray  # m/s^2
    lane: np.ndarray  # internal lane of car following (the target lane from the start of a lane change)
    x: np.ndarray  # m, lateral centre from the left edge
    lc_start: np.ndarray  # frame a running lane change started, -1 if none
    lc_from: np.ndarray  # m, lateral position where it started
    lc_to: np.ndarray  # m, lateral centre of its target lane
    last_lc_end: np.ndarray  # frame the last lane change ended
    vid: np.ndarray  # NGSIM id, by order of entry (0 before entry)
    on: np.ndarray  # bool, on the road
    done: np.ndarray  # bool, left at the downstream edge
    next_id: int  # NGSIM id of the next vehicle to enter
    queue_head: np.ndarray  # per entry lane: position in its arrival list
    arrivals_by_lane: list[np.ndarray]  # per entry lane: its vehicles in arrival order


def _initial_traffic(fleet: _Fleet, n_vehicles: int, n_lanes: int) -> _Traffic:
    """An empty road with every vehicle queued at its entry lane."""
    return _Traffic(
        y=np.zeros(n_vehicles),
        v=np.zeros(n_vehicles),
        acc=np.zeros(n_vehicles),
        lane=fleet.entry_lane.copy(),
        x=np.zeros(n_vehicles),
        lc_start=np.full(n_vehicles, -1, dtype=np.int64),
        lc_from=np.zeros(n_vehicles),
        lc_to=np.zeros(n_vehicles),
        last_lc_end=np.full(n_vehicles, -(10**9), dtype=np.int64),
        vid=np.zeros(n_vehicles, dtype=np.int64),
        on=np.zeros(n_vehicles, dtype=bool),
        done=np.zeros(n_vehicles, dtype=bool),
        next_id=1,
        queue_head=np.zeros(n_lanes + 1, dtype=np.int64),
        arrivals_by_lane=[np.flatnonzero(fleet.entry_lane == k) for k in range(n_lanes + 1)],
    )


def _insert_arrivals(st: _Traffic, fleet: _Fleet, cfg: HighwayConfig, now: float) -> None:
    """Insert the next arrival at the upstream edge of each lane (and of the ramp), if the first gap allows it."""
    y, v, lane = st.y, st.v, st.lane
    idx = np.flatnonzero(st.on)
    for k in range(cfg.n_lanes + 1):
        q = st.arrivals_by_lane[k]
        h = st.queue_head[k]
        if h >= len(q) or fleet.arrival[q[h]] > now:
            continue
        i = q[h]
        in_lane = idx[lane[idx] == k]
        v_ins = fleet.v0[i]
        if len(in_lane):
            j = in_lane[np.argmin(y[in_lane])]
            gap = y[j] - fleet.length[j]
            v_ins = min(v_ins, v[j] + 1.0)
            if gap < fleet.s0[i] + 0.6 * v_ins * fleet.t_gap[i]:
                continue  # wait; the vehicle queues upstream of the section
        st.queue_head[k] = h + 1
        st.on[i] = True
        st.vid[i] = st.next_id
        st.next_id += 1
        y[i], v[i], lane[i] = 0.0, v_ins, k
        st.x[i] = _centre(np.array([k]), np.array([0.0]), cfg)[0]


def _car_following(st: _Traffic, fleet: _Fleet, cfg: HighwayConfig, idx: np.ndarray) -> np.ndarray:
    """IDM acceleration behind the leader in the car-following lane (or the auxiliary lane's end).

    Returns:
        [n] the vehicles on the road sorted by (lane, y).
    """
    n_vehicles, n_lanes = len(st.y), cfg.n_lanes
    y, v, lane = st.y, st.v, st.lane
    order = idx[np.lexsort((y[idx], lane[idx]))]
    same = lane[order[1:]] == lane[order[:-1]]
    leader = np.full(n_vehicles, -1, dtype=np.int64)
    leader[order[:-1][same]] = order[1:][same]
    gap = np.full(n_vehicles, np.inf)
    dv = np.zeros(n_vehicles)
    has = leader[idx] >= 0
    li = leader[idx][has]
    gap[idx[has]] = y[li] - fleet.length[li] - y[idx[has]]
    dv[idx[has]] = v[idx[has]] - v[li]
    # The auxiliary lane ends: a stopped obstacle at its end for vehicles that have not merged.
    aux = idx[(lane[idx] == n_lanes) & (y[idx] < cfg.aux_end)]
    end_gap = cfg.aux_end - y[aux]
    closer = end_gap < gap[aux]
    gap[aux[closer]] = end_gap[closer]
    dv[aux[closer]] = v[aux[closer]]
    acc_all = _idm(v, fleet.v0, fleet.t_gap, fleet.a, fleet.b, fleet.s0, gap, dv)
    st.acc[idx] = np.clip(acc_all[idx], -9.0, fleet.a[idx])
    return order


def _lane_changes(
    st: _Traffic, fleet: _Fleet, cfg: HighwayConfig, idx: np.ndarray, order: np.ndarray, f: int, lc_every: int
) -> None:
    """Lane changes (MOBIL-like), evaluated once per ``lc_every`` frames for each vehicle not already changing."""
    n_lanes = cfg.n_lanes
    y, lane, acc = st.y, st.lane, st.acc
    cand = idx[(st.lc_start[idx] < 0) & ((f + fleet.phase[idx]) % lc_every == 0) & (f - st.last_lc_end[idx] > 20)]
    if not len(cand):
        return
    by_lane = {}
    for k in range(n_lanes + 1):
        members = order[lane[order] == k]
        by_lane[k] = (members, y[members])
    for i in cand.tolist():
        li_ = int(lane[i])
        mandatory = li_ == n_lanes
        if mandatory:
            if y[i] < cfg.ramp_junction + cfg.merge_start:
                continue
            targets = [n_lanes - 1]
        else:
            targets = [t for t in (li_ - 1, li_ + 1) if 0 <= t < n_lanes]
        best = _best_lane(st, fleet, cfg, by_lane, i, targets, mandatory)
        if best < 0:
            continue
        st.lc_start[i] = f
        st.lc_from[i] = st.x[i]
        st.lc_to[i] = (best + 0.5) * cfg.lane_width
        lane[i] = best
        acc[i] = min(acc[i], 0.0) if mandatory else acc[i]
        for k in {li_, best}:  # keep the per-lane lists current for the next candidate
            members = order[lane[order] == k]
            members = members[np.argsort(y[members], kind="stable")]
            by_lane[k] = (members, y[members])


def _best_lane(
    st: _Traffic,
    fleet: _Fleet,
    cfg: HighwayConfig,
    by_lane: dict[int, tuple[np.ndarray, np.ndarray]],
    i: int,
    targets: list[int],
    mandatory: bool,
) -> int:
    """Vehicle ``i``'s safe target lane of largest MOBIL gain above the threshold (any gain if mandatory), or -1."""
    y, v, acc = st.y, st.v, st.acc
    best, best_gain = -1, -np.inf
    for tl in targets:
        members, ys = by_lane[tl]
        p = int(np.searchsorted(ys, y[i]))
        lead = int(members[p]) if p < len(members) else -1
        fol = int(members[p - 1]) if p > 0 else -1
        gap_lead = (y[lead] - fleet.length[lead] - y[i]) if lead >= 0 else np.inf
        gap_fol = (y[i] - fleet.length[i] - y[fol]) if fol >= 0 else np.inf
        if gap_lead < 1.0 or gap_fol < 1.0:
            continue
        dv_lead = v[i] - (v[lead] if lead >= 0 else v[i])
        a_self = _idm(v[i : i + 1], fleet.v0[i], fleet.t_gap[i], fleet.a[i], fleet.b[i], fleet.s0[i],
                      np.array([gap_lead]), np.array([dv_lead]))[0]  # fmt: skip
        gain_fol = 0.0
        if fol >= 0:
            a_fol_new = _idm(v[fol : fol + 1], fleet.v0[fol], fleet.t_gap[fol], fleet.a[fol],
                             fleet.b[fol], fleet.s0[fol], np.array([gap_fol]),
                             np.array([v[fol] - v[i]]))[0]  # fmt: skip
            limit = 1.5 * cfg.b_safe if mandatory else cfg.b_safe
            if a_fol_new < -limit:
                continue
            gain_fol = a_fol_new - acc[fol]
        gain = a_self - acc[i] + cfg.politeness * gain_fol
        if (mandatory or gain > cfg.lc_threshold) and gain > best_gain:
            best, best_gain = tl, gain
    return best


def _kinematics(st: _Traffic, fleet: _Fleet, cfg: HighwayConfig, idx: np.ndarray, f: int, now: float) -> None:
    """Ballistic update that never reverses; lateral motion along a running lane change, else a slow sway."""
    y, v, x, lc_start = st.y, st.v, st.x, st.lc_start
    vi = v[idx]
    ai = st.acc[idx]
    v_new = vi + ai * FRAME_DT
    stop = v_new < 0
    dy = np.where(stop, np.where(ai < 0, -(vi**2) / (2 * np.where(ai < 0, ai, -1.0)), 0.0), (vi + v_new) / 2 * FRAME_DT)
    y[idx] += dy
    v[idx] = np.maximum(v_new, 0.0)
    changing = idx[lc_start[idx] >= 0]
    phase = (f + 1 - lc_start[changing]) / fleet.lc_frames[changing]
    lc_from, lc_to = st.lc_from, st.lc_to
    x[changing] = (
        lc_from[changing] + (lc_to[changing] - lc_from[changing]) * (1 - np.cos(np.pi * np.minimum(phase, 1.0))) / 2
    )
    finished = changing[phase >= 1.0]
    lc_start[finished] = -1
    st.last_lc_end[finished] = f
    steady = idx[lc_start[idx] < 0]
    sway = cfg.wander * np.sin(2 * np.pi * (now / fleet.wander_period[steady]) + fleet.wander_phase[steady])
    x[steady] = _centre(st.lane[steady], y[steady], cfg) + sway


def _leave_and_record(
    st: _Traffic, cfg: HighwayConfig, idx: np.ndarray, f: int, out: list[tuple[np.ndarray, ...]]
) -> None:
    """Vehicles past the downstream edge leave; the rest are recorded as (frame, vehicle, x, y, v, acc) rows."""
    y = st.y
    gone = idx[y[idx] > cfg.length]
    st.on[gone] = False
    st.done[gone] = True
    idx = idx[y[idx] <= cfg.length]
    if len(idx):
        out.append((np.full(len(idx), f + cfg.first_frame, dtype=np.int64), idx.copy(), st.x[idx].copy(),
                    y[idx].copy(), st.v[idx].copy(), st.acc[idx].copy()))  # fmt: skip


def _lane_id(x: np.ndarray, y: np.ndarray, cfg: HighwayConfig) -> np.ndarray:
    """NGSIM Lane_ID from the lateral position: 1..n main, n+1 auxiliary, n+2 on-ramp (before the junction)."""
    band = np.clip(np.floor(x / cfg.lane_width).astype(np.int64) + 1, 1, cfg.n_lanes + 2)
    return np.where((band == cfg.n_lanes + 2) & (y >= cfg.ramp_junction), cfg.n_lanes + 1, band)


def _to_columns(
    out: list[tuple[np.ndarray, ...]], vid: np.ndarray, fleet: _Fleet, cfg: HighwayConfig
) -> dict[str, np.ndarray]:
    if not out:
        return {c: np.zeros(0) for c in RAW_COLUMNS}
    frame, idx, x, y, v, a = (np.concatenate(c) for c in zip(*out, strict=True))
    veh = vid[idx]
    lane_id = _lane_id(x, y, cfg)

    # Preceding / Following / headways from the written Lane_ID, frame by frame.
    o = np.lexsort((y, lane_id, frame))
    same = (frame[o][1:] == frame[o][:-1]) & (lane_id[o][1:] == lane_id[o][:-1])
    prec = np.zeros(len(o), dtype=np.int64)
    foll = np.zeros(len(o), dtype=np.int64)
    space = np.zeros(len(o))
    prec[o[:-1][same]] = veh[o[1:][same]]
    foll[o[1:][same]] = veh[o[:-1][same]]
    space[o[:-1][same]] = y[o[1:][same]] - y[o[:-1][same]]
    with np.errstate(divide="ignore", invalid="ignore"):
        time_hw = np.where(prec == 0, 0.0, np.where(v > 0, space / np.where(v > 0, v, 1.0), NO_TIME_HEADWAY))

    # NGSIM order: by vehicle, then frame.
    o = np.lexsort((frame, veh))
    total = np.bincount(veh)[veh]
    theta = math.radians(-28.0)  # azimuth of the section; only used for the Global_* columns
    gx = 6451000.0 + (x * math.cos(theta) - y * math.sin(theta)) / FT
    gy = 1873000.0 + (x * math.sin(theta) + y * math.cos(theta)) / FT
    cols = {
        "Vehicle_ID": veh,
        "Frame_ID": frame,
        "Total_Frames": total,
        "Global_Time": EPOCH_MS + (frame - cfg.first_frame) * 100,
        "Local_X": x / FT,
        "Local_Y": y / FT,
        "Global_X": gx,
        "Global_Y": gy,
        "v_Length": fleet.length[idx] / FT,
        "v_Width": fleet.width[idx] / FT,
        "v_Class": fleet.cls[idx],
        "v_Vel": v / FT,
        "v_Acc": a / FT,
        "Lane_ID": lane_id,
        "Preceding": prec,
        "Following": foll,
        "Space_Headway": space / FT,
        "Time_Headway": time_hw,
    }
    return {k: c[o] for k, c in cols.items()}


def write_raw(columns: dict[str, np.ndarray], path: Path, *, padded: bool = False) -> Path:
    """Write raw NGSIM columns as a whitespace-separated text file (no header), floats to 3 decimals.

    Args:
        columns: one [R] array per name in ``RAW_COLUMNS`` (NGSIM units: ft, ft/s, ft/s^2, ms, s).
        path: output file.
        padded: separate columns by runs of 3 spaces and indent each line by 2, as NGSIM's own space-padded text
            files do (the reader then normalises whitespace); default single spaces.

    Returns:
        ``path``.
    """
    arrays = []
    for name in RAW_COLUMNS:
        c = np.asarray(columns[name])
        arrays.append(pa.array(c.astype(np.int64) if c.dtype.kind in "iub" else np.round(c.astype(np.float64), 3)))
    table = pa.Table.from_arrays(arrays, names=list(RAW_COLUMNS))
    options = pacsv.WriteOptions(include_header=False, delimiter=" ", quoting_style="none")
    with atomic_open(path, "wb") as fh:
        if not padded:
            pacsv.write_csv(table, fh, options)
            return path
        buf = pa.BufferOutputStream()
        pacsv.write_csv(table, buf, options)
        text = buf.getvalue().to_pybytes()
        fh.write(b"  " + text.replace(b" ", b"   ").replace(b"\n", b"\n  ").rstrip(b" "))
    return path


def write_ngsim(
    out_dir: Path,
    *,
    name: str = "us101-0750-0805",
    n_vehicles: int = 400,
    duration_s: float = 150.0,
    seed: int = 0,
    config: HighwayConfig | None = None,
    padded: bool = False,
) -> Path:
    """Simulate a highway and write it as one raw NGSIM trajectory file ``out_dir / f"{name}.txt"``.

    The defaults (400 vehicles arriving over about 2 minutes, 150 s simulated) give about 100k rows in a
    couple of seconds. For a benchmark-sized file use e.g. ``n_vehicles=3200, duration_s=1200`` (>= 1M rows):
    the row count grows linearly with both.

    Args:
        out_dir: directory to write into (created).
        name: file stem; the reader takes the dataset id from it (``us101-*`` names also get lane clamping).
        n_vehicles: vehicles that arrive (fewer enter when the entrance queues).
        duration_s: simulated time in seconds.
        seed: random seed; same arguments, same bytes.
        config: road and traffic parameters.
        padded: space-padded columns like NGSIM's own files (see :func:`write_raw`).

    Returns:
        The path of the written file.
    """
    cols = simulate(n_vehicles, duration_s, seed, config)
    return write_raw(cols, Path(out_dir) / f"{name}.txt", padded=padded)


#: Values written for the columns the derived I-80 extract dropped (see :func:`convert_derived_i80`).
DERIVED_I80_EPOCH_MS: Final[int] = 1113433200000  # 2005-04-13 16:00 PDT, an offset only; the extract has no time


def convert_derived_i80(df_parquet: Path, out: Path) -> Path:
    """Convert the derived I-80 car-following extract (metres) back to a raw-layout NGSIM file (feet).

    This is a smoke-test input only: the extract (``../shared/data/ngsim/derived_i80_0400-0415_carfollowing``,
    see its SOURCE.md) is EMD-smoothed, keeps lanes 1-3 only, vehicles that never change lane and followers with
    a leader, so it **cannot reproduce the conv-social-pooling split or the paper's RMSE numbers**.

    Column by column: positions, sizes, speeds, accelerations and space headways are divided by 0.3048 (the
    extract rounded its metres, so the feet are not NGSIM's original digits); ``Vehicle_ID``, ``Frame_ID``,
    ``v_Class``, ``Lane_ID``, ``Preceding`` and ``Time_Headway`` are copied. The extract dropped these, which are
    filled as follows: ``Total_Frames`` = rows of the vehicle in the extract; ``Global_Time`` =
    ``DERIVED_I80_EPOCH_MS + 100 * Frame_ID``; ``Global_X`` = ``Global_Y`` = 0 (unknown; the reader ignores them);
    ``Following`` = the vehicle of the extract whose ``Preceding`` is this one in the same frame, else 0.

    Args:
        df_parquet: the extract's ``df.parquet``.
        out: output text file; name it e.g. ``i80-0400-0415.txt`` (not one of the six protocol stems, so the
            reader gives it dataset id 7 and does not clamp lanes).

    Returns:
        ``out``.
    """
    t = pq.read_table(df_parquet)

    def col(name: str, dtype: type) -> np.ndarray:
        c = t.column(name)
        if pa.types.is_dictionary(c.type):
            c = c.cast(pa.string())
        return c.to_numpy().astype(dtype)

    veh = col("vehicle_id", np.int64)
    frame = col("frame_id", np.int64)
    prec = col("preceding", np.int64)
    o = np.lexsort((frame, veh))
    veh, frame, prec = veh[o], frame[o], prec[o]

    # Following: invert Preceding within each frame (the extract keeps one follower per leader at most).
    follow = np.zeros(len(veh), dtype=np.int64)
    key = veh * 100000 + frame
    ko = np.argsort(key)
    has = prec > 0
    lead_key = prec[has] * 100000 + frame[has]
    pos = np.searchsorted(key[ko], lead_key)
    found = (pos < len(key)) & (key[ko][np.minimum(pos, len(key) - 1)] == lead_key)
    follow[ko[pos[found]]] = veh[has][found]

    def m(name: str) -> np.ndarray:
        return col(name, np.float64)[o] / FT

    cols = {
        "Vehicle_ID": veh,
        "Frame_ID": frame,
        "Total_Frames": np.bincount(veh)[veh],
        "Global_Time": DERIVED_I80_EPOCH_MS + 100 * frame,
        "Local_X": m("local_x"),
        "Local_Y": m("local_y"),
        "Global_X": np.zeros(len(veh)),
        "Global_Y": np.zeros(len(veh)),
        "v_Length": m("v_length"),
        "v_Width": m("v_width"),
        "v_Class": col("v_class", np.int64)[o],
        "v_Vel": m("v_vel"),
        "v_Acc": m("v_acc"),
        "Lane_ID": col("lane_id", np.int64)[o],
        "Preceding": prec,
        "Following": follow,
        "Space_Headway": m("space_headway"),
        "Time_Headway": col("time_headway", np.float64)[o],
    }
    return write_raw(cols, Path(out))
