"""The learned partition (issue 12; paper section III-B, Fig. 2): pool winners, ``explain`` and its figures.

The winners are checked against per-point features recomputed by hand from the encoder's layers (plain
``nn.Linear`` / ``nn.BatchNorm1d`` calls on ``[P, F]`` rows, explicit concatenation, a Python loop for the max),
so neither the packed nor the padded path of the encoder is its own reference.
"""

from __future__ import annotations

import copy
import json
import struct
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
import torch

from conftest import random_batch
from ust_bench.bench import runner
from ust_bench.bench.explain import (
    SCENES_FILE,
    SUMMARY_FILE,
    WINNER_COLUMNS,
    WINNERS_FILE,
    explain,
    parse_dims,
    ust_of,
)
from ust_bench.bench.partition import plot_partition, plot_partition_summary, write_partition_figures
from ust_bench.config import TrainConfig
from ust_bench.data.batch import Batch
from ust_bench.data.datamodule import PointSetDataModule
from ust_bench.data.schema import F_IS_TARGET, F_T, F_X, F_Y, NUM_POINT_FIELDS
from ust_bench.datasets import DATASETS
from ust_bench.datasets.apolloscape.synthetic import write_apolloscape
from ust_bench.models.baselines import build_baseline
from ust_bench.models.encoder import USTEncoder
from ust_bench.models.layers import PointMLP

COUNTS = [5, 17, 1, 40, 9, 2]
CONFIGS = [
    {},
    {"refine_input": "embedding"},
    {"target_branch": True, "target_width": 8},
    {"iterations": 1},
    {"iterations": 3, "n_layers": 3},
]


def _ids(cfg: dict) -> str:
    return ",".join(f"{k}={v}" for k, v in cfg.items()) or "paper"


def trained_encoder(cfg: dict, naive: bool = False, seed: int = 0) -> USTEncoder:
    """An encoder whose BatchNorm running statistics and affine parameters are not the identity, in eval mode."""
    torch.manual_seed(seed)
    enc = USTEncoder(width=16, naive=naive, **cfg)
    for m in enc.modules():
        if isinstance(m, torch.nn.BatchNorm1d):
            m.weight.data.uniform_(0.5, 1.5)
            m.bias.data.uniform_(-0.5, 0.5)
    enc.train()
    for s in range(3):
        enc(random_batch([30, 12, 50], seed=10 + s))  # updates the running statistics
    return enc.eval()


def _mlp_by_hand(mlp: PointMLP, z: torch.Tensor) -> torch.Tensor:
    """[P, in] -> [P, D]: Linear -> BatchNorm1d (eval) -> ReLU, row by row as the paper writes it."""
    for lin, bn in zip(mlp.linears, mlp.norms, strict=True):
        z = torch.relu(bn(lin(z)))
    return z


def _max_by_hand(h: torch.Tensor, sample: torch.Tensor, b: int) -> torch.Tensor:
    """[P, D] -> [B, D] per-sample max by a Python loop (0 for an empty sample)."""
    return torch.stack([h[sample == i].amax(0) if (sample == i).any() else h.new_zeros(h.shape[1]) for i in range(b)])


def features_by_hand(enc: USTEncoder, batch: Batch) -> torch.Tensor:
    """[P, out_dim] per-point features of the final pool (scene stage, then target branch); -inf where a point
    does not take part in a pool (non-target points in the target branch)."""
    x = enc.point_features(batch.points)  # [P, F]
    s, b = batch.point_sample, batch.batch_size
    h = _mlp_by_hand(enc.stem, x)  # [P, D]
    for mlp in enc.refine:
        ctx = _max_by_hand(h, s, b)  # [B, D]
        per_point = x if enc.refine_input == "points" else h
        h = _mlp_by_hand(mlp, torch.cat([ctx[s], per_point], dim=1))  # [P, D]
    if enc.target_mlp is None:
        return h
    own = batch.points[:, F_IS_TARGET] > 0.5  # [P]
    ht = torch.full((len(x), enc.out_dim - enc.width), float("-inf"))  # [P, Dt]
    ht[own] = _mlp_by_hand(enc.target_mlp, x[own])
    return torch.cat([h, ht], dim=1)  # [P, out_dim]


# ---------------------------------------------------------------------------------------------------------------
# USTEncoder.pool_winners
# ---------------------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("naive", [False, True], ids=["packed", "naive"])
@pytest.mark.parametrize("cfg", CONFIGS, ids=_ids)
@torch.no_grad()
def test_context_equals_encode_exactly(cfg: dict, naive: bool) -> None:
    enc = trained_encoder(cfg, naive)
    batch = random_batch(COUNTS, seed=1)
    ctx, win = enc.pool_winners(batch.points, batch.point_sample, batch.batch_size)
    assert torch.equal(ctx, enc.encode(batch.points, batch.point_sample, batch.batch_size))
    assert win.shape == ctx.shape == (len(COUNTS), enc.out_dim) and win.dtype == torch.int64


@pytest.mark.parametrize("cfg", CONFIGS, ids=_ids)
def test_training_mode_matches_encode_and_its_batch_norm_updates(cfg: dict) -> None:
    a = trained_encoder(cfg).train()
    b = copy.deepcopy(a)
    batch = random_batch(COUNTS, seed=2)
    with torch.no_grad():
        want = a.encode(batch.points, batch.point_sample, batch.batch_size)
        got, _ = b.pool_winners(batch.points, batch.point_sample, batch.batch_size)
    assert torch.equal(got, want)
    for (name, x), (_, y) in zip(a.state_dict().items(), b.state_dict().items(), strict=True):
        assert torch.equal(x, y), name  # running means, variances and counts updated identically


@pytest.mark.parametrize("naive", [False, True], ids=["packed", "naive"])
@pytest.mark.parametrize("cfg", CONFIGS, ids=_ids)
@torch.no_grad()
def test_winner_is_the_argmax_of_the_final_features(cfg: dict, naive: bool) -> None:
    enc = trained_encoder(cfg, naive)
    batch = random_batch(COUNTS, seed=3)
    ctx, win = enc.pool_winners(batch.points, batch.point_sample, batch.batch_size)
    feats = features_by_hand(enc, batch)  # [P, out_dim]
    cols = torch.arange(enc.out_dim)
    for i in range(batch.batch_size):
        assert bool((batch.point_sample[win[i]] == i).all()), "a winner outside its sample"
        value = feats[win[i], cols]  # [out_dim] the winner's own feature
        torch.testing.assert_close(value, ctx[i], rtol=1e-5, atol=1e-5)
        others = feats[batch.point_sample == i]  # [n_i, out_dim]
        assert bool((others <= ctx[i] + 1e-5).all()), "another point of the sample exceeds the pooled value"
        torch.testing.assert_close(others.amax(0), ctx[i], rtol=1e-5, atol=1e-5)


@torch.no_grad()
def test_ties_go_to_the_first_point() -> None:
    """A dimension whose last BatchNorm maps every point below 0 is 0 after the ReLU at all of them: the sample's
    first point must win it (its first target point in the target branch)."""
    enc = trained_encoder({"target_branch": True, "target_width": 8})
    for mlp, dim in ((enc.refine[-1], 3), (enc.target_mlp, 5)):
        mlp.norms[-1].weight.data[dim] = 0.0
        mlp.norms[-1].bias.data[dim] = -1.0
    batch = random_batch(COUNTS, seed=4)
    ctx, win = enc.pool_winners(batch.points, batch.point_sample, batch.batch_size)
    first = torch.cumsum(torch.tensor(COUNTS), 0) - torch.tensor(COUNTS)  # [B]; random_batch: first 3 are targets
    assert bool((ctx[:, 3] == 0).all()) and bool((ctx[:, enc.width + 5] == 0).all())
    assert torch.equal(win[:, 3], first)
    assert torch.equal(win[:, enc.width + 5], first)


@pytest.mark.parametrize("naive", [False, True], ids=["packed", "naive"])
@torch.no_grad()
def test_target_branch_winners_are_target_points(naive: bool) -> None:
    enc = trained_encoder({"target_branch": True, "target_width": 8}, naive)
    batch = random_batch([6, 0, 9, 4], seed=5)
    pts = batch.points.clone()
    pts[batch.point_sample == 3, F_IS_TARGET] = 0.0  # sample 3 has points but no target point
    ctx, win = enc.pool_winners(pts, batch.point_sample, batch.batch_size)
    target = win[:, enc.width :]  # [B, Dt]
    for i in (0, 2):
        assert bool((pts[target[i], F_IS_TARGET] == 1).all())
    assert bool((pts[win[0, : enc.width], F_IS_TARGET] == 0).any()), "scene dims may name any point"
    for i in (1, 3):  # no target point (sample 1: no point at all): -1 and a zero context
        assert bool((target[i] == -1).all()) and bool((ctx[i, enc.width :] == 0).all())
    assert bool((win[1, : enc.width] == -1).all()) and bool((ctx[1] == 0).all())
    assert bool((win[3, : enc.width] >= 0).all())


def test_pool_winners_rejects_unsorted_points() -> None:
    enc = trained_encoder({})
    batch = random_batch([3, 3], seed=6)
    with pytest.raises(ValueError, match="sorted"):
        enc.pool_winners(batch.points, batch.point_sample.flip(0), 2)


# ---------------------------------------------------------------------------------------------------------------
# explain() and the figures, end to end on a tiny prepared synthetic split
# ---------------------------------------------------------------------------------------------------------------
WIDTH = 16


@pytest.fixture(scope="module")
def prepared(tmp_path_factory: pytest.TempPathFactory) -> tuple[PointSetDataModule, Path]:
    """Synthetic ApolloScape (3 files of 30 frames), prepared, and a UST with a target branch trained 2 steps."""
    root = tmp_path_factory.mktemp("explain")
    write_apolloscape(root / "raw", n_files=3, frames_per_file=30, seed=0)
    dm = PointSetDataModule(DATASETS["apolloscape"], raw=root / "raw", cache_root=root / "cache")
    dm.prepare_data()
    dm.setup()
    result = runner.train(
        dm,
        root / "run",
        TrainConfig(dataset=dm.spec.name, epochs=1, limit_train_batches=2, width=WIDTH, hidden=16),
        progress=False,
    )
    return dm, result.best


@pytest.fixture(scope="module")
def explained(prepared: tuple[PointSetDataModule, Path], tmp_path_factory: pytest.TempPathFactory) -> dict:
    dm, ckpt = prepared
    calls: list[tuple[str, int, int]] = []
    out = tmp_path_factory.mktemp("out")
    result = explain(ckpt, dm, "val", out, num_dims=3, top=2, batch_size=50, progress=lambda *a: calls.append(a))
    return {"result": result, "calls": calls, "out": out}


def _encode_split(dm: PointSetDataModule, ckpt: Path) -> tuple[Batch, torch.Tensor]:
    """The whole val split as one batch and its contexts by ``encode`` (the model's own path)."""
    ds = dm.dataset("val")
    batch = ds.__getitems__(list(range(len(ds))))
    with torch.no_grad():
        ctx = ust_of(ckpt).encoder.encode(batch.points, batch.point_sample, batch.batch_size)  # [N, out_dim]
    return batch, ctx


def test_explain_picks_the_most_varying_dims_and_records_every_sample(
    prepared: tuple[PointSetDataModule, Path], explained: dict
) -> None:
    dm, ckpt = prepared
    result, out = explained["result"], explained["out"]
    n = len(dm.dataset("val"))
    batch, ctx = _encode_split(dm, ckpt)
    variance = ctx.double().var(dim=0, unbiased=False)  # [out_dim]
    assert result.dims == torch.argsort(variance, descending=True, stable=True)[:3].tolist()
    assert result.samples == n

    table = pq.read_table(out / WINNERS_FILE)
    assert table.num_rows == 3 * n and table.column_names == list(WINNER_COLUMNS)
    cols = {k: table.column(k).to_numpy(zero_copy_only=False) for k in table.column_names}
    assert cols["dim"].tolist() == [d for d in result.dims for _ in range(n)]  # dimension-major
    assert cols["row"].tolist() == list(range(n)) * 3
    np.testing.assert_allclose(cols["activation"], ctx.numpy()[cols["row"], cols["dim"]], rtol=1e-5, atol=1e-6)
    np.testing.assert_array_equal(cols["active"], cols["activation"] > 0)
    first = (torch.cumsum(torch.bincount(batch.point_sample), 0) - torch.bincount(batch.point_sample)).numpy()
    rows = first[cols["row"]] + cols["point"]  # packed rows of the winners in the whole-split batch
    pts = batch.points.numpy()
    assert (cols["point"] >= 0).all() and (batch.point_sample.numpy()[rows] == cols["row"]).all()
    for name, field in (("x", F_X), ("y", F_Y), ("t", F_T)):
        np.testing.assert_array_equal(cols[name], pts[rows, field])
    np.testing.assert_array_equal(cols["is_target"], pts[rows, F_IS_TARGET] == 1)
    np.testing.assert_array_equal(cols["part"] == "target", cols["dim"] >= WIDTH)
    meta = dm.dataset("val").meta
    assert cols["recording"].tolist() == meta.column("recording").to_pylist() * 3
    assert cols["frame"].tolist() == meta.column("frame").to_pylist() * 3

    phases = [c[0] for c in explained["calls"]]
    assert phases[0] == "rank" and phases[-1] == "winners"
    assert explained["calls"][-1] == ("winners", n, n)
    assert [c[1] for c in explained["calls"] if c[0] == "winners"] == sorted({*range(50, n, 50), n})

    summary = json.loads((out / SUMMARY_FILE).read_text())
    assert summary["samples"] == n and summary["dims"] == result.dims and summary["dims_from"] == "variance"
    assert summary["dataset"] == "apolloscape" and summary["split"] == "val"
    for entry, d in zip(summary["per_dim"], result.dims, strict=True):
        assert entry["dim"] == d
        assert entry["variance"] == pytest.approx(float(variance[d]), rel=1e-4)


def _columns(path: Path) -> dict[str, np.ndarray]:
    table = pq.read_table(path)
    return {k: table.column(k).to_numpy(zero_copy_only=False) for k in table.column_names}


def test_scenes_are_the_top_activating_samples(explained: dict) -> None:
    out = explained["out"]
    winners = _columns(out / WINNERS_FILE)
    scenes = pq.read_table(out / SCENES_FILE).to_pylist()
    assert len(scenes) == 2 * len(explained["result"].dims)
    for d in explained["result"].dims:
        rows = [s for s in scenes if s["dim"] == d]
        idx = np.flatnonzero(winners["dim"] == d)
        ranked = idx[np.argsort(-winners["activation"][idx], kind="stable")]  # ties: the earlier sample
        keys = [(winners["recording"][r], winners["track_id"][r]) for r in ranked]
        best = [r for i, r in enumerate(ranked) if keys[i] not in keys[:i]][:2]  # one scene per target
        assert best[0] == ranked[0]  # the most activating sample always leads
        assert [s["rank"] for s in rows] == [0, 1]
        assert [s["row"] for s in rows] == winners["row"][best].tolist()
        for s, w in zip(rows, best, strict=True):
            pts = np.asarray(s["points"]).reshape(-1, NUM_POINT_FIELDS)
            assert pts[s["point"], F_X] == winners["x"][w] and pts[s["point"], F_Y] == winners["y"][w]
            assert s["activation"] == winners["activation"][w]
            assert len(s["hist_mask"]) * 2 == len(s["hist"]) and len(s["fut_mask"]) * 2 == len(s["fut"])


def test_given_dims_include_the_target_branch(prepared: tuple[PointSetDataModule, Path], tmp_path: Path) -> None:
    dm, ckpt = prepared
    calls: list[tuple[str, int, int]] = []
    result = explain(ckpt, dm, "val", tmp_path, dims=[WIDTH + 1, 0], limit=40, progress=lambda *a: calls.append(a))
    assert result.dims == [WIDTH + 1, 0] and result.samples == 40
    assert {c[0] for c in calls} == {"winners"}  # no variance pass
    table = _columns(tmp_path / WINNERS_FILE)
    assert len(table["dim"]) == 80
    target = table["dim"] == WIDTH + 1
    assert target.sum() == 40 and table["is_target"][target].all() and (table["part"][target] == "target").all()
    assert (table["part"][~target] == "scene").all()
    assert json.loads((tmp_path / SUMMARY_FILE).read_text())["dims_from"] == "given"


def test_explain_rejects_bad_input(prepared: tuple[PointSetDataModule, Path], tmp_path: Path) -> None:
    dm, ckpt = prepared
    out_dim = ust_of(ckpt).encoder.out_dim
    for dims in ([out_dim], [-1], [2, 2]):
        with pytest.raises(ValueError, match="dims must be distinct"):
            explain(ckpt, dm, "val", tmp_path, dims=dims)
    with pytest.raises(KeyError, match="nope"):
        explain(ckpt, dm, "nope", tmp_path)
    with pytest.raises(ValueError, match="UST checkpoint"):
        ust_of(build_baseline("cv", 6, 6))
    assert not (tmp_path / WINNERS_FILE).exists()


def _png_size(path: Path) -> tuple[int, int]:
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n", f"{path} is not a PNG"
    return struct.unpack(">II", data[16:24])  # the IHDR chunk's width and height


def test_figures_are_written_as_small_pngs(explained: dict, tmp_path: Path) -> None:
    out, dims = explained["out"], explained["result"].dims
    written = write_partition_figures(out, tmp_path / "figs")
    assert [p.name for p in written] == ["summary.png"] + [f"dim_{d:03d}.png" for d in dims]
    for p in written:
        w, h = _png_size(p)
        assert 100 < w < 1600 and 100 < h < 1200, (p.name, w, h)
    assert not list((tmp_path / "figs").glob(".*.tmp"))  # atomic writes leave no temporary file
    one = plot_partition(out, dims[0], tmp_path / "one.png")
    assert _png_size(one)[0] > _png_size(plot_partition_summary(out, tmp_path / "s.png", dims=[dims[0]]))[0]
    with pytest.raises(ValueError, match="not explained"):
        plot_partition(out, 10_000, tmp_path / "x.png")
    with pytest.raises(FileNotFoundError, match="not an explanation"):
        write_partition_figures(tmp_path / "empty")
    some = write_partition_figures(out, tmp_path / "some", dims=[dims[-1]])
    assert [p.name for p in some] == ["summary.png", f"dim_{dims[-1]:03d}.png"]
    with pytest.raises(ValueError, match="not explained"):
        write_partition_figures(out, tmp_path / "bad", dims=[10_000])


def test_parse_dims() -> None:
    assert parse_dims("3, 17,40") == [3, 17, 40]
    assert parse_dims("") is None and parse_dims(" , ") is None
    with pytest.raises(ValueError, match="comma-separated integers"):
        parse_dims("3,x")
