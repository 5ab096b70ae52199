"""The deterministic LSTM decoder (paper section III-C: "we feed the encoded spatio-temporal feature into a standard
LSTM. At each time step, we minimize the l2 loss between predicted 2D positions and the ground-truth").

Design (section IV-C: LSTM hidden size 128, equal to the encoder width):

- input at every future step: the context concatenated with the target's own last state (last observed position
  and per-step velocity from the last two observed points, plus a has-velocity flag); the same vector is fed at
  each step, so all Tf steps run in one fused ``nn.LSTM`` call;
- output: a per-step *displacement* (m/step) by default, accumulated from the last observed position (the form a
  pre-project ApolloScape prototype used; docs/results.md); a displacement head starts near "stand still" and needs
  no knowledge of absolute offsets. ``output="position"`` regresses target-frame positions directly;
- loss: :func:`ust_bench.losses.masked_l2` over valid future steps (Euclidean distance, i.e. the ADE, by
  default; ``squared=True`` for the squared distance).
"""

from __future__ import annotations

from typing import Any, Final

import torch
from torch import nn

from ust_bench import registry
from ust_bench.data.batch import Batch
from ust_bench.losses import masked_l2
from ust_bench.models.decoders.base import STATE_DIM, ContextDecoder, Prediction, history_state

OUTPUTS: Final[tuple[str, ...]] = registry.DEC_OUTPUTS


class LSTMTrunk(nn.Module):
    """A constant-input LSTM that unrolls ``fut_steps`` 2-D outputs from one vector per row.

    Args:
        in_dim: width of the input vector.
        hidden: LSTM hidden size.
        fut_steps: Tf, steps to unroll.
        num_layers: stacked LSTM layers.
        dropout: dropout on the input vector (training only).
        output: ``"displacement"`` (cumulative sum of per-step outputs added to an origin), ``"residual"`` (the
            same, with each step's output added to a base per-step velocity: the untrained network starts as
            constant velocity and learns corrections) or ``"position"``.
    """

    def __init__(
        self,
        in_dim: int,
        hidden: int,
        fut_steps: int,
        num_layers: int = 1,
        dropout: float = 0.0,
        output: str = "displacement",
    ) -> None:
        super().__init__()
        if output not in OUTPUTS:
            raise ValueError(f"output must be one of {OUTPUTS}, got {output!r}")
        self.fut_steps = fut_steps
        self.output = output
        self.drop = nn.Dropout(dropout)
        self.lstm = nn.LSTM(in_dim, hidden, num_layers=num_layers, batch_first=True)
        self.head = nn.Linear(hidden, 2)

    def forward(self, x: torch.Tensor, origin: torch.Tensor, base_step: torch.Tensor | None = None) -> torch.Tensor:
        """Unroll.

        Args:
            x: [N, in_dim] one input vector per row.
            origin: [N, 2] position the displacements start from (m); unused for ``output="position"``.
            base_step: [N, 2] per-step displacement (m/step) the ``"residual"`` outputs are added to (the last
                observed velocity); required for ``"residual"``.

        Returns:
            [N, Tf, 2] positions (m).
        """
        x = self.drop(x) if self.training else x  # dropout is the identity in eval: skip its call
        seq = x.unsqueeze(1).expand(-1, self.fut_steps, -1)  # [N, Tf, in_dim]
        out, _ = self.lstm(seq)  # [N, Tf, H]
        y = self.head(out)  # [N, Tf, 2]
        if self.output == "position":
            return y
        if self.output == "residual":
            if base_step is None:
                raise ValueError('output="residual" needs base_step, the last observed per-step velocity')
            y = y + base_step.unsqueeze(1)  # [N, Tf, 2]
        return origin.unsqueeze(1) + torch.cumsum(y, dim=1)  # [N, Tf, 2]


class LSTMDecoder(ContextDecoder):
    """Deterministic decoder: context + target state -> LSTM -> one trajectory (K = 1, ``prob`` None).

    Args:
        context_dim: D, encoder context width.
        hist_steps: Th.
        fut_steps: Tf.
        hidden: LSTM hidden size (paper: 128).
        num_layers: stacked LSTM layers.
        dropout: dropout on the LSTM input (training only).
        output: ``"displacement"`` or ``"position"`` (see module docstring).
        use_state: feed the target's last state next to the context.
        squared: train on squared distances instead of distances.
    """

    num_modes = 1
    exportable = True  # decode_tensors: TorchScript and ONNX

    def __init__(
        self,
        context_dim: int,
        hist_steps: int,
        fut_steps: int,
        hidden: int = 128,
        num_layers: int = 1,
        dropout: float = 0.0,
        output: str = "displacement",
        use_state: bool = True,
        squared: bool = False,
    ) -> None:
        super().__init__(context_dim, hist_steps, fut_steps)
        self.use_state = use_state
        self.squared = squared
        in_dim = context_dim + (STATE_DIM if use_state else 0)
        self.trunk = LSTMTrunk(in_dim, hidden, fut_steps, num_layers, dropout, output)

    def decode(self, context: torch.Tensor, batch: Batch, **extra: Any) -> Prediction:
        return Prediction(traj=self.decode_tensors(context, batch.hist, batch.hist_mask))  # [B, 1, Tf, 2]

    def decode_tensors(
        self, context: torch.Tensor, hist: torch.Tensor, hist_mask: torch.Tensor, noise: torch.Tensor | None = None
    ) -> torch.Tensor:
        """Decode on plain tensors (the export contract, ``models/decoders/base.py``).

        Args:
            context: [B, D] encoder output.
            hist: [B, Th, 2] target history (m, target frame).
            hist_mask: [B, Th] bool, observed steps.
            noise: ignored (the decoder is deterministic).

        Returns:
            [B, 1, Tf, 2] positions (m, target frame).
        """
        state, last_pos = history_state(hist, hist_mask)  # [B, 5], [B, 2]
        x = torch.cat([context, state], dim=1) if self.use_state else context  # [B, D + 5]
        traj = self.trunk(x, last_pos, state[:, 2:4])  # [B, Tf, 2]
        return traj.unsqueeze(1)  # [B, 1, Tf, 2]

    def loss(self, pred: Prediction, batch: Batch, weight: torch.Tensor | None = None) -> torch.Tensor:
        return masked_l2(pred.traj[:, 0], batch.fut, batch.fut_mask, weight, squared=self.squared)
