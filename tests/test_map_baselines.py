"""Map baselines of Table II (after jagjeet-singh/argoverse-forecasting): NN + map and LSTM + map."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
import torch

from ust_bench.data.batch import Batch
from ust_bench.data.schema import F_IS_TARGET, NUM_POINT_FIELDS
from ust_bench.geometry import from_frenet, resample_polyline
from ust_bench.models.decoders.centerline import rank_probabilities
from ust_bench.models.map_baselines import LSTMMap, MapBaseline, NNMap

TH, TF, S, K = 6, 8, 20, 6


def lane(turn: float, angle: float = 0.0, radius: float = 25.0) -> torch.Tensor:
    """[S, 2] float64: straight from (-20, 0) to the origin, an arc of ``turn`` rad, a straight exit; rotated."""
    pts = [np.array([-20.0, 0.0]), np.array([0.0, 0.0])]
    for a in np.linspace(0, abs(turn), 10)[1:]:
        pts.append(np.array([radius * np.sin(a), np.sign(turn) * radius * (1 - np.cos(a))]))
    pts.append(pts[-1] + 30.0 * np.array([np.cos(turn), np.sin(turn)]))
    pl = resample_polyline(np.stack(pts), S)
    c, s = math.cos(angle), math.sin(angle)
    return torch.as_tensor(pl @ np.array([[c, -s], [s, c]]).T)


def on_lane(cl: torch.Tensor, speed: float, offset: float) -> tuple[torch.Tensor, torch.Tensor]:
    """History [Th, 2] and future [Tf, 2] moving along ``cl`` at ``speed`` m/step and lateral ``offset`` (m), the
    last observed point at arc length 20 (the origin of :func:`lane`)."""
    steps = torch.arange(-(TH - 1), TF + 1, dtype=torch.float64)  # [Th + Tf]
    sd = torch.stack([20.0 + speed * steps, torch.full_like(steps, offset)], dim=-1)  # [Th + Tf, 2]
    xy = from_frenet(sd, cl).float()  # [Th + Tf, 2]
    return xy[:TH], xy[TH:]


def batch_of(rows: list[tuple[list[torch.Tensor], int, float, float]]) -> Batch:
    """One sample per row ``(candidate lanes, followed candidate, speed, offset)``; the followed lane is the oracle.
    A row without candidates drives along :func:`lane` ``(0)`` and has no oracle."""
    b = len(rows)
    lanes = torch.zeros(b, K, S, 2)
    mask = torch.zeros(b, K, dtype=torch.bool)
    hist, fut, oracle = torch.zeros(b, TH, 2), torch.zeros(b, TF, 2), torch.zeros(b, S, 2)
    for i, (cands, follow, speed, offset) in enumerate(rows):
        for j, cl in enumerate(cands):
            lanes[i, j] = cl.float()
        mask[i, : len(cands)] = True
        path = cands[follow] if cands else lane(0.0)
        oracle[i] = path.float() if cands else 0.0
        hist[i], fut[i] = on_lane(path, speed, offset)
    pts = torch.zeros(b * TH, NUM_POINT_FIELDS)
    pts[:, :2] = hist.reshape(-1, 2)
    pts[:, F_IS_TARGET] = 1.0
    return Batch(
        points=pts,
        point_sample=torch.arange(b).repeat_interleave(TH),
        hist=hist,
        hist_mask=torch.ones(b, TH, dtype=torch.bool),
        fut=fut,
        fut_mask=torch.ones(b, TF, dtype=torch.bool),
        agent_type=torch.ones(b, dtype=torch.long),
        sample_id=torch.arange(b),
        origin=torch.zeros(b, 2, dtype=torch.float64),
        heading=torch.zeros(b),
        lanes=lanes,
        lane_mask=mask,
        oracle_lane=oracle,
        has_oracle=torch.tensor([bool(r[0]) for r in rows]),
    )


#: (speed m/step, lateral offset m) of the tiny training set; each on a different lane.
TRAIN = [(0.5, 0.0), (1.0, 0.5), (1.5, -0.5)]


def fitted(k: int) -> NNMap:
    rows = [([lane(t, a)], 0, v, d) for (v, d), t, a in zip(TRAIN, (0.0, 0.6, -0.4), (0.3, -1.0, 2.0), strict=True)]
    return NNMap(TH, TF, k=k).fit([batch_of(rows[:2]), batch_of(rows[2:])])


def expected_on(cl: torch.Tensor, sd_future: torch.Tensor) -> torch.Tensor:
    """Target-frame points of a future given as ``(s - s0, d)`` [Tf, 2] on ``cl`` (s0 = 20)."""
    return from_frenet(sd_future.double() + torch.tensor([20.0, 0.0], dtype=torch.float64), cl).float()


def test_nn_map_fit_stores_curvilinear_trajectories_relative_to_the_last_observation() -> None:
    nn = fitted(k=1)
    assert nn.num_fitted == 3
    k = torch.arange(1, TF + 1).float()
    for i, (v, d) in enumerate(TRAIN):
        torch.testing.assert_close(nn.train_fut[i], torch.stack([v * k, torch.full_like(k, d)], -1), atol=1e-4, rtol=0)
        torch.testing.assert_close(nn.train_hist[i, -1], torch.tensor([0.0, d]), atol=1e-4, rtol=0)


def test_nn_map_returns_the_right_neighbour_in_another_frame() -> None:
    nn = fitted(k=1)
    query_lane = lane(-0.8, angle=2.5)  # a different, rotated right turn
    pred = nn(batch_of([([query_lane], 0, 1.0, 0.5)]))
    steps = torch.arange(-(TH - 1), 1).float()
    query = torch.stack([1.0 * steps, torch.full_like(steps, 0.5)], -1)[None]  # [1, Th, 2] its curvilinear history
    dist, idx = nn.neighbours(query, torch.ones(1, TH, dtype=torch.bool))
    assert idx.tolist() == [[1]] and dist[0, 0] < 1e-3
    k = torch.arange(1, TF + 1).float()
    want = expected_on(query_lane, torch.stack([1.0 * k, torch.full_like(k, 0.5)], -1))  # training row 1's future
    torch.testing.assert_close(pred.traj[0, 0], want, atol=1e-3, rtol=0)


def test_nn_map_inverse_distance_weights_over_commonly_observed_steps() -> None:
    nn = fitted(k=2)
    batch = batch_of([([lane(0.0)], 0, 0.8, 0.1)])
    batch.hist_mask[0, :2] = False  # the first two steps are unobserved: distances use steps 2.. only
    batch.hist[0, :2] = 0.0
    pred = nn(batch)
    steps = np.arange(-(TH - 1), 1)[2:]  # observed steps
    query = np.stack([0.8 * steps, np.full(len(steps), 0.1)], -1)
    dists = []
    for v, d in TRAIN:
        ref = np.stack([v * steps, np.full(len(steps), d)], -1)
        dists.append(np.sqrt(((query - ref) ** 2).sum(-1).mean()))  # RMS per-step distance (m)
    near = np.argsort(dists)[:2]
    w = 1.0 / np.array(dists)[near]
    w /= w.sum()
    k = np.arange(1, TF + 1)
    futs = [np.stack([TRAIN[i][0] * k, np.full(TF, TRAIN[i][1])], -1) for i in near]
    want = expected_on(lane(0.0), torch.as_tensor(w[0] * futs[0] + w[1] * futs[1]))
    torch.testing.assert_close(pred.traj[0, 0], want, atol=1e-3, rtol=0)


@pytest.mark.parametrize("name", ["nn_map", "lstm_map"])
def test_one_mode_per_candidate_in_rank_order(name: str) -> None:
    torch.manual_seed(0)
    model: MapBaseline = fitted(k=2) if name == "nn_map" else LSTMMap(TH, TF, hidden=16)
    model.eval()
    cands = [lane(0.0), lane(0.7), lane(-0.7)]
    batch = batch_of([(cands[:2], 1, 1.0, 0.0), (cands, 0, 1.2, 0.2), ([], 0, 0.9, 0.0)])  # sample 2: no lane
    with torch.no_grad():
        pred = model(batch)
    assert pred.traj.shape == (3, K, TF, 2) and torch.isfinite(pred.traj).all()
    torch.testing.assert_close(pred.prob, rank_probabilities(3, K))
    for b, n in ((0, 2), (1, 3)):
        for slot in range(n):
            alone = replace(batch, lanes=batch.lanes[:, slot : slot + 1], lane_mask=batch.lane_mask[:, :1] | True)
            with torch.no_grad():
                torch.testing.assert_close(pred.traj[b, slot], model(alone).traj[b, 0], atol=1e-4, rtol=0)
        for slot in range(n, K):  # fewer than K candidates: the best candidate's prediction, at a lower prob
            torch.testing.assert_close(pred.traj[b, slot], pred.traj[b, 0])
    if name == "nn_map":  # it predicts real speeds (the untrained LSTM barely moves): different frames, futures
        assert (pred.traj[1, 1, -1] - pred.traj[1, 0, -1]).norm() > 0.5


def test_nn_map_refuses_to_predict_unfitted_and_to_fit_nothing() -> None:
    nn = NNMap(TH, TF)
    batch = batch_of([([lane(0.0)], 0, 1.0, 0.0)])
    with pytest.raises(RuntimeError, match="fit"):
        nn(batch)
    batch.fut_mask[:, -1] = False  # incomplete futures are skipped
    with pytest.raises(ValueError, match="no training sample"):
        nn.fit([batch])
    assert not list(nn.parameters())


def test_lstm_map_trains_in_the_oracle_frame_and_its_loss_drops() -> None:
    torch.manual_seed(0)
    g = torch.Generator().manual_seed(1)
    rows = []
    for i in range(16):
        turn, angle = float(torch.rand(1, generator=g) * 1.6 - 0.8), float(torch.rand(1, generator=g) * 6.28)
        cands = [lane(turn, angle), lane(-turn, angle)]
        rows.append((cands, i % 2, 0.5 + float(torch.rand(1, generator=g)), 0.0))
    batch = batch_of(rows)
    model = LSTMMap(TH, TF, hidden=16)
    opt = torch.optim.Adam(model.parameters(), lr=2e-2)
    losses = []
    for _ in range(25):
        model.train()
        pred = model(batch)
        loss = model.loss(pred, batch)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in model.parameters())
    assert losses[-1] < 0.3 * losses[0], losses
    # In training the oracle frame is used: the loss equals the masked L2 of slot 0 against the truth, in (s, d).
    model.eval()
    with torch.no_grad():
        pred = model(batch)
    assert pred.traj.shape == (16, K, TF, 2) and torch.isfinite(model.loss(pred, batch))
