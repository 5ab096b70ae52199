"""Tests of ``ust_bench.metrics`` against independent plain-Python/numpy references of the official code."""

from __future__ import annotations

import math
from functools import partial
from pathlib import Path

import numpy as np
import pytest
import torch
from torchmetrics import MetricCollection

from ust_bench import metrics as M
from ust_bench.datasets import DATASETS
from ust_bench.datasets.apolloscape.leaderboard import score_apolloscape, write_apolloscape_result, write_considered
from ust_bench.datasets.apolloscape.spec import APOLLOSCAPE

CLASS_OF = {1: "vehicle", 2: "vehicle", 3: "pedestrian", 4: "bicycle"}
WEIGHTS = {"vehicle": 0.2, "pedestrian": 0.58, "bicycle": 0.22}
FOOT = 0.3048  # metres
#: The classes under test: ApolloScape's, as the generic metrics read them from its spec.
CLASSES = APOLLOSCAPE.metric_classes


def make_inputs(
    seed: int, b: int = 40, k: int = 6, tf: int = 12, ties: bool = True
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """Random float64 inputs with masked steps, all agent types, tied probabilities and tied final errors."""
    g = torch.Generator().manual_seed(seed)
    target = torch.randn(b, tf, 2, generator=g, dtype=torch.float64) * 3  # [B, Tf, 2]
    pred = target[:, None] + torch.randn(b, k, tf, 2, generator=g, dtype=torch.float64) * 2  # [B, K, Tf, 2]
    mask = torch.rand(b, tf, generator=g) > 0.25  # [B, Tf]
    mask[: b // 4, -1] = True  # plenty of complete final steps
    mask[0] = False  # one sample with no valid step at all
    agent_type = torch.randint(0, 6, (b,), generator=g)  # [B]
    prob = torch.randint(0, 3, (b, k), generator=g).to(torch.float64) / 3  # [B, K], many ties
    if ties and k >= 4:
        # Mode 3 ends where mode 1 ends (same FDE at the last step) but differs earlier (different ADE).
        pred[:, 3] = pred[:, 1] + torch.randn(b, tf, 2, generator=g, dtype=torch.float64)
        pred[:, 3, -1] = pred[:, 1, -1]
        mask[b // 2 :, -1] = True
    target = torch.where(mask[..., None], target, 0.0)
    return pred, target, mask, agent_type, prob


# ---------------------------------------------------------------------------------------------------------------
# References: loops over samples, written from the protocol text, not from the module.
# ---------------------------------------------------------------------------------------------------------------


def ref_most_likely(p: np.ndarray | None, k: int) -> int:
    if p is None:
        return 0
    best = 0
    for m in range(k):
        if p[m] > p[best]:
            best = m
    return best


def ref_pooled(pred, target, mask, agent_type, prob, final: bool, classes: set[int] | None) -> float:
    pred, target, mask, agent_type = pred.numpy(), target.numpy(), mask.numpy(), agent_type.numpy()
    errs = []
    for i in range(pred.shape[0]):
        if classes is not None and int(agent_type[i]) not in classes:
            continue
        m = ref_most_likely(None if prob is None else prob[i].numpy(), pred.shape[1])
        steps = [pred.shape[2] - 1] if final else range(pred.shape[2])
        for t in steps:
            if mask[i, t]:
                errs.append(math.dist(pred[i, m, t], target[i, t]))
    return sum(errs) / len(errs) if errs else math.nan


def ref_argoverse(pred, target, mask, prob, k: int, threshold: float) -> tuple[float, float, float]:
    """argoverse-api get_displacement_errors_and_miss_rate, with masks taken at the last valid step."""
    ades, fdes, misses = [], [], []
    for i in range(pred.shape[0]):
        valid = [t for t in range(pred.shape[2]) if mask[i, t]]
        if not valid:
            continue
        if prob is None:
            order = list(range(pred.shape[1]))
        else:
            order = sorted(range(pred.shape[1]), key=lambda m: -float(prob[i, m]))  # Python's sort is stable
        order = order[: min(k, pred.shape[1])]
        best_fde, best = math.inf, 0
        for j, m in enumerate(order):
            f = math.dist(pred[i, m, valid[-1]], target[i, valid[-1]])
            if f < best_fde:
                best_fde, best = f, j
        m = order[best]
        ades.append(sum(math.dist(pred[i, m, t], target[i, t]) for t in valid) / len(valid))
        fdes.append(best_fde)
        misses.append(best_fde > threshold)
    n = len(ades)
    return sum(ades) / n, sum(fdes) / n, sum(misses) / n


def ref_rmse(pred, target, mask, prob) -> np.ndarray:
    out = []
    for t in range(pred.shape[2]):
        sq, n = 0.0, 0
        for i in range(pred.shape[0]):
            if mask[i, t]:
                m = ref_most_likely(None if prob is None else prob[i].numpy(), pred.shape[1])
                sq += float(((pred[i, m, t] - target[i, t]) ** 2).sum())
                n += 1
        out.append(math.sqrt(sq / n) if n else math.nan)
    return np.array(out)


# ---------------------------------------------------------------------------------------------------------------
# Deterministic metrics
# ---------------------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("seed", [0, 1])
@pytest.mark.parametrize("with_prob", [True, False])
@pytest.mark.parametrize("agent_class", [None, "vehicle", "pedestrian", "bicycle"])
def test_ade_fde_match_reference(seed: int, with_prob: bool, agent_class: str | None) -> None:
    pred, target, mask, agent_type, prob = make_inputs(seed)
    prob = prob if with_prob else None
    classes = None if agent_class is None else {t for t, c in CLASS_OF.items() if c == agent_class}
    for cls, fn, final in ((M.ADE, M.ade, False), (M.FDE, M.fde, True)):
        want = ref_pooled(pred, target, mask, agent_type, prob, final, classes)
        metric = cls(agent_class=agent_class, classes=CLASSES)
        metric.update(pred[:17], target[:17], mask[:17], agent_type[:17], None if prob is None else prob[:17])
        metric.update(pred[17:], target[17:], mask[17:], agent_type[17:], None if prob is None else prob[17:])
        assert metric.compute().item() == pytest.approx(want, rel=1e-12)
        got_fn = fn(pred, target, mask, agent_type, prob, agent_class=agent_class, classes=CLASSES)
        assert got_fn.item() == pytest.approx(want, rel=1e-12)


def test_most_likely_mode_first_on_ties() -> None:
    target = torch.zeros(2, 3, 2)  # [B, Tf, 2]
    pred = torch.arange(4.0)[None, :, None, None].expand(2, 4, 3, 2).clone()  # [B, K, Tf, 2], mode m at (m, m)
    mask = torch.ones(2, 3, dtype=torch.bool)
    prob = torch.tensor([[0.1, 0.4, 0.4, 0.1], [0.5, 0.1, 0.2, 0.5]])  # [B, K]
    pooled = M.ade(pred, target, mask, prob=prob)
    assert pooled.item() == pytest.approx((math.sqrt(2) * 1 + 0) / 2)  # modes 1 and 0, the first maxima
    assert M.ade(pred, target, mask).item() == 0.0  # no prob: mode 0


def test_masked_nan_predictions_do_not_leak() -> None:
    pred, target, mask, agent_type, prob = make_inputs(3)
    pred = pred.clone()
    pred[..., 2, :] = math.nan  # step 2 of every mode
    mask[:, 2] = False
    for fn in (M.ade, M.fde, partial(M.weighted_ade, classes=CLASSES), M.min_ade, M.min_fde):
        assert torch.isfinite(fn(pred, target, mask, agent_type, prob))
    assert torch.isnan(M.rmse_per_step(pred, target, mask)[2])  # no valid sample at that step: NaN, not 0


@pytest.mark.parametrize("seed", [0, 4])
def test_weighted_and_per_class_match_reference(seed: int) -> None:
    pred, target, mask, agent_type, prob = make_inputs(seed, b=80)
    for final, cls, fn, per_fn in (
        (False, M.WeightedADE, M.weighted_ade, M.per_class_ade),
        (True, M.WeightedFDE, M.weighted_fde, M.per_class_fde),
    ):
        want = {
            c: ref_pooled(pred, target, mask, agent_type, prob, final, {t for t in CLASS_OF if CLASS_OF[t] == c})
            for c in WEIGHTS
        }
        metric = cls(CLASSES)
        metric.update(pred, target, mask, agent_type, prob)
        per = metric.compute_per_class()
        assert set(per) == set(WEIGHTS)
        for c in WEIGHTS:
            assert per[c].item() == pytest.approx(want[c], rel=1e-12)
            got = per_fn(pred, target, mask, agent_type, prob, classes=CLASSES)[c]
            assert got.item() == pytest.approx(want[c], rel=1e-12)
        ws = sum(WEIGHTS[c] * want[c] for c in WEIGHTS)
        assert metric.compute().item() == pytest.approx(ws, rel=1e-12)
        assert fn(pred, target, mask, agent_type, prob, classes=CLASSES).item() == pytest.approx(ws, rel=1e-12)


def test_weighted_ignores_other_and_unknown_types() -> None:
    pred, target, mask, agent_type, prob = make_inputs(5)
    base = M.weighted_ade(pred, target, mask, agent_type, prob, classes=CLASSES)
    noisy = pred.clone()
    noisy[(agent_type == 0) | (agent_type == 5)] += 1000.0
    noisy_ws = M.weighted_ade(noisy, target, mask, agent_type, prob, classes=CLASSES)
    assert noisy_ws.item() == pytest.approx(base.item(), rel=1e-12)


def test_empty_class_is_nan() -> None:
    pred, target, mask, _, prob = make_inputs(6)
    agent_type = torch.where(torch.arange(pred.shape[0]) % 2 == 0, 1, 3)  # vehicles and pedestrians only
    metric = M.WeightedADE(CLASSES)
    metric.update(pred, target, mask, agent_type, prob)
    per = metric.compute_per_class()
    assert math.isnan(per["bicycle"].item())
    assert math.isfinite(per["vehicle"].item()) and math.isfinite(per["pedestrian"].item())
    assert math.isnan(metric.compute().item())
    with pytest.warns(UserWarning, match="before the ``update``"):
        assert math.isnan(M.ADE(agent_class="bicycle", classes=CLASSES).compute().item())  # nothing seen at all


def _episode_files(tmp_path: Path, seed: int) -> tuple[dict, dict, dict]:
    """A small leaderboard case written both as files and as tensors; returns (official, metric, per-class)."""
    rng = np.random.default_rng(seed)
    n_seq, tf, k = 5, 6, 3
    gt_rows, res_rows, considered = [], [], []
    preds, targets, masks, types, probs = [], [], [], [], []
    oid = 1
    for s in range(n_seq):
        objs = []
        for _ in range(rng.integers(4, 9)):
            otype = int(rng.integers(1, 6))
            present = rng.random(tf) > 0.2
            if not present.any():
                present[-1] = True
            gt_xy = rng.normal(size=(tf, 2)) * 20
            modes = gt_xy[None] + rng.normal(size=(k, tf, 2)) * 2
            p = rng.integers(0, 3, size=k) / 3
            objs.append((oid, otype, present, gt_xy, modes, p))
            preds.append(modes)
            targets.append(np.where(present[:, None], gt_xy, 0.0))
            masks.append(present)
            types.append(otype)
            probs.append(p)
            oid += 1
        considered.append([o[0] for o in objs])
        for t in range(tf):
            frame = 1000 + s * 10 + t
            gt_rows.append((frame, 99_999, 5, 0.0, 0.0))  # unconsidered filler: no frame is ever empty
            res_rows.append((t, 99_999, 5, 0.0, 0.0))
            for o, otype, present, gt_xy, modes, p in objs:
                if present[t]:
                    gt_rows.append((frame, o, otype, *gt_xy[t]))
                best = int(np.argmax(p))  # numpy's argmax returns the first maximum
                res_rows.append((t, o, otype, *modes[best, t]))
    write_apolloscape_result(tmp_path / "gt.txt", gt_rows)
    write_apolloscape_result(tmp_path / "res.txt", res_rows)
    write_considered(tmp_path / "cons.txt", considered)
    official = score_apolloscape(tmp_path / "res.txt", tmp_path / "gt.txt", tmp_path / "cons.txt")
    args = (
        torch.tensor(np.stack(preds)),  # [B, K, Tf, 2]
        torch.tensor(np.stack(targets)),  # [B, Tf, 2]
        torch.tensor(np.stack(masks)),  # [B, Tf]
        torch.tensor(types),  # [B]
        torch.tensor(np.stack(probs)),  # [B, K]
    )
    wsade, wsfde = M.WeightedADE(CLASSES), M.WeightedFDE(CLASSES)
    wsade.update(*args)
    wsfde.update(*args)
    ours = {"wsade": wsade.compute().item(), "wsfde": wsfde.compute().item()}
    per = {
        "ade": {c: v.item() for c, v in wsade.compute_per_class().items()},
        "fde": {c: v.item() for c, v in wsfde.compute_per_class().items()},
    }
    return official, ours, per


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_weighted_metric_equals_leaderboard_scorer(tmp_path: Path, seed: int) -> None:
    official, ours, per = _episode_files(tmp_path, seed)
    assert ours["wsade"] == pytest.approx(official["wsade"], rel=1e-12, nan_ok=True)
    assert ours["wsfde"] == pytest.approx(official["wsfde"], rel=1e-12, nan_ok=True)
    for key in ("ade", "fde"):
        for c in WEIGHTS:
            assert per[key][c] == pytest.approx(official[key][c], rel=1e-12, nan_ok=True), (key, c)
    assert math.isfinite(official["wsade"])


# ---------------------------------------------------------------------------------------------------------------
# Best-of-K metrics
# ---------------------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("seed", [0, 7])
@pytest.mark.parametrize("k", [1, 3, 6, 10])
@pytest.mark.parametrize("with_prob", [True, False])
def test_min_k_match_argoverse_reference(seed: int, k: int, with_prob: bool) -> None:
    pred, target, mask, agent_type, prob = make_inputs(seed)
    prob = prob if with_prob else None
    want_ade, want_fde, want_mr = ref_argoverse(pred.numpy(), target.numpy(), mask.numpy(), prob, k, 2.0)
    for cls, fn, want in ((M.MinADE, M.min_ade, want_ade), (M.MinFDE, M.min_fde, want_fde)):
        metric = cls(k=k)
        metric.update(pred, target, mask, agent_type, prob)
        assert metric.compute().item() == pytest.approx(want, rel=1e-12)
        assert fn(pred, target, mask, agent_type, prob, k=k).item() == pytest.approx(want, rel=1e-12)
    mr = M.MissRate(k=k)
    mr.update(pred, target, mask, agent_type, prob)
    assert mr.compute().item() == pytest.approx(want_mr, rel=1e-12)
    assert M.miss_rate(pred, target, mask, agent_type, prob, k=k).item() == pytest.approx(want_mr, rel=1e-12)


def test_min_ade_is_the_ade_of_the_min_fde_mode() -> None:
    """The argoverse-api pitfall: min over ADE and min over FDE taken independently give a lower minADE."""
    target = torch.zeros(1, 2, 2)  # [B, Tf, 2]
    pred = torch.tensor([[[[0.0, 0.0], [3.0, 0.0]], [[5.0, 0.0], [1.0, 0.0]]]])  # [B, K, Tf, 2]
    mask = torch.ones(1, 2, dtype=torch.bool)
    assert M.min_fde(pred, target, mask).item() == 1.0
    assert M.min_ade(pred, target, mask).item() == 3.0  # mode 1's ADE, not mode 0's 1.5


def test_min_k_tie_goes_to_the_first_kept_mode() -> None:
    target = torch.zeros(1, 2, 2)  # [B, Tf, 2]
    pred = torch.tensor([[[[4.0, 0.0], [1.0, 0.0]], [[0.0, 0.0], [1.0, 0.0]]]])  # [B, K, Tf, 2], equal FDE
    mask = torch.ones(1, 2, dtype=torch.bool)
    assert M.min_ade(pred, target, mask).item() == 2.5  # mode 0 first
    assert M.min_ade(pred, target, mask, prob=torch.tensor([[0.3, 0.7]])).item() == 0.5  # sorted: mode 1 first


def test_miss_threshold_is_strict_and_configurable() -> None:
    target = torch.zeros(2, 1, 2)  # [B, Tf, 2]
    pred = torch.tensor([[[[2.0, 0.0]]], [[[2.5, 0.0]]]])  # [B, K, Tf, 2]
    mask = torch.ones(2, 1, dtype=torch.bool)
    assert M.miss_rate(pred, target, mask).item() == 0.5  # exactly 2.0 m is not a miss
    assert M.miss_rate(pred, target, mask, miss_threshold=1.0).item() == 1.0


# ---------------------------------------------------------------------------------------------------------------
# RMSE
# ---------------------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("with_prob", [True, False])
def test_rmse_matches_reference(with_prob: bool) -> None:
    pred, target, mask, agent_type, prob = make_inputs(8, tf=25)
    prob = prob if with_prob else None
    want = ref_rmse(pred.numpy(), target.numpy(), mask.numpy(), prob)
    metric = M.RMSEPerStep(fut_steps=25)
    metric.update(pred[:10], target[:10], mask[:10], agent_type[:10], None if prob is None else prob[:10])
    metric.update(pred[10:], target[10:], mask[10:], agent_type[10:], None if prob is None else prob[10:])
    np.testing.assert_allclose(metric.compute().numpy(), want, rtol=1e-12)
    np.testing.assert_allclose(M.rmse_per_step(pred, target, mask, agent_type, prob).numpy(), want, rtol=1e-12)


def test_rmse_one_foot_off_is_0_3048_m() -> None:
    g = torch.Generator().manual_seed(0)
    b, tf = 64, 25
    target = torch.randn(b, tf, 2, generator=g, dtype=torch.float64) * 30  # [B, Tf, 2]
    angle = torch.rand(b, tf, generator=g, dtype=torch.float64) * 2 * math.pi  # [B, Tf]
    offset = FOOT * torch.stack([angle.cos(), angle.sin()], dim=-1)  # [B, Tf, 2], 1 ft in a random direction
    pred = (target + offset)[:, None]  # [B, 1, Tf, 2]
    mask = torch.rand(b, tf, generator=g) > 0.3  # [B, Tf]
    metric = M.RMSEPerStep(fut_steps=tf)
    metric.update(pred, target, mask, torch.ones(b, dtype=torch.long))
    np.testing.assert_allclose(metric.compute().numpy(), np.full(tf, FOOT), rtol=1e-12)


def test_rmse_scores_the_most_likely_mode_not_the_best() -> None:
    target = torch.zeros(1, 2, 2)  # [B, Tf, 2]
    pred = torch.stack([torch.full((2, 2), 0.0), torch.full((2, 2), 3.0)])[None]  # [B, K, Tf, 2]
    mask = torch.ones(1, 2, dtype=torch.bool)
    got = M.rmse_per_step(pred, target, mask, prob=torch.tensor([[0.2, 0.8]]))
    np.testing.assert_allclose(got.numpy(), [math.sqrt(18)] * 2)


# ---------------------------------------------------------------------------------------------------------------
# Registry, collection, DDP-style merge, validation
# ---------------------------------------------------------------------------------------------------------------

_KW = {"fut_steps": 12, "k": 3, "miss_threshold": 2.0}
#: Metrics over windows (``Batch.group``): per-sample "cat" states, merged by concatenation.
_GROUPED = {"min_ade_20", "min_fde_20", "windows"}


@pytest.mark.parametrize("name", sorted(M.METRICS))
def test_merged_halves_equal_one_pass(name: str) -> None:
    """DDP-style: states of two ranks merged (or summed by hand, as dist_reduce_fx="sum" does) == one pass. The
    windowed metrics get windows of 4 samples, one of them cut between the two ranks."""
    pred, target, mask, agent_type, prob = make_inputs(9, b=60)
    group = torch.arange(60) // 4  # [B]

    def kw(rows: slice) -> dict[str, torch.Tensor]:
        return {"group": group[rows]} if name in _GROUPED else {}

    whole, left, right = (M.build_metrics(sorted(M.METRICS), **_KW)[name] for _ in range(3))
    assert whole.higher_is_better is (None if name == "windows" else False) and whole.full_state_update is False
    whole.update(pred, target, mask, agent_type, prob, **kw(slice(None)))
    left.update(pred[:25], target[:25], mask[:25], agent_type[:25], prob[:25], **kw(slice(None, 25)))
    right.update(pred[25:], target[25:], mask[25:], agent_type[25:], prob[25:], **kw(slice(25, None)))
    left.merge_state(right)
    np.testing.assert_allclose(left.compute().numpy(), whole.compute().numpy(), rtol=1e-12)
    if name in _GROUPED:
        return
    by_hand = M.build_metrics(sorted(M.METRICS), **_KW)[name]
    by_hand.update(pred[:25], target[:25], mask[:25], agent_type[:25], prob[:25])
    for state in ("total", "count"):
        setattr(by_hand, state, getattr(by_hand, state) + getattr(right, state))
    np.testing.assert_allclose(by_hand.compute().numpy(), whole.compute().numpy(), rtol=1e-12)


def test_build_metrics_collection_and_clone() -> None:
    pred, target, mask, agent_type, prob = make_inputs(10)
    coll = M.build_metrics(["ade", "min_ade", "wsade", "rmse"], fut_steps=12, k=6)
    assert isinstance(coll, MetricCollection)
    val = coll.clone(prefix="val/")
    val.update(pred, target, mask, agent_type, prob)
    out = val.compute()
    assert set(out) == {"val/ade", "val/min_ade", "val/wsade", "val/rmse"}
    assert out["val/ade"].item() == pytest.approx(M.ade(pred, target, mask, agent_type, prob).item())
    assert out["val/rmse"].shape == (12,)


def test_collection_does_not_merge_look_alike_metrics() -> None:
    """ade and ade_vehicle have equal states after an all-vehicle batch; they must stay separate after."""
    pred, target, mask, _, prob = make_inputs(11)
    coll = M.build_metrics(["ade", "ade_vehicle"])
    b = pred.shape[0]
    coll.update(pred, target, mask, torch.ones(b, dtype=torch.long), prob)
    coll.update(pred, target, mask, torch.full((b,), 3), prob)
    out = coll.compute()
    vehicle_only = M.ade(pred, target, mask, torch.ones(b, dtype=torch.long), prob)
    assert out["ade_vehicle"].item() == pytest.approx(vehicle_only.item(), rel=1e-12)
    assert out["ade"].item() == pytest.approx(vehicle_only.item(), rel=1e-12)  # same errors twice
    assert coll["ade"].count.item() == 2 * coll["ade_vehicle"].count.item()


def test_build_metrics_fails_loudly() -> None:
    with pytest.raises(KeyError, match="valid names: ade, ade_bicycle"):
        M.build_metrics(["ade", "wsadee"])
    with pytest.raises(TypeError, match="taken by none"):
        M.build_metrics(["ade"], k=6)
    with pytest.raises(TypeError, match="'rmse'.*fut_steps"):
        M.build_metrics(["rmse"])
    with pytest.raises(ValueError, match="no metric"):
        M.build_metrics([])


def test_registry_keys() -> None:
    expected = {"ade", "fde", "wsade", "wsfde", "min_ade", "min_fde", "miss_rate", "rmse", "windows"}
    expected |= {f"{m}_{c}" for m in ("ade", "fde") for c in WEIGHTS}
    expected |= {"min_ade_20", "min_fde_20", "min_ade_20_ped", "min_fde_20_ped"}  # ETH/UCY, Social-GAN
    assert set(M.METRICS) == expected


@pytest.mark.parametrize(
    ("change", "match"),
    [
        (lambda a: {**a, "pred": a["pred"][:, :, :, :1]}, r"pred must be \[B, K, Tf, 2\]"),
        (lambda a: {**a, "target": a["target"][:, :-1]}, "target must be"),
        (lambda a: {**a, "mask": a["mask"].float()}, "mask must be bool"),
        (lambda a: {**a, "mask": a["mask"][:-1]}, r"mask must be \[B, Tf\]"),
        (lambda a: {**a, "agent_type": a["agent_type"][:-1]}, "agent_type must be"),
        (lambda a: {**a, "agent_type": a["agent_type"].float()}, "integer"),
        (lambda a: {**a, "agent_type": a["agent_type"] + 6}, r"codes must lie in \[0, 6\)"),
        (lambda a: {**a, "prob": a["prob"][:, :-1]}, r"prob must be \[B, K\]"),
    ],
)
def test_update_validates_shapes(change, match: str) -> None:
    pred, target, mask, agent_type, prob = make_inputs(12, b=4)
    args = change({"pred": pred, "target": target, "mask": mask, "agent_type": agent_type, "prob": prob})
    metric = M.WeightedADE(CLASSES)
    with pytest.raises(ValueError, match=match):
        metric.update(**args)


def test_constructor_validation() -> None:
    with pytest.raises(ValueError, match="agent_class"):
        M.ADE(agent_class="truck", classes=CLASSES)
    with pytest.raises(ValueError, match="metric classes"):  # a class needs the dataset's classes
        M.ADE(agent_class="vehicle")
    with pytest.raises(ValueError, match="metric classes"):
        M.WeightedADE({})
    with pytest.raises(ValueError, match="k must be"):
        M.MinADE(k=0)
    with pytest.raises(ValueError, match="fut_steps"):
        M.RMSEPerStep(fut_steps=0)
    metric = M.RMSEPerStep(fut_steps=5)
    pred, target, mask, agent_type, prob = make_inputs(13, b=3)
    with pytest.raises(ValueError, match="built for 5"):
        metric.update(pred, target, mask, agent_type, prob)


def test_metric_classes_are_the_leaderboards() -> None:
    """The generic metrics read ApolloScape's classes from its spec; the registry's per-class names are those."""
    assert {c: w for c, (_, w) in CLASSES.items()} == WEIGHTS
    assert {int(t): c for c, (types, _) in CLASSES.items() for t in types} == CLASS_OF
    assert M.CLASS_NAMES == tuple(WEIGHTS)
    assert {f"ade_{c}" for c in WEIGHTS} | {"wsade", "wsfde"} <= set(M.METRICS)
    assert all(not e.spec.metric_classes for name, e in DATASETS.items() if name != "apolloscape")
