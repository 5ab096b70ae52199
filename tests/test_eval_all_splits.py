"""``eval --split all`` scores every window of the data: for every decoder it equals the sample-weighted union of
the per-split results (the centerline decoder lost its lane table when the splits were concatenated)."""

from __future__ import annotations

from pathlib import Path

import pytest

from ust_bench.bench import runner
from ust_bench.config import TrainConfig
from ust_bench.datasets.argoverse.synthetic import write_argoverse
from ust_bench.models.decoders import DECODERS

METRICS = ["min_ade", "min_fde", "miss_rate", "ade", "fde"]


@pytest.fixture(scope="module")
def av(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path, Path]:
    root = tmp_path_factory.mktemp("av_all")
    csv_dir, map_dir = write_argoverse(root / "raw", n_sequences=40, seed=5)
    return csv_dir, map_dir, root


@pytest.mark.parametrize("decoder", sorted(DECODERS))
def test_split_all_is_the_weighted_union_of_the_splits(av: tuple[Path, Path, Path], decoder: str) -> None:
    csv_dir, map_dir, root = av
    cfg = TrainConfig(dataset="argoverse", decoder=decoder, epochs=1, limit_train_batches=1, width=16, hidden=16)
    dm = runner.datamodule_for(cfg, [csv_dir], None, map_dir=map_dir, cache=root / "cache")
    dm.prepare_data()
    dm.setup()
    assert dm.has_lanes()
    ckpt = runner.train(dm, root / f"run-{decoder}", cfg, progress=False).best
    model, _, _, edm = runner.predictor_with_data("argoverse", ckpt, None, [csv_dir], None, map_dir)
    edm.prepare_data()
    edm.setup()
    parts = {s: runner.evaluate(model, edm.loader(s, batch_size=8), METRICS) for s in edm.available_splits()}
    whole, count = runner.evaluate(model, edm.loader("all", batch_size=8), METRICS)
    assert count == sum(n for _, n in parts.values()) and len(parts) >= 2
    for m in METRICS:
        union = sum(v[m] * n for v, n in parts.values()) / count
        assert whole[m] == pytest.approx(union, rel=1e-5, abs=1e-6), (decoder, m, whole[m], union)
