"""What every metric family here shares: the one ``update`` contract, its input checks, the choice of the scored
mode, the float64 sum/count states, and the table of a dataset's metric classes.

Every metric takes ``update(pred, target, mask, agent_type, prob=None)`` (the per-window ones also ``group``), so
that any of them can live in one ``MetricCollection`` (see :func:`ust_bench.metrics.build_metrics`). Deterministic
metrics (ADE, FDE, WSADE, WSFDE, RMSE) score the most likely mode: the argmax of ``prob`` (the first on ties), or
mode 0 without probabilities; never the best of K.
"""

from __future__ import annotations

from typing import Any, Final

import torch
from torch import Tensor
from torchmetrics import Metric

from ust_bench.data.spec import NUM_AGENT_TYPES, MetricClasses

# Sums are kept in float64: a test set has millions of (object, step) errors.
_SUM_DTYPE: Final = torch.float64


def _check_inputs(pred: Tensor, target: Tensor, mask: Tensor, agent_type: Tensor | None, prob: Tensor | None) -> None:
    """Raise ``ValueError`` unless the shapes and dtypes follow the shared update contract."""
    if pred.dim() != 4 or pred.shape[-1] != 2:
        raise ValueError(f"pred must be [B, K, Tf, 2], got {tuple(pred.shape)}")
    b, k, tf, _ = pred.shape
    if k < 1 or tf < 1:
        raise ValueError(f"pred needs at least one mode and one step, got {tuple(pred.shape)}")
    if tuple(target.shape) != (b, tf, 2):
        raise ValueError(f"target must be [B, Tf, 2] = {(b, tf, 2)} to match pred, got {tuple(target.shape)}")
    if tuple(mask.shape) != (b, tf):
        raise ValueError(f"mask must be [B, Tf] = {(b, tf)}, got {tuple(mask.shape)}")
    if mask.dtype != torch.bool:
        raise ValueError(f"mask must be bool, got {mask.dtype}")
    if not pred.is_floating_point() or not target.is_floating_point():
        raise ValueError(f"pred and target must be floating point, got {pred.dtype} and {target.dtype}")
    if agent_type is not None:
        if tuple(agent_type.shape) != (b,):
            raise ValueError(f"agent_type must be [B] = {(b,)}, got {tuple(agent_type.shape)}")
        if agent_type.is_floating_point() or agent_type.dtype == torch.bool:
            raise ValueError(f"agent_type must be an integer tensor, got {agent_type.dtype}")
        if bool(((agent_type < 0) | (agent_type >= NUM_AGENT_TYPES)).any()):
            raise ValueError(f"agent_type codes must lie in [0, {NUM_AGENT_TYPES}), got {agent_type.unique().tolist()}")
    if prob is not None and tuple(prob.shape) != (b, k):
        raise ValueError(f"prob must be [B, K] = {(b, k)}, got {tuple(prob.shape)}")


def _mode_order(prob: Tensor | None, batch: int, modes: int, device: torch.device) -> Tensor:
    """[B, K] int64 mode indices, most likely first (stable descending sort), or 0..K-1 without ``prob``."""
    if prob is None:
        return torch.arange(modes, device=device).expand(batch, modes)  # [B, K]
    return torch.sort(prob, dim=1, descending=True, stable=True).indices  # [B, K]


def _most_likely(pred: Tensor, prob: Tensor | None) -> Tensor:
    """[B, Tf, 2] the most likely mode of ``pred`` [B, K, Tf, 2] (first on ties; mode 0 without ``prob``)."""
    b, k, tf, _ = pred.shape
    best = _mode_order(prob, b, k, pred.device)[:, 0]  # [B]
    return pred[torch.arange(b, device=pred.device), best]  # [B, Tf, 2]


def _step_errors(pred: Tensor, target: Tensor, prob: Tensor | None) -> Tensor:
    """[B, Tf] float64 Euclidean error (m) of the most likely mode at every step."""
    diff = _most_likely(pred, prob).to(_SUM_DTYPE) - target.to(_SUM_DTYPE)  # [B, Tf, 2]
    return torch.linalg.vector_norm(diff, dim=-1)  # [B, Tf]


def _scored_steps(mask: Tensor, final: bool) -> Tensor:
    """[B, Tf] bool: the steps that enter ADE (all valid ones) or FDE (the last step, where valid)."""
    if not final:
        return mask
    last = torch.zeros_like(mask)  # [B, Tf]
    last[:, -1] = mask[:, -1]
    return last


def _mean_compute(total: Tensor, count: Tensor) -> Tensor:
    """Mean error (m); NaN where nothing was counted."""
    return total / count.to(total.dtype)


# ---------------------------------------------------------------------------------------------------------------
# Metric classes (a dataset's ``DatasetSpec.metric_classes``)
# ---------------------------------------------------------------------------------------------------------------


def _class_names(classes: MetricClasses) -> tuple[str, ...]:
    """The class names in the order of the per-class states."""
    return tuple(classes)


def _class_weights(classes: MetricClasses) -> tuple[float, ...]:
    """The weight of each class in the weighted sums, in :func:`_class_names` order."""
    return tuple(w for _, w in classes.values())


def _class_table(classes: MetricClasses) -> Tensor:
    """[NUM_AGENT_TYPES] int64 table: canonical AgentType code -> index into the class names, or -1 if unscored."""
    table = torch.full((NUM_AGENT_TYPES,), -1, dtype=torch.long)
    for c, (types, _) in enumerate(classes.values()):
        table[list(types)] = c
    return table


def _check_classes(classes: MetricClasses | None, needed_by: str) -> MetricClasses:
    """``classes`` when it names at least one class, else ``ValueError`` naming who needs them."""
    if not classes:
        raise ValueError(f"{needed_by} needs the dataset's metric classes (classes=spec.metric_classes), got none")
    return classes


class _SumCount(Metric):
    """The states every pooled mean here shares: one float64 error sum and one count, summed across processes;
    ``compute`` is their ratio (NaN if nothing was counted). Subclasses validate their options and ``update``."""

    is_differentiable: bool = False
    higher_is_better: bool = False
    full_state_update: bool = False

    total: Tensor
    count: Tensor

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.add_state("total", default=torch.tensor(0.0, dtype=_SUM_DTYPE), dist_reduce_fx="sum")
        self.add_state("count", default=torch.tensor(0, dtype=torch.long), dist_reduce_fx="sum")

    def _add(self, total: Tensor, count: Tensor) -> None:
        self.total += total.to(_SUM_DTYPE)
        self.count += count

    def compute(self) -> Tensor:
        """Scalar float64 mean error in metres (NaN if nothing was counted)."""
        return _mean_compute(self.total, self.count)
