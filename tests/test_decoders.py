"""Every registered decoder (parametrised over DECODERS), on top of the UST encoder."""

from __future__ import annotations

import pytest
import torch

from conftest import random_batch
from ust_bench.data.batch import Batch
from ust_bench.losses import masked_l2
from ust_bench.models import UST
from ust_bench.models.decoders import DECODERS, Prediction, build_decoder
from ust_bench.models.decoders.lstm import LSTMDecoder
from ust_bench.models.decoders.variety import VarietyDecoder
from ust_bench.models.encoder import USTEncoder

TH, TF = 6, 6
NAMES = sorted(DECODERS)


def make_batch(counts: list[int], seed: int = 0) -> Batch:
    return random_batch(counts, seed, th=TH, tf=TF)


def make_model(name: str, **enc_kw: object) -> UST:
    torch.manual_seed(0)
    enc = USTEncoder(**enc_kw)
    return UST(enc, build_decoder(name, enc.out_dim, TH, TF))


def seeded(model: UST, batch: Batch) -> Prediction:
    return model(batch, generator=torch.Generator().manual_seed(123))


@pytest.mark.parametrize("name", NAMES)
def test_shapes_and_finite(name: str) -> None:
    model = make_model(name)
    batch = make_batch([7, 3, 12, 1, 5])
    for train in (True, False):
        pred = seeded(model.train(train), batch)
        k = model.decoder.num_modes
        assert pred.traj.shape == (5, k, TF, 2) and pred.num_modes == k
        assert torch.isfinite(pred.traj).all()
        if pred.prob is not None:
            assert pred.prob.shape == (5, k)
            torch.testing.assert_close(pred.prob.sum(1), torch.ones(5))
        loss = model.loss(pred, batch)
        assert loss.dim() == 0 and torch.isfinite(loss) and loss > 0


@pytest.mark.parametrize("name", NAMES)
def test_gradients_reach_encoder_and_every_decoder_parameter(name: str) -> None:
    model = make_model(name, target_branch=True)
    batch = make_batch([9, 14, 6, 20], seed=1)
    model.loss(seeded(model, batch), batch).backward()
    for pname, p in model.named_parameters():
        assert p.grad is not None and torch.isfinite(p.grad).all() and p.grad.abs().sum() > 0, pname


@pytest.mark.parametrize("name", NAMES)
def test_point_order_invariance(name: str) -> None:
    model = make_model(name).eval()
    batch = make_batch([6, 11, 3, 25], seed=2)
    key = batch.point_sample.double() + torch.rand(batch.points.shape[0], generator=torch.Generator().manual_seed(3))
    perm = torch.argsort(key)
    permuted = Batch(**{**batch.__dict__, "points": batch.points[perm], "point_sample": batch.point_sample[perm]})
    torch.testing.assert_close(seeded(model, batch).traj, seeded(model, permuted).traj, rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("name", NAMES)
def test_missing_history_and_batch_size_one(name: str) -> None:
    model = make_model(name)
    batch = make_batch([4, 6, 2], seed=4)
    batch.hist_mask[0, :5] = False  # observed once (now)
    batch.hist_mask[1, [1, 2, 4]] = False  # gaps
    batch.hist[~batch.hist_mask] = 0.0
    batch.fut_mask[2, 3:] = False  # a partly known future
    batch.fut[~batch.fut_mask] = 0.0
    pred = seeded(model, batch)
    assert torch.isfinite(pred.traj).all() and torch.isfinite(model.loss(pred, batch))
    model.eval()
    one = make_batch([5], seed=5)
    assert seeded(model, one).traj.shape == (1, model.decoder.num_modes, TF, 2)


@pytest.mark.parametrize("name", NAMES)
def test_loss_weights(name: str) -> None:
    model = make_model(name)
    batch = make_batch([5, 5, 5, 5], seed=6)
    pred = seeded(model, batch)
    base = model.loss(pred, batch)
    torch.testing.assert_close(model.loss(pred, batch, torch.ones(4)), base)
    torch.testing.assert_close(model.loss(pred, batch, torch.full((4,), 2.0)), 2 * base)
    assert model.loss(pred, batch, torch.zeros(4)) == 0


def test_registry_fails_loudly() -> None:
    with pytest.raises(ValueError, match="valid decoders: \\['centerline', 'lstm', 'variety'\\]"):
        build_decoder("centerline2", 128, TH, TF)
    assert isinstance(build_decoder("lstm", 16, TH, TF, hidden=8), LSTMDecoder)


def test_lstm_decoder_is_deterministic_single_mode_and_uses_masked_l2() -> None:
    model = make_model("lstm")
    batch = make_batch([5, 8], seed=7)
    pred = model(batch)
    assert pred.prob is None and pred.traj.shape[1] == 1
    torch.testing.assert_close(model.loss(pred, batch), masked_l2(pred.traj[:, 0], batch.fut, batch.fut_mask))
    model.eval()
    torch.testing.assert_close(model(batch).traj, model(batch).traj)


def test_lstm_decoder_displacements_start_at_last_observed_position() -> None:
    dec = LSTMDecoder(8, TH, TF)
    torch.nn.init.zeros_(dec.trunk.head.weight)
    torch.nn.init.zeros_(dec.trunk.head.bias)
    batch = make_batch([3, 3], seed=8)
    batch.hist_mask[1, -1] = False  # last observation one step earlier
    traj = dec.decode(torch.randn(2, 8), batch).traj  # [B, 1, Tf, 2]
    torch.testing.assert_close(traj[0, 0], batch.hist[0, -1].expand(TF, 2))
    torch.testing.assert_close(traj[1, 0], batch.hist[1, -2].expand(TF, 2))


def test_variety_samples_differ_and_are_reproducible_with_a_generator() -> None:
    model = make_model("variety").eval()
    batch = make_batch([6, 9], seed=9)
    a, b = seeded(model, batch).traj, seeded(model, batch).traj
    torch.testing.assert_close(a, b)
    assert a.shape[1] == 6 and not torch.allclose(a[:, 0], a[:, 1])  # noise is sampled at eval too
    assert not torch.allclose(model(batch).traj, a)  # a different draw without the generator
    quiet = VarietyDecoder(128, TH, TF, num_modes=3, noise_scale=0.0)
    traj = quiet.decode(torch.randn(2, 128), batch).traj  # [B, 3, Tf, 2]
    torch.testing.assert_close(traj[:, 0], traj[:, 2])  # zero noise: all samples equal


def test_variety_loss_trains_only_the_best_sample() -> None:
    model = make_model("variety")
    batch = make_batch([6, 9, 4], seed=10)
    pred = seeded(model, batch)
    traj = pred.traj.detach().requires_grad_(True)
    model.loss(Prediction(traj=traj), batch).backward()
    touched = traj.grad.abs().sum(dim=(2, 3)) > 0  # [B, K]
    assert torch.equal(touched.sum(1), torch.ones(3, dtype=torch.long))
