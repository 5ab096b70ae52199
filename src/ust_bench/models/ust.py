"""The UST network: the spatio-temporal set encoder (paper section III-B) followed by a registered decoder.

``UST`` and the trainable baselines share one interface, ``forward(batch) -> Prediction`` and
``loss(pred, batch, weight)``, so the LightningModule wraps either without branching on which.
Every decoder is handed the encoder (``decoder(encoder, batch)``, ``models/decoders/base.py``), so a decoder that
re-expresses the input in its own frames (the ``centerline`` decoder) runs it itself, with no special path here.
"""

from __future__ import annotations

from typing import Any

import torch
from torch import nn

from ust_bench.data.batch import Batch
from ust_bench.models.decoders import Decoder, build_decoder
from ust_bench.models.decoders.base import Prediction
from ust_bench.models.encoder import USTEncoder


class UST(nn.Module):
    """Encoder + decoder.

    Args:
        encoder: the point-set encoder.
        decoder: a registry decoder whose ``context_dim`` equals ``encoder.out_dim``.
    """

    def __init__(self, encoder: USTEncoder, decoder: Decoder) -> None:
        super().__init__()
        if decoder.context_dim != encoder.out_dim:
            raise ValueError(f"decoder context_dim {decoder.context_dim} != encoder out_dim {encoder.out_dim}")
        self.encoder = encoder
        self.decoder = decoder

    @property
    def num_modes(self) -> int:
        return int(self.decoder.num_modes)

    def forward(self, batch: Batch, **extra: Any) -> Prediction:
        """Predict ``traj [B, K, Tf, 2]`` (target frame); ``extra`` holds decoder-specific inputs."""
        return self.decoder(self.encoder, batch, **extra)

    def loss(self, pred: Prediction, batch: Batch, weight: torch.Tensor | None = None) -> torch.Tensor:
        """The decoder's training loss (scalar)."""
        return self.decoder.loss(pred, batch, weight)


def build_ust(
    hist_steps: int,
    fut_steps: int,
    decoder: str = "lstm",
    encoder_kw: dict[str, Any] | None = None,
    decoder_kw: dict[str, Any] | None = None,
) -> UST:
    """A UST from registry names and flat keyword arguments (what the LightningModule stores)."""
    encoder = USTEncoder(**(encoder_kw or {}))
    return UST(encoder, build_decoder(decoder, encoder.out_dim, hist_steps, fut_steps, **(decoder_kw or {})))
