"""The UST spatio-temporal set encoder (paper section III-B, Alg. 1 "STPooling").

Every observed (agent, step) of a sample is one point ``{x, y, vx, vy, t, type, id}`` (section III-A). The
encoder embeds each point with an MLP of Linear -> BatchNorm -> ReLU blocks, max-pools the embeddings of a sample
into a global context, then *refines*: it concatenates the context to every point and embeds and pools again
(Alg. 1 has two stages; the paper finds more than two refinements saturate, Fig. 6).

Faithful defaults: 2 layers of width 128 per stage, 2 stages, and, as in Alg. 1 (``cat((context2, x))``), the
second stage concatenates the context to the point's *input* features. Section IV-C's input is "2D location,
velocity, discrete time, and ID" plus the agent type on ApolloScape, i.e. ``features="xy,t,v,type,id"``.

Two exact rewrites make it fast (both tested against the naive form, which is kept as ``naive=True``):

- points stay **packed** ``[P, F]`` and are pooled with a segment max, so BatchNorm sees real points only and no
  compute is spent on padding;
- the refinement's first Linear ``W [ctx; p]`` is computed as ``Wc ctx`` once per sample (gathered to its points)
  plus ``Wp p`` per point; with ``refine_input="points"`` all per-point products with the input features (the
  first stage's first Linear and every ``Wp``) are one fused matmul.

Levers against the over-fitting measured on ApolloScape, all off by default so the default is the paper's model
(a pre-project prototype of Alg. 1, fed ~90 neighbour points, scored WSADE 1.589 on the file-level validation
split against 1.367 for the same network fed only the target's own points; docs/results.md):
``target_branch`` (the target's own points embedded and pooled separately and concatenated to the context, so 90
neighbour points cannot drown its motion), ``id_weight`` (scales the ``is_target`` feature), ``context_dropout``,
``width``, ``n_layers``, ``iterations`` and ``features``.
"""

from __future__ import annotations

from typing import Final

import torch
import torch.nn.functional as F
from torch import nn

from ust_bench.config import DEFAULT_FEATURES
from ust_bench.data.batch import Batch
from ust_bench.data.schema import F_HAS_VEL, F_IS_TARGET, F_T, F_TYPE, F_VX, F_VY, F_X, F_Y, NUM_POINT_FIELDS
from ust_bench.data.spec import NUM_AGENT_TYPES
from ust_bench.models.layers import PointMLP, masked_max, pad_points, scatter_max, segment_lengths, segment_max

#: Feature groups of the paper's input-representation ablation, and the input columns each one adds.
#: ``v`` carries ``has_vel`` with the velocity: a zero velocity is otherwise ambiguous (still vs. unknown).
FEATURE_GROUPS: Final[dict[str, int]] = {"xy": 2, "t": 1, "v": 3, "type": NUM_AGENT_TYPES, "id": 1}
REFINE_INPUTS: Final[tuple[str, ...]] = ("points", "embedding")
#: How packed points are max-pooled: ``segment_max`` (the model's) or the identical ``scatter_max`` (ONNX export).
POOLS: Final[tuple[str, ...]] = ("segment", "scatter")
#: Input columns of the groups that are copied as they are; ``type`` (one-hot) and ``id`` (scaled) follow them in
#: the canonical order of :data:`FEATURE_GROUPS`.
_PLAIN_COLUMNS: Final[dict[str, tuple[int, ...]]] = {"xy": (F_X, F_Y), "t": (F_T,), "v": (F_VX, F_VY, F_HAS_VEL)}


def parse_features(features: str) -> tuple[str, ...]:
    """Parse a comma-separated feature-group list such as ``"xy,t,v"``.

    Args:
        features: groups from :data:`FEATURE_GROUPS`; ``xy`` is required (a point must have a position).

    Returns:
        The groups in canonical order.

    Raises:
        ValueError: on an unknown or missing group.
    """
    groups = {g.strip() for g in features.split(",") if g.strip()}
    unknown = groups - FEATURE_GROUPS.keys()
    if unknown:
        raise ValueError(f"unknown feature group(s) {sorted(unknown)} in {features!r}; valid: {list(FEATURE_GROUPS)}")
    if "xy" not in groups:
        raise ValueError(f"features {features!r} must include 'xy' (valid groups: {list(FEATURE_GROUPS)})")
    return tuple(g for g in FEATURE_GROUPS if g in groups)


def _data_checks() -> bool:
    """Whether data-dependent checks run: in eager mode and TorchScript, not while ``torch.compile`` or
    ``torch.export`` trace (a check that reads tensor values would break their graph)."""
    if torch.jit.is_scripting():
        return True
    return not torch.compiler.is_compiling()


class USTEncoder(nn.Module):
    """Spatio-temporal point-set encoder: packed points -> one context vector per sample.

    Args:
        features: comma-separated input groups (:data:`FEATURE_GROUPS`): ``xy`` position (m), ``t`` time relative
            to now (s), ``v`` velocity (m/s) with its ``has_vel`` flag, ``type`` one-hot agent type, ``id`` the
            is-target flag.
        width: D, width of every embedding layer (paper: 128).
        n_layers: Linear-BatchNorm-ReLU blocks per stage (paper: 2).
        iterations: embed-and-pool stages; 1 is the plain pool, 2 the paper's one refinement.
        refine_input: what the context is concatenated to in a refinement stage: ``"points"`` the input features
            (Alg. 1) or ``"embedding"`` the previous stage's per-point embedding.
        target_branch: also embed the target's own points (``is_target == 1``) with a separate MLP, max-pool them
            and concatenate the result to the context.
        target_width: width of the target branch (default: ``width``).
        context_dropout: dropout probability on the output context (training only).
        context_gate: multiply the scene context by a learned scalar initialised at 0 before the target branch is
            concatenated (beyond the paper), so that training starts from the target's own points alone, as the
            context control (``--context-range 0``) does, and lets the neighbours in as far as they pay. Needs
            ``target_branch``.
        id_weight: multiplier of the ``is_target`` feature (1 is the paper's binary id).
        naive: run the padded reference (masked BatchNorm, masked max, explicit concatenation) instead of the
            packed, factored form. Same parameters and same results; slower. For tests and benchmarks.
    """

    def __init__(
        self,
        features: str = DEFAULT_FEATURES,
        width: int = 128,
        n_layers: int = 2,
        iterations: int = 2,
        refine_input: str = "points",
        target_branch: bool = False,
        target_width: int | None = None,
        context_dropout: float = 0.0,
        id_weight: float = 1.0,
        naive: bool = False,
        context_gate: bool = False,
    ) -> None:
        super().__init__()
        if iterations < 1:
            raise ValueError(f"iterations must be >= 1, got {iterations}")
        if refine_input not in REFINE_INPUTS:
            raise ValueError(f"refine_input must be one of {REFINE_INPUTS}, got {refine_input!r}")
        if not 0.0 <= context_dropout < 1.0:
            raise ValueError(f"context_dropout must be in [0, 1), got {context_dropout}")
        if context_gate and not target_branch:
            raise ValueError("context_gate starts from the target branch alone: it needs target_branch")
        self.features = parse_features(features)
        self.in_dim = sum(FEATURE_GROUPS[g] for g in self.features)
        self.width = width
        self.iterations = iterations
        self.refine_input = refine_input
        self.id_weight = id_weight
        self.naive = naive
        self.stem = PointMLP(self.in_dim, width, n_layers)
        refine_in = self.in_dim if refine_input == "points" else width
        # Each refinement's first Linear is the paper's concat layer W over [context; point], stored whole so the
        # naive path can use it as written; the fast path slices it into Wc = W[:, :D] and Wp = W[:, D:].
        self.refine = nn.ModuleList(PointMLP(width + refine_in, width, n_layers) for _ in range(iterations - 1))
        t_width = (target_width or width) if target_branch else 0
        self.target_mlp = PointMLP(self.in_dim, t_width, n_layers) if target_branch else None
        self.dropout = nn.Dropout(context_dropout)
        # only a gated encoder has the parameter, so ungated checkpoints keep their exact state dict
        self.gate: nn.Parameter | None = nn.Parameter(torch.zeros(1)) if context_gate else None
        self.out_dim = width + t_width
        #: ``"segment"`` or ``"scatter"`` (:data:`POOLS`); same values, the ONNX export switches its copy to scatter.
        self.pool = "segment"
        # Column plan of point_features, as plain attributes (TorchScript reads no module-level constants).
        self._num_fields = NUM_POINT_FIELDS
        self._plain_cols = [c for g in self.features for c in _PLAIN_COLUMNS.get(g, ())]
        self._one_hot_type = "type" in self.features
        self._num_types = NUM_AGENT_TYPES
        self._type_col = F_TYPE
        self._has_id = "id" in self.features
        self._id_col = F_IS_TARGET

    def point_features(self, points: torch.Tensor) -> torch.Tensor:
        """Select and encode the input columns of packed points.

        Args:
            points: [P, NUM_POINT_FIELDS] fields ``schema.POINT_FIELDS``.

        Returns:
            [P, in_dim] float features.
        """
        if points.dim() != 2 or points.shape[1] != self._num_fields:
            raise ValueError(f"points must be [P, {self._num_fields}], got {list(points.shape)}")
        cols = [points[:, self._plain_cols]]  # [P, F_plain]  xy, t, v in group order, one gather
        if self._one_hot_type:
            cols.append(F.one_hot(points[:, self._type_col].long(), self._num_types).to(points.dtype))  # [P, types]
        if self._has_id:
            cols.append(points[:, self._id_col : self._id_col + 1] * self.id_weight)  # [P, 1]
        return torch.cat(cols, dim=1)  # [P, in_dim]

    @torch.jit.unused  # TorchScript compiles :meth:`encode` (plain tensors), not the Batch entry point
    def forward(self, batch: Batch) -> torch.Tensor:
        """Encode a batch.

        Args:
            batch: packed points with a sorted ``point_sample``.

        Returns:
            [B, out_dim] context per sample.
        """
        return self.encode(batch.points, batch.point_sample, batch.batch_size)

    def encode(self, points: torch.Tensor, point_sample: torch.Tensor, num_samples: int) -> torch.Tensor:
        """Encode packed points.

        Args:
            points: [P, NUM_POINT_FIELDS] packed points.
            point_sample: [P] int64 sample index, sorted ascending.
            num_samples: B.

        Returns:
            [B, out_dim] context per sample.

        Raises:
            ValueError: on wrongly shaped points or an unsorted ``point_sample``.
        """
        if point_sample.shape != points.shape[:1]:
            raise ValueError(f"point_sample must be [P] = {[points.shape[0]]}, got {list(point_sample.shape)}")
        if _data_checks() and point_sample.numel() > 1 and bool((point_sample[1:] < point_sample[:-1]).any()):
            raise ValueError("point_sample must be sorted ascending (points grouped by sample)")
        x = self.point_features(points)  # [P, F]
        # ``not is_scripting() and``: TorchScript compiles the packed model only (the export refuses a naive one).
        if not torch.jit.is_scripting() and self.naive:
            ctx = self._scene_naive(x, point_sample, num_samples)  # [B, D]
        else:
            ctx = self._scene_packed(x, point_sample, num_samples)  # [B, D]
        gate = self.gate
        if gate is not None:
            ctx = ctx * gate  # [B, D], 0 at initialisation
        if self.target_mlp is not None:
            own = points[:, self._id_col] > 0.5  # [P]
            if not torch.jit.is_scripting() and self.naive:
                own_ctx = self._target_naive(x[own], point_sample[own], num_samples)  # [B, Dt]
            elif self.pool == "scatter" and not self.training:
                own_ctx = self._target_unselected(x, point_sample, own, num_samples)  # [B, Dt]
            else:
                own_ctx = self._target_packed(x[own], point_sample[own], num_samples)  # [B, Dt]
            ctx = torch.cat([ctx, own_ctx], dim=1)  # [B, out_dim]
        return self.dropout(ctx) if self.training else ctx  # dropout is the identity in eval: skip its call

    def _pool(
        self, h: torch.Tensor, point_sample: torch.Tensor, lengths: torch.Tensor, num_samples: int
    ) -> torch.Tensor:
        """Per-sample max, [D, P] -> [D, B], by :func:`segment_max` or (``pool == "scatter"``) :func:`scatter_max`."""
        if self.pool == "scatter":
            return scatter_max(h, point_sample, num_samples)
        return segment_max(h, lengths)

    # The packed, factored model; features are held feature-major, [D, P] (see layers.py).
    def _scene_packed(self, x: torch.Tensor, point_sample: torch.Tensor, num_samples: int) -> torch.Tensor:
        return self._scene_packed_stages(x, point_sample, num_samples)[1].t()  # [B, D]

    def _scene_packed_stages(
        self, x: torch.Tensor, point_sample: torch.Tensor, num_samples: int
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """The packed stages: (last stage's per-point features [D, P], pooled context [D, B])."""
        lengths = segment_lengths(point_sample, num_samples)  # [B]
        d = self.width
        xt = x.t()  # [F, P]
        first = self.stem.linears[0]
        if self.refine_input == "points" and len(self.refine) > 0:
            # One matmul for every per-point product with the input features: [W0; Wp_1; ...; Wp_n].
            ws = [first.weight]
            for r in self.refine:
                ws.append(r.linears[0].weight[:, d:])
            pre = (torch.cat(ws, dim=0) @ xt).split(d, dim=0)  # iterations x [D, P]
        else:
            pre = [first.weight @ xt]  # [D, P]
        h = self.stem(pre[0], skip_first_linear=True)  # [D, P]
        ctx = self._pool(h, point_sample, lengths, num_samples)  # [D, B]
        for i, mlp in enumerate(self.refine):
            w = mlp.linears[0].weight  # [D, D + F_or_D], the concat layer
            from_ctx = w[:, :d] @ ctx  # [D, B]  Wc ctx, once per sample
            from_point = pre[i + 1] if self.refine_input == "points" else w[:, d:] @ h  # [D, P]  Wp x (or Wp h)
            h = mlp(from_point + from_ctx.index_select(1, point_sample), skip_first_linear=True)  # [D, P]
            ctx = self._pool(h, point_sample, lengths, num_samples)  # [D, B]
        return h, ctx

    def _target_packed(self, x: torch.Tensor, point_sample: torch.Tensor, num_samples: int) -> torch.Tensor:
        assert self.target_mlp is not None
        h = self.target_mlp(x.t())  # [Dt, P_own]
        return self._pool(h, point_sample, segment_lengths(point_sample, num_samples), num_samples).t()  # [B, Dt]

    def _target_unselected(
        self, x: torch.Tensor, point_sample: torch.Tensor, own: torch.Tensor, num_samples: int
    ) -> torch.Tensor:
        """The target branch in eval mode without selecting rows (``x[own]`` has a data-dependent size, which ONNX
        export cannot trace through BatchNorm): every point goes through the MLP, which in eval mode acts on each
        point alone, and the other points are pooled into an extra sample that is dropped. The target points get
        the values of :meth:`_target_packed` up to matmul rounding."""
        assert self.target_mlp is not None
        h = self.target_mlp(x.t())  # [Dt, P]
        seg = torch.where(own, point_sample, num_samples)  # [P] non-target points -> sample B
        return scatter_max(h, seg, num_samples + 1)[:, :num_samples].t()  # [B, Dt]

    # The naive reference: padded points, masked BatchNorm and max, the concat layer applied as written. Eager only
    # (TorchScript skips it): the export refuses a naive encoder.
    def _scene_naive(self, x: torch.Tensor, point_sample: torch.Tensor, num_samples: int) -> torch.Tensor:
        return self._scene_naive_stages(x, point_sample, num_samples)[1]  # [B, D]

    def _scene_naive_stages(
        self, x: torch.Tensor, point_sample: torch.Tensor, num_samples: int
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """The padded stages: (last stage's features [B, Pmax, D], context [B, D], mask [B, Pmax])."""
        xp, mask = pad_points(x, point_sample, num_samples)  # [B, Pmax, F], [B, Pmax]
        h = self.stem.forward_padded(xp, mask)  # [B, Pmax, D]
        ctx = masked_max(h, mask)  # [B, D]
        for mlp in self.refine:
            per_point = xp if self.refine_input == "points" else h  # [B, Pmax, F or D]
            tiled = ctx.unsqueeze(1).expand(-1, xp.shape[1], -1)  # [B, Pmax, D]
            h = mlp.forward_padded(torch.cat([tiled, per_point], dim=2), mask)  # [B, Pmax, D]
            ctx = masked_max(h, mask)  # [B, D]
        return h, ctx, mask

    def _target_naive(self, x: torch.Tensor, point_sample: torch.Tensor, num_samples: int) -> torch.Tensor:
        assert self.target_mlp is not None
        xp, mask = pad_points(x, point_sample, num_samples)  # [B, Pmax_t, F], [B, Pmax_t]
        return masked_max(self.target_mlp.forward_padded(xp, mask), mask)  # [B, Dt]

    # --- the learned partition (paper section III-B, "Permutation Invariant Aggregator", Fig. 2) -------------------
    # Each dimension of the pooled context is the largest activation of one feature over a sample's points: a
    # learned partition of space-time, and the point attaining it is the sample's point "in" that partition. The
    # methods below run the same stages as :meth:`encode` (``_scene_*_stages``, so the context is bit-identical),
    # keep the last stage's per-point features, and find the point that attains each max. Training and inference
    # compute nothing for them.
    @torch.jit.unused
    def pool_winners(
        self, points: torch.Tensor, point_sample: torch.Tensor, num_samples: int
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """The context of :meth:`encode` and, per sample and dimension, the point that wins the max-pool.

        The packed path is followed, or the padded reference when ``naive``; either way ``context`` equals
        ``encode(points, point_sample, num_samples)`` bit for bit in eval mode whenever ``pool == "segment"`` (the
        model's; only the ONNX export's copy switches to ``"scatter"``, whose target branch agrees to rounding). In
        training mode BatchNorm normalises with the batch's statistics and updates its running ones, exactly as
        :meth:`encode` does, and the context is returned before context dropout.

        Ties: the **first** point (lowest row of ``points``) attaining the max wins. After the last ReLU a dimension is
        often exactly 0 at every point of a sample; then the sample's first point (for a target-branch dimension its
        first target point) is reported, and the context value 0 says that no point activates the dimension.

        Args:
            points: [P, NUM_POINT_FIELDS] packed points.
            point_sample: [P] int64 sample index, sorted ascending.
            num_samples: B.

        Returns:
            context: [B, out_dim] the pooled context; dimensions ``[0, width)`` the scene pool, ``[width, out_dim)``
            the target branch's.
            winner: [B, out_dim] int64 row of ``points`` attaining each context value; a target-branch dimension
            only ever names a target point (``is_target == 1``); -1 where the sample has no points (for the target
            branch: no target point) and the context value is 0.

        Raises:
            ValueError: on wrongly shaped points or an unsorted ``point_sample``.
        """
        if point_sample.shape != points.shape[:1]:
            raise ValueError(f"point_sample must be [P] = {[points.shape[0]]}, got {list(point_sample.shape)}")
        if point_sample.numel() > 1 and bool((point_sample[1:] < point_sample[:-1]).any()):
            raise ValueError("point_sample must be sorted ascending (points grouped by sample)")
        x = self.point_features(points)  # [P, F]
        winners = self._scene_naive_winners if self.naive else self._scene_packed_winners
        ctx, win = winners(x, point_sample, num_samples)  # [B, D], [B, D]
        if self.target_mlp is None:
            return ctx, win
        own = points[:, self._id_col] > 0.5  # [P], the same selection as encode's
        own_rows = own.nonzero().squeeze(1)  # [P_own] rows of the target points in ``points``
        target_winners = self._target_naive_winners if self.naive else self._target_packed_winners
        own_ctx, own_win = target_winners(x[own], point_sample[own], num_samples)  # [B, Dt], [B, Dt] rows of x[own]
        own_win = torch.where(own_win >= 0, own_rows[own_win.clamp_min(0)], -1)  # [B, Dt] rows of ``points``
        return torch.cat([ctx, own_ctx], dim=1), torch.cat([win, own_win], dim=1)  # [B, out_dim] x 2

    def _scene_packed_winners(
        self, x: torch.Tensor, point_sample: torch.Tensor, num_samples: int
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """:meth:`_scene_packed`, also returning the winning rows (see :meth:`pool_winners`)."""
        h, ctx = self._scene_packed_stages(x, point_sample, num_samples)  # [D, P], [D, B]
        return ctx.t(), segment_winners(h, ctx, point_sample).t()  # [B, D], [B, D]

    def _target_packed_winners(
        self, x: torch.Tensor, point_sample: torch.Tensor, num_samples: int
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """:meth:`_target_packed`, also returning the winning rows of ``x`` (the target points)."""
        assert self.target_mlp is not None
        h = self.target_mlp(x.t())  # [Dt, P_own]
        ctx = self._pool(h, point_sample, segment_lengths(point_sample, num_samples), num_samples)  # [Dt, B]
        return ctx.t(), segment_winners(h, ctx, point_sample).t()  # [B, Dt], [B, Dt]

    def _scene_naive_winners(
        self, x: torch.Tensor, point_sample: torch.Tensor, num_samples: int
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """:meth:`_scene_naive`, also returning the winning rows."""
        h, ctx, mask = self._scene_naive_stages(x, point_sample, num_samples)  # [B, Pmax, D], [B, D], [B, Pmax]
        return ctx, padded_winners(h, ctx, mask)  # [B, D], [B, D]

    def _target_naive_winners(
        self, x: torch.Tensor, point_sample: torch.Tensor, num_samples: int
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """:meth:`_target_naive`, also returning the winning rows of ``x`` (the target points)."""
        assert self.target_mlp is not None
        xp, mask = pad_points(x, point_sample, num_samples)  # [B, Pmax_t, F], [B, Pmax_t]
        h = self.target_mlp.forward_padded(xp, mask)  # [B, Pmax_t, Dt]
        ctx = masked_max(h, mask)  # [B, Dt]
        return ctx, padded_winners(h, ctx, mask)  # [B, Dt], [B, Dt]


def segment_winners(h: torch.Tensor, pooled: torch.Tensor, point_sample: torch.Tensor) -> torch.Tensor:
    """The first point of each sample attaining its per-sample max, feature-major (the argmax of a segment max).

    A max is exact, so the pooled value is one of the sample's values and equality finds it; the lowest row among
    those equal to it wins.

    Args:
        h: [D, P] packed per-point features.
        pooled: [D, B] their per-sample max (:func:`~ust_bench.models.layers.segment_max` of ``h``).
        point_sample: [P] int64 sample index.

    Returns:
        [D, B] int64 row in ``[0, P)`` of the winning point; -1 for a sample with no points.
    """
    d, p = h.shape
    hit = h == pooled.index_select(1, point_sample)  # [D, P]
    rows = torch.arange(p, device=h.device).expand(d, -1)  # [D, P]
    cand = torch.where(hit, rows, p)  # [D, P] p where the point does not attain the max
    first = torch.full_like(pooled, p, dtype=torch.long)  # [D, B]
    first = first.scatter_reduce(1, point_sample.expand(d, -1), cand, "amin", include_self=True)  # [D, B]
    return torch.where(first == p, -1, first)


def padded_winners(h: torch.Tensor, pooled: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """:func:`segment_winners` in the padded layout: the packed row of the first real point attaining each max.

    Args:
        h: [B, Pmax, D] padded per-point features (the layout of :func:`~ust_bench.models.layers.pad_points`).
        pooled: [B, D] their masked max.
        mask: [B, Pmax] bool, real points.

    Returns:
        [B, D] int64 packed row of the winning point (its sample's first row plus its slot); -1 for a sample with no
        points.
    """
    b, pmax, d = h.shape
    if pmax == 0:
        return torch.full((b, d), -1, dtype=torch.long, device=h.device)
    hit = (h == pooled.unsqueeze(1)) & mask.unsqueeze(-1)  # [B, Pmax, D]
    slots = torch.arange(pmax, device=h.device).view(1, pmax, 1)  # [1, Pmax, 1]
    slot = torch.where(hit, slots, pmax).amin(dim=1)  # [B, D]
    lengths = mask.sum(dim=1)  # [B]
    starts = torch.cumsum(lengths, 0) - lengths  # [B] first packed row of each sample
    return torch.where(slot == pmax, -1, starts.unsqueeze(1) + slot)
