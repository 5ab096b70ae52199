"""Best-of-K metrics with argoverse-api semantics: minADE, minFDE and miss rate (paper Table II;
``argoverse/evaluation/eval_forecasting.py``).

With probabilities, modes are sorted by descending probability with a stable sort and the first ``k`` kept; without,
the first ``k`` in the order given. The best mode is the one with the lowest FDE, the first one winning ties;
minADE is **that mode's** ADE (not the minimum ADE over modes); a miss is minFDE > ``miss_threshold`` (2.0 m). All
three are plain means over sequences. Argoverse futures are complete; where the last future step is masked, FDE is
taken at the sample's last *valid* step and ADE averages its valid steps. Samples with no valid future step are not
counted.
"""

from __future__ import annotations

from typing import Any, Final

import torch
from torch import Tensor

from ust_bench.metrics.base import _SUM_DTYPE, _check_inputs, _mean_compute, _mode_order, _SumCount

__all__ = ["DEFAULT_K", "DEFAULT_MISS_THRESHOLD", "MinADE", "MinFDE", "MissRate", "min_ade", "min_fde", "miss_rate"]

#: argoverse-api's leaderboard setting: K = 6 modes, miss if minFDE > 2.0 m.
DEFAULT_K: Final[int] = 6
DEFAULT_MISS_THRESHOLD: Final[float] = 2.0


def _first_argmin(values: Tensor) -> Tensor:
    """[B] index of the minimum over the last dim of ``values`` [B, K]; the lowest index wins ties."""
    k = values.shape[-1]
    idx = torch.arange(k, device=values.device).expand_as(values)  # [B, K]
    is_min = values == values.min(dim=-1, keepdim=True).values  # [B, K]
    return torch.where(is_min, idx, k).min(dim=-1).values  # [B]


def _min_k_update(
    pred: Tensor, target: Tensor, mask: Tensor, prob: Tensor | None, k: int, miss_threshold: float
) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """Sums over sequences of minADE, minFDE and misses, and the number of sequences counted.

    Returns:
        (float64 sum of minADE in m, float64 sum of minFDE in m, int64 misses, int64 sequences).
    """
    _check_inputs(pred, target, mask, None, prob)
    b, modes, tf, _ = pred.shape
    keep = min(k, modes)
    order = _mode_order(prob, b, modes, pred.device)[:, :keep]  # [B, k]
    rows = torch.arange(b, device=pred.device)[:, None]  # [B, 1]
    cand = pred[rows, order].to(_SUM_DTYPE)  # [B, k, Tf, 2]
    err = torch.linalg.vector_norm(cand - target.to(_SUM_DTYPE)[:, None], dim=-1)  # [B, k, Tf]
    steps = torch.arange(tf, device=pred.device)  # [Tf]
    last = torch.where(mask, steps, -1).max(dim=1).values  # [B], last valid step, -1 if none
    counted = last >= 0  # [B]
    at_last = last.clamp(min=0)[:, None, None].expand(b, keep, 1)  # [B, k, 1]
    fde_k = err.gather(2, at_last).squeeze(2)  # [B, k]
    n_valid = mask.sum(dim=1).clamp(min=1).to(_SUM_DTYPE)  # [B]
    ade_k = torch.where(mask[:, None], err, 0.0).sum(dim=-1) / n_valid[:, None]  # [B, k]
    best = _first_argmin(fde_k)[:, None]  # [B, 1]
    min_fde = fde_k.gather(1, best).squeeze(1)  # [B]
    min_ade = ade_k.gather(1, best).squeeze(1)  # [B]
    zero = torch.zeros_like(min_fde)
    return (
        torch.where(counted, min_ade, zero).sum(),
        torch.where(counted, min_fde, zero).sum(),
        (counted & (min_fde > miss_threshold)).sum(),
        counted.sum(),
    )


def _check_k(k: int, miss_threshold: float) -> None:
    if not isinstance(k, int) or k < 1:
        raise ValueError(f"k must be a positive int, got {k!r}")
    if not miss_threshold >= 0:
        raise ValueError(f"miss_threshold must be >= 0 m, got {miss_threshold!r}")


def min_ade(
    pred: Tensor,
    target: Tensor,
    mask: Tensor,
    agent_type: Tensor | None = None,
    prob: Tensor | None = None,
    k: int = DEFAULT_K,
) -> Tensor:
    """argoverse-api minADE (m): ADE of the mode with the lowest FDE among the top ``k``, mean over sequences.

    Args:
        pred: [B, K, Tf, 2] predicted positions (m).
        target: [B, Tf, 2] ground-truth positions (m).
        mask: [B, Tf] bool, valid future steps.
        agent_type: [B], unused; accepted for the shared signature.
        prob: [B, K] mode probabilities, or None (the first ``k`` modes are kept).
        k: modes kept (the leaderboard uses 6; K = 1 is also reported).

    Returns:
        Scalar float64; NaN if no sequence has a valid step.
    """
    _check_k(k, DEFAULT_MISS_THRESHOLD)
    s_ade, _, _, n = _min_k_update(pred, target, mask, prob, k, DEFAULT_MISS_THRESHOLD)
    return _mean_compute(s_ade, n)


def min_fde(
    pred: Tensor,
    target: Tensor,
    mask: Tensor,
    agent_type: Tensor | None = None,
    prob: Tensor | None = None,
    k: int = DEFAULT_K,
) -> Tensor:
    """argoverse-api minFDE (m): lowest FDE among the top ``k`` modes, mean over sequences; args as ``min_ade``."""
    _check_k(k, DEFAULT_MISS_THRESHOLD)
    _, s_fde, _, n = _min_k_update(pred, target, mask, prob, k, DEFAULT_MISS_THRESHOLD)
    return _mean_compute(s_fde, n)


def miss_rate(
    pred: Tensor,
    target: Tensor,
    mask: Tensor,
    agent_type: Tensor | None = None,
    prob: Tensor | None = None,
    k: int = DEFAULT_K,
    miss_threshold: float = DEFAULT_MISS_THRESHOLD,
) -> Tensor:
    """argoverse-api miss rate: fraction of sequences with minFDE > ``miss_threshold`` (m); args as ``min_ade``."""
    _check_k(k, miss_threshold)
    _, _, misses, n = _min_k_update(pred, target, mask, prob, k, miss_threshold)
    return _mean_compute(misses.to(_SUM_DTYPE), n)


class _MinK(_SumCount):
    """Shared body of the best-of-K metrics: a mean over sequences."""

    def __init__(self, k: int = DEFAULT_K, miss_threshold: float = DEFAULT_MISS_THRESHOLD, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        _check_k(k, miss_threshold)
        self.k = k
        self.miss_threshold = miss_threshold

    def _pick(self, parts: tuple[Tensor, Tensor, Tensor, Tensor]) -> Tensor:
        raise NotImplementedError

    def update(
        self, pred: Tensor, target: Tensor, mask: Tensor, agent_type: Tensor, prob: Tensor | None = None
    ) -> None:
        """Accumulate one batch; shapes as in ``min_ade`` (``agent_type`` is unused)."""
        parts = _min_k_update(pred, target, mask, prob, self.k, self.miss_threshold)
        self._add(self._pick(parts), parts[3])


class MinADE(_MinK):
    """argoverse-api minADE (m): the ADE of the mode with the lowest FDE among the top ``k``, mean over sequences.

    Args:
        k: modes kept, by descending probability (stable) or in the given order without ``prob``.
        kwargs: passed to ``torchmetrics.Metric``.
    """

    def __init__(self, k: int = DEFAULT_K, **kwargs: Any) -> None:
        super().__init__(k=k, **kwargs)

    def _pick(self, parts: tuple[Tensor, Tensor, Tensor, Tensor]) -> Tensor:
        return parts[0]


class MinFDE(_MinK):
    """argoverse-api minFDE (m): the lowest FDE among the top ``k`` modes, mean over sequences; args as ``MinADE``."""

    def __init__(self, k: int = DEFAULT_K, **kwargs: Any) -> None:
        super().__init__(k=k, **kwargs)

    def _pick(self, parts: tuple[Tensor, Tensor, Tensor, Tensor]) -> Tensor:
        return parts[1]


class MissRate(_MinK):
    """argoverse-api miss rate: fraction of sequences whose minFDE over the top ``k`` exceeds ``miss_threshold``.

    Args:
        k: modes kept, as in ``MinADE``.
        miss_threshold: metres; the official baseline uses 2.0.
        kwargs: passed to ``torchmetrics.Metric``.
    """

    def _pick(self, parts: tuple[Tensor, Tensor, Tensor, Tensor]) -> Tensor:
        return parts[2]
