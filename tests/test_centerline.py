"""The centerline multimodal decoder (paper section IV-A, Argoverse): frames, modes, ranking, equivariance."""

from __future__ import annotations

import math
import tempfile
from dataclasses import replace

import numpy as np
import pytest
import torch

from ust_bench.data.batch import Batch
from ust_bench.data.schema import F_HAS_VEL, F_IS_TARGET, F_T, F_TYPE, F_VX, F_VY, F_X, F_Y, NUM_POINT_FIELDS
from ust_bench.geometry import from_frenet, resample_polyline, to_frenet
from ust_bench.metrics import min_fde
from ust_bench.models.decoders.base import Prediction
from ust_bench.models.decoders.centerline import (
    CenterlineDecoder,
    CenterlinePrediction,
    plan_frames,
    rank_probabilities,
    usable_lanes,
)
from ust_bench.models.encoder import USTEncoder

TH, TF, S, K = 8, 10, 24, 6
DT = 0.1  # s per step of the synthetic scenes


def lane(turn: float, radius: float = 20.0, start: float = -30.0, straight: float = 30.0) -> np.ndarray:
    """[S, 2] a lane along +x from x=start to 0, then an arc of ``turn`` rad (left > 0) and a straight exit."""
    pts = [np.array([start, 0.0]), np.array([0.0, 0.0])]
    if abs(turn) > 1e-9:
        r = radius * np.sign(turn)
        for a in np.linspace(0, abs(turn), 12)[1:]:
            pts.append(np.array([abs(r) * np.sin(a), r * (1 - np.cos(a))]))
    h = turn
    pts.append(pts[-1] + straight * np.array([np.cos(h), np.sin(h)]))
    return resample_polyline(np.stack(pts), S)


TURNS = (0.0, math.pi / 2, -math.pi / 2, math.pi / 6, -math.pi / 5, math.pi / 3)


def scene(
    n_lanes: list[int], follow: list[int] | None = None, speed: float = 1.2, seed: int = 0, neighbours: int = 5
) -> Batch:
    """Targets driving along +x at ``speed`` m/step, with candidate lanes ``TURNS[:n]`` and a future along lane
    ``follow[b]`` (its oracle) at the same speed; a few random neighbour points."""
    g = torch.Generator().manual_seed(seed)
    b = len(n_lanes)
    follow = follow or [0] * b
    lanes = torch.zeros(b, K, S, 2)
    mask = torch.zeros(b, K, dtype=torch.bool)
    for i, n in enumerate(n_lanes):
        for j in range(n):
            lanes[i, j] = torch.as_tensor(lane(TURNS[j]), dtype=torch.float32)
        mask[i, :n] = True
    oracle = torch.stack([torch.as_tensor(lane(TURNS[f]), dtype=torch.float32) for f in follow])  # [B, S, 2]
    steps = torch.arange(TH, dtype=torch.float32) - (TH - 1)  # [Th]
    hist = torch.stack([speed * steps, torch.zeros(TH)], dim=-1).expand(b, TH, 2).clone()  # [B, Th, 2]
    # The future keeps the origin's curvilinear offset (s0, d0) on the oracle lane and advances s at ``speed``.
    s0d0 = to_frenet(torch.zeros(b, 1, 2, dtype=torch.float64), oracle.double())  # [B, 1, 2]
    k = torch.arange(1, TF + 1, dtype=torch.float64)  # [Tf]
    fut_sd = s0d0 + torch.stack([speed * k, torch.zeros_like(k)], dim=-1)  # [B, Tf, 2]
    fut = from_frenet(fut_sd, oracle.double()).float()  # [B, Tf, 2]
    pts, sample = [], []
    for i in range(b):
        own = torch.zeros(TH, NUM_POINT_FIELDS)
        own[:, [F_X, F_Y]] = hist[i]
        own[:, F_VX] = speed / DT
        own[:, F_T] = steps * DT
        own[:, F_TYPE] = 1.0
        own[:, F_IS_TARGET] = 1.0
        own[:, F_HAS_VEL] = 1.0
        other = torch.zeros(neighbours, NUM_POINT_FIELDS)
        other[:, :4] = torch.randn(neighbours, 4, generator=g) * torch.tensor([15.0, 15.0, 3.0, 3.0])
        other[:, F_T] = -DT * torch.randint(0, TH, (neighbours,), generator=g)
        other[:, F_TYPE] = 1.0
        other[:, F_HAS_VEL] = 1.0
        pts += [own, other]
        sample.append(torch.full((TH + neighbours,), i))
    return Batch(
        points=torch.cat(pts),
        point_sample=torch.cat(sample),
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
        has_oracle=torch.ones(b, dtype=torch.bool),
    )


def rigid(batch: Batch, angle: float, shift: tuple[float, float]) -> Batch:
    """The same scene rotated by ``angle`` and translated by ``shift`` (points, velocities, target, lanes)."""
    c, s = math.cos(angle), math.sin(angle)
    rot = torch.tensor([[c, -s], [s, c]])
    t = torch.tensor(shift)

    def move(xy: torch.Tensor) -> torch.Tensor:
        return xy @ rot.t() + t

    pts = batch.points.clone()
    pts[:, [F_X, F_Y]] = move(pts[:, [F_X, F_Y]])
    pts[:, [F_VX, F_VY]] = pts[:, [F_VX, F_VY]] @ rot.t()
    return replace(
        batch,
        points=pts,
        hist=move(batch.hist),
        fut=move(batch.fut),
        lanes=move(batch.lanes),
        oracle_lane=move(batch.oracle_lane),
    )


def model(seed: int = 0, **kw: float) -> tuple[USTEncoder, CenterlineDecoder]:
    torch.manual_seed(seed)
    enc = USTEncoder(width=32)
    return enc, CenterlineDecoder(enc.out_dim, TH, TF, hidden=32, **kw)


def run(enc: USTEncoder, dec: CenterlineDecoder, batch: Batch, train: bool = False) -> CenterlinePrediction:
    enc.train(train)
    dec.train(train)
    return dec(enc, batch, generator=torch.Generator().manual_seed(7))


@pytest.mark.parametrize("train", [True, False])
@pytest.mark.parametrize("n_lanes", [[0, 1, 2, 6], [3, 3, 3, 3]])
def test_shapes_probabilities_and_loss(n_lanes: list[int], train: bool) -> None:
    enc, dec = model()
    batch = scene(n_lanes)
    pred = run(enc, dec, batch, train)
    assert pred.traj.shape == (4, K, TF, 2) and torch.isfinite(pred.traj).all()
    torch.testing.assert_close(pred.prob.sum(1), torch.ones(4))
    assert (pred.prob[:, 1:] < pred.prob[:, :-1]).all()  # strictly decreasing: the argoverse top-K keeps rank order
    torch.testing.assert_close(pred.prob, rank_probabilities(4, K))
    loss = dec.loss(pred, batch)
    assert loss.dim() == 0 and torch.isfinite(loss) and loss > 0
    torch.testing.assert_close(dec.loss(pred, batch, torch.full((4,), 2.0)), 2 * loss)


def test_modes_follow_candidate_rank_and_skip_missing_candidates() -> None:
    enc, dec = model()
    batch = scene([4, 4])
    batch.lane_mask[1, 1] = False  # sample 1: candidates 0, 2, 3 exist, in that rank order
    pred = run(enc, dec, batch)
    for b, ranks in ((0, [0, 1, 2, 3]), (1, [0, 2, 3])):
        for slot, cand in enumerate(ranks):
            alone = replace(batch, lanes=batch.lanes[:, cand : cand + 1], lane_mask=batch.lane_mask[:, :1] | True)
            torch.testing.assert_close(pred.traj[b, slot], run(enc, dec, alone).traj[b, 0], atol=1e-5, rtol=1e-5)
    # Every candidate gives a different future: the curvilinear frames differ.
    assert (pred.traj[0, 1:4, -1] - pred.traj[0, :1, -1]).norm(dim=-1).min() > 0.1


@pytest.mark.parametrize("train", [True, False])
def test_straight_lane_along_x_equals_the_cartesian_frame(train: bool) -> None:
    enc, dec = model()
    batch = scene([1, 1, 1])  # TURNS[0]: the straight lane along +x through the origin
    cartesian = replace(batch, lanes=None, lane_mask=None, oracle_lane=None, has_oracle=None)
    a, b = run(enc, dec, batch, train), run(enc, dec, cartesian, train)
    torch.testing.assert_close(a.traj, b.traj, atol=1e-4, rtol=1e-4)  # the slot-0 lane and the noise modes alike
    torch.testing.assert_close(a.sd, b.sd, atol=1e-4, rtol=1e-4)


@pytest.mark.parametrize("train", [True, False])
def test_rigid_motion_equivariance(train: bool) -> None:
    enc, dec = model()
    batch = scene([2, 3, 6], follow=[1, 2, 0], seed=3)
    angle, shift = 0.9, (7.0, -4.0)
    pred = run(enc, dec, batch, train)
    moved = run(enc, dec, rigid(batch, angle, shift), train)
    c, s = math.cos(angle), math.sin(angle)
    expect = pred.traj @ torch.tensor([[c, -s], [s, c]]).t() + torch.tensor(shift)  # [B, K, Tf, 2]
    torch.testing.assert_close(moved.traj, expect, atol=2e-4, rtol=1e-4)
    torch.testing.assert_close(dec.loss(moved, batch), dec.loss(pred, batch), atol=1e-4, rtol=1e-4)


def test_two_candidates_get_four_noise_filled_modes_of_lower_probability() -> None:
    enc, dec = model()
    batch = scene([2])
    pred = run(enc, dec, batch)
    assert (pred.prob[0, 2:] < pred.prob[0, 1]).all()
    ends = pred.traj[0, :, -1]  # [K, 2]
    gaps = (ends[:, None] - ends[None]).norm(dim=-1) + torch.eye(K)  # [K, K]
    assert gaps[2:].min() > 1e-3  # every noise mode differs from each other mode
    # The fillers are the best candidate's frame with injected noise: without noise they collapse onto slot 0.
    quiet_enc, quiet = model(noise_scale=0.0)
    q = run(quiet_enc, quiet, batch).traj  # [1, K, Tf, 2]
    torch.testing.assert_close(q[0, 0], pred.traj[0, 0])
    for slot in range(2, K):
        torch.testing.assert_close(q[0, slot], q[0, 0])
    assert (q[0, 1] - q[0, 0]).norm(dim=-1).max() > 0.1  # slot 1 is the second candidate, not noise


@pytest.mark.parametrize("train", [True, False])
def test_missing_and_degenerate_lanes_are_never_used(train: bool) -> None:
    enc, dec = model()
    batch = scene([1, 1])
    none = replace(batch, lanes=None, lane_mask=None, oracle_lane=None, has_oracle=None)
    zeros = replace(batch, lanes=torch.zeros_like(batch.lanes), oracle_lane=torch.zeros_like(batch.oracle_lane))
    flagged = replace(zeros, lane_mask=torch.ones(2, K, dtype=torch.bool))  # claimed but all-zero padding
    kinked = batch.lanes.clone()
    kinked[:, 0, 5] = kinked[:, 0, 4]  # a repeated vertex: zero-length segment
    repeated = replace(batch, lanes=kinked, oracle_lane=kinked[:, 0])
    assert not usable_lanes(kinked[:, 0]).any()
    ref = run(enc, dec, none, train)
    assert torch.isfinite(ref.traj).all() and torch.isfinite(dec.loss(ref, batch))
    for variant in (zeros, flagged, repeated):
        torch.testing.assert_close(run(enc, dec, variant, train).traj, ref.traj)


def test_training_uses_the_oracle_and_falls_back_to_the_top_candidate() -> None:
    batch = scene([3, 3], follow=[2, 1])
    plan = plan_frames(batch, training=True, max_frames=K)
    torch.testing.assert_close(plan.lanes.float(), batch.oracle_lane)
    no_oracle = replace(batch, has_oracle=torch.tensor([False, True]))
    plan = plan_frames(no_oracle, training=True, max_frames=K)
    torch.testing.assert_close(plan.lanes[0].float(), batch.lanes[0, 0])
    torch.testing.assert_close(plan.lanes[1].float(), batch.oracle_lane[1])
    plan = plan_frames(batch, training=False, max_frames=2)  # at most K frames per sample
    assert plan.num_frames.tolist() == [2, 2] and plan.src.tolist() == [0, 1, 0, 1]


def test_gradients_reach_the_encoder_and_every_decoder_parameter() -> None:
    enc, dec = model()
    batch = scene([2, 0, 4], follow=[1, 0, 3])
    pred = run(enc, dec, batch, train=True)
    dec.loss(pred, batch).backward()
    for name, p in [*enc.named_parameters(), *dec.named_parameters()]:
        assert p.grad is not None and torch.isfinite(p.grad).all() and p.grad.abs().sum() > 0, name


def test_fork_min_over_k_beats_the_top_mode() -> None:
    """Two lanes fork (straight, then left); the truth follows lane 2. A decoder that drives on along its frame's
    lane at the current speed is exact in lane 2's frame, so minFDE over K is ~0 while K = 1 (lane 1) is far off."""
    enc, dec = model()
    with torch.no_grad():  # head -> constant per-step displacement (speed, 0) in (s, d): "follow the lane"
        dec.trunk.head.weight.zero_()
        dec.trunk.head.bias.copy_(torch.tensor([1.2, 0.0]))
    batch = scene([2, 2], follow=[1, 1], speed=1.2)
    with torch.no_grad():
        pred = run(enc, dec, batch)
    fde1 = min_fde(pred.traj, batch.fut, batch.fut_mask, prob=pred.prob, k=1)
    fde6 = min_fde(pred.traj, batch.fut, batch.fut_mask, prob=pred.prob, k=K)
    assert fde6 < 1e-3 and fde1 > 2.0, (fde6.item(), fde1.item())


def test_a_foreign_prediction_is_refused() -> None:
    enc, dec = model()
    batch = scene([1])
    with pytest.raises(ValueError, match="CenterlinePrediction"):
        dec.loss(Prediction(traj=torch.zeros(1, K, TF, 2)), batch)


def test_real_argoverse2_scenario() -> None:
    from conftest import require_data
    from ust_bench.data.datamodule import PointSetDataModule
    from ust_bench.datasets import DATASETS

    raw = require_data("argoverse2", "forecasting_scenarios")
    with tempfile.TemporaryDirectory() as tmp:
        dm = PointSetDataModule(DATASETS["argoverse2"], raw=str(raw), cache_root=tmp)
        dm.prepare_data()
        dm.setup()
        batch = dm.dataset("train").__getitems__([0])
    th, tf = batch.hist.shape[1], batch.fut.shape[1]
    n = int(batch.lane_mask.sum())
    assert batch.lanes is not None and n >= 1
    torch.manual_seed(0)
    enc = USTEncoder(width=32)
    dec = CenterlineDecoder(enc.out_dim, th, tf, hidden=32)
    pred = run(enc, dec, batch, train=True)
    loss = dec.loss(pred, batch)
    loss.backward()
    assert torch.isfinite(loss) and pred.traj.shape == (1, K, tf, 2)
    pred = run(enc, dec, batch)
    assert torch.isfinite(pred.traj).all()
    for slot in range(n):  # slot k is the k-th real candidate's frame
        alone = replace(batch, lanes=batch.lanes[:, slot : slot + 1], lane_mask=batch.lane_mask[:, :1])
        torch.testing.assert_close(pred.traj[0, slot], run(enc, dec, alone).traj[0, 0], atol=1e-4, rtol=1e-4)
