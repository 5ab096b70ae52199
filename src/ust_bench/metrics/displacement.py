"""ADE and FDE of the most likely mode, optionally restricted to one metric class (paper section IV-A).

Conventions (ApolloScapeAuto/dataset-api ``trajectory_prediction/evaluation.py``): errors are Euclidean distances
in metres, pooled over every valid (sample, future step) pair, not averaged per agent first. FDE pools the errors at
the *last future step* (index ``Tf - 1``) of the samples whose last step is valid, as the official script scores
only the objects present in the 6th frame of each block. ``agent_class`` restricts either to one class of the
dataset's metric classes (``DatasetSpec.metric_classes``, given as ``classes``).
"""

from __future__ import annotations

from typing import Any

import torch
from torch import Tensor

from ust_bench.data.spec import MetricClasses
from ust_bench.metrics.base import (
    _check_classes,
    _check_inputs,
    _class_names,
    _class_table,
    _mean_compute,
    _scored_steps,
    _step_errors,
    _SumCount,
)

__all__ = ["ADE", "FDE", "ade", "fde"]


def _displacement_update(
    pred: Tensor,
    target: Tensor,
    mask: Tensor,
    agent_type: Tensor | None,
    prob: Tensor | None,
    agent_class: str | None,
    final: bool,
    classes: MetricClasses | None = None,
) -> tuple[Tensor, Tensor]:
    """Sum and count of the pooled errors of ADE (``final=False``) or FDE (``final=True``).

    Returns:
        (float64 scalar sum of errors in m, int64 scalar number of errors).
    """
    _check_inputs(pred, target, mask, agent_type, prob)
    scored = _scored_steps(mask, final)  # [B, Tf]
    if agent_class is not None:
        if agent_type is None:
            raise ValueError(f"agent_class={agent_class!r} needs agent_type")
        classes = _check_classes(classes, f"agent_class={agent_class!r}")
        in_class = _class_table(classes).to(agent_type.device)[agent_type] == _class_names(classes).index(agent_class)
        scored = scored & in_class[:, None]  # [B, Tf]
    err = _step_errors(pred, target, prob)  # [B, Tf]
    # torch.where, not err * mask: a NaN predicted for a masked step must not leak into the sum.
    total = torch.where(scored, err, torch.zeros_like(err)).sum()
    return total, scored.sum()


def _check_class(agent_class: str | None, classes: MetricClasses | None) -> None:
    if agent_class is None:
        return
    classes = _check_classes(classes, f"agent_class={agent_class!r}")
    if agent_class not in classes:
        raise ValueError(f"agent_class must be one of {sorted(classes)} or None, got {agent_class!r}")


def ade(
    pred: Tensor,
    target: Tensor,
    mask: Tensor,
    agent_type: Tensor | None = None,
    prob: Tensor | None = None,
    agent_class: str | None = None,
    classes: MetricClasses | None = None,
) -> Tensor:
    """Average displacement error of the most likely mode, pooled over all valid (sample, step) pairs.

    Args:
        pred: [B, K, Tf, 2] predicted positions (m).
        target: [B, Tf, 2] ground-truth positions (m).
        mask: [B, Tf] bool, valid future steps.
        agent_type: [B] canonical AgentType codes; needed only with ``agent_class``.
        prob: [B, K] mode probabilities, or None (mode 0 is scored).
        agent_class: restrict to one class of ``classes``, or None for all samples.
        classes: the dataset's metric classes (``DatasetSpec.metric_classes``); needed only with ``agent_class``.

    Returns:
        Scalar float64 ADE in metres; NaN if no step is valid.
    """
    _check_class(agent_class, classes)
    return _mean_compute(
        *_displacement_update(pred, target, mask, agent_type, prob, agent_class, final=False, classes=classes)
    )


def fde(
    pred: Tensor,
    target: Tensor,
    mask: Tensor,
    agent_type: Tensor | None = None,
    prob: Tensor | None = None,
    agent_class: str | None = None,
    classes: MetricClasses | None = None,
) -> Tensor:
    """Final displacement error of the most likely mode at the last future step, over samples where it is valid.

    Args: as ``ade``.

    Returns:
        Scalar float64 FDE in metres; NaN if no sample has a valid last step.
    """
    _check_class(agent_class, classes)
    return _mean_compute(
        *_displacement_update(pred, target, mask, agent_type, prob, agent_class, final=True, classes=classes)
    )


class _PooledDisplacement(_SumCount):
    """Shared body of ADE and FDE: errors pooled over valid (sample, step) pairs."""

    _final: bool = False

    def __init__(self, agent_class: str | None = None, classes: MetricClasses | None = None, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        _check_class(agent_class, classes)
        self.agent_class = agent_class
        self.classes = classes

    def update(
        self, pred: Tensor, target: Tensor, mask: Tensor, agent_type: Tensor, prob: Tensor | None = None
    ) -> None:
        """Accumulate one batch; shapes as in ``ade``."""
        self._add(
            *_displacement_update(pred, target, mask, agent_type, prob, self.agent_class, self._final, self.classes)
        )


class ADE(_PooledDisplacement):
    """Average displacement error (m) of the most likely mode, pooled over all valid (sample, step) pairs.

    Args:
        agent_class: restrict to one class of ``classes`` (ApolloScape's "vehicle", "pedestrian", "bicycle"),
            or None to score every sample whatever its type.
        classes: the dataset's metric classes (``DatasetSpec.metric_classes``); needed only with ``agent_class``.
        kwargs: passed to ``torchmetrics.Metric``.
    """

    _final = False


class FDE(_PooledDisplacement):
    """Final displacement error (m) of the most likely mode at the last future step, where that step is valid.

    Args: as ``ADE``.
    """

    _final = True
