"""Prediction-time combinations of trained deterministic predictors, beyond the paper (issue 20's levers).

- :class:`RotationAveraged`: test-time rotation averaging. UST is trained with random rotations of the whole scene
  (``--augment-rotation``), so the same scene rotated by ``2 pi j / R`` is as valid an input as the original; the
  prediction of each rotated copy is rotated back and the R predictions are averaged.
- :class:`SeedEnsemble`: the mean trajectory of several checkpoints (e.g. the seeds trained anyway).
- :class:`ByClass`: each object's prediction from the model of its class (the paper's "we separate the model for
  pedestrians by increasing the pedestrians' weight in the loss function": a pedestrian-weighted model predicts
  the pedestrians, the general model everything else).

Both average positions, which is the L2-optimal combination of single-mode (K = 1) predictions; averaging the modes
of different stochastic or multimodal predictors would mix unrelated hypotheses, so both refuse K > 1.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import replace

import torch
from torch import nn

from ust_bench.data.batch import Batch
from ust_bench.data.schema import F_VX, F_VY, F_X, F_Y
from ust_bench.models.decoders.base import Prediction


def _rotate_xy(xy: torch.Tensor, c: float, s: float) -> torch.Tensor:
    """[..., 2] positions rotated by the angle whose cosine and sine are ``c``, ``s``."""
    x, y = xy[..., 0], xy[..., 1]
    return torch.stack([c * x - s * y, s * x + c * y], dim=-1)


def rotate_batch(batch: Batch, theta: float) -> Batch:
    """The batch's scenes rotated by ``theta`` (rad) about each target's origin: points (positions and velocities),
    history, future and lanes, as the training augmentation rotates them (``data/dataset.py: gather_batch``)."""
    c, s = math.cos(theta), math.sin(theta)
    points = batch.points.clone()  # [P, F]
    for fx, fy in ((F_X, F_Y), (F_VX, F_VY)):
        points[:, [fx, fy]] = _rotate_xy(batch.points[:, [fx, fy]], c, s)
    return replace(
        batch,
        points=points,
        hist=_rotate_xy(batch.hist, c, s),  # [B, Th, 2]
        fut=_rotate_xy(batch.fut, c, s),  # [B, Tf, 2]
        lanes=None if batch.lanes is None else _rotate_xy(batch.lanes, c, s),  # [B, L, S, 2]
        oracle_lane=None if batch.oracle_lane is None else _rotate_xy(batch.oracle_lane, c, s),  # [B, S, 2]
        heading=batch.heading - theta,
    )


def _single_mode(pred: Prediction, what: str) -> torch.Tensor:
    if pred.num_modes != 1:
        raise ValueError(f"{what} averages single-mode predictions; this model predicts K = {pred.num_modes}")
    return pred.traj  # [B, 1, Tf, 2]


class RotationAveraged(nn.Module):
    """Test-time rotation averaging of a deterministic predictor over ``rotations`` evenly spaced angles.

    Args:
        model: a Batch -> Prediction module with K = 1.
        rotations: R >= 1 copies at angles ``2 pi j / R`` (j = 0 is the input itself).
    """

    def __init__(self, model: nn.Module, rotations: int) -> None:
        super().__init__()
        if rotations < 1:
            raise ValueError(f"rotations must be >= 1, got {rotations}")
        self.model = model
        self.rotations = rotations

    def forward(self, batch: Batch) -> Prediction:
        total = None
        for j in range(self.rotations):
            theta = 2 * math.pi * j / self.rotations
            traj = _single_mode(self.model(rotate_batch(batch, theta) if j else batch), "rotation averaging")
            back = _rotate_xy(traj, math.cos(-theta), math.sin(-theta))  # [B, 1, Tf, 2]
            total = back if total is None else total + back
        assert total is not None
        return Prediction(traj=total / self.rotations)  # [B, 1, Tf, 2]


class SeedEnsemble(nn.Module):
    """The mean trajectory of several deterministic predictors (each K = 1)."""

    def __init__(self, models: Sequence[nn.Module]) -> None:
        super().__init__()
        if not models:
            raise ValueError("an ensemble needs at least one model")
        self.members = nn.ModuleList(models)

    def forward(self, batch: Batch) -> Prediction:
        trajs = [_single_mode(m(batch), "a seed ensemble") for m in self.members]  # each [B, 1, Tf, 2]
        return Prediction(traj=torch.stack(trajs).mean(dim=0))  # [B, 1, Tf, 2]


class ByClass(nn.Module):
    """Each sample's prediction from the model of its agent type: ``members`` are (agent types, model) pairs whose
    samples they predict; every other sample keeps ``base``'s prediction. All predict the same K.

    Args:
        base: the general Batch -> Prediction module.
        members: (agent type codes, model) pairs, e.g. ``([AgentType.PEDESTRIAN], pedestrian_model)``.
    """

    def __init__(self, base: nn.Module, members: Sequence[tuple[Sequence[int], nn.Module]]) -> None:
        super().__init__()
        self.base = base
        self.types = [torch.tensor(sorted(int(t) for t in types)) for types, _ in members]
        self.members = nn.ModuleList(m for _, m in members)

    def forward(self, batch: Batch) -> Prediction:
        pred = self.base(batch)
        traj, prob = pred.traj.clone(), None if pred.prob is None else pred.prob.clone()  # [B, K, Tf, 2], [B, K]
        for types, member in zip(self.types, self.members, strict=True):
            sel = torch.isin(batch.agent_type, types)  # [B]
            if not sel.any():
                continue
            other = member(batch)
            if other.traj.shape != traj.shape:
                raise ValueError(
                    f"a class model predicts {tuple(other.traj.shape[1:])}, the base {tuple(traj.shape[1:])}"
                )
            traj[sel] = other.traj[sel]
            if prob is not None and other.prob is not None:
                prob[sel] = other.prob[sel]
        return Prediction(traj=traj, prob=prob)
