"""The UST encoder (paper Alg. 1): packed/factored form vs the naive padded form, invariances, gradients."""

from __future__ import annotations

import copy
from pathlib import Path

import numpy as np
import pytest
import torch

from conftest import random_batch
from ust_bench.data.batch import Batch
from ust_bench.data.schema import F_HAS_VEL, F_IS_TARGET, F_TYPE, F_VX, F_VY
from ust_bench.data.windows import WindowParams, window_recording
from ust_bench.datasets.apolloscape.reader import read_train_file
from ust_bench.datasets.apolloscape.spec import APOLLOSCAPE
from ust_bench.models.encoder import FEATURE_GROUPS, USTEncoder, parse_features
from ust_bench.models.layers import (
    PointMLP,
    masked_batch_norm,
    masked_max,
    pad_points,
    scatter_max,
    segment_lengths,
    segment_max,
)

TH, TF = 6, 6


def make_batch(counts: list[int], seed: int = 0) -> Batch:
    return random_batch(counts, seed, th=TH, tf=TF, has_vel=0.8)


def with_points(batch: Batch, points: torch.Tensor, point_sample: torch.Tensor) -> Batch:
    return Batch(**{**batch.__dict__, "points": points, "point_sample": point_sample})


CONFIGS = [
    {},
    {"refine_input": "embedding"},
    {"target_branch": True, "target_width": 32},
    {"iterations": 1},
    {"iterations": 3, "n_layers": 3, "width": 48},
    {"features": "xy"},
    {"features": "xy,t,id", "id_weight": 5.0},
    {"target_branch": True, "context_gate": True},
]


def naive_twin(enc: USTEncoder) -> USTEncoder:
    twin = copy.deepcopy(enc)
    twin.naive = True
    return twin


@pytest.mark.parametrize("cfg", CONFIGS, ids=lambda c: ",".join(f"{k}={v}" for k, v in c.items()) or "paper")
def test_packed_factored_matches_naive(cfg: dict) -> None:
    torch.manual_seed(0)
    batch = make_batch([5, 17, 1, 40, 9, 2])
    fast = USTEncoder(**cfg)
    slow = naive_twin(fast)
    out_f, out_s = fast(batch), slow(batch)  # train mode: batch statistics
    assert out_f.shape == (6, fast.out_dim)
    torch.testing.assert_close(out_f, out_s, rtol=1e-5, atol=1e-5)
    # Same BatchNorm running statistics (the naive path updates them over real points only).
    for (name, buf_f), (_, buf_s) in zip(fast.named_buffers(), slow.named_buffers(), strict=True):
        torch.testing.assert_close(buf_f, buf_s, rtol=1e-5, atol=1e-6, msg=name)
    # Same gradients for every parameter, to float tolerance relative to the gradient's scale.
    w = torch.randn_like(out_f)
    (out_f * w).sum().backward()
    (out_s * w).sum().backward()
    for (name, p_f), (_, p_s) in zip(fast.named_parameters(), slow.named_parameters(), strict=True):
        scale = float(p_s.grad.abs().max())
        torch.testing.assert_close(p_f.grad, p_s.grad, rtol=1e-4, atol=1e-5 * scale, msg=name)
    fast.eval(), slow.eval()
    torch.testing.assert_close(fast(batch), slow(batch), rtol=1e-5, atol=1e-5)


def test_segment_max_matches_masked_max_and_ignores_padding_values() -> None:
    g = torch.Generator().manual_seed(1)
    counts = [3, 0, 7, 1]
    x = torch.randn(sum(counts), 5, generator=g)  # [P, D]
    sample = torch.repeat_interleave(torch.arange(4), torch.tensor(counts))
    packed = segment_max(x.t(), segment_lengths(sample, 4)).t()  # [B, D] (segment_max is feature-major)
    padded, mask = pad_points(x, sample, 4)  # [B, Pmax, D]
    garbage = torch.where(mask.unsqueeze(-1), padded, torch.full_like(padded, 1e6))
    torch.testing.assert_close(masked_max(garbage, mask), packed)
    torch.testing.assert_close(packed[1], torch.zeros(5))  # an empty sample pools to zeros
    ref = torch.stack([x[sample == i].max(0).values if c else torch.zeros(5) for i, c in enumerate(counts)])
    torch.testing.assert_close(packed, ref)


def test_masked_batch_norm_ignores_padding_values() -> None:
    g = torch.Generator().manual_seed(2)
    counts = [4, 9, 2]
    x = torch.randn(sum(counts), 6, generator=g) * 3 + 1
    sample = torch.repeat_interleave(torch.arange(3), torch.tensor(counts))
    padded, mask = pad_points(x, sample, 3)
    garbage = torch.where(mask.unsqueeze(-1), padded, torch.full_like(padded, -1e4))
    bn_a, bn_b = torch.nn.BatchNorm1d(6), torch.nn.BatchNorm1d(6)
    ref = bn_a(x)  # packed: the real points only
    got = masked_batch_norm(garbage, mask, bn_b)[mask]
    torch.testing.assert_close(got, ref, rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(bn_b.running_mean, bn_a.running_mean)
    torch.testing.assert_close(bn_b.running_var, bn_a.running_var)


@pytest.mark.parametrize("train", [False, True], ids=["eval", "train"])
def test_point_order_invariance(train: bool) -> None:
    torch.manual_seed(0)
    batch = make_batch([6, 11, 3, 25], seed=3)
    enc = USTEncoder(target_branch=True).train(train)
    # Permute points within each sample (point_sample stays sorted).
    key = batch.point_sample.double() + torch.rand(batch.points.shape[0], generator=torch.Generator().manual_seed(4))
    perm = torch.argsort(key)
    assert torch.equal(batch.point_sample[perm], batch.point_sample)
    out = enc(batch)
    out_perm = enc(with_points(batch, batch.points[perm], batch.point_sample[perm]))
    torch.testing.assert_close(out, out_perm, rtol=1e-5, atol=1e-5)


def test_samples_are_independent_in_eval() -> None:
    """Adding a point to one sample, or removing one, leaves every other sample's context unchanged."""
    torch.manual_seed(0)
    enc = USTEncoder(target_branch=True)
    enc(make_batch([30, 30, 30], seed=5))  # non-trivial running statistics
    enc.eval()
    batch = make_batch([8, 12, 5], seed=6)
    base = enc(batch)
    far = torch.tensor([[900.0, -800.0, 30.0, 0.0, -2.5, 1.0, 0.0, 1.0]])  # a far-away neighbour of sample 1
    at = int((batch.point_sample <= 1).sum())
    added = with_points(
        batch,
        torch.cat([batch.points[:at], far, batch.points[at:]]),
        torch.cat([batch.point_sample[:at], torch.tensor([1]), batch.point_sample[at:]]),
    )
    out = enc(added)
    torch.testing.assert_close(out[[0, 2]], base[[0, 2]])
    assert not torch.allclose(out[1], base[1])  # its own features do matter (far beyond any pooled maximum)
    keep = torch.ones(batch.points.shape[0], dtype=torch.bool)
    keep[at - 1] = False  # drop sample 1's last point
    removed = enc(with_points(batch, batch.points[keep], batch.point_sample[keep]))
    torch.testing.assert_close(removed[[0, 2]], base[[0, 2]])


def test_missing_observations_and_empty_samples_run() -> None:
    torch.manual_seed(0)
    enc = USTEncoder()
    batch = make_batch([1, 0, 7, 2], seed=7)  # a lone target point, a sample with no points at all
    out = enc(batch)
    assert out.shape == (4, 128) and torch.isfinite(out).all()
    torch.testing.assert_close(naive_twin(enc).eval()(batch), enc.eval()(batch), rtol=1e-5, atol=1e-5)


def test_batch_size_one_in_eval() -> None:
    enc = USTEncoder()
    enc(make_batch([10, 10]))
    enc.eval()
    out = enc(make_batch([4], seed=8))
    assert out.shape == (1, 128) and torch.isfinite(out).all()


@pytest.mark.parametrize("cfg", CONFIGS[:3], ids=["paper", "embedding", "target_branch"])
def test_gradients_reach_every_layer(cfg: dict) -> None:
    torch.manual_seed(0)
    enc = USTEncoder(**cfg)
    out = enc(make_batch([9, 14, 6, 20], seed=9))
    (out * torch.randn_like(out)).sum().backward()
    for name, p in enc.named_parameters():
        assert p.grad is not None, name
        assert torch.isfinite(p.grad).all() and p.grad.abs().sum() > 0, name


def test_feature_flags_select_inputs() -> None:
    assert parse_features("v, xy") == ("xy", "v")
    with pytest.raises(ValueError, match="valid"):
        parse_features("xy,speed")
    with pytest.raises(ValueError, match="xy"):
        parse_features("t,v")
    for groups in ("xy", "xy,t", "xy,t,v", "xy,t,v,type", "xy,t,v,type,id"):
        assert USTEncoder(features=groups).in_dim == sum(FEATURE_GROUPS[g] for g in groups.split(","))
    torch.manual_seed(0)
    enc = USTEncoder(features="xy,t").eval()
    batch = make_batch([5, 7], seed=10)
    other = batch.points.clone()
    other[:, [F_VX, F_VY, F_TYPE, F_IS_TARGET, F_HAS_VEL]] = torch.tensor([9.0, -9.0, 4.0, 1.0, 0.0])
    torch.testing.assert_close(enc(batch), enc(with_points(batch, other, batch.point_sample)))
    feats = USTEncoder(features="xy,id", id_weight=4.0).point_features(batch.points)
    torch.testing.assert_close(feats[:, 2], 4.0 * batch.points[:, F_IS_TARGET])
    one_hot = USTEncoder(features="xy,type").point_features(batch.points)[:, 2:]
    assert torch.equal(one_hot.argmax(1), batch.points[:, F_TYPE].long()) and torch.all(one_hot.sum(1) == 1)


def test_bad_input_is_rejected() -> None:
    enc = USTEncoder()
    batch = make_batch([3, 4])
    with pytest.raises(ValueError, match="sorted"):
        enc(with_points(batch, batch.points, batch.point_sample.flip(0)))
    with pytest.raises(ValueError, match=r"\[P, 8\]"):
        enc(with_points(batch, batch.points[:, :5], batch.point_sample))
    with pytest.raises(ValueError, match="refine_input"):
        USTEncoder(refine_input="context")


def _real_batch(train_dir: Path, n: int) -> Batch:
    path = sorted(train_dir.glob("*.txt"))[0]
    s = window_recording(read_train_file(path)[0], APOLLOSCAPE, WindowParams())
    counts = np.concatenate(s.num_points)[:n]
    pts = np.concatenate(s.points)[: counts.sum()]
    return Batch(
        points=torch.from_numpy(pts),
        point_sample=torch.repeat_interleave(torch.arange(n), torch.from_numpy(counts.astype(np.int64))),
        hist=torch.from_numpy(np.concatenate(s.hist)[:n]),
        hist_mask=torch.from_numpy(np.concatenate(s.hist_mask)[:n]),
        fut=torch.from_numpy(np.concatenate(s.fut)[:n]),
        fut_mask=torch.from_numpy(np.concatenate(s.fut_mask)[:n]),
        agent_type=torch.from_numpy(np.concatenate(s.agent_type)[:n].astype(np.int64)),
        sample_id=torch.arange(n),
        origin=torch.zeros(n, 2, dtype=torch.float64),
        heading=torch.zeros(n),
    )


def test_packed_matches_naive_on_real_apolloscape(apollo_train: Path) -> None:
    batch = _real_batch(apollo_train, 64)
    assert batch.points.shape[0] > 64 * 10  # real scenes: tens of points per sample
    torch.manual_seed(0)
    fast = USTEncoder()
    slow = naive_twin(fast)
    torch.testing.assert_close(fast(batch), slow(batch), rtol=1e-4, atol=1e-4)
    fast.eval(), slow.eval()
    torch.testing.assert_close(fast(batch), slow(batch), rtol=1e-4, atol=1e-4)


def test_context_dropout_only_in_training() -> None:
    torch.manual_seed(0)
    enc = USTEncoder(context_dropout=0.5)
    twin = copy.deepcopy(enc)
    twin.dropout.p = 0.0
    batch = make_batch([6, 9, 4], seed=11)
    out, ref = enc(batch), twin(batch)
    kept = out != 0
    torch.testing.assert_close(out[kept], 2.0 * ref[kept])  # inverted dropout: survivors scaled by 1 / (1 - p)
    assert (~kept & (ref != 0)).any()
    enc.eval(), twin.eval()
    torch.testing.assert_close(enc(batch), twin(batch))


def test_the_context_gate_starts_as_the_target_branch_alone_and_learns() -> None:
    """A gated encoder's scene context is 0 at initialisation, so its output does not depend on the neighbours;
    the gate gets a gradient, and once it moves the neighbours count. An ungated encoder has no gate parameter."""
    torch.manual_seed(0)
    enc = USTEncoder(target_branch=True, context_gate=True)
    batch = make_batch([6, 9, 4], seed=3)
    own = batch.points[:, F_IS_TARGET] > 0.5  # [P]
    alone = with_points(batch, batch.points[own], batch.point_sample[own])
    enc.eval()
    torch.testing.assert_close(enc(batch), enc(alone))  # the neighbours are gated out
    enc.train()
    enc(batch).sum().backward()
    assert enc.gate is not None and enc.gate.grad is not None and float(enc.gate.grad.abs()) > 0
    with torch.no_grad():
        enc.gate.fill_(0.5)
    enc.eval()
    assert not torch.allclose(enc(batch), enc(alone))
    assert "gate" not in dict(USTEncoder(target_branch=True).named_parameters())
    with pytest.raises(ValueError, match="needs target_branch"):
        USTEncoder(context_gate=True)


def test_inference_fast_paths_are_bit_identical() -> None:
    """The batch-1 cuts are exact rewrites: one sample's segment max is a plain max, the eval BatchNorm is the very
    kernel call of ``BatchNorm1d.forward``, and the ONNX export's ``scatter_max`` is the same max."""
    g = torch.Generator().manual_seed(3)
    x = torch.randn(16, 40, generator=g)  # [D, P]
    one = torch.zeros(40, dtype=torch.long)
    reduce_one = torch.segment_reduce(x, "max", lengths=torch.tensor([[40]] * 16), axis=1, unsafe=True)  # [D, 1]
    assert torch.equal(segment_max(x, segment_lengths(one, 1)), reduce_one)
    counts = torch.tensor([5, 0, 20, 15])
    sample = torch.repeat_interleave(torch.arange(4), counts)
    assert torch.equal(scatter_max(x, sample, 4), segment_max(x, segment_lengths(sample, 4)))
    mlp = PointMLP(16, 8, 2)
    with torch.no_grad():
        mlp(torch.randn(16, 50, generator=g) * 2 + 1)  # training-mode pass: non-trivial running statistics
    mlp.eval()
    ref = x
    for lin, bn in zip(mlp.linears, mlp.norms, strict=True):  # the modules called as they are
        ref = torch.relu(bn((lin.weight @ ref).unsqueeze(0))).squeeze(0)
    assert torch.equal(mlp(x), ref)


@pytest.mark.parametrize("counts", [[5, 7, 20, 15], [5, 0, 20, 0], [0, 3, 1, 0]])
def test_segment_max_kernel_equals_torch_segment_reduce_with_its_gradient(counts: list[int]) -> None:
    """The training pool (numpy's ``maximum.reduceat`` forward, torch's ``segment_reduce`` backward) gives the
    values and gradients of ``torch.segment_reduce`` bit for bit, empty samples and tied maxima included."""
    g = torch.Generator().manual_seed(5)
    lengths = torch.tensor(counts)
    p = int(lengths.sum())
    x = torch.randn(6, p, generator=g).relu()  # [D, P] post-ReLU: many tied zeros
    x[:3, :2] = 10.0  # channels 0-2: a tied positive maximum of the sample that holds points 0 and 1
    grad = torch.randn(6, 4, generator=g)  # [D, B]
    a = x.clone().requires_grad_()
    out = segment_max(a, lengths)
    out.backward(grad)
    b = x.clone().requires_grad_()
    ref = torch.segment_reduce(b, "max", lengths=lengths.expand(6, -1), axis=1, unsafe=True).masked_fill(
        lengths == 0, 0
    )
    ref.backward(grad)
    assert torch.equal(out, ref)
    assert torch.equal(a.grad, b.grad)
    if (lengths > 0).all():  # (with empty samples torch's own backward splits ties unevenly; equal above anyway)
        half = grad[:3, 0] / 2  # [3] each of the two tied points gets half the gradient
        assert torch.equal(a.grad[:3, 0], half) and torch.equal(a.grad[:3, 1], half)
