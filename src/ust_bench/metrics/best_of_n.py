"""Best of N samples with Social-GAN semantics (agrimgupta92/sgan ``scripts/evaluate_model.py``, ETH/UCY): per
window, or per pedestrian; and the count of windows scored.

N = 20 samples. ``min_ade_20`` / ``min_fde_20`` choose per *window* (the paper's protocol, ``evaluate_helper``): the
sample whose error summed over the window's pedestrians is lowest, separately for ADE and FDE; then, as ADE/FDE,
pooled: summed errors / (pedestrians x Tf) and / pedestrians. ``min_ade_20_ped`` / ``min_fde_20_ped`` choose per
*pedestrian* (the later papers): its lowest ADE and, independently, its lowest FDE. Neither takes minADE as the ADE
of the best-FDE sample (the argoverse-api convention of :mod:`ust_bench.metrics.best_of_k`). A model with fewer
than N modes is scored on all it has (a deterministic one: its ADE / FDE).
"""

from __future__ import annotations

from typing import Any, Final

import torch
from torch import Tensor
from torchmetrics import Metric
from torchmetrics.utilities import dim_zero_cat

from ust_bench.metrics.base import _SUM_DTYPE, _check_inputs, _mean_compute, _mode_order, _SumCount

__all__ = [
    "SGAN_SAMPLES",
    "MinADEPerAgent",
    "MinADEPerWindow",
    "MinFDEPerAgent",
    "MinFDEPerWindow",
    "WindowCount",
    "min_ade_per_agent",
    "min_ade_per_window",
    "min_fde_per_agent",
    "min_fde_per_window",
]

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
