"""The packed batch that every model consumes (dataset-agnostic).

Points of all samples are packed into one flat ``[P, F]`` tensor with a ``[P]`` sample index, never padded:
the paper's BatchNorm then normalises over real points only (see docs/model.md).
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import torch


@dataclass
class Batch:
    """A batch of B samples with P points in all.

    Attributes:
        points: [P, F] float32 point features, fields ``schema.POINT_FIELDS``, target frame.
        point_sample: [P] int64 sample index in ``[0, B)``, sorted ascending.
        hist: [B, Th, 2] float32 target history positions (m, target frame); 0 where masked.
        hist_mask: [B, Th] bool, observed history steps.
        fut: [B, Tf, 2] float32 target future positions (m, target frame); 0 where masked.
        fut_mask: [B, Tf] bool, valid future steps.
        agent_type: [B] int64 canonical AgentType of the target.
        sample_id: [B] int64 row of the sample in its split (maps predictions back to raw ids).
        origin: [B, 2] float64 world position of the target-frame origin (m).
        heading: [B] float32 world rotation of the target frame (rad).
        lanes: [B, L, S, 2] float32 candidate centerlines, target frame, best first (datasets with maps), or None.
        lane_mask: [B, L] bool, which candidates exist, or None.
        oracle_lane: [B, S, 2] float32 the training-mode ("most likely") centerline, or None.
        has_oracle: [B] bool, whether ``oracle_lane`` exists, or None.
        group: [B] int64 scene id within the split (samples sharing recording and last observed frame: one
            Social-GAN window on ETH/UCY), for per-scene metrics; None when the data carries none.
        noise_key: [B] int64 a hash of each sample's identity (recording, track, frame), which seeds a stochastic
            decoder's evaluation noise (``models/decoders/base.py: mode_noise``); None when the data carries none.
    """

    points: torch.Tensor
    point_sample: torch.Tensor
    hist: torch.Tensor
    hist_mask: torch.Tensor
    fut: torch.Tensor
    fut_mask: torch.Tensor
    agent_type: torch.Tensor
    sample_id: torch.Tensor
    origin: torch.Tensor
    heading: torch.Tensor
    lanes: torch.Tensor | None = None
    lane_mask: torch.Tensor | None = None
    oracle_lane: torch.Tensor | None = None
    has_oracle: torch.Tensor | None = None
    group: torch.Tensor | None = None
    noise_key: torch.Tensor | None = None

    @property
    def batch_size(self) -> int:
        return int(self.hist.shape[0])

    def to(self, device: torch.device | str) -> Batch:
        return Batch(**{f.name: _to(getattr(self, f.name), device) for f in fields(self)})

    def to_world(self, xy: torch.Tensor) -> torch.Tensor:
        """Map target-frame positions back to world coordinates.

        Args:
            xy: [B, ..., 2] positions in each sample's target frame (m).

        Returns:
            [B, ..., 2] float64 world positions (m).
        """
        c, s = torch.cos(self.heading).double(), torch.sin(self.heading).double()  # [B]
        shape = (-1,) + (1,) * (xy.dim() - 2)
        c, s = c.view(shape), s.view(shape)
        x, y = xy[..., 0].double(), xy[..., 1].double()
        wx = c * x - s * y + self.origin[:, 0].view(shape)
        wy = s * x + c * y + self.origin[:, 1].view(shape)
        return torch.stack([wx, wy], dim=-1)


def _to(x: torch.Tensor | None, device: torch.device | str) -> torch.Tensor | None:
    return None if x is None else x.to(device)
