"""Training losses as pure functions (paper section III-C).

- :func:`masked_l2`: the deterministic decoder's loss, "the l2 loss between predicted 2D positions and the
  ground truth" at each valid future step.
- :func:`variety_loss`: the stochastic decoder's best-of-K ("variety") loss of Social GAN (Gupta et al. 2018),
  which the paper cites: only the mode closest to the ground truth (lowest masked ADE) is penalised.

Conventions:

- "l2" is read as the Euclidean distance ``||pred - gt||_2`` per step (m), not its square: its batch mean is
  exactly the ADE that the benchmark reports, and it is less dominated by a few large errors. ``squared=True``
  gives the squared distance (m^2) instead.
- A sample's loss is the mean over its valid future steps; the batch loss is the (optionally weighted) mean over
  the samples with at least one valid step: ``sum_b w_b l_b / #valid``. Weights are *not* renormalised, so the
  loss is an unbiased estimate of ``E[w l]``; per-type weights (the paper's pedestrian-weighted model) should have
  mean about 1 over the training set to keep the learning rate meaningful.
"""

from __future__ import annotations

import torch


def _check(pred: torch.Tensor, target: torch.Tensor, mask: torch.Tensor, weight: torch.Tensor | None) -> None:
    b, tf = target.shape[0], target.shape[1]
    if target.shape != (b, tf, 2) or pred.shape[0] != b or pred.shape[-2:] != (tf, 2):
        raise ValueError(f"pred {list(pred.shape)} and target {list(target.shape)} must be [B, (K,) Tf, 2]")
    if mask.shape != (b, tf):
        raise ValueError(f"mask must be [B, Tf] = {[b, tf]}, got {list(mask.shape)}")
    if weight is not None and weight.shape != (b,):
        raise ValueError(f"weight must be [B] = {[b]}, got {list(weight.shape)}")


def step_errors(pred: torch.Tensor, target: torch.Tensor, mask: torch.Tensor, squared: bool = False) -> torch.Tensor:
    """Per-step displacement errors, zero at masked steps.

    Args:
        pred: [B, ..., Tf, 2] predicted positions (m); any mode dimensions sit between B and Tf.
        target: [B, Tf, 2] ground-truth positions (m).
        mask: [B, Tf] bool, valid steps.
        squared: squared distance (m^2) instead of distance (m).

    Returns:
        [B, ..., Tf] errors.
    """
    extra = pred.dim() - target.dim()
    shape = (target.shape[0],) + (1,) * extra + tuple(target.shape[1:])
    m = mask.view(shape[:-1])  # [B, 1.., Tf]
    diff = torch.where(m.unsqueeze(-1), pred - target.view(shape), 0.0)  # [B, ..., Tf, 2]
    if squared:
        return (diff**2).sum(-1)  # [B, ..., Tf]
    return torch.linalg.vector_norm(diff, dim=-1)  # [B, ..., Tf] (its gradient at 0 is 0)


def _reduce(per_sample: torch.Tensor, valid: torch.Tensor, weight: torch.Tensor | None) -> torch.Tensor:
    if weight is not None:
        per_sample = per_sample * weight.to(per_sample.dtype)
    return per_sample.sum() / valid.sum().clamp_min(1)


def masked_l2(
    pred: torch.Tensor,
    target: torch.Tensor,
    mask: torch.Tensor,
    weight: torch.Tensor | None = None,
    squared: bool = False,
) -> torch.Tensor:
    """Masked L2 loss of one predicted trajectory per sample.

    Args:
        pred: [B, Tf, 2] predicted positions (m).
        target: [B, Tf, 2] ground-truth positions (m).
        mask: [B, Tf] bool, valid future steps.
        weight: [B] per-sample weights (e.g. per agent type), or None for 1.
        squared: squared distance (m^2) instead of distance (m).

    Returns:
        Scalar: weighted mean over samples with a valid step of their mean error over valid steps.
    """
    _check(pred, target, mask, weight)
    err = step_errors(pred, target, mask, squared)  # [B, Tf]
    n = mask.sum(dim=1)  # [B]
    per_sample = err.sum(dim=1) / n.clamp_min(1)  # [B]
    return _reduce(per_sample, n > 0, weight)


def variety_loss(
    pred: torch.Tensor,
    target: torch.Tensor,
    mask: torch.Tensor,
    weight: torch.Tensor | None = None,
    squared: bool = False,
) -> torch.Tensor:
    """Best-of-K (variety) loss: the masked loss of the mode with the lowest masked ADE, per sample.

    Args:
        pred: [B, K, Tf, 2] K predicted trajectories per sample (m).
        target: [B, Tf, 2] ground-truth positions (m).
        mask: [B, Tf] bool, valid future steps.
        weight: [B] per-sample weights, or None for 1.
        squared: penalise the chosen mode's squared distance (m^2); the mode is chosen by ADE either way.

    Returns:
        Scalar: weighted mean over samples with a valid step of the best mode's mean error over valid steps.
    """
    _check(pred, target, mask, weight)
    if pred.dim() != 4:
        raise ValueError(f"variety_loss needs pred [B, K, Tf, 2], got {list(pred.shape)}")
    n = mask.sum(dim=1).clamp_min(1).unsqueeze(1)  # [B, 1]
    ade = step_errors(pred, target, mask).sum(dim=2) / n  # [B, K]
    best = ade.argmin(dim=1)  # [B]
    if squared:
        chosen = step_errors(pred, target, mask, squared=True).sum(dim=2) / n  # [B, K]
    else:
        chosen = ade
    per_sample = chosen.gather(1, best.unsqueeze(1)).squeeze(1)  # [B]
    return _reduce(per_sample, mask.any(dim=1), weight)
