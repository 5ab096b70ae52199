"""Losses against hand-written loop references."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from ust_bench.losses import masked_l2, variety_loss


def ref_sample_loss(pred: np.ndarray, gt: np.ndarray, mask: np.ndarray, squared: bool) -> float | None:
    """Mean per-step (squared) distance over valid steps of one sample; None when no step is valid."""
    errs = []
    for t in range(len(gt)):
        if mask[t]:
            d2 = (pred[t, 0] - gt[t, 0]) ** 2 + (pred[t, 1] - gt[t, 1]) ** 2
            errs.append(d2 if squared else math.sqrt(d2))
    return sum(errs) / len(errs) if errs else None


def ref_batch(per_sample: list[float | None], weight: np.ndarray | None) -> float:
    total, n = 0.0, 0
    for i, v in enumerate(per_sample):
        if v is not None:
            total += v * (1.0 if weight is None else float(weight[i]))
            n += 1
    return total / max(n, 1)


@pytest.fixture
def data() -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(0)
    pred = torch.randn(5, 4, 6, 2, generator=g, dtype=torch.float64) * 2  # [B, K, Tf, 2]
    gt = torch.randn(5, 6, 2, generator=g, dtype=torch.float64)  # [B, Tf, 2]
    mask = torch.rand(5, 6, generator=g) < 0.7  # [B, Tf]
    mask[3] = False  # a sample with no valid step is left out of the mean
    mask[0, :] = True
    weight = torch.tensor([0.5, 2.0, 1.0, 7.0, 0.0], dtype=torch.float64)
    return pred, gt, mask, weight


@pytest.mark.parametrize("squared", [False, True])
@pytest.mark.parametrize("weighted", [False, True])
def test_masked_l2_matches_reference(data: tuple, squared: bool, weighted: bool) -> None:
    pred, gt, mask, weight = data
    w = weight if weighted else None
    got = masked_l2(pred[:, 0], gt, mask, w, squared=squared)
    per = [ref_sample_loss(pred[i, 0].numpy(), gt[i].numpy(), mask[i].numpy(), squared) for i in range(5)]
    assert float(got) == pytest.approx(ref_batch(per, None if w is None else w.numpy()), rel=1e-12)


def test_masked_l2_of_a_known_case() -> None:
    pred = torch.tensor([[[3.0, 4.0], [0.0, 0.0]]])  # [1, 2, 2]: errors 5 and 100 (masked)
    gt = torch.tensor([[[0.0, 0.0], [100.0, 0.0]]])
    mask = torch.tensor([[True, False]])
    assert float(masked_l2(pred, gt, mask)) == 5.0
    assert float(masked_l2(pred, gt, mask, squared=True)) == 25.0


@pytest.mark.parametrize("squared", [False, True])
@pytest.mark.parametrize("weighted", [False, True])
def test_variety_loss_matches_reference(data: tuple, squared: bool, weighted: bool) -> None:
    pred, gt, mask, weight = data
    w = weight if weighted else None
    got = variety_loss(pred, gt, mask, w, squared=squared)
    per: list[float | None] = []
    for i in range(5):
        p, g, m = pred[i].numpy(), gt[i].numpy(), mask[i].numpy()
        ades = [ref_sample_loss(p[k], g, m, False) for k in range(4)]
        if ades[0] is None:
            per.append(None)
            continue
        best = int(np.argmin(ades))  # the mode is chosen by ADE, whatever is penalised
        per.append(ref_sample_loss(p[best], g, m, squared))
    assert float(got) == pytest.approx(ref_batch(per, None if w is None else w.numpy()), rel=1e-12)


def test_variety_with_one_mode_is_masked_l2(data: tuple) -> None:
    pred, gt, mask, weight = data
    torch.testing.assert_close(variety_loss(pred[:, :1], gt, mask, weight), masked_l2(pred[:, 0], gt, mask, weight))


def test_no_gradient_through_masked_steps_and_none_nan_at_zero_error() -> None:
    gt = torch.zeros(2, 3, 2)
    pred = torch.zeros(2, 3, 2, requires_grad=True)  # zero error: the norm's gradient must not be NaN
    mask = torch.tensor([[True, False, True], [False, False, False]])
    masked_l2(pred + 0.0, gt, mask).backward()
    assert torch.isfinite(pred.grad).all()
    pred2 = torch.ones(2, 3, 2, requires_grad=True)
    masked_l2(pred2, gt, mask).backward()
    assert torch.all(pred2.grad[~mask] == 0) and torch.all(pred2.grad[mask] != 0)


def test_shape_errors_are_clear() -> None:
    with pytest.raises(ValueError, match="mask"):
        masked_l2(torch.zeros(2, 6, 2), torch.zeros(2, 6, 2), torch.ones(2, 5, dtype=torch.bool))
    with pytest.raises(ValueError, match="weight"):
        masked_l2(torch.zeros(2, 6, 2), torch.zeros(2, 6, 2), torch.ones(2, 6, dtype=torch.bool), torch.ones(3))
    with pytest.raises(ValueError, match="K"):
        variety_loss(torch.zeros(2, 6, 2), torch.zeros(2, 6, 2), torch.ones(2, 6, dtype=torch.bool))
