"""The decoder contract (paper section III-C, "Future Trajectory Decoder").

The paper argues that with a good spatio-temporal context "off-the-shelf decoders" suffice, so decoders are
interchangeable behind one contract:

- constructor ``(context_dim, hist_steps, fut_steps, **kw)``: flat primitive hyper-parameters only, so a
  LightningModule can ``save_hyperparameters()`` them;
- ``forward(encoder, batch, **extra) -> Prediction``: every decoder is handed the encoder and the batch. Most
  encode once and decode the context (:class:`ContextDecoder`, whose ``decode(context [B, D], batch)`` the
  history-only baselines also call); the centerline decoder re-encodes the scene in each candidate lane's frame;
  ``extra`` carries optional inputs (a noise ``generator``), and decoders ignore keys they do not use;
- ``exportable``: the decoder also has ``decode_tensors(context [B, D], hist [B, Th, 2], hist_mask [B, Th],
  noise [B, K, Z] | None) -> traj [B, K, Tf, 2]``, the same decode on plain tensors with the noise given, which
  TorchScript compiles and ONNX traces (``models/export.py``); ``decode`` is a thin wrapper of it;
- ``loss(pred, batch, weight [B] | None) -> scalar`` with the decoder's own training criterion;
- ``num_modes``: K, the number of trajectories per sample;
- declared capabilities, read by the CLI and the LightningModule instead of probing: ``needs_lanes`` (batches
  must carry candidate centerlines) and ``stochastic`` (takes ``num_modes``, ``noise_dim`` and ``noise_scale``).

Every trajectory is in the target frame, in metres, for the ``fut_steps`` steps after the last history step.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, ClassVar

import torch
from torch import nn

from ust_bench.data.batch import Batch
from ust_bench.models.layers import last_observed_state


@dataclass
class Prediction:
    """What every decoder and baseline returns.

    Attributes:
        traj: [B, K, Tf, 2] predicted positions (m, target frame); K = 1 for deterministic models.
        prob: [B, K] mode probabilities summing to 1, or None when the modes are unranked (deterministic models,
            or equally likely samples of a stochastic decoder; metrics that need one treat None as uniform).
    """

    traj: torch.Tensor
    prob: torch.Tensor | None = None

    def __post_init__(self) -> None:
        if self.traj.dim() != 4 or self.traj.shape[-1] != 2:
            raise ValueError(f"Prediction.traj must be [B, K, Tf, 2], got {list(self.traj.shape)}")
        if self.prob is not None and self.prob.shape != self.traj.shape[:2]:
            want, got = list(self.traj.shape[:2]), list(self.prob.shape)
            raise ValueError(f"Prediction.prob must be [B, K] = {want}, got {got}")

    @property
    def num_modes(self) -> int:
        return int(self.traj.shape[1])


#: Width of :func:`target_state`: last position (2), last per-step velocity (2), has-velocity flag (1).
STATE_DIM = 5


def target_state(batch: Batch) -> tuple[torch.Tensor, torch.Tensor]:
    """The target's own last state, which decoders condition on next to the pooled context.

    Args:
        batch: uses ``hist [B, Th, 2]`` and ``hist_mask [B, Th]``.

    Returns:
        state: [B, STATE_DIM] ``(x, y, vx, vy, has_vel)`` with velocity in m/step from the last two observed
        points; last_pos: [B, 2] last observed position (m), the origin the decoders' displacements start from.
    """
    return history_state(batch.hist, batch.hist_mask)


def history_state(hist: torch.Tensor, hist_mask: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """:func:`target_state` on plain tensors.

    Args:
        hist: [B, Th, 2] target history (m, target frame).
        hist_mask: [B, Th] bool, observed steps.

    Returns:
        state: [B, STATE_DIM]; last_pos: [B, 2] (as :func:`target_state`).
    """
    last_pos, vel, _, has_vel = last_observed_state(hist, hist_mask)  # [B, 2], [B, 2], _, [B]
    state = torch.cat([last_pos, vel, has_vel.unsqueeze(1).to(last_pos.dtype)], dim=1)  # [B, 5]
    return state, last_pos


def mode_noise(
    batch: Batch,
    shape: tuple[int, int],
    *,
    training: bool,
    generator: torch.Generator | None,
    like: torch.Tensor,
) -> torch.Tensor:
    """[B, *shape] standard-normal noise for the stochastic decoders' modes.

    In training, and whenever a ``generator`` is given or the batch carries no ``noise_key``, the draws come from
    that generator (or the global one). At evaluation with keys, each sample's draws are a function of its own key
    alone (a generator seeded by it), so a sample's modes do not depend on the batch it is in: ``--split all``
    scores every sample exactly as its own split does, and evaluation is repeatable.

    Args:
        batch: the batch (``noise_key [B]`` when the dataset gives one).
        shape: (modes, noise width).
        training: the module's mode.
        generator: an explicit RNG (tests, export checks).
        like: a tensor whose device and dtype the noise takes.
    """
    b = batch.batch_size
    keys = batch.noise_key
    if training or generator is not None or keys is None:
        return torch.randn(b, *shape, generator=generator, device=like.device, dtype=like.dtype)
    out = torch.empty((b, *shape), dtype=like.dtype)
    g = torch.Generator()
    for i, key in enumerate(keys.tolist()):
        g.manual_seed(key)
        out[i] = torch.randn(shape, generator=g, dtype=like.dtype)
    return out.to(like.device)


class Decoder(nn.Module, ABC):
    """Base class of the registry's decoders.

    Args:
        context_dim: D, width of the encoder context.
        hist_steps: Th, observed steps.
        fut_steps: Tf, predicted steps.
    """

    #: K, trajectories per sample (an int). Not annotated: under ``from __future__ import annotations`` the
    #: annotation is the string ``"int"``, which TorchScript cannot read when it types a subclass's attribute.
    num_modes = 1
    #: Batches must carry candidate centerlines (a lane table); without them the CLI falls back to ``variety``.
    needs_lanes: ClassVar[bool] = False
    #: Takes ``num_modes``, ``noise_dim`` and ``noise_scale`` (noise-injected modes).
    stochastic: ClassVar[bool] = False
    #: Has ``decode_tensors`` (module docstring), so ``ust-bench export`` can write it as TorchScript and ONNX.
    exportable: ClassVar[bool] = False
    #: Why not, for a decoder that is not exportable (``ust-bench export`` says it).
    not_exportable_because: ClassVar[str] = "it has no decode_tensors (models/decoders/base.py)"

    def __init__(self, context_dim: int, hist_steps: int, fut_steps: int) -> None:
        super().__init__()
        self.context_dim = context_dim
        self.hist_steps = hist_steps
        self.fut_steps = fut_steps

    @abstractmethod
    def forward(self, encoder: Callable[[Batch], torch.Tensor], batch: Batch, **extra: Any) -> Prediction:
        """Encode and decode.

        Args:
            encoder: the UST encoder, ``Batch -> [B', D]`` (``out_dim == context_dim``).
            batch: the (Cartesian, target-frame) batch.
            **extra: decoder-specific inputs; unused keys are ignored.

        Returns:
            The prediction, ``traj [B, K, Tf, 2]``.
        """

    @abstractmethod
    def loss(self, pred: Prediction, batch: Batch, weight: torch.Tensor | None = None) -> torch.Tensor:
        """Training criterion.

        Args:
            pred: this decoder's output on ``batch``.
            batch: ground truth ``fut [B, Tf, 2]`` and ``fut_mask [B, Tf]``.
            weight: [B] per-sample weights (e.g. per agent type), or None.

        Returns:
            Scalar loss.
        """


class ContextDecoder(Decoder):
    """A decoder of one pooled context per sample: ``forward`` encodes the batch once and calls :meth:`decode`."""

    @torch.jit.unused  # TorchScript compiles ``decode_tensors`` (plain tensors), not the Batch entry point
    def forward(self, encoder: Callable[[Batch], torch.Tensor], batch: Batch, **extra: Any) -> Prediction:
        return self.decode(encoder(batch), batch, **extra)

    @abstractmethod
    def decode(self, context: torch.Tensor, batch: Batch, **extra: Any) -> Prediction:
        """Decode a context.

        Args:
            context: [B, D] the encoder's (or a history encoder's) output.
            batch: the batch the context was computed from (target history, masks).
            **extra: decoder-specific inputs; unused keys are ignored.

        Returns:
            The prediction, ``traj [B, K, Tf, 2]``.
        """
