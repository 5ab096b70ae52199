"""Baselines of the paper's comparison tables (section IV-D, "baseline models"), computed by us on the same split.

- ``cv``: constant velocity from the last two observed history points (default). The paper's CV is "a constant
  velocity Kalman filter", but it publishes no noise parameters, so any Kalman CV would be tuned by us; the
  two-point extrapolation has no parameters at all, is exactly reproducible, and is the usual reading of "CV" on
  ApolloScape (it scores WSADE 1.670 on the file-level validation split, docs/results.md). Missing
  history is handled with the real step gap between the last two observations; a target observed once is
  predicted static.
- ``linear``: Social-GAN's "Linear", the least-squares line through the observed positions (ETH/UCY's Table 1).
- ``cv_kf``: the Kalman variant, with documented, untuned noise parameters (see :class:`KalmanCV`).
- ``lstm``: "a simple LSTM encoder-decoder which only models each agent's temporal context independently": an
  LSTM over the target's own history (no social context) and the ``lstm`` decoder, trained like it.

Every baseline maps a :class:`~ust_bench.data.batch.Batch` to a
:class:`~ust_bench.models.decoders.base.Prediction`. Velocities are per *step*, so no sampling rate is needed.
"""

from __future__ import annotations

from typing import Final

import torch
from torch import nn

from ust_bench import registry
from ust_bench.data.batch import Batch
from ust_bench.models.decoders.base import Prediction
from ust_bench.models.decoders.lstm import LSTMDecoder
from ust_bench.models.layers import history_sequence, last_observed_state


class Baseline(nn.Module):
    """Common interface: ``(hist_steps, fut_steps, **kw)``, ``forward(batch) -> Prediction``.

    Args:
        hist_steps: Th.
        fut_steps: Tf.
    """

    def __init__(self, hist_steps: int, fut_steps: int) -> None:
        super().__init__()
        self.hist_steps = hist_steps
        self.fut_steps = fut_steps

    def _future_offsets(self, last_idx: torch.Tensor) -> torch.Tensor:
        """Steps from each target's last observation to every future step.

        Args:
            last_idx: [B] index of the last observed history step (-1 when none).

        Returns:
            [B, Tf] float step counts (``Th - 1 - last_idx + k`` for k = 1..Tf).
        """
        k = torch.arange(1, self.fut_steps + 1, device=last_idx.device)  # [Tf]
        return (self.hist_steps - 1 - last_idx.clamp_min(0)).unsqueeze(1) + k  # [B, Tf]


class ConstantVelocity(Baseline):
    """Constant velocity from the last two observed points (no parameters).

    Args:
        hist_steps: Th.
        fut_steps: Tf.
    """

    def forward(self, batch: Batch) -> Prediction:
        last_pos, vel, last_idx, _ = last_observed_state(batch.hist, batch.hist_mask)  # [B, 2], [B, 2], [B]
        steps = self._future_offsets(last_idx).to(vel.dtype)  # [B, Tf]
        traj = last_pos.unsqueeze(1) + steps.unsqueeze(-1) * vel.unsqueeze(1)  # [B, Tf, 2]
        return Prediction(traj=traj.unsqueeze(1))  # [B, 1, Tf, 2]


class MeanVelocity(Baseline):
    """The Argoverse benchmark's constant velocity (argoverse-forecasting ``const_vel_train_test.py``): the last
    observed point moved by the *mean* of the observed per-step displacements, steps taken by index (no parameters).

    With every history step observed the mean of the Th - 1 displacements is ``(p[Th-1] - p[0]) / (Th - 1)``; with
    missing steps it is ``(p[last] - p[first]) / (last - first)``, the same per-index mean over the observed span.
    A target observed once is predicted static. Averaging over 1.9 s makes it far less sensitive to Argoverse 1's
    timestamp jitter than the two-point ``cv``.

    Args:
        hist_steps: Th.
        fut_steps: Tf.
    """

    def forward(self, batch: Batch) -> Prediction:
        last_pos, _, last_idx, _ = last_observed_state(batch.hist, batch.hist_mask)  # [B, 2], _, [B]
        steps = torch.arange(batch.hist.shape[1], device=batch.hist.device)  # [Th]
        first_idx = torch.where(batch.hist_mask, steps, batch.hist.shape[1]).amin(dim=1)  # [B]
        rows = torch.arange(batch.hist.shape[0], device=batch.hist.device)  # [B]
        first_pos = batch.hist[rows, first_idx.clamp_max(batch.hist.shape[1] - 1)]  # [B, 2]
        span = (last_idx - first_idx).clamp_min(0)  # [B] steps between the first and last observation
        vel = torch.where(  # [B, 2] m/step
            (span > 0).unsqueeze(-1), (last_pos - first_pos) / span.clamp_min(1).unsqueeze(-1).to(last_pos.dtype), 0.0
        )
        future = self._future_offsets(last_idx).to(vel.dtype)  # [B, Tf]
        traj = last_pos.unsqueeze(1) + future.unsqueeze(-1) * vel.unsqueeze(1)  # [B, Tf, 2]
        return Prediction(traj=traj.unsqueeze(1))  # [B, 1, Tf, 2]


class LeastSquaresLine(Baseline):
    """Social-GAN's "Linear" baseline (Gupta et al. 2018, Table 1): "a linear regressor that estimates linear
    parameters by minimizing the least square error", i.e. per coordinate the least-squares line ``p(t) = a + b t``
    through the observed history positions over the step index, extrapolated to the future steps (no parameters).

    Missing history steps are left out of the fit; a target observed once is predicted static.

    Args:
        hist_steps: Th.
        fut_steps: Tf.
    """

    def forward(self, batch: Batch) -> Prediction:
        hist = batch.hist.double()  # [B, Th, 2]
        w = batch.hist_mask.double()  # [B, Th]
        t = torch.arange(self.hist_steps, dtype=torch.float64, device=hist.device)  # [Th]
        n = w.sum(dim=1).clamp_min(1.0)  # [B]
        t_mean = (w * t).sum(dim=1) / n  # [B]
        p_mean = (w.unsqueeze(-1) * hist).sum(dim=1) / n.unsqueeze(-1)  # [B, 2]
        dt = (t - t_mean.unsqueeze(1)) * w  # [B, Th], 0 at missing steps
        var = (dt * dt).sum(dim=1)  # [B]; 0 with fewer than two observations
        cov = (dt.unsqueeze(-1) * (hist - p_mean.unsqueeze(1))).sum(dim=1)  # [B, 2]
        slope = torch.where((var > 0).unsqueeze(-1), cov / var.clamp_min(1e-12).unsqueeze(-1), 0.0)  # [B, 2] m/step
        t_fut = torch.arange(self.hist_steps, self.hist_steps + self.fut_steps, dtype=torch.float64, device=hist.device)
        traj = p_mean.unsqueeze(1) + (t_fut.view(1, -1, 1) - t_mean.view(-1, 1, 1)) * slope.unsqueeze(1)  # [B, Tf, 2]
        return Prediction(traj=traj.to(batch.hist.dtype).unsqueeze(1))  # [B, 1, Tf, 2]


class KalmanCV(Baseline):
    """Constant-velocity Kalman filter over the observed history, then its noise-free extrapolation.

    State ``(x, y, vx, vy)`` with velocity in m/step; discrete white-noise-acceleration process model. The filter is
    initialised at each target's first observation with zero velocity, predicts through every history step
    (missing steps are predicted, not updated) and is extrapolated from the last history step. The defaults are
    plausible, *untuned* guesses for 2 Hz road-user tracks; that they need choosing is why ``cv`` is the default.

    Args:
        hist_steps: Th.
        fut_steps: Tf.
        accel_std: process noise, standard deviation of the acceleration (m/step^2).
        meas_std: measurement noise, standard deviation of an observed position (m).
        init_vel_std: prior standard deviation of the initial velocity (m/step).
    """

    def __init__(
        self, hist_steps: int, fut_steps: int, accel_std: float = 0.5, meas_std: float = 0.2, init_vel_std: float = 5.0
    ) -> None:
        super().__init__(hist_steps, fut_steps)
        self.accel_std = accel_std
        self.meas_std = meas_std
        self.init_vel_std = init_vel_std

    def forward(self, batch: Batch) -> Prediction:
        hist = batch.hist.double()  # [B, Th, 2]
        mask = batch.hist_mask  # [B, Th]
        b, dev = hist.shape[0], hist.device
        eye4 = torch.eye(4, dtype=torch.float64, device=dev)
        f = eye4.clone()
        f[0, 2] = f[1, 3] = 1.0  # x += vx, y += vy per step
        g = torch.tensor([[0.5, 0.0], [0.0, 0.5], [1.0, 0.0], [0.0, 1.0]], dtype=torch.float64, device=dev)
        q = self.accel_std**2 * g @ g.t()  # [4, 4]
        h = eye4[:2]  # [2, 4] observe position
        r = self.meas_std**2 * torch.eye(2, dtype=torch.float64, device=dev)  # [2, 2]
        p0 = torch.diag(
            torch.tensor([self.meas_std**2] * 2 + [self.init_vel_std**2] * 2, dtype=torch.float64, device=dev)
        )  # [4, 4]
        x = hist.new_zeros(b, 4)  # [B, 4]
        p = p0.expand(b, 4, 4).clone()  # [B, 4, 4]
        started = torch.zeros(b, dtype=torch.bool, device=dev)  # [B]
        for t in range(self.hist_steps):
            obs = mask[:, t]  # [B]
            z = hist[:, t]  # [B, 2]
            # Predict (only filters already started).
            xp = x @ f.t()  # [B, 4]
            pp = f @ p @ f.t() + q  # [B, 4, 4]
            x = torch.where(started.unsqueeze(1), xp, x)
            p = torch.where(started.view(b, 1, 1), pp, p)
            # Update where observed and started.
            s = h @ p @ h.t() + r  # [B, 2, 2]
            k = p @ h.t() @ torch.linalg.inv(s)  # [B, 4, 2]
            xu = x + (k @ (z - x[:, :2]).unsqueeze(-1)).squeeze(-1)  # [B, 4]
            pu = (eye4 - k @ h) @ p  # [B, 4, 4]
            upd = obs & started
            x = torch.where(upd.unsqueeze(1), xu, x)
            p = torch.where(upd.view(b, 1, 1), pu, p)
            # Initialise at the first observation.
            init = obs & ~started
            x = torch.where(init.unsqueeze(1), torch.cat([z, torch.zeros_like(z)], dim=1), x)
            p = torch.where(init.view(b, 1, 1), p0, p)
            started = started | obs
        k = torch.arange(1, self.fut_steps + 1, dtype=torch.float64, device=dev)  # [Tf]
        traj = x[:, None, :2] + k[None, :, None] * x[:, None, 2:]  # [B, Tf, 2]
        return Prediction(traj=traj.to(batch.hist.dtype).unsqueeze(1))  # [B, 1, Tf, 2]


class HistoryLSTM(Baseline):
    """LSTM encoder-decoder over the target's own history only (no social context).

    Per history step the encoder sees ``(x, y, dx, dy, observed)``: position (m, target frame; 0 where missing),
    displacement from the previous step (m; 0 unless both observed) and the observed flag, so missing steps are
    visible to it. Its last hidden state is the context of an :class:`~ust_bench.models.decoders.lstm.LSTMDecoder`
    with the same defaults as UST's, trained with the same masked L2.

    Args:
        hist_steps: Th.
        fut_steps: Tf.
        hidden: encoder and decoder LSTM hidden size.
        num_layers: encoder LSTM layers.
        dropout: dropout on the decoder input.
        squared: train on squared distances.
    """

    def __init__(
        self,
        hist_steps: int,
        fut_steps: int,
        hidden: int = 128,
        num_layers: int = 1,
        dropout: float = 0.0,
        squared: bool = False,
    ) -> None:
        super().__init__(hist_steps, fut_steps)
        self.encoder = nn.LSTM(5, hidden, num_layers=num_layers, batch_first=True)
        self.decoder = LSTMDecoder(hidden, hist_steps, fut_steps, hidden=hidden, dropout=dropout, squared=squared)

    def forward(self, batch: Batch) -> Prediction:
        _, (h, _) = self.encoder(history_sequence(batch.hist, batch.hist_mask))  # h: [layers, B, H]
        return self.decoder.decode(h[-1], batch)

    def loss(self, pred: Prediction, batch: Batch, weight: torch.Tensor | None = None) -> torch.Tensor:
        return self.decoder.loss(pred, batch, weight)


#: Name -> class, resolved from :data:`ust_bench.registry.BASELINES` (the names' one home).
BASELINES: Final[dict[str, type[nn.Module]]] = {
    name: registry.resolve(path) for name, (path, _) in registry.BASELINES.items()
}


def build_baseline(name: str, hist_steps: int, fut_steps: int, **kw: float | int | bool) -> Baseline:
    """Instantiate a registered baseline.

    Args:
        name: a key of :data:`BASELINES`.
        hist_steps: Th.
        fut_steps: Tf.
        **kw: the baseline's own hyper-parameters.

    Returns:
        The baseline.

    Raises:
        ValueError: for an unknown name, listing the valid ones.
    """
    if name not in BASELINES:
        raise ValueError(f"unknown baseline {name!r}; valid baselines: {sorted(BASELINES)}")
    return BASELINES[name](hist_steps, fut_steps, **kw)
