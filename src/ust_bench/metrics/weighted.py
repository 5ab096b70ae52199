"""Per-class pooled ADE / FDE and their weighted sums, the ApolloScape leaderboard's WSADE / WSFDE (paper section
IV-A, ApolloScapeAuto/dataset-api ``trajectory_prediction/evaluation.py``).

WSADE = sum over classes c of w_c * ADE_c, with the classes and weights of the dataset's metric classes
(``DatasetSpec.metric_classes``, given as ``classes``; ApolloScape's: vehicle = types 1+2, 0.20; pedestrian = 3,
0.58; bicycle = 4, 0.22); other types (OTHER 5, UNKNOWN 0) are ignored. Errors are pooled per class over every valid
(object, step) pair, FDE at the last step where valid, as in :mod:`ust_bench.metrics.displacement`. A class with no
valid error gives NaN for that class and for the weighted sum (the official script would divide by zero).
"""

from __future__ import annotations

from typing import Any

import torch
from torch import Tensor
from torchmetrics import Metric

from ust_bench.data.spec import MetricClasses
from ust_bench.metrics.base import (
    _SUM_DTYPE,
    _check_classes,
    _check_inputs,
    _class_names,
    _class_table,
    _class_weights,
    _mean_compute,
    _scored_steps,
    _step_errors,
)

__all__ = ["WeightedADE", "WeightedFDE", "per_class_ade", "per_class_fde", "weighted_ade", "weighted_fde"]


def _class_displacement_update(
    pred: Tensor,
    target: Tensor,
    mask: Tensor,
    agent_type: Tensor,
    prob: Tensor | None,
    final: bool,
    classes: MetricClasses,
) -> tuple[Tensor, Tensor]:
    """Per-class error sums and counts, classes in ``classes`` order.

    Returns:
        ([C] float64 sums of errors in m, [C] int64 counts).
    """
    _check_inputs(pred, target, mask, agent_type, prob)
    cls = _class_table(classes).to(agent_type.device)[agent_type]  # [B], -1 for unscored types
    scored = _scored_steps(mask, final) & (cls >= 0)[:, None]  # [B, Tf]
    err = torch.where(scored, _step_errors(pred, target, prob), 0.0)  # [B, Tf]
    n = len(classes)
    idx = cls.clamp(min=0)  # [B]; unscored samples add zeros to class 0
    total = torch.zeros(n, dtype=_SUM_DTYPE, device=pred.device).index_add_(0, idx, err.sum(dim=1))  # [C]
    count = torch.zeros(n, dtype=torch.long, device=pred.device).index_add_(0, idx, scored.sum(dim=1))  # [C]
    return total, count


def _per_class_compute(total: Tensor, count: Tensor, classes: MetricClasses) -> dict[str, Tensor]:
    """Class name -> scalar float64 mean error (m), NaN for a class with no error counted."""
    means = _mean_compute(total, count)  # [C]
    return {name: means[c] for c, name in enumerate(_class_names(classes))}


def _weighted_compute(total: Tensor, count: Tensor, classes: MetricClasses) -> Tensor:
    """sum_c w_c * mean_c (m); NaN when any class has no error counted."""
    weights = torch.tensor(_class_weights(classes), dtype=total.dtype, device=total.device)  # [C]
    return (weights * _mean_compute(total, count)).sum()


def per_class_ade(
    pred: Tensor,
    target: Tensor,
    mask: Tensor,
    agent_type: Tensor,
    prob: Tensor | None = None,
    *,
    classes: MetricClasses,
) -> dict[str, Tensor]:
    """ADE (m) per metric class, pooled over (object, step) pairs; shapes as in ``ade``.

    Args:
        classes: the dataset's metric classes (``DatasetSpec.metric_classes``).
    """
    classes = _check_classes(classes, "per_class_ade")
    return _per_class_compute(
        *_class_displacement_update(pred, target, mask, agent_type, prob, False, classes), classes
    )


def per_class_fde(
    pred: Tensor,
    target: Tensor,
    mask: Tensor,
    agent_type: Tensor,
    prob: Tensor | None = None,
    *,
    classes: MetricClasses,
) -> dict[str, Tensor]:
    """FDE (m) per metric class at the last step, where valid; shapes as in ``ade``, ``classes`` as in
    ``per_class_ade``."""
    classes = _check_classes(classes, "per_class_fde")
    return _per_class_compute(*_class_displacement_update(pred, target, mask, agent_type, prob, True, classes), classes)


def weighted_ade(
    pred: Tensor,
    target: Tensor,
    mask: Tensor,
    agent_type: Tensor,
    prob: Tensor | None = None,
    *,
    classes: MetricClasses,
) -> Tensor:
    """Weighted ADE (m) = sum_c w_c ADE_c; ApolloScape's WSADE = 0.20 ADE_vehicle + 0.58 ADE_pedestrian +
    0.22 ADE_bicycle. Shapes as in ``ade``, ``classes`` as in ``per_class_ade``.

    Returns:
        Scalar float64; NaN if a class has no valid step.
    """
    classes = _check_classes(classes, "weighted_ade")
    return _weighted_compute(*_class_displacement_update(pred, target, mask, agent_type, prob, False, classes), classes)


def weighted_fde(
    pred: Tensor,
    target: Tensor,
    mask: Tensor,
    agent_type: Tensor,
    prob: Tensor | None = None,
    *,
    classes: MetricClasses,
) -> Tensor:
    """Weighted FDE (m), ApolloScape's WSFDE: the weighted sum of per-class FDE at the last step; args as
    ``weighted_ade``."""
    classes = _check_classes(classes, "weighted_fde")
    return _weighted_compute(*_class_displacement_update(pred, target, mask, agent_type, prob, True, classes), classes)


class _ClassPooledDisplacement(Metric):
    """Shared body of WSADE and WSFDE: [C] float64 error sums and [C] counts."""

    is_differentiable: bool = False
    higher_is_better: bool = False
    full_state_update: bool = False
    _final: bool = False

    total: Tensor
    count: Tensor

    def __init__(self, classes: MetricClasses, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.classes = _check_classes(classes, type(self).__name__)
        n = len(self.classes)
        self.add_state("total", default=torch.zeros(n, dtype=_SUM_DTYPE), dist_reduce_fx="sum")
        self.add_state("count", default=torch.zeros(n, dtype=torch.long), dist_reduce_fx="sum")

    def update(
        self, pred: Tensor, target: Tensor, mask: Tensor, agent_type: Tensor, prob: Tensor | None = None
    ) -> None:
        """Accumulate one batch; shapes as in ``ade``."""
        total, count = _class_displacement_update(pred, target, mask, agent_type, prob, self._final, self.classes)
        self.total += total
        self.count += count

    def compute(self) -> Tensor:
        """Scalar float64 weighted error (m); NaN if any class has no error counted."""
        return _weighted_compute(self.total, self.count, self.classes)

    def compute_per_class(self) -> dict[str, Tensor]:
        """Class name -> scalar float64 error (m); NaN for a class with no error. Synced across processes."""
        with self.sync_context(should_sync=self._to_sync, should_unsync=self._should_unsync):
            return _per_class_compute(self.total.clone(), self.count.clone(), self.classes)


class WeightedADE(_ClassPooledDisplacement):
    """Weighted ADE (m), ApolloScape's WSADE: per-class ADE pooled over all (object, frame) pairs, weighted
    0.20/0.58/0.22 there.

    Types outside ``classes`` (ApolloScape: OTHER, UNKNOWN) are ignored. ``compute_per_class()`` gives ADE per
    class (ADE_vehicle, ADE_pedestrian and ADE_bicycle). A class with no valid step is NaN, and so is the weighted
    sum.

    Args:
        classes: the dataset's metric classes (``DatasetSpec.metric_classes``).
        kwargs: passed to ``torchmetrics.Metric``.
    """

    _final = False


class WeightedFDE(_ClassPooledDisplacement):
    """Weighted FDE (m), ApolloScape's WSFDE: per-class FDE at the last step (where valid), weighted like
    ``WeightedADE``.

    ``compute_per_class()`` gives FDE per class. NaN conventions and args as ``WeightedADE``.
    """

    _final = True
