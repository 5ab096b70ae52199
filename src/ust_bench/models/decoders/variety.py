"""The stochastic decoder (paper section III-C: "inject a zero-mean Gaussian noise to the encoded feature C in each
decoding process, and using variety loss as supervision", after Social GAN, Gupta et al. 2018).

Design:

- noise: for each of the K samples, ``z ~ N(0, noise_scale^2 I)`` of size ``noise_dim`` is concatenated to the
  context (Social GAN's injection; the paper does not say concatenate or add, and concatenation keeps the context
  itself intact);
- all K samples are decoded in one batched pass over ``[B * K, ...]`` rows by the same LSTM trunk as the ``lstm``
  decoder;
- training: :func:`ust_bench.losses.variety_loss` (best of K by masked ADE);
- noise is sampled at evaluation too (that is what makes the K outputs differ), each sample's from its own key
  (:func:`~ust_bench.models.decoders.base.mode_noise`: independent of the batch); pass ``generator=`` to
  :meth:`VarietyDecoder.forward` for reproducible samples;
- ``prob`` is None: the K outputs are equally likely draws, not ranked modes (metrics treat None as uniform).
"""

from __future__ import annotations

from typing import Any

import torch

from ust_bench.data.batch import Batch
from ust_bench.losses import variety_loss
from ust_bench.models.decoders.base import STATE_DIM, ContextDecoder, Prediction, history_state, mode_noise
from ust_bench.models.decoders.lstm import LSTMTrunk


class VarietyDecoder(ContextDecoder):
    """Noise-injected LSTM decoder producing K sampled trajectories, trained with the variety loss.

    Args:
        context_dim: D, encoder context width.
        hist_steps: Th.
        fut_steps: Tf.
        num_modes: K, samples per target (the benchmark's minADE/minFDE use 6).
        noise_dim: width of the injected noise vector.
        noise_scale: standard deviation of the noise.
        hidden: LSTM hidden size (paper: 128).
        num_layers: stacked LSTM layers.
        dropout: dropout on the LSTM input (training only).
        output: ``"displacement"`` or ``"position"`` (as in the ``lstm`` decoder).
        use_state: feed the target's last state next to the context.
        squared: penalise the best mode's squared distances instead of distances.
    """

    stochastic = True  # K noise-injected samples
    exportable = True  # decode_tensors, with the noise as an input: TorchScript and ONNX

    def __init__(
        self,
        context_dim: int,
        hist_steps: int,
        fut_steps: int,
        num_modes: int = 6,
        noise_dim: int = 16,
        noise_scale: float = 1.0,
        hidden: int = 128,
        num_layers: int = 1,
        dropout: float = 0.0,
        output: str = "displacement",
        use_state: bool = True,
        squared: bool = False,
    ) -> None:
        super().__init__(context_dim, hist_steps, fut_steps)
        if num_modes < 1 or noise_dim < 1 or noise_scale < 0:
            raise ValueError(
                f"need num_modes >= 1, noise_dim >= 1, noise_scale >= 0; got {num_modes}, {noise_dim}, {noise_scale}"
            )
        self.num_modes = num_modes
        self.noise_dim = noise_dim
        self.noise_scale = noise_scale
        self.use_state = use_state
        self.squared = squared
        in_dim = context_dim + noise_dim + (STATE_DIM if use_state else 0)
        self.trunk = LSTMTrunk(in_dim, hidden, fut_steps, num_layers, dropout, output)

    def decode(
        self, context: torch.Tensor, batch: Batch, generator: torch.Generator | None = None, **extra: Any
    ) -> Prediction:
        """Decode K noisy samples per target.

        Args:
            context: [B, D] encoder output.
            batch: the batch (target history).
            generator: optional RNG for the noise (on the context's device), for reproducible samples.
            **extra: ignored.

        Returns:
            ``traj [B, K, Tf, 2]``, ``prob`` None.
        """
        b, k = context.shape[0], self.num_modes
        z = mode_noise(batch, (k, self.noise_dim), training=self.training, generator=generator, like=context)
        assert z.shape[0] == b  # [B, K, Z]
        return Prediction(traj=self.decode_tensors(context, batch.hist, batch.hist_mask, z))  # [B, K, Tf, 2]

    def decode_tensors(
        self, context: torch.Tensor, hist: torch.Tensor, hist_mask: torch.Tensor, noise: torch.Tensor | None = None
    ) -> torch.Tensor:
        """Decode K samples on plain tensors, the noise given (the export contract, ``models/decoders/base.py``).

        Args:
            context: [B, D] encoder output.
            hist: [B, Th, 2] target history (m, target frame).
            hist_mask: [B, Th] bool, observed steps.
            noise: [B, K, Z] standard-normal draws (``Z = noise_dim``), scaled by ``noise_scale`` here.

        Returns:
            [B, K, Tf, 2] positions (m, target frame).

        Raises:
            ValueError: ``noise`` missing or not [B, K, Z].
        """
        b, k = context.shape[0], self.num_modes
        if noise is None or list(noise.shape) != [b, k, self.noise_dim]:
            got = "None" if noise is None else str(list(noise.shape))
            raise ValueError(f"VarietyDecoder needs noise [B, K, Z] = {[b, k, self.noise_dim]}, got {got}")
        z = noise * self.noise_scale  # [B, K, Z]
        parts = [context.unsqueeze(1).expand(-1, k, -1), z]  # [B, K, D], [B, K, Z]
        state, last_pos = history_state(hist, hist_mask)  # [B, 5], [B, 2]
        if self.use_state:
            parts.append(state.unsqueeze(1).expand(-1, k, -1))  # [B, K, 5]
        x = torch.cat(parts, dim=2).reshape(b * k, -1)  # [B*K, D + Z + 5]
        origin = last_pos.unsqueeze(1).expand(-1, k, -1).reshape(b * k, 2)  # [B*K, 2]
        base = state[:, 2:4].unsqueeze(1).expand(-1, k, -1).reshape(b * k, 2)  # [B*K, 2] last velocity
        return self.trunk(x, origin, base).view(b, k, self.fut_steps, 2)  # [B, K, Tf, 2]

    def loss(self, pred: Prediction, batch: Batch, weight: torch.Tensor | None = None) -> torch.Tensor:
        return variety_loss(pred.traj, batch.fut, batch.fut_mask, weight, squared=self.squared)
