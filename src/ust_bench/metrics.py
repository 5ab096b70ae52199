"""Trajectory metrics as torchmetrics classes, their functional twins, and the ``METRICS`` registry.

Each metric follows the torchmetrics pattern (``MeanSquaredError``): the maths lives once in a private
``_*_update`` / ``_*_compute`` pair, the class only holds sum/count states with ``dist_reduce_fx="sum"`` (so
DDP sync and ``merge_state`` are exact), and a public function computes the same value in one call.

Conventions, each matching the official code named (see docs/metrics.md and PROTOCOLS.md):

- **ADE / FDE / WSADE / WSFDE** (paper section IV-A, ApolloScapeAuto/dataset-api
  ``trajectory_prediction/evaluation.py``): errors are Euclidean distances in metres, pooled over every valid
  (sample, future step) pair, not averaged per agent first. FDE pools the errors at the *last future step*
  (index ``Tf - 1``) of the samples whose last step is valid, as the official script scores only the objects
  present in the 6th frame of each block. WSADE = sum over classes c of w_c * ADE_c with the classes and
  weights of ``spec.METRIC_CLASSES`` (vehicle = types 1+2, 0.20; pedestrian = 3, 0.58; bicycle = 4, 0.22);
  other types (OTHER 5, UNKNOWN 0) are ignored. A class with no valid error gives NaN for that class and for the
  weighted sum (the official script would divide by zero).
- **minADE / minFDE / miss rate** (argoverse-api ``argoverse/evaluation/eval_forecasting.py``): with
  probabilities, modes are sorted by descending probability with a stable sort and the first ``k`` kept;
  without, the first ``k`` in the order given. The best mode is the one with the lowest FDE, the first one
  winning ties; minADE is **that mode's** ADE (not the minimum ADE over modes); a miss is minFDE >
  ``miss_threshold`` (2.0 m). All three are plain means over sequences. Argoverse futures are complete; where the
  last future step is masked, FDE is taken at the sample's last *valid* step and ADE averages its valid steps.
  Samples with no valid future step are not counted.
- **Best of N, Social-GAN** (agrimgupta92/sgan ``scripts/evaluate_model.py``, ETH/UCY): N = 20 samples.
  ``min_ade_20`` / ``min_fde_20`` choose per *window* (the paper's protocol, ``evaluate_helper``): the sample whose
  error summed over the window's pedestrians is lowest, separately for ADE and FDE; then, as ADE/FDE, pooled:
  summed errors / (pedestrians x Tf) and / pedestrians. ``min_ade_20_ped`` / ``min_fde_20_ped`` choose per
  *pedestrian* (the later papers): its lowest ADE and, independently, its lowest FDE. Neither takes minADE as the
  ADE of the best-FDE sample (the argoverse-api convention above). A model with fewer than N modes is scored on
  all it has (a deterministic one: its ADE / FDE).
- **RMSE per step** (nachiket92/conv-social-pooling ``maskedMSETest``): for each future step,
  sqrt(sum of squared Euclidean errors / number of valid samples), pooled over the whole set.
- **Deterministic metrics** (ADE, FDE, WSADE, WSFDE, RMSE) score the most likely mode: the argmax of ``prob``
  (the first on ties), or mode 0 without probabilities; never the best of K.

Every class shares one ``update(pred, target, mask, agent_type, prob=None)`` signature so that any of them can
live in one ``MetricCollection`` (see ``build_metrics``).
"""

from __future__ import annotations

import inspect
from collections.abc import Callable, Iterable
from functools import partial
from typing import Any, Final

import torch
from torch import Tensor
from torchmetrics import Metric, MetricCollection
from torchmetrics.utilities import dim_zero_cat

from ust_bench import registry
from ust_bench.data.spec import METRIC_CLASSES, NUM_AGENT_TYPES

__all__ = [
    "ADE",
    "CLASS_NAMES",
    "FDE",
    "METRICS",
    "MinADE",
    "MinADEPerAgent",
    "MinADEPerWindow",
    "MinFDE",
    "MinFDEPerAgent",
    "MinFDEPerWindow",
    "MissRate",
    "RMSEPerStep",
    "WeightedADE",
    "WeightedFDE",
    "WindowCount",
    "ade",
    "build_metrics",
    "fde",
    "min_ade",
    "min_ade_per_agent",
    "min_ade_per_window",
    "min_fde",
    "min_fde_per_agent",
    "min_fde_per_window",
    "miss_rate",
    "per_class_ade",
    "per_class_fde",
    "rmse_per_step",
    "weighted_ade",
    "weighted_fde",
]

#: Class names in the order of the per-class states.
CLASS_NAMES: Final[tuple[str, ...]] = tuple(METRIC_CLASSES)
#: Leaderboard weight of each class, in ``CLASS_NAMES`` order.
CLASS_WEIGHTS: Final[tuple[float, ...]] = tuple(w for _, w in METRIC_CLASSES.values())
#: argoverse-api's leaderboard setting: K = 6 modes, miss if minFDE > 2.0 m.
DEFAULT_K: Final[int] = 6
DEFAULT_MISS_THRESHOLD: Final[float] = 2.0

# Sums are kept in float64: a test set has millions of (object, step) errors.
_SUM_DTYPE: Final = torch.float64


def _build_class_table() -> Tensor:
    """[NUM_AGENT_TYPES] int64 table: canonical AgentType code -> index into CLASS_NAMES, or -1 if unscored."""
    table = torch.full((NUM_AGENT_TYPES,), -1, dtype=torch.long)
    for c, (types, _) in enumerate(METRIC_CLASSES.values()):
        table[list(types)] = c
    return table


_CLASS_TABLE: Final[Tensor] = _build_class_table()


def _class_lookup(device: torch.device) -> Tensor:
    """The class table of ``_build_class_table`` on ``device``."""
    return _CLASS_TABLE.to(device)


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


# ---------------------------------------------------------------------------------------------------------------
# ADE / FDE, optionally restricted to one metric class
# ---------------------------------------------------------------------------------------------------------------


def _displacement_update(
    pred: Tensor,
    target: Tensor,
    mask: Tensor,
    agent_type: Tensor | None,
    prob: Tensor | None,
    agent_class: str | None,
    final: bool,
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
        in_class = _class_lookup(agent_type.device)[agent_type] == CLASS_NAMES.index(agent_class)  # [B]
        scored = scored & in_class[:, None]  # [B, Tf]
    err = _step_errors(pred, target, prob)  # [B, Tf]
    # torch.where, not err * mask: a NaN predicted for a masked step must not leak into the sum.
    total = torch.where(scored, err, torch.zeros_like(err)).sum()
    return total, scored.sum()


def _mean_compute(total: Tensor, count: Tensor) -> Tensor:
    """Mean error (m); NaN where nothing was counted."""
    return total / count.to(total.dtype)


def _check_class(agent_class: str | None) -> None:
    if agent_class is not None and agent_class not in METRIC_CLASSES:
        raise ValueError(f"agent_class must be one of {sorted(METRIC_CLASSES)} or None, got {agent_class!r}")


def ade(
    pred: Tensor,
    target: Tensor,
    mask: Tensor,
    agent_type: Tensor | None = None,
    prob: Tensor | None = None,
    agent_class: str | None = None,
) -> Tensor:
    """Average displacement error of the most likely mode, pooled over all valid (sample, step) pairs.

    Args:
        pred: [B, K, Tf, 2] predicted positions (m).
        target: [B, Tf, 2] ground-truth positions (m).
        mask: [B, Tf] bool, valid future steps.
        agent_type: [B] canonical AgentType codes; needed only with ``agent_class``.
        prob: [B, K] mode probabilities, or None (mode 0 is scored).
        agent_class: restrict to one class of ``spec.METRIC_CLASSES``, or None for all samples.

    Returns:
        Scalar float64 ADE in metres; NaN if no step is valid.
    """
    _check_class(agent_class)
    return _mean_compute(*_displacement_update(pred, target, mask, agent_type, prob, agent_class, final=False))


def fde(
    pred: Tensor,
    target: Tensor,
    mask: Tensor,
    agent_type: Tensor | None = None,
    prob: Tensor | None = None,
    agent_class: str | None = None,
) -> Tensor:
    """Final displacement error of the most likely mode at the last future step, over samples where it is valid.

    Args: as ``ade``.

    Returns:
        Scalar float64 FDE in metres; NaN if no sample has a valid last step.
    """
    _check_class(agent_class)
    return _mean_compute(*_displacement_update(pred, target, mask, agent_type, prob, agent_class, final=True))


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


class _PooledDisplacement(_SumCount):
    """Shared body of ADE and FDE: errors pooled over valid (sample, step) pairs."""

    _final: bool = False

    def __init__(self, agent_class: str | None = None, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        _check_class(agent_class)
        self.agent_class = agent_class

    def update(
        self, pred: Tensor, target: Tensor, mask: Tensor, agent_type: Tensor, prob: Tensor | None = None
    ) -> None:
        """Accumulate one batch; shapes as in ``ade``."""
        self._add(*_displacement_update(pred, target, mask, agent_type, prob, self.agent_class, self._final))


class ADE(_PooledDisplacement):
    """Average displacement error (m) of the most likely mode, pooled over all valid (sample, step) pairs.

    Args:
        agent_class: restrict to one class of ``spec.METRIC_CLASSES`` ("vehicle", "pedestrian", "bicycle"),
            or None to score every sample whatever its type.
        kwargs: passed to ``torchmetrics.Metric``.
    """

    _final = False


class FDE(_PooledDisplacement):
    """Final displacement error (m) of the most likely mode at the last future step, where that step is valid.

    Args: as ``ADE``.
    """

    _final = True


# ---------------------------------------------------------------------------------------------------------------
# Per-class pooled errors and the leaderboard's weighted sums
# ---------------------------------------------------------------------------------------------------------------


def _class_displacement_update(
    pred: Tensor, target: Tensor, mask: Tensor, agent_type: Tensor, prob: Tensor | None, final: bool
) -> tuple[Tensor, Tensor]:
    """Per-class error sums and counts, classes in ``CLASS_NAMES`` order.

    Returns:
        ([C] float64 sums of errors in m, [C] int64 counts).
    """
    _check_inputs(pred, target, mask, agent_type, prob)
    cls = _class_lookup(agent_type.device)[agent_type]  # [B], -1 for unscored types
    scored = _scored_steps(mask, final) & (cls >= 0)[:, None]  # [B, Tf]
    err = torch.where(scored, _step_errors(pred, target, prob), 0.0)  # [B, Tf]
    n = len(CLASS_NAMES)
    idx = cls.clamp(min=0)  # [B]; unscored samples add zeros to class 0
    total = torch.zeros(n, dtype=_SUM_DTYPE, device=pred.device).index_add_(0, idx, err.sum(dim=1))  # [C]
    count = torch.zeros(n, dtype=torch.long, device=pred.device).index_add_(0, idx, scored.sum(dim=1))  # [C]
    return total, count


def _per_class_compute(total: Tensor, count: Tensor) -> dict[str, Tensor]:
    """Class name -> scalar float64 mean error (m), NaN for a class with no error counted."""
    means = _mean_compute(total, count)  # [C]
    return {name: means[c] for c, name in enumerate(CLASS_NAMES)}


def _weighted_compute(total: Tensor, count: Tensor) -> Tensor:
    """sum_c w_c * mean_c (m); NaN when any class has no error counted."""
    weights = torch.tensor(CLASS_WEIGHTS, dtype=total.dtype, device=total.device)  # [C]
    return (weights * _mean_compute(total, count)).sum()


def per_class_ade(
    pred: Tensor, target: Tensor, mask: Tensor, agent_type: Tensor, prob: Tensor | None = None
) -> dict[str, Tensor]:
    """ADE (m) per class of ``spec.METRIC_CLASSES``, pooled over (object, step) pairs; shapes as in ``ade``."""
    return _per_class_compute(*_class_displacement_update(pred, target, mask, agent_type, prob, final=False))


def per_class_fde(
    pred: Tensor, target: Tensor, mask: Tensor, agent_type: Tensor, prob: Tensor | None = None
) -> dict[str, Tensor]:
    """FDE (m) per class at the last step, where valid; shapes as in ``ade``."""
    return _per_class_compute(*_class_displacement_update(pred, target, mask, agent_type, prob, final=True))


def weighted_ade(pred: Tensor, target: Tensor, mask: Tensor, agent_type: Tensor, prob: Tensor | None = None) -> Tensor:
    """ApolloScape WSADE (m) = 0.20 ADE_vehicle + 0.58 ADE_pedestrian + 0.22 ADE_bicycle; shapes as in ``ade``.

    Returns:
        Scalar float64; NaN if a class has no valid step.
    """
    return _weighted_compute(*_class_displacement_update(pred, target, mask, agent_type, prob, final=False))


def weighted_fde(pred: Tensor, target: Tensor, mask: Tensor, agent_type: Tensor, prob: Tensor | None = None) -> Tensor:
    """ApolloScape WSFDE (m), the weighted sum of per-class FDE at the last step; shapes as in ``ade``."""
    return _weighted_compute(*_class_displacement_update(pred, target, mask, agent_type, prob, final=True))


class _ClassPooledDisplacement(Metric):
    """Shared body of WSADE and WSFDE: [C] float64 error sums and [C] counts."""

    is_differentiable: bool = False
    higher_is_better: bool = False
    full_state_update: bool = False
    _final: bool = False

    total: Tensor
    count: Tensor

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        n = len(CLASS_NAMES)
        self.add_state("total", default=torch.zeros(n, dtype=_SUM_DTYPE), dist_reduce_fx="sum")
        self.add_state("count", default=torch.zeros(n, dtype=torch.long), dist_reduce_fx="sum")

    def update(
        self, pred: Tensor, target: Tensor, mask: Tensor, agent_type: Tensor, prob: Tensor | None = None
    ) -> None:
        """Accumulate one batch; shapes as in ``ade``."""
        total, count = _class_displacement_update(pred, target, mask, agent_type, prob, self._final)
        self.total += total
        self.count += count

    def compute(self) -> Tensor:
        """Scalar float64 weighted error (m); NaN if any class has no error counted."""
        return _weighted_compute(self.total, self.count)

    def compute_per_class(self) -> dict[str, Tensor]:
        """Class name -> scalar float64 error (m); NaN for a class with no error. Synced across processes."""
        with self.sync_context(should_sync=self._to_sync, should_unsync=self._should_unsync):
            return _per_class_compute(self.total.clone(), self.count.clone())


class WeightedADE(_ClassPooledDisplacement):
    """ApolloScape WSADE (m): per-class ADE pooled over all (object, frame) pairs, weighted 0.20/0.58/0.22.

    Types outside ``spec.METRIC_CLASSES`` (OTHER, UNKNOWN) are ignored. ``compute_per_class()`` gives
    ADE_vehicle, ADE_pedestrian and ADE_bicycle. A class with no valid step is NaN, and so is the weighted sum.
    """

    _final = False


class WeightedFDE(_ClassPooledDisplacement):
    """ApolloScape WSFDE (m): per-class FDE at the last step (where valid), weighted 0.20/0.58/0.22.

    ``compute_per_class()`` gives FDE per class. NaN conventions as ``WeightedADE``.
    """

    _final = True


# ---------------------------------------------------------------------------------------------------------------
# Best-of-K metrics, argoverse-api semantics
# ---------------------------------------------------------------------------------------------------------------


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


# ---------------------------------------------------------------------------------------------------------------
# Best of N samples, Social-GAN semantics (ETH/UCY): per window, or per pedestrian
# ---------------------------------------------------------------------------------------------------------------

#: Social-GAN's best-of-N (SGAN-20V-20): 20 samples.
SGAN_SAMPLES: Final[int] = 20


def _sample_errors_update(
    pred: Tensor, target: Tensor, mask: Tensor, prob: Tensor | None, num_samples: int
) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """Each sample's summed displacement error and final error, per target.

    Keeps the first ``num_samples`` modes (by descending ``prob``, stable; in the given order without it); a model
    with fewer modes keeps all it has, so a deterministic one is scored on its single prediction.

    Returns:
        (ade_k [B, S] float64 summed L2 error over valid steps (m), fde_k [B, S] float64 error at the last step
        (m; 0 where it is not valid), steps [B] int64 valid steps, final [B] bool last step valid).
    """
    _check_inputs(pred, target, mask, None, prob)
    b, modes, _, _ = pred.shape
    keep = min(num_samples, modes)
    order = _mode_order(prob, b, modes, pred.device)[:, :keep]  # [B, S]
    rows = torch.arange(b, device=pred.device)[:, None]  # [B, 1]
    cand = pred[rows, order].to(_SUM_DTYPE)  # [B, S, Tf, 2]
    err = torch.linalg.vector_norm(cand - target.to(_SUM_DTYPE)[:, None], dim=-1)  # [B, S, Tf]
    err = torch.where(mask[:, None], err, 0.0)  # a NaN at a masked step must not leak into the sums
    final = mask[:, -1]  # [B]
    return err.sum(dim=-1), err[..., -1], mask.sum(dim=1), final


def _per_agent_compute(ade_k: Tensor, fde_k: Tensor, steps: Tensor, final: Tensor) -> tuple[Tensor, ...]:
    """Sums for the per-pedestrian best of N: (sum of min ADE errors, valid steps, sum of min FDE, finals)."""
    min_fde = torch.where(final, fde_k.min(dim=1).values, 0.0)  # [B]
    return ade_k.min(dim=1).values.sum(), steps.sum(), min_fde.sum(), final.sum()


def _per_window_compute(
    ade_k: Tensor, fde_k: Tensor, steps: Tensor, final: Tensor, group: Tensor
) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """Sums for Social-GAN's best of N per window (``evaluate_model.py``'s ``evaluate_helper``): per window, the
    sample with the lowest error summed over its pedestrians, chosen separately for ADE and FDE.

    Returns:
        (sum over windows of the min summed ADE error, valid steps, sum of the min summed FDE error, finals).
    """
    if ade_k.numel() == 0:
        zero = torch.zeros((), dtype=_SUM_DTYPE, device=ade_k.device)
        return zero, steps.sum(), zero, final.sum()
    windows, idx = torch.unique(group, return_inverse=True)  # [G], [N]
    s = ade_k.shape[1]
    per_window_ade = torch.zeros(len(windows), s, dtype=_SUM_DTYPE, device=ade_k.device).index_add_(0, idx, ade_k)
    per_window_fde = torch.zeros(len(windows), s, dtype=_SUM_DTYPE, device=ade_k.device).index_add_(
        0, idx, torch.where(final[:, None], fde_k, 0.0)
    )  # [G, S]
    return per_window_ade.min(dim=1).values.sum(), steps.sum(), per_window_fde.min(dim=1).values.sum(), final.sum()


def _check_samples(num_samples: int) -> None:
    if not isinstance(num_samples, int) or num_samples < 1:
        raise ValueError(f"num_samples must be a positive int, got {num_samples!r}")


def _check_group(group: Tensor | None, batch: int) -> Tensor:
    if group is None:
        raise ValueError("a per-window metric needs group: [B] window ids (Batch.group)")
    if tuple(group.shape) != (batch,) or group.is_floating_point() or group.dtype == torch.bool:
        raise ValueError(f"group must be an integer tensor [B] = {(batch,)}, got {group.dtype} {tuple(group.shape)}")
    return group


def min_ade_per_window(
    pred: Tensor,
    target: Tensor,
    mask: Tensor,
    group: Tensor,
    prob: Tensor | None = None,
    num_samples: int = SGAN_SAMPLES,
) -> Tensor:
    """Social-GAN's best-of-N ADE (m): per window, the sample with the lowest ADE error summed over the window's
    pedestrians; the chosen errors summed over all windows / (valid steps of all pedestrians).

    Args:
        pred: [B, K, Tf, 2] predicted positions (m), K samples (the first ``num_samples`` are scored).
        target: [B, Tf, 2] ground truth (m).
        mask: [B, Tf] bool, valid future steps (all valid on ETH/UCY).
        group: [B] int64 window id of each pedestrian (``Batch.group``).
        prob: [B, K] or None; with it, the most likely ``num_samples`` are kept.
        num_samples: N of best-of-N (Social-GAN: 20).
    """
    _check_samples(num_samples)
    ade_k, fde_k, steps, final = _sample_errors_update(pred, target, mask, prob, num_samples)
    total, count, _, _ = _per_window_compute(ade_k, fde_k, steps, final, _check_group(group, pred.shape[0]))
    return _mean_compute(total, count)


def min_fde_per_window(
    pred: Tensor,
    target: Tensor,
    mask: Tensor,
    group: Tensor,
    prob: Tensor | None = None,
    num_samples: int = SGAN_SAMPLES,
) -> Tensor:
    """Social-GAN's best-of-N FDE (m): per window, the sample with the lowest final error summed over the window's
    pedestrians (chosen independently of the ADE's), / pedestrians; args as ``min_ade_per_window``."""
    _check_samples(num_samples)
    ade_k, fde_k, steps, final = _sample_errors_update(pred, target, mask, prob, num_samples)
    _, _, total, count = _per_window_compute(ade_k, fde_k, steps, final, _check_group(group, pred.shape[0]))
    return _mean_compute(total, count)


def min_ade_per_agent(
    pred: Tensor, target: Tensor, mask: Tensor, prob: Tensor | None = None, num_samples: int = SGAN_SAMPLES
) -> Tensor:
    """Best-of-N ADE (m) chosen per pedestrian, as the papers after Social-GAN do (e.g. Social-STGCNN, STGAT): the
    lowest ADE error over the samples of each pedestrian, pooled; args as ``min_ade_per_window`` without ``group``."""
    _check_samples(num_samples)
    total, count, _, _ = _per_agent_compute(*_sample_errors_update(pred, target, mask, prob, num_samples))
    return _mean_compute(total, count)


def min_fde_per_agent(
    pred: Tensor, target: Tensor, mask: Tensor, prob: Tensor | None = None, num_samples: int = SGAN_SAMPLES
) -> Tensor:
    """Best-of-N FDE (m) chosen per pedestrian (independently of its ADE's choice); args as ``min_ade_per_agent``."""
    _check_samples(num_samples)
    _, _, total, count = _per_agent_compute(*_sample_errors_update(pred, target, mask, prob, num_samples))
    return _mean_compute(total, count)


class _MinOfAgents(_SumCount):
    """Shared body of the per-pedestrian best-of-N metrics: a mean of the chosen errors."""

    _final: bool = False

    def __init__(self, num_samples: int = SGAN_SAMPLES, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        _check_samples(num_samples)
        self.num_samples = num_samples

    def update(
        self, pred: Tensor, target: Tensor, mask: Tensor, agent_type: Tensor, prob: Tensor | None = None
    ) -> None:
        """Accumulate one batch; shapes as in ``min_ade_per_agent`` (``agent_type`` is unused)."""
        sums = _per_agent_compute(*_sample_errors_update(pred, target, mask, prob, self.num_samples))
        self._add(*(sums[2:] if self._final else sums[:2]))


class MinADEPerAgent(_MinOfAgents):
    """Best-of-N ADE (m) chosen per pedestrian (the later papers' reading of Social-GAN's best-of-20).

    Args:
        num_samples: N, the samples kept per pedestrian (20).
        kwargs: passed to ``torchmetrics.Metric``.
    """


class MinFDEPerAgent(_MinOfAgents):
    """Best-of-N FDE (m) chosen per pedestrian, independently of its ADE's choice; args as ``MinADEPerAgent``."""

    _final = True


class _MinOfWindows(Metric):
    """Shared body of Social-GAN's per-window best-of-N metrics.

    A window's pedestrians may fall into different batches, so the per-sample errors and window ids are kept
    (``dist_reduce_fx="cat"``) and the choice per window is made in ``compute``.
    """

    is_differentiable: bool = False
    higher_is_better: bool = False
    full_state_update: bool = False
    _final: bool = False

    ade_k: list[Tensor]
    fde_k: list[Tensor]
    steps: list[Tensor]
    final: list[Tensor]
    group: list[Tensor]

    def __init__(self, num_samples: int = SGAN_SAMPLES, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        _check_samples(num_samples)
        self.num_samples = num_samples
        for name in ("ade_k", "fde_k", "steps", "final", "group"):
            self.add_state(name, default=[], dist_reduce_fx="cat")

    def update(
        self,
        pred: Tensor,
        target: Tensor,
        mask: Tensor,
        agent_type: Tensor,
        prob: Tensor | None = None,
        group: Tensor | None = None,
    ) -> None:
        """Accumulate one batch; shapes as in ``min_ade_per_window`` (``agent_type`` is unused)."""
        group = _check_group(group, pred.shape[0])
        ade_k, fde_k, steps, final = _sample_errors_update(pred, target, mask, prob, self.num_samples)
        self.ade_k.append(ade_k)
        self.fde_k.append(fde_k)
        self.steps.append(steps)
        self.final.append(final)
        self.group.append(group.to(torch.long))

    def compute(self) -> Tensor:
        """Scalar float64 error (m); NaN if nothing was counted."""
        if not self.group:  # no update
            return torch.tensor(float("nan"), dtype=_SUM_DTYPE)
        cat = [dim_zero_cat(getattr(self, name)) for name in ("ade_k", "fde_k", "steps", "final", "group")]
        sums = _per_window_compute(*cat)
        return _mean_compute(*(sums[2:] if self._final else sums[:2]))


class MinADEPerWindow(_MinOfWindows):
    """Social-GAN's best-of-N ADE (m), ``scripts/evaluate_model.py``: per window the sample with the lowest ADE
    error summed over the window's pedestrians; the chosen sums over all windows / (pedestrians x Tf).

    ``update`` needs ``group`` (``Batch.group``, the window id of each pedestrian).

    Args:
        num_samples: N, the samples kept (20: SGAN-20V-20).
        kwargs: passed to ``torchmetrics.Metric``.
    """


class MinFDEPerWindow(_MinOfWindows):
    """Social-GAN's best-of-N FDE (m): per window the sample with the lowest summed final error (chosen separately
    from the ADE's), over all windows / pedestrians; args as ``MinADEPerWindow``."""

    _final = True


class WindowCount(Metric):
    """The number of distinct windows (``Batch.group`` ids) scored: Social-GAN's sequence count beside its ADE.

    ``compute()`` returns an int64 scalar; it is a count, not an error.
    """

    is_differentiable: bool = False
    higher_is_better: bool | None = None
    full_state_update: bool = False

    group: list[Tensor]

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.add_state("group", default=[], dist_reduce_fx="cat")

    def update(
        self,
        pred: Tensor,
        target: Tensor,
        mask: Tensor,
        agent_type: Tensor,
        prob: Tensor | None = None,
        group: Tensor | None = None,
    ) -> None:
        """Record the window ids of one batch; ``group`` as in ``min_ade_per_window``."""
        self.group.append(torch.unique(_check_group(group, pred.shape[0])).to(torch.long))

    def compute(self) -> Tensor:
        """Scalar int64: distinct window ids seen."""
        if not self.group:
            return torch.tensor(0, dtype=torch.long)
        return torch.unique(dim_zero_cat(self.group)).numel() * torch.ones((), dtype=torch.long)


# ---------------------------------------------------------------------------------------------------------------
# RMSE per future step (NGSIM, conv-social-pooling)
# ---------------------------------------------------------------------------------------------------------------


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


# ---------------------------------------------------------------------------------------------------------------
# Registry and factory
# ---------------------------------------------------------------------------------------------------------------

#: CLI name -> metric factory. Every metric takes the same ``update(pred, target, mask, agent_type, prob)``.
_FACTORIES: Final[dict[str, Callable[..., Metric]]] = {
    "ade": ADE,
    "fde": FDE,
    **{f"ade_{c}": partial(ADE, agent_class=c) for c in CLASS_NAMES},
    **{f"fde_{c}": partial(FDE, agent_class=c) for c in CLASS_NAMES},
    "wsade": WeightedADE,
    "wsfde": WeightedFDE,
    "min_ade": MinADE,
    "min_fde": MinFDE,
    "miss_rate": MissRate,
    "rmse": RMSEPerStep,
    "min_ade_20": MinADEPerWindow,
    "min_fde_20": MinFDEPerWindow,
    "min_ade_20_ped": MinADEPerAgent,
    "min_fde_20_ped": MinFDEPerAgent,
    "windows": WindowCount,
}
#: Name -> factory, in the order (and with exactly the names) of :data:`ust_bench.registry.METRICS`, the names' one
#: home; a name without a factory fails at import.
METRICS: Final[dict[str, Callable[..., Metric]]] = {name: _FACTORIES[name] for name in registry.METRICS}


def _named_params(factory: Callable[..., Metric]) -> set[str]:
    """Explicit keyword parameters of a factory (``**kwargs`` of ``Metric`` excluded)."""
    params = inspect.signature(factory).parameters.values()
    return {p.name for p in params if p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY)}


def metric_kwargs(names: Iterable[str], fut_steps: int) -> dict[str, Any]:
    """The constructor keywords a set of registry names needs from the dataset (``fut_steps`` for ``rmse``)."""
    return {"fut_steps": fut_steps} if "rmse" in set(names) else {}


def build_metrics(names: Iterable[str], **kw: Any) -> MetricCollection:
    """Build a ``MetricCollection`` keyed by registry name.

    Each factory receives only the keyword arguments it names (e.g. ``k`` goes to the best-of-K metrics,
    ``fut_steps`` to ``rmse``). Compute groups are disabled: metrics of one class with identical states after
    the first batch (``ade`` and ``ade_vehicle`` on an all-vehicle batch) must not be merged.

    Args:
        names: keys of ``METRICS``.
        kw: constructor arguments, e.g. ``k=6``, ``miss_threshold=2.0``, ``fut_steps=25``.

    Returns:
        The collection; use ``.clone(prefix="val/")`` for one object per stage.

    Raises:
        KeyError: an unknown name (the message lists the valid ones).
        TypeError: a keyword that none of the chosen metrics takes, or a missing required one.
    """
    names = list(names)
    unknown = [n for n in names if n not in METRICS]
    if unknown:
        raise KeyError(f"unknown metric(s) {unknown}; valid names: {', '.join(sorted(METRICS))}")
    if not names:
        raise ValueError(f"no metric named; valid names: {', '.join(sorted(METRICS))}")
    used: set[str] = set()
    built: dict[str, Metric] = {}
    for name in names:
        factory = METRICS[name]
        params = _named_params(factory)
        args = {key: value for key, value in kw.items() if key in params}
        used |= args.keys()
        try:
            built[name] = factory(**args)
        except TypeError as exc:
            raise TypeError(f"metric {name!r}: {exc} (pass it to build_metrics as a keyword)") from exc
    unused = sorted(set(kw) - used)
    if unused:
        raise TypeError(f"keyword(s) {unused} are taken by none of the metrics {names}")
    return MetricCollection(built, compute_groups=False)
