"""Tests of the synthetic ApolloScape generator (``ust_bench.datasets.traffic``).

Besides the format, these measure the property the demo relies on: the scene holds interactions that context
explains and a target's own history does not. The measurements read the written files only (what a model sees),
except the physical sanity checks, which use the simulator's noise-free tracks.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from ust_bench.datasets.apolloscape import reader as apolloscape
from ust_bench.datasets.apolloscape.leaderboard import score_apolloscape, write_apolloscape_result
from ust_bench.datasets.apolloscape.synthetic import write_apolloscape, write_apolloscape_test
from ust_bench.datasets.traffic import (
    KIND_FOLLOWER,
    SIM_DT,
    random_scene_config,
    simulate,
)

DT = 0.5  # s between ApolloScape frames
TH, TF = 6, 6


def _load(path: Path) -> np.ndarray:
    rows = np.loadtxt(path, ndmin=2)  # [R, 10]
    return rows


@pytest.fixture(scope="module")
def train_files(tmp_path_factory: pytest.TempPathFactory) -> list[Path]:
    return write_apolloscape(tmp_path_factory.mktemp("syn_train"))


@pytest.fixture(scope="module")
def heldout_files(tmp_path_factory: pytest.TempPathFactory) -> list[Path]:
    return write_apolloscape(tmp_path_factory.mktemp("syn_heldout"), n_files=8, seed=7)


@pytest.fixture(scope="module")
def test_set(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path, Path]:
    return write_apolloscape_test(tmp_path_factory.mktemp("syn_test"))


# ----------------------------------------------------------------------------------------------- format
def test_deterministic_and_seeded(tmp_path: Path) -> None:
    a = write_apolloscape(tmp_path / "a", n_files=2, frames_per_file=40, seed=5)
    b = write_apolloscape(tmp_path / "b", n_files=2, frames_per_file=40, seed=5)
    c = write_apolloscape(tmp_path / "c", n_files=2, frames_per_file=40, seed=6)
    assert [p.name for p in a] == [p.name for p in b]
    assert all(pa.read_bytes() == pb.read_bytes() for pa, pb in zip(a, b, strict=True))
    assert all(pa.read_bytes() != pc.read_bytes() for pa, pc in zip(a, c, strict=True))
    t1 = write_apolloscape_test(tmp_path / "t1", n_sequences=12, seed=3)
    t2 = write_apolloscape_test(tmp_path / "t2", n_sequences=12, seed=3)
    assert all(p.read_bytes() == q.read_bytes() for p, q in zip(t1, t2, strict=True))


def test_bad_arguments_are_rejected(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="dropout"):
        write_apolloscape(tmp_path, dropout=1.0)
    with pytest.raises(ValueError, match="frames_per_file"):
        write_apolloscape(tmp_path, frames_per_file=5)
    with pytest.raises(ValueError, match="seed"):
        write_apolloscape_test(tmp_path, seed=-1)
    with pytest.raises(ValueError, match="n_sequences"):
        write_apolloscape_test(tmp_path, n_sequences=0)
    assert not any(tmp_path.iterdir())


def test_train_format(train_files: list[Path]) -> None:
    assert len(train_files) == 12
    types_seen: set[int] = set()
    n_gap_files = 0
    for path in train_files:
        assert path.name.startswith("result_") and path.name.endswith("_frame.txt")
        lines = path.read_text().splitlines()
        fields = [ln.split(" ") for ln in lines]
        assert {len(f) for f in fields} == {10}
        rows = np.array(fields, dtype=np.float64)  # every field numeric
        assert np.isfinite(rows).all()
        frame, obj, typ = rows[:, 0], rows[:, 1], rows[:, 2]
        assert np.array_equal(frame, np.round(frame)) and np.array_equal(obj, np.round(obj))
        assert set(np.unique(typ).tolist()) <= {1, 2, 3, 4, 5}
        types_seen |= set(np.unique(typ).astype(int).tolist())
        key = frame * 1e6 + obj
        assert len(np.unique(key)) == len(key), f"duplicate (frame, object) in {path}"
        assert np.all(np.diff(key) > 0), f"lines of {path} are not sorted by frame then object"
        assert (rows[:, 6:9] > 0).all() and (np.abs(rows[:, 9]) <= np.pi + 1e-3).all()
        n_gap_files += int(np.diff(np.unique(frame)).max() > 1)
        # The project's strict reader accepts the file.
        assert len(apolloscape.parse_file(path)) == len(rows)
    assert types_seen == {1, 2, 3, 4, 5}
    assert n_gap_files >= 1, "some file should have a frame-id jump"


def test_dropout_makes_missing_observations(tmp_path: Path) -> None:
    def holes(dropout: float) -> int:
        """Missing (object, frame) cells inside a track's life, counting only frames the file has."""
        (path,) = write_apolloscape(tmp_path / f"d{dropout}", n_files=1, frames_per_file=60, seed=2, dropout=dropout)
        rows = _load(path)
        frames = np.unique(rows[:, 0])
        n = 0
        for oid in np.unique(rows[:, 1]):
            f = rows[rows[:, 1] == oid, 0]
            n += int(((frames >= f.min()) & (frames <= f.max())).sum()) - len(f)
        return n

    assert holes(0.0) == 0  # agents enter and leave the view once, so every hole is a dropout
    assert holes(0.1) > 20


def test_sizes_of_default_set(train_files: list[Path]) -> None:
    per_frame, samples = [], 0
    for path in train_files:
        rows = _load(path)
        frame, obj, typ = rows[:, 0].astype(int), rows[:, 1].astype(int), rows[:, 2].astype(int)
        per_frame.append(np.unique(frame, return_counts=True)[1])
        present = set(zip(frame.tolist(), obj.tolist(), strict=True))
        for f, o, t in zip(frame.tolist(), obj.tolist(), typ.tolist(), strict=True):
            samples += t <= 4 and all((f + k, o) in present for k in range(1, TF + 1))
    counts = np.concatenate(per_frame)
    assert 15 <= counts.mean() <= 60
    assert 5_000 <= samples <= 25_000


# ----------------------------------------------------------------------------------------------- test set
def test_test_files_are_consistent(test_set: tuple[Path, Path, Path]) -> None:
    test_path, gt_path, cons_path = test_set
    rows = _load(test_path)
    gt = _load(gt_path)
    assert rows.shape[1] == 10 and gt.shape[1] == 5
    considered = [np.array(ln.split(), dtype=np.int64) for ln in cons_path.read_text().splitlines()]
    assert len(considered) == 40
    seqs = apolloscape.test_sequences(apolloscape.parse_file(test_path))
    assert len(seqs) == 40
    gt_frames = np.unique(gt[:, 0])
    assert len(gt_frames) == 6 * 40
    all_ids: list[np.ndarray] = []
    for i, (seq, ids) in enumerate(zip(seqs, considered, strict=True)):
        frames = np.unique(seq[:, 0])
        assert np.array_equal(frames, frames[0] + np.arange(TH)), f"sequence {i} is not 6 consecutive frames"
        last = seq[seq[:, 0] == frames[-1]]
        expect = np.sort(last[np.isin(last[:, 2], (1, 2, 3, 4)), 1].astype(np.int64))
        assert np.array_equal(np.sort(ids), expect)
        fut = gt[(gt[:, 0] > frames[-1]) & (gt[:, 0] <= frames[-1] + TF)]
        assert np.array_equal(np.unique(fut[:, 0]), frames[-1] + 1 + np.arange(TF))
        assert set(fut[:, 1].astype(np.int64).tolist()) <= set(ids.tolist())
        assert len(fut) >= 0.9 * TF * len(ids)  # nearly every considered object has its whole future
        all_ids.append(np.unique(seq[:, 1]))
    ids_cat = np.concatenate(all_ids)
    assert len(np.unique(ids_cat)) == len(ids_cat), "object ids must not repeat across sequences"
    assert len(apolloscape.read_test_file(test_path)) == 40


def test_test_set_scores_end_to_end(test_set: tuple[Path, Path, Path], tmp_path: Path) -> None:
    test_path, gt_path, cons_path = test_set
    rows = _load(test_path)
    seqs = apolloscape.test_sequences(rows[:, :5])
    considered = [np.array(ln.split(), dtype=np.int64) for ln in cons_path.read_text().splitlines()]
    out = []
    for seq, ids in zip(seqs, considered, strict=True):
        frames = np.unique(seq[:, 0])
        for oid in ids.tolist():
            tr = seq[seq[:, 1] == oid]
            p1 = tr[-1, 3:5]
            p0 = tr[-2, 3:5] if len(tr) > 1 else p1
            step = (p1 - p0) / max(tr[-1, 0] - tr[-2, 0], 1) if len(tr) > 1 else np.zeros(2)
            for k in range(1, TF + 1):
                out.append((frames[-1] + k, oid, tr[-1, 2], *(p1 + k * step)))
    out.sort(key=lambda r: (r[0], r[1]))
    result = tmp_path / "cv_result.txt"
    write_apolloscape_result(result, out)
    cv = score_apolloscape(result, gt_path, cons_path)
    perfect = score_apolloscape(gt_path, gt_path, cons_path)
    assert perfect["wsade"] == 0.0 and perfect["wsfde"] == 0.0
    assert 0.2 < cv["wsade"] < 10.0 and cv["wsfde"] > cv["wsade"]
    assert all(np.isfinite(v) for v in cv["ade"].values())


# ----------------------------------------------------------------------------------------------- physics
def _scene(seed: int):  # noqa: ANN202 - test helper
    rng = np.random.default_rng(seed)
    return simulate(random_scene_config(rng), duration=60.0, rng=rng)


def test_no_collisions_and_pedestrians_cross() -> None:
    crossed = 0
    for seed in range(3):
        tr = _scene(seed)
        fol = np.flatnonzero(tr.kind == KIND_FOLLOWER)
        peds = np.flatnonzero(tr.agent_type == 3)
        # Lane followers never overlap the vehicle ahead in their lane.
        for lane in np.unique(tr.lane[fol]):
            mem = fol[tr.lane[fol] == lane]
            u = tr.station[mem] * tr.road.lanes[lane].direction  # [n, T] along the driving direction
            for t in range(0, tr.num_steps, 5):
                here = mem[tr.present[mem, t]]
                if len(here) < 2:
                    continue
                order = np.argsort(u[np.isin(mem, here), t])
                uu = u[np.isin(mem, here), t][order]
                half = tr.size[here[order], 0] / 2
                assert (uu[1:] - half[1:] - uu[:-1] - half[:-1]).min() > 0.0
        # No vehicle box ever contains a pedestrian (both yield to each other on the crossing).
        veh = fol[tr.agent_type[fol] <= 2]
        for t in range(0, tr.num_steps, 2):
            v = veh[tr.present[veh, t]]
            p = peds[tr.present[peds, t]]
            rel_x = tr.x[p, t][None] - tr.x[v, t][:, None]  # [V, P]
            rel_y = tr.y[p, t][None] - tr.y[v, t][:, None]
            c, s = np.cos(tr.heading[v, t])[:, None], np.sin(tr.heading[v, t])[:, None]
            lon, lat = c * rel_x + s * rel_y, -s * rel_x + c * rel_y
            inside = (np.abs(lon) < tr.size[v, 0][:, None] / 2) & (np.abs(lat) < tr.size[v, 1][:, None] / 2)
            assert not inside.any(), f"collision at step {t} of scene {seed}"
        # Pedestrians cross the street from one kerb to the other, after waiting at the kerb for some.
        d = tr.offset[peds]
        crossed += int(((np.nanmax(d, axis=1) > 8.5) & (np.nanmin(d, axis=1) < -8.5)).sum())
        assert tr.dt == SIM_DT
    assert crossed >= 5


# ----------------------------------------------------------------------------------------------- interactions
def _vehicle_samples(paths: list[Path]) -> np.ndarray:
    """One row per vehicle (types 1-2) window with full 6+6 frames, features read from the file only.

    Columns: 0-4 own speeds along the heading over the 5 history intervals (m/s); 5 gap to the nearest object
    ahead in the own lane corridor (m, 60 if none); 6 that leader's speed along the heading now, 7 one second
    earlier; 8 has-leader flag; 9 distance to the nearest pedestrian within 6 m of the path ahead; 10 its flag;
    11 future displacement along the heading after 3 s (m); 12 constant-velocity final displacement error (m).
    """
    out = []
    for path in paths:
        rows = _load(path)
        frame, obj = rows[:, 0].astype(int), rows[:, 1].astype(int)
        ids, oi = np.unique(obj, return_inverse=True)
        n, nf = len(ids), frame.max() + 1
        pres = np.zeros((n, nf), dtype=bool)  # [N, F]
        pres[oi, frame] = True
        pos = np.zeros((n, nf, 2))  # [N, F, 2]
        pos[oi, frame] = rows[:, 3:5]
        yaw = np.zeros((n, nf))
        yaw[oi, frame] = rows[:, 9]
        length = np.zeros(n)
        length[oi] = rows[:, 6]
        typ = np.zeros(n, dtype=int)
        typ[oi] = rows[:, 2]
        for a in range(TH - 1, nf - TF):
            full = pres[:, a - TH + 1 : a + TF + 1].all(axis=1)
            tgt = np.flatnonzero(full & (typ <= 2))
            oth = np.flatnonzero(pres[:, a])
            if len(tgt) == 0:
                continue
            e = np.stack([np.cos(yaw[tgt, a]), np.sin(yaw[tgt, a])], axis=1)  # [k, 2]
            hist = pos[tgt, a - TH + 1 : a + 1]  # [k, Th, 2]
            v_own = np.einsum("ktc,kc->kt", np.diff(hist, axis=1), e) / DT  # [k, Th-1]
            fut = np.einsum("kc,kc->k", pos[tgt, a + TF] - pos[tgt, a], e)  # [k]
            cv = pos[tgt, a] + TF * (pos[tgt, a] - pos[tgt, a - 1])
            cv_fde = np.linalg.norm(cv - pos[tgt, a + TF], axis=1)
            rel = pos[oth, a][None] - pos[tgt, a][:, None]  # [k, O, 2]
            lon = np.einsum("koc,kc->ko", rel, e)
            lat = rel[..., 1] * e[:, None, 0] - rel[..., 0] * e[:, None, 1]
            self_ = oth[None] == tgt[:, None]
            ahead = (lon > 0) & (lon < 60) & ~self_
            lead_m = ahead & (np.abs(lat) < 1.8)
            ped_m = ahead & (np.abs(lat) < 6.0) & (typ[oth] == 3)[None]
            for k in range(len(tgt)):
                if lead_m[k].any():
                    j = oth[lead_m[k]][np.argmin(lon[k, lead_m[k]])]
                    gap = max(lon[k, lead_m[k]].min() - (length[tgt[k]] + length[j]) / 2, 0.5)
                    vl = (pos[j, a] - pos[j, a - 1]) @ e[k] / DT if pres[j, a - 1] else 0.0
                    ok_prev = pres[j, a - 2] and pres[j, a - 3]
                    vlp = (pos[j, a - 2] - pos[j, a - 3]) @ e[k] / DT if ok_prev else vl
                    lead = (gap, vl, vlp, 1.0)
                else:
                    lead = (60.0, v_own[k, -1], v_own[k, -1], 0.0)
                ped = (max(lon[k, ped_m[k]].min(), 0.5), 1.0) if ped_m[k].any() else (60.0, 0.0)
                out.append([*v_own[k], *lead, *ped, fut[k], cv_fde[k]])
    return np.array(out)


def _features(s: np.ndarray, context: bool) -> np.ndarray:
    """Design matrix: own speeds, plus (context) IDM-inspired functions of the leader gap and speeds."""
    v = s[:, :5]
    cols = [np.ones(len(s)), *v.T]
    if context:
        gap, vl, vlp, has, gp, hp = s[:, 5], s[:, 6], s[:, 7], s[:, 8], s[:, 9], s[:, 10]
        dv = v[:, -1] - vl
        s_star = np.maximum(2.0 + 1.2 * v[:, -1] + v[:, -1] * dv / (2 * np.sqrt(3.0)), 0.0)
        idm = np.clip(1.5 * (1 - (v[:, -1] / 13.0) ** 4) - 1.5 * has * (s_star / gap) ** 2, -9.0, 2.0)
        cols += [has, has * gap, has / gap, has * dv / gap, has * vl, has * dv, has * (vl - vlp), idm]
        s_ped = np.maximum(2.0 + 1.2 * v[:, -1] + v[:, -1] ** 2 / (2 * np.sqrt(3.0)), 0.0)  # a pedestrian: v = 0
        idm_ped = np.clip(-1.5 * hp * (s_ped / np.maximum(gp - 3.0, 0.5)) ** 2, -9.0, 0.0)
        cols += [idm * v[:, -1], hp, hp / gp, hp * v[:, -1] / gp, idm_ped, np.minimum(idm, idm_ped)]
    x = np.stack(cols, axis=1)
    quad = [x] + [x[:, i : i + 1] * x[:, i:] for i in range(1, x.shape[1])]  # degree-2 expansion
    return np.concatenate(quad, axis=1)


def _ridge_residuals(train: np.ndarray, test: np.ndarray, context: bool) -> np.ndarray:
    """Held-out residuals (m) of a ridge least-squares fit of the 3 s displacement on the features."""
    a, b = _features(train, context), _features(test, context)
    mu, sd = a.mean(axis=0), a.std(axis=0) + 1e-9
    mu[0], sd[0] = 0.0, 1.0
    a, b = (a - mu) / sd, (b - mu) / sd
    w = np.linalg.solve(a.T @ a + 1e-3 * len(a) * np.eye(a.shape[1]), a.T @ train[:, 11])
    return b @ w - test[:, 11]


@pytest.fixture(scope="module")
def vehicle_samples(train_files: list[Path], heldout_files: list[Path]) -> tuple[np.ndarray, np.ndarray]:
    return _vehicle_samples(train_files), _vehicle_samples(heldout_files)


def test_car_following_interaction(vehicle_samples: tuple[np.ndarray, np.ndarray]) -> None:
    s = np.concatenate(vehicle_samples)
    v, gap, vl, vlp, has = s[:, 4], s[:, 5], s[:, 6], s[:, 7], s[:, 8] > 0
    future_dv = s[:, 11] / (TF * DT) - v  # mean future speed minus current speed, m/s
    close = has & (gap < 40)
    # Followers closing on their leader slow down: closing speed and future speed change anti-correlate.
    assert np.corrcoef((v - vl)[close], future_dv[close])[0, 1] < -0.3
    # Constant velocity fails behind a braking (or much slower) leader, not in free flow.
    braking = close & ((vl - vlp < -1.0) | (v - vl > 2.0))
    free = ~has & (s[:, 10] == 0) & (v > 3.0)
    assert braking.sum() > 300 and free.sum() > 300
    assert s[braking, 12].mean() > 1.5 * s[free, 12].mean()


def test_context_beats_own_history(vehicle_samples: tuple[np.ndarray, np.ndarray]) -> None:
    train, test = vehicle_samples
    own = _ridge_residuals(train, test, context=False)
    ctx = _ridge_residuals(train, test, context=True)
    cv = TF * DT * test[:, 4] - test[:, 11]

    def rmse(r: np.ndarray) -> float:
        return float(np.sqrt(np.mean(r**2)))

    assert rmse(own) < 0.8 * rmse(cv)  # the own-history fit is a fair, smoothed baseline
    assert rmse(ctx) < 0.92 * rmse(own)
    assert np.abs(ctx).mean() < 0.85 * np.abs(own).mean()
    # Where the target closes on a leader, the leader explains most of what its own history cannot.
    closing = (test[:, 8] > 0) & (test[:, 5] < 30) & (test[:, 4] - test[:, 6] > 1.0)
    assert closing.sum() > 200
    assert rmse(ctx[closing]) < 0.75 * rmse(own[closing])
