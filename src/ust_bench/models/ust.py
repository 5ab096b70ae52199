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
    """A UST from registry names and flat keyword arguments (what the LightningModule stores).

    Raises:
        ValueError: the points lack time or velocity but the decoder would bring it back (see
            :func:`check_clean_inputs`).
    """
    encoder = USTEncoder(**(encoder_kw or {}))
    check_clean_inputs(encoder.features, decoder_kw or {})
    return UST(encoder, build_decoder(decoder, encoder.out_dim, hist_steps, fut_steps, **(decoder_kw or {})))


def check_clean_inputs(features: tuple[str, ...], decoder_kw: dict[str, Any]) -> None:
    """Keep the input ablation clean (paper Table IV): without ``t`` or ``v`` in the points, no other input may
    bring velocity back. The decoder's last-state input holds the last two-point velocity (a time derivative) and
    the ``residual`` output adds corrections to it, so both are refused unless the points carry time and velocity.

    Raises:
        ValueError: naming the feature that is missing and the decoder input that would reintroduce it.
    """
    missing = [g for g in ("t", "v") if g not in features]
    if not missing:
        return
    leaks = []
    if decoder_kw.get("use_state", True):
        leaks.append("the decoder's last-state input (dec_state)")
    if decoder_kw.get("output", "displacement") == "residual":
        leaks.append("the residual output's constant-velocity base (dec_output='residual')")
    if leaks:
        raise ValueError(
            f"features {','.join(features)!r} lack {' and '.join(missing)}, but {' and '.join(leaks)} would bring "
            "velocity back: use dec_state=False and dec_output='displacement' (train --no-dec-state "
            "--dec-output displacement)"
        )
