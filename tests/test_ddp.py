"""Two-process DDP on CPU (gloo): training runs, and validation metrics are exact (issue 3, "Scale beyond one machine").

torchmetrics sum states are all-reduced in ``compute``; the evaluation sampler
(:class:`~ust_bench.data.dataset.ContiguousShardSampler`) gives each rank a disjoint contiguous block, so no sample
is counted twice. torch's ``DistributedSampler`` would pad the last rank with a repeated sample whenever the split
size is odd; the validation split used here is odd, and a control below shows that one repeated sample would
change WSADE, so equality with the single-process value really checks the sharding.

``ddp_spawn`` is used (not ``ddp``, which re-launches ``sys.argv``, i.e. pytest itself, in each worker).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import lightning as L
import pytest
import torch
from torch.utils.data import DataLoader, DistributedSampler

from ust_bench.bench import runner
from ust_bench.config import TrainConfig
from ust_bench.data.datamodule import PointSetDataModule
from ust_bench.data.dataset import ContiguousShardSampler, identity_collate
from ust_bench.datasets import DATASETS
from ust_bench.datasets.apolloscape.synthetic import write_apolloscape
from ust_bench.models.forecaster import Forecaster

WORLD = 2
SMALL: dict[str, Any] = {"width": 32, "hidden": 32}


def datamodule(raw: Path, cache: Path) -> PointSetDataModule:
    dm = PointSetDataModule(DATASETS["apolloscape"], raw=raw, cache_root=cache, batch_size=64)
    dm.prepare_data()
    dm.setup()
    return dm


def validate(checkpoint: Path, raw: Path, cache: Path, devices: int) -> dict[str, float]:
    """``trainer.validate`` of a checkpoint on ``devices`` CPU processes; the logged ``val/*`` values."""
    trainer = L.Trainer(
        accelerator="cpu",
        devices=devices,
        strategy="ddp_spawn" if devices > 1 else "auto",
        use_distributed_sampler=False,  # as runner.train: the datamodule shards evaluation itself
        logger=False,
        enable_progress_bar=False,
        enable_model_summary=False,
    )
    (out,) = trainer.validate(Forecaster.load_from_checkpoint(checkpoint), datamodule=datamodule(raw, cache))
    return {k: float(v) for k, v in out.items()}


@pytest.mark.parametrize("n", [0, 1, 2, 5, 299])
@pytest.mark.parametrize("world", [1, 2, 3, 4])
def test_contiguous_shards_cover_every_sample_once(n: int, world: int) -> None:
    shards = [list(ContiguousShardSampler(n, world, r)) for r in range(world)]
    assert [i for s in shards for i in s] == list(range(n))
    assert max(map(len, shards)) - min(map(len, shards)) <= 1
    assert [len(ContiguousShardSampler(n, world, r)) for r in range(world)] == list(map(len, shards))


@pytest.fixture(scope="module")
def ddp_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[runner.TrainResult, Path, Path]:
    """A few DDP training steps through the same entry point as ``ust-bench train --devices 2``."""
    root = tmp_path_factory.mktemp("ddp")
    raw, cache = root / "raw", root / "cache"
    write_apolloscape(raw, n_files=5, frames_per_file=40, seed=0)
    result = runner.train(
        datamodule(raw, cache),
        root / "run",
        TrainConfig(
            dataset="apolloscape", epochs=1, devices=str(WORLD), strategy="ddp_spawn", limit_train_batches=2, **SMALL
        ),
        progress=False,
    )
    return result, raw, cache


def test_ddp_training_and_synced_validation_equal_single_process(
    ddp_run: tuple[runner.TrainResult, Path, Path],
) -> None:
    result, raw, cache = ddp_run
    dm = datamodule(raw, cache)
    n_val = len(dm.dataset("val"))
    assert n_val % WORLD == 1, "an odd split, so that a padding sampler would repeat a sample"
    ckpt = torch.load(result.last, map_location="cpu", weights_only=False)
    assert ckpt["global_step"] == 2 and result.best.is_file()

    multi = validate(result.best, raw, cache, devices=WORLD)
    single = validate(result.best, raw, cache, devices=1)
    metrics = [k for k in single if k != "val/loss"]  # the loss is a Lightning mean of batch means, not a metric
    assert "val/wsade" in metrics and set(multi) == set(single)
    for k in metrics:
        assert math.isfinite(single[k])
        assert multi[k] == pytest.approx(single[k], abs=1e-6), k

    # The same number as a plain loop over the whole split (no Lightning).
    net, _, _ = runner.load_predictor(result.best, None, dm.spec.hist_steps, dm.spec.fut_steps)
    values, count = runner.evaluate(net, dm.loader("val"), ["wsade"])
    assert count == n_val
    assert single["val/wsade"] == pytest.approx(values["wsade"], abs=1e-6)

    # Control: DistributedSampler's padding (one repeated sample for an odd split) would change the value.
    ds = dm.dataset("val")
    padded = [i for r in range(WORLD) for i in DistributedSampler(ds, num_replicas=WORLD, rank=r, shuffle=False)]
    assert len(padded) == n_val + 1
    loader = DataLoader(ds, batch_size=64, sampler=padded, collate_fn=identity_collate)
    repeated, _ = runner.evaluate(net, loader, ["wsade"])
    assert abs(repeated["wsade"] - values["wsade"]) > 1e-5


def test_ddp_train_reports_the_best_score(ddp_run: tuple[runner.TrainResult, Path, Path]) -> None:
    """The best checkpoint's score survives the spawn: ``TrainResult``, ``run.json`` and the CLI summary use it."""
    import json

    result, _, _ = ddp_run
    state = torch.load(result.best, map_location="cpu", weights_only=False)["callbacks"]
    monitored = [v for k, v in state.items() if k.startswith("ModelCheckpoint") and v["monitor"] is not None]
    (saved,) = [v["best_model_score"] for v in monitored]  # the other one writes last.ckpt, monitoring nothing
    assert result.best_score is not None, "runner.train lost ModelCheckpoint.best_model_score under ddp_spawn"
    assert result.best_score == pytest.approx(float(saved))
    assert json.loads((result.run_dir / "run.json").read_text())["best_score"] == pytest.approx(float(saved))
