"""The map baselines of the paper's Argoverse table (section IV-D, Table II), after the official Argoverse baseline
(jagjeet-singh/argoverse-forecasting, ``nn_train_test.py`` / ``utils/nn_utils.py`` and ``lstm_train_test.py``).

- ``nn_map`` (:class:`NNMap`), "NN + map: weighted nearest neighbor regression where trajectories are queried by
  coordinate in the curvilinear coordinate system". :meth:`NNMap.fit` stores every training history and future in
  its *oracle* centerline's frame; :meth:`NNMap.forward` expresses the query history in each candidate
  centerline's frame, finds the ``k`` nearest training histories and predicts the inverse-distance-weighted mean
  of their futures (scikit-learn's ``KNeighborsRegressor(weights="distance")``, the estimator the official
  baseline grid-searches), mapped back to the target frame. Differences from the official script, on purpose: the
  official inference lists the ``n_neigh`` raw neighbour futures of every candidate as separate forecasts; here
  each candidate gives one weighted mean, so the K modes are the K candidates as for UST's decoder. Coordinates
  are ``(s - s0, d)`` with ``s0`` the target's last observed position (the official ``--use_delta`` normalises
  displacements likewise), so a history is compared by its shape along the lane and its lateral offset, not by
  where the lane polyline happens to begin.
- ``lstm_map`` (:class:`LSTMMap`), "LSTM + map: standard LSTM encoder-decoder structure, which uses map
  information to define multiple curvilinear coordinate systems": the ``lstm`` baseline's history-only LSTM
  (no social context) run on the target's ``(s - s0, d)`` history, trained in the oracle frame with the masked L2
  in that frame, and run once per candidate at inference.

Frames, the identity-frame fallback for samples without a usable lane and the mode ranking are exactly those of
:mod:`ust_bench.models.decoders.centerline` (its ``plan_frames`` / ``rank_probabilities``). With fewer than K
candidates both baselines repeat their best candidate's prediction in the remaining slots (lower ``prob``): for
minADE/minFDE/miss rate that is the same as returning fewer trajectories, which is what the official baseline
does, while keeping the fixed ``[B, K, Tf, 2]`` shape.
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Final

import torch
from torch import nn

from ust_bench.data.batch import Batch
from ust_bench.losses import masked_l2
from ust_bench.models.decoders.base import Prediction
from ust_bench.models.decoders.centerline import (
    CenterlinePrediction,
    assemble_modes,
    frenet_batch,
    plan_frames,
    rank_probabilities,
    trajectory_from_frame,
)
from ust_bench.models.decoders.lstm import LSTMDecoder
from ust_bench.models.layers import history_sequence

#: Training histories compared per chunk in :meth:`NNMap.forward` (bounds the [Q, N] distance matrices' memory).
NN_CHUNK: Final[int] = 65536
#: Distances below this (m) count as exact matches: they alone share the weight (scikit-learn's convention); a
#: micrometre, above the float64 rounding of the expanded distance.
_EXACT: Final[float] = 1e-6


class MapBaseline(nn.Module):
    """The :class:`ust_bench.models.baselines.Baseline` interface, mirrored rather than subclassed so that
    ``baselines.py`` can import this module to register the map baselines without an import cycle.

    Args:
        hist_steps: Th.
        fut_steps: Tf.
        num_modes: K, candidate frames used at inference.
    """

    def __init__(self, hist_steps: int, fut_steps: int, num_modes: int) -> None:
        super().__init__()
        if num_modes < 1:
            raise ValueError(f"num_modes must be >= 1, got {num_modes}")
        self.hist_steps = hist_steps
        self.fut_steps = fut_steps
        self.num_modes = num_modes


def _repeat_best(lane_xy: torch.Tensor, b: int, k: int) -> torch.Tensor:
    """[B, K-1, Tf, 2] the best frame's prediction (rows 0..B-1 of ``lane_xy`` [R, Tf, 2]) as filler."""
    return lane_xy[:b, None].expand(-1, max(k - 1, 0), -1, -1)


class NNMap(MapBaseline):
    """Weighted k-nearest-neighbour regression in the curvilinear frames (no parameters; fit on training batches).

    Args:
        hist_steps: Th.
        fut_steps: Tf.
        k: neighbours averaged per candidate (the official ``n_neigh``).
        num_modes: K, candidates used (the leaderboard's 6).
    """

    def __init__(self, hist_steps: int, fut_steps: int, k: int = 6, num_modes: int = 6) -> None:
        super().__init__(hist_steps, fut_steps, num_modes)
        if k < 1:
            raise ValueError(f"k must be >= 1, got {k}")
        self.k = k
        # The fitted set (non-persistent: refit from the training split instead of checkpointing the data).
        self.register_buffer("train_hist", torch.zeros(0, hist_steps, 2), persistent=False)  # [N, Th, 2]
        self.register_buffer("train_hist_mask", torch.zeros(0, hist_steps, dtype=torch.bool), persistent=False)
        self.register_buffer("train_fut", torch.zeros(0, fut_steps, 2), persistent=False)  # [N, Tf, 2]

    @property
    def num_fitted(self) -> int:
        """N, training trajectories stored."""
        return int(self.train_hist.shape[0])

    @torch.no_grad()
    def fit(self, batches: Iterable[Batch]) -> NNMap:
        """Store the training trajectories in their oracle frames.

        Samples whose future is not fully valid, or with no observed history step, are skipped (a weighted mean of
        futures needs every step).

        Args:
            batches: training batches (their ``oracle_lane``; the top candidate or the identity frame otherwise).

        Returns:
            self.

        Raises:
            ValueError: when no batch holds a usable sample.
        """
        hists, masks, futs = [], [], []
        for batch in batches:
            plan = plan_frames(batch, training=True, max_frames=1)
            fb, _ = frenet_batch(batch, plan, with_points=False)
            keep = fb.fut_mask.all(dim=1) & fb.hist_mask.any(dim=1)  # [B]
            hists.append(fb.hist[keep].float())
            masks.append(fb.hist_mask[keep])
            futs.append(fb.fut[keep].float())
        if not hists or sum(len(h) for h in hists) == 0:
            raise ValueError("NNMap.fit: no training sample with a complete future and an observed history")
        dev = self.train_hist.device
        self.train_hist = torch.cat(hists).to(dev)
        self.train_hist_mask = torch.cat(masks).to(dev)
        self.train_fut = torch.cat(futs).to(dev)
        return self

    def neighbours(self, hist: torch.Tensor, hist_mask: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The k nearest training histories of each query.

        The distance is the root-mean-square per-step distance (m) over the steps observed in both the query and
        the training history (infinite when there is none).

        Args:
            hist: [Q, Th, 2] query histories in their frames (m).
            hist_mask: [Q, Th] bool, observed steps.

        Returns:
            dist: [Q, k'] distances (m), ascending; idx: [Q, k'] training rows; ``k' = min(k, N)``.
        """
        # float64: the expanded square below cancels catastrophically in float32 for 50-step histories.
        q = hist.reshape(hist.shape[0], -1).double()  # [Q, 2Th]
        mq = hist_mask.repeat_interleave(2, dim=1).double()  # [Q, 2Th]
        k = min(self.k, self.num_fitted)
        best_d = q.new_full((q.shape[0], 0), torch.inf)
        best_i = torch.zeros(q.shape[0], 0, dtype=torch.long, device=q.device)
        for start in range(0, self.num_fitted, NN_CHUNK):
            x = self.train_hist[start : start + NN_CHUNK].reshape(-1, q.shape[1]).double()  # [N_c, 2Th]
            mx = self.train_hist_mask[start : start + NN_CHUNK].repeat_interleave(2, dim=1).double()  # [N_c, 2Th]
            # sum over common steps of (q - x)^2, expanded into three matmuls (exact with masks).
            sq = (mq * q * q) @ mx.t() - 2.0 * (mq * q) @ (mx * x).t() + mq @ (mx * x * x).t()  # [Q, N_c]
            count = (mq @ mx.t()) / 2.0  # [Q, N_c] common steps
            d = torch.sqrt((sq / count.clamp_min(1.0)).clamp_min(0.0))  # [Q, N_c]
            d = torch.where(count > 0, d, torch.inf)
            dist = torch.cat([best_d, d], dim=1)
            idx = torch.cat(
                [best_i, torch.arange(start, start + x.shape[0], device=q.device).expand(q.shape[0], -1)], 1
            )
            best_d, pos = torch.topk(dist, min(k, dist.shape[1]), dim=1, largest=False)  # [Q, k]
            best_i = idx.gather(1, pos)
        return best_d, best_i

    def regress(self, hist: torch.Tensor, hist_mask: torch.Tensor) -> torch.Tensor:
        """Inverse-distance-weighted mean of the k nearest training futures.

        Args:
            hist: [Q, Th, 2] query histories (m, curvilinear).
            hist_mask: [Q, Th] bool.

        Returns:
            [Q, Tf, 2] predicted futures in the queries' frames (m).
        """
        dist, idx = self.neighbours(hist, hist_mask)  # [Q, k], [Q, k]
        exact = dist < _EXACT  # [Q, k]
        w = torch.where(exact.any(dim=1, keepdim=True), exact.float(), 1.0 / dist.clamp_min(_EXACT))  # [Q, k]
        w = torch.where(torch.isfinite(dist), w, 0.0)
        w = w / w.sum(dim=1, keepdim=True).clamp_min(1e-30)  # [Q, k]
        return (w[..., None, None] * self.train_fut[idx].double()).sum(dim=1)  # [Q, Tf, 2] float64

    @torch.no_grad()
    def forward(self, batch: Batch) -> CenterlinePrediction:
        """One prediction per candidate centerline (up to K), best candidate first.

        Args:
            batch: the Cartesian batch.

        Returns:
            ``traj [B, K, Tf, 2]`` (target frame, m), ``prob [B, K]``.

        Raises:
            RuntimeError: before :meth:`fit`.
        """
        if self.num_fitted == 0:
            raise RuntimeError("NNMap has no training trajectories: call fit(train_batches) first")
        b, k = batch.batch_size, self.num_modes
        plan = plan_frames(batch, training=False, max_frames=k)
        fb, s0 = frenet_batch(batch, plan, with_points=False)
        sd = self.regress(fb.hist, fb.hist_mask).to(batch.hist.dtype)  # [R, Tf, 2]
        lane_xy = trajectory_from_frame(sd, plan.lanes, s0)  # [R, Tf, 2]
        traj = assemble_modes(lane_xy, _repeat_best(lane_xy, b, k), plan, k)  # [B, K, Tf, 2]
        return CenterlinePrediction(traj=traj, prob=rank_probabilities(b, k, traj.device), sd=sd[:b, None])


class LSTMMap(MapBaseline):
    """History-only LSTM encoder-decoder in the curvilinear frames (the ``lstm`` baseline + map frames).

    Per history step the encoder sees ``(s, d, ds, dd, observed)`` of the target alone; its last hidden state is the
    context of an :class:`~ust_bench.models.decoders.lstm.LSTMDecoder` predicting ``(s, d)``.

    Args:
        hist_steps: Th.
        fut_steps: Tf.
        hidden: encoder and decoder LSTM hidden size.
        num_layers: encoder LSTM layers.
        dropout: dropout on the decoder input.
        squared: train on squared distances.
        num_modes: K, candidates used at inference.
    """

    def __init__(
        self,
        hist_steps: int,
        fut_steps: int,
        hidden: int = 128,
        num_layers: int = 1,
        dropout: float = 0.0,
        squared: bool = False,
        num_modes: int = 6,
    ) -> None:
        super().__init__(hist_steps, fut_steps, num_modes)
        self.squared = squared
        self.encoder = nn.LSTM(5, hidden, num_layers=num_layers, batch_first=True)
        self.decoder = LSTMDecoder(hidden, hist_steps, fut_steps, hidden=hidden, dropout=dropout, squared=squared)

    def forward(self, batch: Batch) -> CenterlinePrediction:
        """Predict in the oracle frame (training) or once per candidate frame (inference).

        Args:
            batch: the Cartesian batch.

        Returns:
            ``traj [B, K, Tf, 2]`` (target frame, m), ``prob [B, K]``, slot 0's ``sd``/``sd_fut`` for the loss.
        """
        b, k = batch.batch_size, self.num_modes
        plan = plan_frames(batch, self.training, k)
        fb, s0 = frenet_batch(batch, plan, with_points=False)
        _, (h, _) = self.encoder(history_sequence(fb.hist, fb.hist_mask))  # h: [layers, R, H]; hist 0 where masked
        sd = self.decoder.decode(h[-1], fb).traj[:, 0]  # [R, Tf, 2]
        lane_xy = trajectory_from_frame(sd, plan.lanes, s0)  # [R, Tf, 2]
        traj = assemble_modes(lane_xy, _repeat_best(lane_xy, b, k), plan, k)  # [B, K, Tf, 2]
        prob = rank_probabilities(b, k, traj.device)
        return CenterlinePrediction(traj=traj, prob=prob, sd=sd[:b, None], sd_fut=fb.fut[:b])

    def loss(self, pred: Prediction, batch: Batch, weight: torch.Tensor | None = None) -> torch.Tensor:
        """Masked L2 in slot 0's curvilinear frame (the oracle frame in training).

        Raises:
            ValueError: when ``pred`` does not carry the curvilinear tensors.
        """
        if not isinstance(pred, CenterlinePrediction) or pred.sd is None or pred.sd_fut is None:
            raise ValueError("LSTMMap.loss needs the CenterlinePrediction of LSTMMap.forward")
        return masked_l2(pred.sd[:, 0], pred.sd_fut, batch.fut_mask, weight, squared=self.squared)
