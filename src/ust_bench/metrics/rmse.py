"""RMSE per future step (NGSIM, paper Table III; nachiket92/conv-social-pooling ``maskedMSETest``): for each
future step, sqrt(sum of squared Euclidean errors / number of valid samples) of the most likely mode, pooled over
the whole set.
"""

from __future__ import annotations

from typing import Any

import torch
from torch import Tensor
from torchmetrics import Metric

from ust_bench.metrics.base import _SUM_DTYPE, _check_inputs, _most_likely

__all__ = ["RMSEPerStep", "rmse_per_step"]


def _rmse_update(pred: Tensor, target: Tensor, mask: Tensor, prob: Tensor | None) -> tuple[Tensor, Tensor]:
    """Per-step sums of squared errors (m^2) and valid counts: ([Tf] float64, [Tf] int64)."""
    _check_inputs(pred, target, mask, None, prob)
    diff = _most_likely(pred, prob).to(_SUM_DTYPE) - target.to(_SUM_DTYPE)  # [B, Tf, 2]
    sq = torch.where(mask, diff.square().sum(dim=-1), 0.0)  # [B, Tf]
    return sq.sum(dim=0), mask.sum(dim=0)


def _rmse_compute(total: Tensor, count: Tensor) -> Tensor:
    """[Tf] float64 RMSE (m) per step; NaN at a step with no valid sample."""
    return torch.sqrt(total / count.to(total.dtype))


def rmse_per_step(
    pred: Tensor,
    target: Tensor,
    mask: Tensor,
    agent_type: Tensor | None = None,
    prob: Tensor | None = None,
) -> Tensor:
    """RMSE (m) of the most likely mode at each future step, pooled over samples (conv-social-pooling).

    Args:
        pred: [B, K, Tf, 2] predicted positions (m).
        target: [B, Tf, 2] ground-truth positions (m).
        mask: [B, Tf] bool, valid future steps.
        agent_type: [B], unused; accepted for the shared signature.
        prob: [B, K] mode probabilities, or None (mode 0 is scored).

    Returns:
        [Tf] float64 sqrt(sum of squared errors / valid count) per step.
    """
    return _rmse_compute(*_rmse_update(pred, target, mask, prob))


class RMSEPerStep(Metric):
    """RMSE (m) per future step of the most likely mode, pooled over the whole set (conv-social-pooling).

    ``compute()`` returns [Tf] (NGSIM's table reports the steps of whole seconds).

    Args:
        fut_steps: Tf, the number of predicted steps (``DatasetSpec.fut_steps``); fixes the state shapes.
        kwargs: passed to ``torchmetrics.Metric``.
    """

    is_differentiable: bool = False
    higher_is_better: bool = False
    full_state_update: bool = False

    total: Tensor
    count: Tensor

    def __init__(self, fut_steps: int, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        if not isinstance(fut_steps, int) or fut_steps < 1:
            raise ValueError(f"fut_steps must be a positive int, got {fut_steps!r}")
        self.fut_steps = fut_steps
        self.add_state("total", default=torch.zeros(fut_steps, dtype=_SUM_DTYPE), dist_reduce_fx="sum")
        self.add_state("count", default=torch.zeros(fut_steps, dtype=torch.long), dist_reduce_fx="sum")

    def update(
        self, pred: Tensor, target: Tensor, mask: Tensor, agent_type: Tensor, prob: Tensor | None = None
    ) -> None:
        """Accumulate one batch; shapes as in ``rmse_per_step`` with Tf == ``fut_steps``."""
        if pred.dim() == 4 and pred.shape[2] != self.fut_steps:
            raise ValueError(f"pred has Tf={pred.shape[2]} steps, this metric was built for {self.fut_steps}")
        total, count = _rmse_update(pred, target, mask, prob)
        self.total += total
        self.count += count

    def compute(self) -> Tensor:
        """[Tf] float64 RMSE (m) per step; NaN at a step with no valid sample."""
        return _rmse_compute(self.total, self.count)
