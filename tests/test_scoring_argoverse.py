"""Argoverse 1 predictions-file scoring against an independent loop reference of argoverse-api ``eval_forecasting``."""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np
import pytest
import torch

from conftest import require_path as _require
from ust_bench.datasets.argoverse.leaderboard import (
    load_argoverse_predictions,
    read_argoverse_ground_truth,
    score_argoverse,
    select_modes,
    write_argoverse_predictions,
)
from ust_bench.errors import InputError
from ust_bench.metrics import MinADE, MinFDE, MissRate
from ust_bench.paths import real_data_root

DATA = real_data_root()
AV1_DIR = DATA / "argoverse1" / "forecasting_sample"
HEADER = "TIMESTAMP,TRACK_ID,OBJECT_TYPE,X,Y,CITY_NAME"


# ---------------------------------------------------------------------------------------------------------------
# Independent reference: the official function's loops, on plain lists, with its own CSV parsing.


def _reference(
    forecasts: dict[str, np.ndarray],
    gts: dict[str, np.ndarray],
    max_guesses: int,
    miss_threshold: float,
    probs: dict[str, np.ndarray] | None,
) -> dict[str, float]:
    """argoverse-api ``get_displacement_errors_and_miss_rate`` (horizon 30), loops and math.sqrt."""
    min_ade, min_fde, misses = [], [], []
    for seq, gt in gts.items():
        trajs = [np.asarray(t).tolist() for t in forecasts[seq]]
        n_keep = min(max_guesses, len(trajs))
        if probs is not None and seq in probs:
            p = [float(v) for v in probs[seq]]
            order = sorted(range(len(p)), key=lambda i: -p[i])  # Python's sort is stable
        else:
            order = list(range(len(trajs)))
        pruned = [trajs[i] for i in order[:n_keep]]
        g = np.asarray(gt).tolist()
        best, best_fde = 0, float("inf")
        for j, traj in enumerate(pruned):
            fde = math.sqrt((traj[-1][0] - g[-1][0]) ** 2 + (traj[-1][1] - g[-1][1]) ** 2)
            if fde < best_fde:
                best, best_fde = j, fde
        traj = pruned[best]
        ade = sum(math.sqrt((traj[i][0] - g[i][0]) ** 2 + (traj[i][1] - g[i][1]) ** 2) for i in range(len(g))) / len(g)
        min_ade.append(ade)
        min_fde.append(best_fde)
        misses.append(best_fde > miss_threshold)
    return {
        "min_ade": sum(min_ade) / len(min_ade),
        "min_fde": sum(min_fde) / len(min_fde),
        "miss_rate": sum(misses) / len(misses),
    }


def _csv_future(path: Path) -> np.ndarray:
    """The AGENT's steps 20..49 read with the csv module (steps = rank of the sorted unique timestamps)."""
    with path.open(newline="") as fh:
        rows = list(csv.DictReader(fh))
    stamps = sorted({float(r["TIMESTAMP"]) for r in rows})
    rank = {t: i for i, t in enumerate(stamps)}
    agent = {rank[float(r["TIMESTAMP"])]: (float(r["X"]), float(r["Y"])) for r in rows if r["OBJECT_TYPE"] == "AGENT"}
    return np.array([agent[s] for s in range(20, 50)])


def _write_sequence(path: Path, future: np.ndarray, rng: np.random.Generator, city: str = "PIT") -> None:
    """A tiny Argoverse 1 CSV: 50 jittered timestamps, an AGENT with the given future, the AV, one OTHERS."""
    t = (315_971_000.0 + np.cumsum(0.1 + 0.004 * rng.standard_normal(50))).tolist()
    hist = future[0] - (np.arange(20, 0, -1)[:, None] * (future[1] - future[0]))
    agent = np.concatenate([hist, future]).tolist()
    lines = [HEADER]
    for k in range(50):
        lines.append(f"{t[k]!r},00000000-0000-0000-0000-000000000000,AV,{agent[k][0] + 10!r},{agent[k][1]!r},{city}")
        lines.append(f"{t[k]!r},00000000-0000-0000-0000-000000000007,AGENT,{agent[k][0]!r},{agent[k][1]!r},{city}")
        if k % 3:
            lines.append(f"{t[k]!r},00000000-0000-0000-0000-000000000009,OTHERS,{agent[k][0] - 5!r},{-4.0!r},{city}")
    path.write_text("\n".join(lines) + "\n")


@pytest.fixture(scope="module")
def tiny_gt(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, np.ndarray]]:
    rng = np.random.default_rng(5)
    root = tmp_path_factory.mktemp("gt")
    gts = {}
    for n in range(1, 41):
        start = rng.uniform([2000, 500], [4000, 2500])
        vel = rng.normal(0, 8, 2)
        fut = start + np.arange(1, 31)[:, None] * 0.1 * vel + np.cumsum(rng.normal(0, 0.05, (30, 2)), axis=0)
        _write_sequence(root / f"{n}.csv", fut, rng)
        gts[str(n)] = fut
    return root, gts


def _random_predictions(
    gts: dict[str, np.ndarray], rng: np.random.Generator, modes: int = 6, ties: bool = True
) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """Predictions scattered around the truth; with ties in probabilities and in FDE (same end, another path)."""
    preds, probs = {}, {}
    for seq, gt in gts.items():
        p = gt[None] + rng.normal(0, 1, (modes, 1, 2)) * rng.uniform(0.3, 8.0) + rng.normal(0, 0.3, (modes, 30, 2))
        if ties and modes >= 3 and rng.random() < 0.5:
            p[2, -1] = p[1, -1]  # same final point: an FDE tie, broken by order, with a different ADE
            p[2, :-1] += 1.0
        prob = rng.dirichlet(np.ones(modes))
        if ties and rng.random() < 0.5:
            prob = np.round(prob, 1)  # equal probabilities: the stable sort keeps file order
        preds[seq], probs[seq] = p, prob
    return preds, probs


# ---------------------------------------------------------------------------------------------------------------
# Semantics


@pytest.mark.parametrize("k", [1, 6])
@pytest.mark.parametrize("with_probs", [False, True])
def test_matches_independent_reference(tmp_path: Path, tiny_gt: tuple[Path, dict], k: int, with_probs: bool) -> None:
    gt_dir, gts = tiny_gt
    rng = np.random.default_rng(100 * k + with_probs)
    preds, probs = _random_predictions(gts, rng, modes=8)
    path = write_argoverse_predictions(tmp_path / "pred.npz", preds, probs if with_probs else None)
    got = score_argoverse(path, gt_dir, k=k)
    ref = _reference(preds, gts, k, 2.0, probs if with_probs else None)
    assert got["k"] == k and got["count"] == len(gts)
    for key in ("min_ade", "min_fde", "miss_rate"):
        assert got[key] == pytest.approx(ref[key], rel=1e-12, abs=1e-12), key
    assert 0.0 < got["miss_rate"] < 1.0  # the data exercise both outcomes of the miss test


def test_probability_order_changes_the_result(tmp_path: Path, tiny_gt: tuple[Path, dict]) -> None:
    """With k=1, the most probable mode is scored, not the first: the two orders give different numbers."""
    gt_dir, gts = tiny_gt
    preds = {s: np.stack([g + 5.0, g + 0.1]) for s, g in gts.items()}  # mode 0 far off, mode 1 close
    probs = {s: np.array([0.2, 0.8]) for s in gts}
    first = score_argoverse(write_argoverse_predictions(tmp_path / "a.npz", preds), gt_dir, k=1)
    likely = score_argoverse(write_argoverse_predictions(tmp_path / "b.npz", preds, probs), gt_dir, k=1)
    assert first["min_fde"] == pytest.approx(5.0 * math.sqrt(2)) and first["miss_rate"] == 1.0
    assert likely["min_fde"] == pytest.approx(0.1 * math.sqrt(2)) and likely["miss_rate"] == 0.0


def test_min_ade_is_the_ade_of_the_lowest_fde_mode(tmp_path: Path, tiny_gt: tuple[Path, dict]) -> None:
    gt_dir, gts = tiny_gt
    preds = {}
    for s, g in gts.items():
        good_end = g.copy()
        good_end[:-1] += 3.0  # far along the way, exact at the end: lowest FDE, high ADE
        good_path = g + 0.5  # close along the way, 0.71 m off at the end
        preds[s] = np.stack([good_path, good_end])
    got = score_argoverse(write_argoverse_predictions(tmp_path / "p.npz", preds), gt_dir, k=6)
    assert got["min_fde"] == pytest.approx(0.0, abs=1e-9)
    assert got["min_ade"] == pytest.approx(3.0 * math.sqrt(2) * 29 / 30)  # not 0.5 * sqrt(2), the lowest ADE


def test_select_modes_is_a_stable_descending_sort() -> None:
    np.testing.assert_array_equal(select_modes(5, 3, None), [0, 1, 2])
    np.testing.assert_array_equal(select_modes(5, 3, np.array([0.1, 0.3, 0.1, 0.3, 0.2])), [1, 3, 4])
    np.testing.assert_array_equal(select_modes(4, 6, np.array([0.25, 0.25, 0.25, 0.25])), [0, 1, 2, 3])
    np.testing.assert_array_equal(select_modes(2, 6, None), [0, 1])


def test_ground_truth_against_itself_is_zero(tmp_path: Path, tiny_gt: tuple[Path, dict]) -> None:
    gt_dir, gts = tiny_gt
    preds = {s: np.repeat(g[None], 3, axis=0) for s, g in gts.items()}
    got = score_argoverse(write_argoverse_predictions(tmp_path / "gt.npz", preds), gt_dir)
    assert got == {"min_ade": 0.0, "min_fde": 0.0, "miss_rate": 0.0, "k": 6, "count": 40}


@pytest.mark.parametrize("k", [1, 6])
def test_agrees_with_the_torchmetrics_classes(tmp_path: Path, tiny_gt: tuple[Path, dict], k: int) -> None:
    gt_dir, gts = tiny_gt
    preds, probs = _random_predictions(gts, np.random.default_rng(7 + k), modes=6)
    got = score_argoverse(write_argoverse_predictions(tmp_path / "p.npz", preds, probs), gt_dir, k=k)
    ids = sorted(gts)
    pred = torch.tensor(np.stack([preds[s] for s in ids]))  # [B, K, Tf, 2]
    target = torch.tensor(np.stack([gts[s] for s in ids]))  # [B, Tf, 2]
    prob = torch.tensor(np.stack([probs[s] for s in ids]))  # [B, K]
    mask = torch.ones(target.shape[:2], dtype=torch.bool)  # [B, Tf]
    agent_type = torch.zeros(len(ids), dtype=torch.long)  # [B]
    for name, metric in (("min_ade", MinADE(k=k)), ("min_fde", MinFDE(k=k)), ("miss_rate", MissRate(k=k))):
        metric.update(pred, target, mask, agent_type, prob)
        assert float(metric.compute()) == pytest.approx(got[name], rel=1e-12, abs=1e-12), name


# ---------------------------------------------------------------------------------------------------------------
# Real files


def test_real_sample_csvs_with_random_predictions(tmp_path: Path) -> None:
    files = sorted(_require(AV1_DIR).glob("*.csv"), key=lambda p: int(p.stem))
    assert len(files) == 200
    gts = {p.stem: _csv_future(p) for p in files}
    ours = read_argoverse_ground_truth(AV1_DIR)
    assert sorted(ours) == sorted(gts)
    for s in gts:
        np.testing.assert_array_equal(ours[s], gts[s])
    preds, probs = _random_predictions(gts, np.random.default_rng(11), modes=6)
    path = write_argoverse_predictions(tmp_path / "real.npz", preds, probs)
    for k in (1, 6):
        got = score_argoverse(path, AV1_DIR, k=k)
        ref = _reference(preds, gts, k, 2.0, probs)
        assert got["count"] == 200 and got["k"] == k
        for key in ("min_ade", "min_fde", "miss_rate"):
            assert got[key] == pytest.approx(ref[key], rel=1e-12, abs=1e-12), (k, key)
    # The miss threshold is a parameter (one argoverse-api unit test uses 1.0).
    strict = score_argoverse(path, AV1_DIR, k=6, miss_threshold=1.0)
    assert strict["miss_rate"] == pytest.approx(_reference(preds, gts, 6, 1.0, probs)["miss_rate"])
    assert strict["miss_rate"] >= score_argoverse(path, AV1_DIR, k=6)["miss_rate"]


# ---------------------------------------------------------------------------------------------------------------
# Bad input


def test_missing_sequences_are_named(tmp_path: Path, tiny_gt: tuple[Path, dict]) -> None:
    gt_dir, gts = tiny_gt
    preds = {s: g[None] for s, g in gts.items() if s not in ("3", "17")}
    path = write_argoverse_predictions(tmp_path / "partial.npz", preds)
    with pytest.raises(InputError, match=r"no prediction for 2 ground-truth sequence\(s\): 17, 3") as info:
        score_argoverse(path, gt_dir)
    assert info.value.path == path


def test_extra_predictions_are_ignored(tmp_path: Path, tiny_gt: tuple[Path, dict]) -> None:
    gt_dir, gts = tiny_gt
    preds = {s: g[None] for s, g in gts.items()} | {"9999": np.zeros((1, 30, 2))}
    got = score_argoverse(write_argoverse_predictions(tmp_path / "extra.npz", preds), gt_dir)
    assert got["count"] == 40 and got["min_fde"] == 0.0


@pytest.mark.parametrize(
    ("arrays", "key", "message"),
    [
        ({"1": np.zeros((6, 29, 2))}, "1", r"expected shape \[K, 30, 2\]"),
        ({"1": np.zeros((30, 2))}, "1", r"expected shape \[K, 30, 2\]"),
        ({"1": np.zeros((0, 30, 2))}, "1", r"K >= 1"),
        ({"1": np.full((2, 30, 2), np.nan)}, "1", r"not finite at mode 0, step 0"),
        ({"1": np.array(["a"] * 60).reshape(1, 30, 2)}, "1", r"numeric array"),
        ({"1": np.zeros((2, 30, 2)), "prob_1": np.ones(3)}, "prob_1", r"expected shape \[2\]"),
        ({"1": np.zeros((2, 30, 2)), "prob_1": np.array([0.5, -0.1])}, "prob_1", r"finite and >= 0"),
        ({"1": np.zeros((2, 30, 2)), "prob_2": np.ones(2)}, "prob_2", r"without its trajectories"),
    ],
)
def test_bad_arrays_name_the_key(tmp_path: Path, arrays: dict[str, np.ndarray], key: str, message: str) -> None:
    path = tmp_path / "bad.npz"
    np.savez(path, **arrays)
    with pytest.raises(InputError, match=message) as info:
        load_argoverse_predictions(path)
    assert info.value.field == key and info.value.path == path


def test_not_an_npz(tmp_path: Path, tiny_gt: tuple[Path, dict]) -> None:
    path = tmp_path / "pred.npz"
    path.write_text("not a zip")
    with pytest.raises(InputError, match="not a readable .npz"):
        score_argoverse(path, tiny_gt[0])
    with pytest.raises(InputError, match="no such file"):
        score_argoverse(tmp_path / "absent.npz", tiny_gt[0])


def test_ground_truth_without_future_or_agent(tmp_path: Path) -> None:
    test_split = tmp_path / "test"
    test_split.mkdir()
    lines = [HEADER] + [f"{315_000_000 + 0.1 * k!r},a,AGENT,{k * 1.0!r},0.0,PIT" for k in range(20)]
    (test_split / "7.csv").write_text("\n".join(lines) + "\n")
    with pytest.raises(InputError, match="test-split files cannot be scored") as info:
        read_argoverse_ground_truth(test_split)
    assert info.value.path.name == "7.csv"
    no_agent = tmp_path / "noagent"
    no_agent.mkdir()
    lines = [HEADER] + [f"{315_000_000 + 0.1 * k!r},a,OTHERS,{k * 1.0!r},0.0,PIT" for k in range(50)]
    (no_agent / "8.csv").write_text("\n".join(lines) + "\n")
    with pytest.raises(InputError, match="no AGENT track"):
        read_argoverse_ground_truth(no_agent)
    with pytest.raises(InputError, match="no such directory"):
        read_argoverse_ground_truth(tmp_path / "absent")


def test_bad_arguments(tmp_path: Path, tiny_gt: tuple[Path, dict]) -> None:
    gt_dir, gts = tiny_gt
    path = write_argoverse_predictions(tmp_path / "p.npz", {s: g[None] for s, g in gts.items()})
    with pytest.raises(ValueError, match="k must be a positive int"):
        score_argoverse(path, gt_dir, k=0)
    with pytest.raises(ValueError, match="miss_threshold"):
        score_argoverse(path, gt_dir, miss_threshold=-1.0)


# ---------------------------------------------------------------------------------------------------------------
# Writer


def test_writer_round_trip_is_atomic_and_validates(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    preds = {"12": rng.normal(size=(6, 30, 2)), "3": rng.normal(size=(2, 30, 2)).astype(np.float32)}
    probs = {"12": rng.dirichlet(np.ones(6))}
    path = write_argoverse_predictions(tmp_path / "sub" / "out.npz", preds, probs)
    assert sorted(p.name for p in path.parent.iterdir()) == ["out.npz"]  # no temporary file left behind
    trajs, got_probs = load_argoverse_predictions(path)
    assert sorted(trajs) == ["12", "3"] and sorted(got_probs) == ["12"]
    np.testing.assert_array_equal(trajs["12"], preds["12"])
    np.testing.assert_array_equal(trajs["3"], preds["3"].astype(np.float64))
    np.testing.assert_array_equal(got_probs["12"], probs["12"])
    with pytest.raises(ValueError, match=r"expected shape \[K, 30, 2\]"):
        write_argoverse_predictions(tmp_path / "x.npz", {"1": np.zeros((6, 30, 3))})
    with pytest.raises(ValueError, match="starts with 'prob_'"):
        write_argoverse_predictions(tmp_path / "x.npz", {"prob_1": np.zeros((6, 30, 2))})
    with pytest.raises(ValueError, match="has no prediction"):
        write_argoverse_predictions(tmp_path / "x.npz", {"1": np.zeros((6, 30, 2))}, {"2": np.ones(6)})
    assert not (tmp_path / "x.npz").exists()


def test_other_horizons_for_argoverse2_files(tmp_path: Path) -> None:
    """Argoverse 2 predictions (60 future steps) go through the same writer and reader with ``steps=60``."""
    preds = {"0a1e6f0a-1817-4a98-b02e-db8c9327d151": np.zeros((6, 60, 2))}
    path = write_argoverse_predictions(tmp_path / "av2.npz", preds, steps=60)
    trajs, _ = load_argoverse_predictions(path, steps=60)
    assert trajs["0a1e6f0a-1817-4a98-b02e-db8c9327d151"].shape == (6, 60, 2)
    with pytest.raises(InputError, match=r"expected shape \[K, 30, 2\]"):
        load_argoverse_predictions(path)
    with pytest.raises(ValueError, match=r"expected shape \[K, 60, 2\]"):
        write_argoverse_predictions(tmp_path / "x.npz", {"a": np.zeros((6, 30, 2))}, steps=60)
