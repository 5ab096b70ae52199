"""Baselines: registry-wide contract, exact constant velocity, the Kalman variant, the history-only LSTM."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from ust_bench.data.batch import Batch
from ust_bench.data.schema import NUM_POINT_FIELDS
from ust_bench.models.baselines import (
    BASELINES,
    ConstantVelocity,
    HistoryLSTM,
    KalmanCV,
    MeanVelocity,
    build_baseline,
)
from ust_bench.registry import NETWORKS

TH, TF = 6, 6


def straight_batch(vel: torch.Tensor, mask: torch.Tensor | None = None, origin_step: int = TH - 1) -> Batch:
    """Targets moving at constant per-step velocity ``vel [B, 2]``, at the origin at step ``origin_step``."""
    b = vel.shape[0]
    steps = torch.arange(TH + TF).float() - origin_step  # [Th + Tf]
    track = steps.view(1, -1, 1) * vel.view(b, 1, 2)  # [B, Th + Tf, 2]
    hist_mask = torch.ones(b, TH, dtype=torch.bool) if mask is None else mask
    hist = track[:, :TH] * hist_mask.unsqueeze(-1)
    return Batch(
        points=torch.zeros(b, NUM_POINT_FIELDS),
        point_sample=torch.arange(b),
        hist=hist,
        hist_mask=hist_mask,
        fut=track[:, TH:],
        fut_mask=torch.ones(b, TF, dtype=torch.bool),
        agent_type=torch.ones(b, dtype=torch.long),
        sample_id=torch.arange(b),
        origin=torch.zeros(b, 2, dtype=torch.float64),
        heading=torch.zeros(b),
    )


@pytest.mark.parametrize("name", sorted(BASELINES))
def test_contract(name: str) -> None:
    torch.manual_seed(0)
    model = build_baseline(name, TH, TF)
    mask = torch.ones(4, TH, dtype=torch.bool)
    mask[1, :5] = False  # single observation
    mask[2, [0, 2, 3]] = False  # gaps
    batch = straight_batch(torch.randn(4, 2), mask)
    if hasattr(model, "fit"):  # nearest neighbour: a training set first
        model.fit([batch])
    pred = model(batch)
    k = getattr(model, "num_modes", 1)
    assert pred.traj.shape == (4, k, TF, 2) and torch.isfinite(pred.traj).all()
    if name in NETWORKS:  # trainable baselines (ust_bench.registry)
        loss = model.loss(pred, batch)
        loss.backward()
        assert all(p.grad is not None for p in model.parameters())
    else:
        assert not list(model.parameters())


def test_registry_fails_loudly() -> None:
    with pytest.raises(ValueError, match="valid baselines"):
        build_baseline("kalman", TH, TF)


def test_cv_is_exact_on_constant_velocity() -> None:
    vel = torch.tensor([[1.5, -0.25], [0.0, 0.0], [-3.0, 2.0]])
    batch = straight_batch(vel)
    torch.testing.assert_close(ConstantVelocity(TH, TF)(batch).traj[:, 0], batch.fut)


def test_cv_uses_the_real_gap_between_the_last_two_observations() -> None:
    vel = torch.tensor([[2.0, 1.0], [-1.0, 0.5]])
    mask = torch.ones(2, TH, dtype=torch.bool)
    mask[0, [3, 4]] = False  # last two observed steps are 2 and 5: a gap of 3 steps
    mask[1, 5] = False  # the target was last seen one step before now
    batch = straight_batch(vel, mask)
    torch.testing.assert_close(ConstantVelocity(TH, TF)(batch).traj[:, 0], batch.fut)


def test_cv_with_a_single_observation_predicts_static() -> None:
    mask = torch.zeros(1, TH, dtype=torch.bool)
    mask[0, 3] = True
    batch = straight_batch(torch.tensor([[1.0, 1.0]]), mask)
    traj = ConstantVelocity(TH, TF)(batch).traj[0, 0]  # [Tf, 2]
    torch.testing.assert_close(traj, batch.hist[0, 3].expand(TF, 2))


def test_kalman_cv_converges_to_constant_velocity_with_accurate_measurements() -> None:
    vel = torch.tensor([[1.5, -0.25], [-3.0, 2.0]])
    batch = straight_batch(vel)
    traj = KalmanCV(TH, TF, accel_std=0.01, meas_std=1e-3)(batch).traj[:, 0]
    torch.testing.assert_close(traj, batch.fut, atol=2e-2, rtol=0)
    smooth = KalmanCV(TH, TF, accel_std=0.01, meas_std=1.0)(batch).traj[:, 0]
    assert (smooth - batch.fut).abs().max() > 0.05  # trusting the prior more lags behind the data


def test_history_lstm_learns_constant_velocity() -> None:
    torch.manual_seed(0)
    model = HistoryLSTM(TH, TF, hidden=32)
    batch = straight_batch(torch.randn(64, 2))
    opt = torch.optim.Adam(model.parameters(), lr=1e-2)
    with torch.no_grad():
        first = float(model.loss(model(batch), batch))
    for _ in range(60):
        opt.zero_grad()
        loss = model.loss(model(batch), batch)
        loss.backward()
        opt.step()
    assert float(loss.detach()) < 0.3 * first


def official_const_vel(obs: np.ndarray, pred_len: int) -> np.ndarray:
    """argoverse-forecasting ``const_vel_train_test.py``, re-implemented: mean of the per-step velocities (dt 0.1 s)
    over the observed window, then ``pred_len`` steps of ``v * 0.1`` from the last observed point."""
    v = np.mean((obs[:, 1:] - obs[:, :-1]) / 0.1, axis=1)  # [B, 2] m/s
    out = np.zeros((obs.shape[0], pred_len, 2))
    prev = obs[:, -1]
    for i in range(pred_len):
        out[:, i] = prev + v * 0.1
        prev = out[:, i]
    return out


def test_cv_mean_matches_the_official_argoverse_baseline_on_jittered_tracks() -> None:
    g = torch.Generator().manual_seed(3)
    th, tf = 20, 30  # Argoverse 1
    hist = torch.cumsum(torch.randn(16, th, 2, generator=g, dtype=torch.float64), dim=1)  # [B, Th, 2] random walks
    batch = straight_batch(torch.zeros(16, 2))
    batch = Batch(**{**batch.__dict__, "hist": hist, "hist_mask": torch.ones(16, th, dtype=torch.bool)})
    got = MeanVelocity(th, tf)(batch).traj[:, 0].numpy()  # [B, Tf, 2]
    np.testing.assert_allclose(got, official_const_vel(hist.numpy(), tf), rtol=1e-10, atol=1e-10)
    two_point = ConstantVelocity(th, tf)(batch).traj[:, 0].numpy()
    assert not np.allclose(got, two_point)  # a different estimator from the two-point cv


def test_cv_mean_with_gaps_and_a_single_observation() -> None:
    vel = torch.tensor([[2.0, 1.0], [-1.0, 0.5], [0.3, 0.3]])
    mask = torch.ones(3, TH, dtype=torch.bool)
    mask[0, [0, 3]] = False  # first observation at step 1, a gap inside
    mask[1, 5] = False  # last seen one step before now
    mask[2] = False
    mask[2, 4] = True  # observed once: static
    batch = straight_batch(vel, mask)
    traj = MeanVelocity(TH, TF)(batch).traj[:, 0]
    torch.testing.assert_close(traj[:2], batch.fut[:2])  # exact on constant velocity, whatever the gaps
    torch.testing.assert_close(traj[2], batch.hist[2, 4].expand(TF, 2))
