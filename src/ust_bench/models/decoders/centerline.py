"""The centerline multimodal decoder (paper section IV-A, Argoverse: "In training, we choose a 2-d curvilinear
coordinate system with axes tangential and perpendicular to the most possible centerline of the trajectory. At
inference, we generate diverse future trajectories by using a different centerline as the 2-d curvilinear
coordinate system. With multiple candidate centerlines, we can define various origins and reference frames").

The paper uses "the basic implementation offered by Argoverse baseline" (jagjeet-singh/argoverse-forecasting):
the whole input is re-expressed in each centerline's curvilinear frame and the network predicts in that frame.
Here that means the *encoder* runs once per frame: the decoder contract hands every decoder the encoder
(:meth:`CenterlineDecoder.forward`).

Curvilinear frame of a centerline (:mod:`ust_bench.geometry`, the miter map): ``s`` arc length (m), ``d`` signed
left offset (m). Conventions of this module:

- **Origin.** ``s`` is shifted so that the target's last observed position has ``s = 0`` (the paper's "various
  origins"); ``d`` is not shifted (the target's lateral offset from the lane is information). Every point
  ``(x, y)`` of the scene, the target history and the future become ``(s - s0, d)``; velocities ``(vx, vy)`` are
  rotated into the tangent/normal of the lane segment the point lies on, ``(v . t, v . n)``. ``t``, type, id and
  ``has_vel`` are unchanged. Geometry runs in float64 and is cast back to the batch dtype.
- **Which frame.** Training (``module.training``): ``batch.oracle_lane`` (the training-mode "most likely"
  centerline, ranked with history and future) where ``has_oracle`` and the lane is usable; otherwise the top
  usable candidate; otherwise the *identity frame*, a straight line along +x through the origin, in which
  ``(s - s0, d) = (x - x_last, y)``: a sample with no lane is predicted in the Cartesian target frame. Inference:
  one frame per usable candidate, in the given rank order, at most ``num_modes``; the identity frame when a sample
  has none. A lane is *usable* when its ``lane_mask`` bit is set, it is finite and none of its segments is shorter
  than :data:`MIN_LANE_SEGMENT` (the all-zero padding of missing candidates never qualifies).
- **Batched encoding.** All (sample, frame) pairs are packed into one batch of ``R`` copies (only the frames that
  exist: ``R = sum_b n_b``), encoded in one pass and decoded in one LSTM pass. BatchNorm therefore sees the copies
  together in training; at inference it uses running statistics, so each copy's output is independent of the
  others.
- **Modes.** ``K = num_modes`` (6, the leaderboard's K) in training and inference alike. Slots ``0 .. n_b - 1``
  hold the per-candidate predictions in candidate rank order (``n_b >= 1``: the identity frame counts as one);
  slots ``n_b .. K - 1`` are filled by **noise injection as the variety decoder does**: ``z ~ N(0, noise_scale^2 I)``
  of size ``noise_dim`` concatenated to the context of the best frame (slot 0's), decoded by the same LSTM; the
  lane predictions use ``z = 0``. In training ``n_b = 1`` (the oracle frame) and slots 1..K-1 are the noise modes.
- **Probabilities** are a documented *ranking*, not a calibrated likelihood: ``prob_k = (1 / (k + 1)) / H_K``
  (harmonic weights over the slot index, :func:`rank_probabilities`). They strictly decrease with the slot, so the
  argoverse-api top-K selection keeps candidates in their rank order, and the noise-filled modes always rank below
  every real candidate.
- **Loss** (in the curvilinear frame, as the Argoverse baseline trains): the masked L2 (:func:`masked_l2`) of
  slot 0's ``(s, d)`` against the future in the same frame, plus ``noise_weight`` times the variety loss
  (:func:`variety_loss`, best of K-1 by ADE) of the noise modes in that frame; without that term the noise columns
  of the LSTM would receive no gradient and weight decay would erase them. The ``(s, d)`` tensors travel on the
  :class:`CenterlinePrediction` (``sd``, ``sd_fut``). In evaluation mode slot 0's frame is the top candidate, so
  the validation loss is the same quantity measured in the frame the prediction was made in.

Positions are mapped back to the target frame with :func:`ust_bench.geometry.from_frenet` (differentiable).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any, Final

import torch

from ust_bench.data.batch import Batch
from ust_bench.data.schema import F_VX, F_VY, F_X, F_Y
from ust_bench.geometry import from_frenet, to_frenet
from ust_bench.losses import masked_l2, variety_loss
from ust_bench.models.decoders.base import STATE_DIM, Decoder, Prediction, mode_noise, target_state
from ust_bench.models.decoders.lstm import LSTMTrunk
from ust_bench.models.layers import last_observed_state, pad_points

#: A lane with a segment shorter than this (m) is unusable: its direction is undefined (zero padding, duplicates).
MIN_LANE_SEGMENT: Final[float] = 1e-4
#: Half length (m) of the identity frame's straight line; beyond it ``to_frenet`` extrapolates linearly, which is
#: still exact for a straight line, so the value only has to keep float64 arc lengths well conditioned.
IDENTITY_HALF_LENGTH: Final[float] = 1000.0
#: Points x lane samples transformed per ``to_frenet`` call: its float64 temporaries are [copies, Pmax, S-1], and
#: at inference an AV2-sized batch has hundreds of copies of thousands of points.
FRENET_CHUNK: Final[int] = 1 << 21


@dataclass
class CenterlinePrediction(Prediction):
    """A :class:`Prediction` that also carries the curvilinear quantities the loss needs.

    Attributes:
        sd: [B, K, Tf, 2] in slot 0's frame, ``(s - s0, d)`` (m): index 0 is slot 0's prediction, indices 1..K-1
            the K-1 noise modes (which fill ``traj`` slots n_b..K-1; candidates 1..n_b-1 live in other frames and
            are not stored).
        sd_fut: [B, Tf, 2] the ground-truth future in slot 0's frame (m); 0 where masked.
    """

    sd: torch.Tensor | None = None
    sd_fut: torch.Tensor | None = None


def rank_probabilities(num_samples: int, num_modes: int, device: torch.device | None = None) -> torch.Tensor:
    """The documented ranking ``prob_k = (1 / (k + 1)) / sum_j 1 / (j + 1)`` over mode slots.

    Args:
        num_samples: B.
        num_modes: K.
        device: output device.

    Returns:
        [B, K] float32, strictly decreasing along K, rows sum to 1.
    """
    w = 1.0 / torch.arange(1, num_modes + 1, dtype=torch.float32, device=device)  # [K]
    return (w / w.sum()).expand(num_samples, num_modes).clone()  # [B, K]


def usable_lanes(lanes: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
    """Which polylines can define a curvilinear frame.

    Args:
        lanes: [..., S, 2] polylines (m).
        mask: [...] bool existence flags, or None for all.

    Returns:
        [...] bool: in ``mask``, finite, S >= 2 and every segment at least :data:`MIN_LANE_SEGMENT` long.
    """
    if lanes.shape[-2] < 2:
        return torch.zeros(lanes.shape[:-2], dtype=torch.bool, device=lanes.device)
    seg = torch.linalg.vector_norm(lanes[..., 1:, :] - lanes[..., :-1, :], dim=-1)  # [..., S-1]
    ok = torch.isfinite(lanes).all(dim=(-1, -2)) & (seg >= MIN_LANE_SEGMENT).all(dim=-1)  # [...]
    return ok if mask is None else ok & mask


def identity_lane(samples: int, dtype: torch.dtype, device: torch.device) -> torch.Tensor:
    """The identity frame's centerline: a straight line along +x through the origin.

    Args:
        samples: S, points of the polyline.
        dtype: output dtype.
        device: output device.

    Returns:
        [S, 2] points from ``(-IDENTITY_HALF_LENGTH, 0)`` to ``(IDENTITY_HALF_LENGTH, 0)`` (m).
    """
    x = torch.linspace(-IDENTITY_HALF_LENGTH, IDENTITY_HALF_LENGTH, max(samples, 2), dtype=dtype, device=device)
    return torch.stack([x, torch.zeros_like(x)], dim=-1)  # [S, 2]


@dataclass
class FramePlan:
    """Which curvilinear frames a batch is expressed in.

    Attributes:
        lanes: [R, S, 2] one usable polyline per (sample, frame) pair (m, target frame), float64.
        src: [R] int64 sample of each pair. Pairs are ordered frame-major: pairs ``0 .. B-1`` are every sample's
            best frame (slot 0) in sample order, then every sample's second frame, and so on.
        slot: [R] int64 rank of each pair's frame within its sample (its mode slot).
        num_frames: [B] int64 frames per sample, ``n_b >= 1``.
    """

    lanes: torch.Tensor
    src: torch.Tensor
    slot: torch.Tensor
    num_frames: torch.Tensor


def plan_frames(batch: Batch, training: bool, max_frames: int) -> FramePlan:
    """Choose the frames of each sample (module docstring, "Which frame").

    Args:
        batch: uses ``lanes``, ``lane_mask``, ``oracle_lane``, ``has_oracle`` when present.
        training: the oracle frame only (one per sample) instead of one frame per candidate.
        max_frames: at most this many candidate frames per sample at inference (K).

    Returns:
        The plan.
    """
    b, dev = batch.batch_size, batch.hist.device
    lanes = batch.lanes
    s = lanes.shape[-2] if lanes is not None else (batch.oracle_lane.shape[-2] if batch.oracle_lane is not None else 2)
    ident = identity_lane(s, torch.float64, dev)  # [S, 2]
    if lanes is not None:
        lanes = lanes.to(torch.float64)  # [B, L, S, 2]
        mask = batch.lane_mask if batch.lane_mask is not None else torch.ones(lanes.shape[:2], dtype=torch.bool)
        ok = usable_lanes(lanes, mask.to(dev))  # [B, L]
        # Compact the usable candidates to the front, keeping their rank order (stable sort on "unusable").
        order = torch.sort((~ok).to(torch.int8), dim=1, stable=True).indices  # [B, L]
        lanes = lanes.gather(1, order[:, :, None, None].expand_as(lanes))  # [B, L, S, 2]
        n_ok = ok.sum(dim=1)  # [B]
    else:
        lanes = ident.expand(b, 1, s, 2)  # [B, 1, S, 2]
        n_ok = torch.zeros(b, dtype=torch.long, device=dev)
    if training:
        best = torch.where((n_ok > 0)[:, None, None], lanes[:, 0], ident)  # [B, S, 2]
        if batch.oracle_lane is not None and batch.oracle_lane.shape[-2] == s:
            oracle = batch.oracle_lane.to(torch.float64)  # [B, S, 2]
            has = batch.has_oracle if batch.has_oracle is not None else torch.ones(b, dtype=torch.bool)
            use = usable_lanes(oracle, has.to(dev))  # [B]
            best = torch.where(use[:, None, None], oracle, best)
        rows = torch.arange(b, device=dev)
        return FramePlan(best, rows, torch.zeros_like(rows), torch.ones_like(rows))
    n = n_ok.clamp(max=max_frames)  # [B]
    first = torch.where((n > 0)[:, None, None], lanes[:, 0], ident)  # [B, S, 2]
    parts, srcs, slots = [first], [torch.arange(b, device=dev)], [torch.zeros(b, dtype=torch.long, device=dev)]
    for c in range(1, int(n.max()) if b > 0 else 0):
        sel = torch.nonzero(n > c).squeeze(1)  # [R_c]
        parts.append(lanes[sel, c])
        srcs.append(sel)
        slots.append(torch.full_like(sel, c))
    return FramePlan(torch.cat(parts), torch.cat(srcs), torch.cat(slots), n.clamp(min=1))


def _tangent(s: torch.Tensor, lanes: torch.Tensor) -> torch.Tensor:
    """Unit tangent of the segment each arc length falls on (the segment ``from_frenet`` uses).

    Args:
        s: [R, N] arc lengths along each lane (m, from its first vertex).
        lanes: [R, S, 2] polylines.

    Returns:
        [R, N, 2] unit tangents.
    """
    seg = lanes[:, 1:] - lanes[:, :-1]  # [R, S-1, 2]
    seg_len = torch.linalg.vector_norm(seg, dim=-1)  # [R, S-1]
    cum = torch.cumsum(seg_len, dim=1)  # [R, S-1] arc length at the end of each segment
    i = torch.searchsorted(cum[:, :-1].contiguous(), s.contiguous(), right=True)  # [R, N] in [0, S-2]
    tan = seg / seg_len[..., None]  # [R, S-1, 2]
    return tan.gather(1, i[..., None].expand(*i.shape, 2))  # [R, N, 2]


def trajectory_to_frame(xy: torch.Tensor, mask: torch.Tensor, lanes: torch.Tensor, s0: torch.Tensor) -> torch.Tensor:
    """Target-frame trajectories to shifted curvilinear coordinates ``(s - s0, d)``, 0 at masked steps.

    Args:
        xy: [R, T, 2] positions (m).
        mask: [R, T] bool, valid steps.
        lanes: [R, S, 2] float64 frames.
        s0: [R] float64 arc length of each copy's origin (the target's last observed position).

    Returns:
        [R, T, 2] float64 ``(s - s0, d)`` (m).
    """
    sd = to_frenet(xy.to(torch.float64), lanes)  # [R, T, 2]
    sd = sd - torch.stack([s0, torch.zeros_like(s0)], dim=-1)[:, None, :]  # [R, T, 2]
    return torch.where(mask[..., None], sd, 0.0)


def trajectory_from_frame(sd: torch.Tensor, lanes: torch.Tensor, s0: torch.Tensor) -> torch.Tensor:
    """Shifted curvilinear ``(s - s0, d)`` back to target-frame positions (differentiable in ``sd``).

    Args:
        sd: [R, ..., T, 2] positions in each copy's frame (m).
        lanes: [R, S, 2] float64 frames.
        s0: [R] float64 origin arc lengths.

    Returns:
        [R, ..., T, 2] positions (m) in ``sd``'s dtype.
    """
    extra = sd.dim() - 3
    shift = torch.stack([s0, torch.zeros_like(s0)], dim=-1).view(-1, *([1] * (extra + 1)), 2)  # [R, 1.., 1, 2]
    cl = lanes.view(lanes.shape[0], *([1] * extra), *lanes.shape[1:])  # [R, 1.., S, 2]
    return from_frenet(sd.to(torch.float64) + shift, cl).to(sd.dtype)


def frame_origin(batch: Batch, plan: FramePlan) -> torch.Tensor:
    """Arc length of each copy's origin: the target's last observed position projected on the copy's lane.

    Args:
        batch: the Cartesian batch.
        plan: its frames.

    Returns:
        [R] float64 ``s0`` (m).
    """
    last_pos, _, _, _ = last_observed_state(batch.hist, batch.hist_mask)  # [B, 2]
    return to_frenet(last_pos[plan.src, None, :].to(torch.float64), plan.lanes)[:, 0, 0]  # [R]


def frenet_batch(batch: Batch, plan: FramePlan, with_points: bool = True) -> tuple[Batch, torch.Tensor]:
    """Re-express a batch in the curvilinear frames of a plan: one copy per (sample, frame) pair.

    Args:
        batch: the Cartesian batch (target frame).
        plan: the frames (:func:`plan_frames`).
        with_points: also transform the scene points (the encoder's input); otherwise the copies get no points.

    Returns:
        The batch of R copies (points, history and future in ``(s - s0, d)``, velocities in the lanes' tangent and
        normal; ``lanes``/``oracle_lane`` dropped) and ``s0`` [R] float64.
    """
    src, lanes = plan.src, plan.lanes
    s0 = frame_origin(batch, plan)  # [R]
    hist = trajectory_to_frame(batch.hist[src], batch.hist_mask[src], lanes, s0).to(batch.hist.dtype)  # [R, Th, 2]
    fut = trajectory_to_frame(batch.fut[src], batch.fut_mask[src], lanes, s0).to(batch.fut.dtype)  # [R, Tf, 2]
    r = src.shape[0]
    if with_points:
        counts = torch.bincount(batch.point_sample, minlength=batch.batch_size)  # [B]
        starts = torch.cumsum(counts, 0) - counts  # [B]
        rep = counts[src]  # [R] points per copy
        total = int(rep.sum())
        first = torch.repeat_interleave(torch.cumsum(rep, 0) - rep, rep, output_size=total)  # [P']
        idx = torch.repeat_interleave(starts[src], rep, output_size=total) - first  # [P']
        idx = idx + torch.arange(total, device=src.device)  # [P'] point rows of every copy, copy by copy
        point_sample = torch.repeat_interleave(torch.arange(r, device=src.device), rep, output_size=total)  # [P']
        pts = batch.points[idx]  # [P', F]
        # Padded per copy, [R, Pmax, 2], so each lane's segment frame is computed once, not once per point.
        xy_pad, real = pad_points(pts[:, [F_X, F_Y]].to(torch.float64), point_sample, r)  # [R, Pmax, 2], [R, Pmax]
        step = max(1, FRENET_CHUNK // max(1, xy_pad.shape[1] * lanes.shape[1]))  # copies per chunk
        sd_pad = torch.cat([to_frenet(xy_pad[i : i + step], lanes[i : i + step]) for i in range(0, r, step)])
        tan_pad = _tangent(sd_pad[..., 0], lanes)  # [R, Pmax, 2]
        sd, tan = sd_pad[real], tan_pad[real]  # [P', 2] in packed order (pad_points keeps it)
        v = pts[:, [F_VX, F_VY]].to(torch.float64)  # [P', 2]
        v_sd = torch.stack([(v * tan).sum(-1), v[:, 1] * tan[:, 0] - v[:, 0] * tan[:, 1]], dim=-1)  # [P', 2]
        pts = pts.clone()
        pts[:, F_X] = (sd[:, 0] - s0[point_sample]).to(pts.dtype)
        pts[:, F_Y] = sd[:, 1].to(pts.dtype)
        pts[:, F_VX] = v_sd[:, 0].to(pts.dtype)
        pts[:, F_VY] = v_sd[:, 1].to(pts.dtype)
    else:
        pts = batch.points.new_zeros(0, batch.points.shape[1])
        point_sample = batch.point_sample.new_zeros(0)
    out = replace(
        batch,
        points=pts,
        point_sample=point_sample,
        hist=hist,
        hist_mask=batch.hist_mask[src],
        fut=fut,
        fut_mask=batch.fut_mask[src],
        agent_type=batch.agent_type[src],
        sample_id=batch.sample_id[src],
        origin=batch.origin[src],
        heading=batch.heading[src],
        lanes=None,
        lane_mask=None,
        oracle_lane=None,
        has_oracle=None,
    )
    return out, s0


def assemble_modes(lane_xy: torch.Tensor, fill_xy: torch.Tensor, plan: FramePlan, num_modes: int) -> torch.Tensor:
    """Put per-frame predictions into their mode slots and fill the rest.

    Args:
        lane_xy: [R, Tf, 2] one prediction per (sample, frame) pair (target frame, m).
        fill_xy: [B, K-1, Tf, 2] filler trajectories per sample, used in order for slots ``n_b .. K-1``.
        plan: the frames.
        num_modes: K.

    Returns:
        [B, K, Tf, 2] slot k < n_b: the prediction in the sample's k-th frame; slot k >= n_b: ``fill_xy[:, k - n_b]``.
    """
    b = plan.num_frames.shape[0]
    dev = lane_xy.device
    pair = torch.full((b, num_modes), -1, dtype=torch.long, device=dev)  # [B, K]
    pair[plan.src, plan.slot] = torch.arange(plan.src.shape[0], device=dev)
    k = torch.arange(num_modes, device=dev)  # [K]
    fill_idx = (k[None, :] - plan.num_frames[:, None]).clamp(min=0, max=max(num_modes - 2, 0))  # [B, K]
    rows = torch.arange(b, device=dev)[:, None].expand(b, num_modes)  # [B, K]
    if fill_xy.shape[1] > 0:
        filled = fill_xy[rows, fill_idx]  # [B, K, Tf, 2]
    else:
        filled = lane_xy.new_zeros(b, num_modes, *lane_xy.shape[1:])
    lane = lane_xy[pair.clamp(min=0)]  # [B, K, Tf, 2]
    return torch.where((pair >= 0)[..., None, None], lane, filled)


class CenterlineDecoder(Decoder):
    """One LSTM prediction per candidate centerline's curvilinear frame, noise-filled to K modes.

    Args:
        context_dim: D, encoder context width.
        hist_steps: Th.
        fut_steps: Tf.
        num_modes: K (the leaderboard's 6).
        hidden: LSTM hidden size (paper: 128).
        num_layers: stacked LSTM layers.
        dropout: dropout on the LSTM input (training only).
        noise_dim: width of the noise vector concatenated to the context for the filler modes.
        noise_scale: standard deviation of that noise.
        noise_weight: weight of the noise modes' variety loss (0 leaves them untrained).
        output: ``"displacement"`` or ``"position"`` (as in the ``lstm`` decoder), in ``(s, d)``.
        use_state: feed the target's last ``(s, d)`` state next to the context.
        squared: penalise squared distances instead of distances.
    """

    needs_lanes = True  # batches must carry candidate centerlines (a lane table); the CLI falls back
    not_exportable_because = (
        "its inference encodes each sample once per usable candidate lane, a data-dependent number of copies "
        "(plan_frames), which neither TorchScript nor ONNX captures as written"
    )
    stochastic = True  # the filler modes are noise-injected

    def __init__(
        self,
        context_dim: int,
        hist_steps: int,
        fut_steps: int,
        num_modes: int = 6,
        hidden: int = 128,
        num_layers: int = 1,
        dropout: float = 0.0,
        noise_dim: int = 16,
        noise_scale: float = 1.0,
        noise_weight: float = 1.0,
        output: str = "displacement",
        use_state: bool = True,
        squared: bool = False,
    ) -> None:
        super().__init__(context_dim, hist_steps, fut_steps)
        if num_modes < 1 or noise_dim < 1 or noise_scale < 0 or noise_weight < 0:
            raise ValueError(
                "need num_modes >= 1, noise_dim >= 1, noise_scale >= 0, noise_weight >= 0; got "
                f"{num_modes}, {noise_dim}, {noise_scale}, {noise_weight}"
            )
        self.num_modes = num_modes
        self.noise_dim = noise_dim
        self.noise_scale = noise_scale
        self.noise_weight = noise_weight
        self.use_state = use_state
        self.squared = squared
        in_dim = context_dim + noise_dim + (STATE_DIM if use_state else 0)
        self.trunk = LSTMTrunk(in_dim, hidden, fut_steps, num_layers, dropout, output)

    def forward(
        self,
        encoder: Callable[[Batch], torch.Tensor],
        batch: Batch,
        generator: torch.Generator | None = None,
        **extra: Any,
    ) -> CenterlinePrediction:
        """Encode and decode in the curvilinear frames (oracle in training, every candidate at inference).

        Args:
            encoder: the UST encoder (``out_dim == context_dim``).
            batch: the Cartesian batch; ``lanes``/``lane_mask``/``oracle_lane``/``has_oracle`` may be None.
            generator: optional RNG for the filler noise, for reproducible outputs.
            **extra: ignored.

        Returns:
            ``traj [B, K, Tf, 2]`` (target frame, m), ``prob [B, K]`` (:func:`rank_probabilities`), and the
            curvilinear ``sd``/``sd_fut`` of slot 0's frame for the loss.
        """
        b, k = batch.batch_size, self.num_modes
        plan = plan_frames(batch, self.training, k)
        fb, s0 = frenet_batch(batch, plan)
        ctx = encoder(fb)  # [R, D]
        r = ctx.shape[0]
        state, last_pos = target_state(fb)  # [R, 5], [R, 2]
        n_fill = k - 1
        z = mode_noise(batch, (n_fill, self.noise_dim), training=self.training, generator=generator, like=ctx)
        z = z * self.noise_scale  # [B, K-1, Z]
        lane_in = [ctx, ctx.new_zeros(r, self.noise_dim)] + ([state] if self.use_state else [])
        fill_in = [ctx[:b, None].expand(-1, n_fill, -1), z]  # slot 0's pairs are rows 0..B-1 (FramePlan.src)
        if self.use_state:
            fill_in.append(state[:b, None].expand(-1, n_fill, -1))
        lane_x = torch.cat(lane_in, dim=1)  # [R, I]
        fill_x = torch.cat(fill_in, dim=2).reshape(b * n_fill, lane_x.shape[1])  # [B(K-1), I]
        x = torch.cat([lane_x, fill_x])  # [R + B(K-1), I]
        origin = torch.cat([last_pos, last_pos[:b, None].expand(-1, n_fill, -1).reshape(b * n_fill, 2)])
        base = torch.cat([state[:, 2:4], state[:b, None, 2:4].expand(-1, n_fill, -1).reshape(b * n_fill, 2)])
        sd_all = self.trunk(x, origin, base)  # [R + B(K-1), Tf, 2]
        sd_lane, sd_fill = sd_all[:r], sd_all[r:].view(b, n_fill, self.fut_steps, 2)  # [R, Tf, 2], [B, K-1, Tf, 2]
        lane_xy = trajectory_from_frame(sd_lane, plan.lanes, s0)  # [R, Tf, 2]
        fill_xy = trajectory_from_frame(sd_fill, plan.lanes[:b], s0[:b])  # [B, K-1, Tf, 2]
        traj = assemble_modes(lane_xy, fill_xy, plan, k)  # [B, K, Tf, 2]
        sd = torch.cat([sd_lane[:b, None], sd_fill], dim=1)  # [B, K, Tf, 2]
        prob = rank_probabilities(b, k, traj.device)
        return CenterlinePrediction(traj=traj, prob=prob, sd=sd, sd_fut=fb.fut[:b])

    def loss(self, pred: Prediction, batch: Batch, weight: torch.Tensor | None = None) -> torch.Tensor:
        """Masked L2 of slot 0 in its frame, plus the noise modes' variety loss (module docstring, "Loss").

        Args:
            pred: this decoder's output on ``batch`` (a :class:`CenterlinePrediction`).
            batch: ``fut_mask [B, Tf]``.
            weight: [B] per-sample weights, or None.

        Returns:
            Scalar loss (m, or m^2 with ``squared``).

        Raises:
            ValueError: when ``pred`` does not carry the curvilinear tensors.
        """
        if not isinstance(pred, CenterlinePrediction) or pred.sd is None or pred.sd_fut is None:
            raise ValueError("CenterlineDecoder.loss needs the CenterlinePrediction of its forward")
        loss = masked_l2(pred.sd[:, 0], pred.sd_fut, batch.fut_mask, weight, squared=self.squared)
        if pred.sd.shape[1] > 1 and self.noise_weight > 0:
            noise = variety_loss(pred.sd[:, 1:], pred.sd_fut, batch.fut_mask, weight, squared=self.squared)
            loss = loss + self.noise_weight * noise
        return loss
