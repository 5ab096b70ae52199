"""The Forecaster LightningModule and ``runner.train`` end to end (issue 3, "Training"; paper section IV-B).

- one ``Trainer(fast_dev_run=True, accelerator="cpu")`` fit per dataset x decoder pair, parametrised over the
  ``DATASETS`` and ``DECODERS`` registries (a new entry is covered with no new test code, and a dataset with no
  fixture data here fails loudly);
- ``save_hyperparameters``: ``Forecaster.load_from_checkpoint(path)`` alone rebuilds a model that predicts exactly
  what the trained one does;
- seeded ``runner.train`` runs are bit-reproducible on CPU;
- per-type loss weights scale each sample's loss by its type's weight (``losses`` module convention:
  ``sum_b w_b l_b / #valid``);
- checkpoints hold the best and the last epoch, and ``resume`` continues the epoch counter and the logs.

Data: the synthetic ApolloScape, NGSIM and ETH/UCY generators, a few real Argoverse 1 CSVs (no map), the synthetic
Argoverse 1 sequences with their lane map, and the single real Argoverse 2 scenario (train split only).
Models are narrow (D = 32) so that every fit takes a second or two on a 2-core CPU.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path
from typing import Any

import lightning as L
import numpy as np
import pytest
import torch

from conftest import require_data
from ust_bench.bench import runner
from ust_bench.config import TrainConfig
from ust_bench.data.batch import Batch
from ust_bench.data.datamodule import PointSetDataModule
from ust_bench.data.spec import NUM_AGENT_TYPES, AgentType
from ust_bench.datasets import DATASETS
from ust_bench.datasets.apolloscape.spec import METRIC_CLASSES
from ust_bench.datasets.apolloscape.synthetic import write_apolloscape
from ust_bench.datasets.ethucy.synthetic import write_ethucy
from ust_bench.datasets.ngsim.synthetic import write_ngsim
from ust_bench.losses import masked_l2
from ust_bench.models.decoders import DECODERS
from ust_bench.models.forecaster import Forecaster, parse_type_weights

#: A narrow model: every fit below is one or two seconds on this CPU.
SMALL: dict[str, Any] = {"width": 32, "hidden": 32}
#: Argoverse 1 sample files used (the lowest ids; ``_av_split_files`` puts index 2 of 6 in val).
AV1_FILES = 6

#: Dataset cases: every ``DATASETS`` key, plus Argoverse 1 with a lane map (the map decoders' input).
CASES: list[str] = [*sorted(DATASETS), "argoverse+map"]


@pytest.fixture(scope="module")
def raw_root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Synthetic raw data of every generated case, written once per module."""
    from ust_bench.datasets.argoverse.synthetic import write_argoverse

    root = tmp_path_factory.mktemp("raw")
    write_apolloscape(root / "apolloscape", n_files=5, frames_per_file=40, seed=0)
    write_ngsim(root / "ngsim", n_vehicles=60, duration_s=40, seed=0)
    write_argoverse(root / "argoverse_syn", n_sequences=8, seed=0)
    write_ethucy(root / "ethucy", n_steps=60, n_peds=12, seed=0)
    return root


@pytest.fixture(scope="module")
def cache_root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """One shard cache for the module (prepared once, reused by every test)."""
    return tmp_path_factory.mktemp("cache")


def make_dm(case: str, raw_root: Path, cache_root: Path, **kw: Any) -> PointSetDataModule:
    """A prepared and set-up datamodule of one case (real data comes from ``require_data``)."""
    kw = {"batch_size": 16, "cache_root": cache_root} | kw
    if case == "apolloscape":
        dm = PointSetDataModule(DATASETS[case], raw=raw_root / "apolloscape", **kw)
    elif case == "ngsim":
        dm = PointSetDataModule(DATASETS[case], raw=raw_root / "ngsim", **kw)
    elif case == "argoverse":
        files = sorted(require_data("argoverse1", "forecasting_sample").glob("*.csv"), key=lambda p: int(p.stem))
        dm = PointSetDataModule(DATASETS[case], raw=files[:AV1_FILES], **kw)
    elif case == "argoverse+map":
        base = raw_root / "argoverse_syn"
        dm = PointSetDataModule(DATASETS["argoverse"], raw=base / "data", map_dir=base / "map_files", **kw)
    elif case == "ethucy":  # the eth fold: its test scene held out, the other scenes cut into train and val
        dm = PointSetDataModule(DATASETS[case], raw=raw_root / "ethucy", fold="eth", **kw)
    elif case == "argoverse2":
        dm = PointSetDataModule(DATASETS[case], raw=require_data("argoverse2", "forecasting_scenarios"), **kw)
    else:
        pytest.fail(f"dataset {case!r} is registered in DATASETS but has no test data in {__file__}; add a case")
    dm.prepare_data()
    dm.setup()
    return dm


def forecaster(dm: PointSetDataModule, decoder: str, **kw: Any) -> Forecaster:
    """A narrow Forecaster for the datamodule's spec, logging the spec's metrics."""
    spec = dm.spec
    return Forecaster(
        spec.hist_steps,
        spec.fut_steps,
        decoder=decoder,
        metrics=",".join(spec.metrics),
        primary_metric=spec.primary_metric,
        dataset=spec.name,
        **(SMALL | kw),
    )


def quiet_trainer(**kw: Any) -> L.Trainer:
    """A CPU Trainer without logger, progress bar or model summary."""
    return L.Trainer(accelerator="cpu", logger=False, enable_progress_bar=False, enable_model_summary=False, **kw)


def first_batch(dm: PointSetDataModule, split: str) -> Batch:
    """The first (unshuffled) batch of a split."""
    return next(iter(dm.loader(split)))


@torch.no_grad()
def predict(model: Forecaster, batch: Batch, seed: int = 0) -> tuple[torch.Tensor, torch.Tensor | None]:
    """Eval-mode prediction with the noise of stochastic decoders seeded."""
    model.eval()
    torch.manual_seed(seed)
    pred = model(batch)
    return pred.traj, pred.prob  # [B, K, Tf, 2], [B, K] | None


def test_every_registered_dataset_has_a_case() -> None:
    assert set(DATASETS) <= set(CASES)


# ---------------------------------------------------------------------------------------------------------------
# one fast_dev_run per dataset x decoder, and the save_hyperparameters round trip
# ---------------------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("decoder", sorted(DECODERS))
@pytest.mark.parametrize("case", CASES)
def test_fast_dev_run(case: str, decoder: str, raw_root: Path, cache_root: Path, tmp_path: Path) -> None:
    """One training and one validation step run, update the weights, log finite losses, and the saved checkpoint
    alone rebuilds a model with identical predictions.

    A lane decoder (``needs_lanes``, e.g. ``centerline``) on a dataset without lanes runs in the identity frame, as
    its module docstring specifies ("a sample with no lane is predicted in the Cartesian target frame"): the library
    runs it (the CLI is what falls back to a map-free decoder, see ``test_cli_train_eval``), so it is run here too.
    """
    dm = make_dm(case, raw_root, cache_root)
    if "val" not in dm.available_splits():  # Argoverse 2: one real scenario, the split puts it in train
        dm.val_dataloader = lambda: dm.loader("train")  # type: ignore[method-assign]
    model = forecaster(dm, decoder)
    before = {k: v.clone() for k, v in model.state_dict().items()}
    trainer = quiet_trainer(fast_dev_run=True)
    trainer.fit(model, datamodule=dm)
    assert trainer.state.finished
    logged = trainer.callback_metrics
    for key in ("train/loss_step", "val/loss"):
        assert key in logged and math.isfinite(float(logged[key])), f"{key}: {logged.get(key)}"
    primary = f"val/{dm.spec.primary_metric}"
    assert primary in logged, f"{primary} not logged; logged: {sorted(logged)}"
    changed = [k for k, v in model.state_dict().items() if v.is_floating_point() and not torch.equal(v, before[k])]
    assert changed, "one optimiser step changed no parameter"

    batch = first_batch(dm, dm.available_splits()[0])
    assert dm.has_lanes() == (batch.lanes is not None)
    traj, prob = predict(model, batch)
    k = model.net.num_modes
    assert traj.shape == (batch.batch_size, k, dm.spec.fut_steps, 2)
    assert torch.isfinite(traj).all()
    if prob is not None:
        torch.testing.assert_close(prob.sum(1), torch.ones(batch.batch_size))

    path = tmp_path / "model.ckpt"
    trainer.save_checkpoint(path)
    loaded = Forecaster.load_from_checkpoint(path)  # nothing else: hyper-parameters come from the checkpoint
    assert dict(loaded.hparams) == dict(model.hparams)
    traj2, prob2 = predict(loaded, batch)
    torch.testing.assert_close(traj2, traj, rtol=0, atol=0)
    if prob is not None:
        torch.testing.assert_close(prob2, prob, rtol=0, atol=0)


def test_lane_case_carries_lanes(raw_root: Path, cache_root: Path) -> None:
    """The ``argoverse+map`` case really feeds lanes (so map decoders are exercised on lanes, not the fallback)."""
    dm = make_dm("argoverse+map", raw_root, cache_root)
    batch = first_batch(dm, "train")
    assert dm.has_lanes()
    assert batch.lanes is not None and batch.lane_mask is not None and bool(batch.lane_mask.any())


# ---------------------------------------------------------------------------------------------------------------
# per-type loss weights
# ---------------------------------------------------------------------------------------------------------------
def test_parse_type_weights() -> None:
    assert parse_type_weights("") == [1.0] * NUM_AGENT_TYPES
    assert parse_type_weights("0,1,2,3,4,5") == [0.0, 1.0, 2.0, 3.0, 4.0, 5.0]
    for bad in ("1,2", "1,1,1,1,1,-1", "1,1,1,1,1,nan"):
        with pytest.raises(ValueError, match="type_weights"):
            parse_type_weights(bad)


@pytest.mark.filterwarnings("ignore:You are trying to `self.log\\(\\)`")  # training_step called without a Trainer
def test_type_weights_scale_the_loss(raw_root: Path, cache_root: Path) -> None:
    """``loss = sum_b w[type_b] l_b / #valid`` with ``l_b`` the sample's masked L2, against a numpy reference."""
    dm = make_dm("apolloscape", raw_root, cache_root, batch_size=256)
    batch = first_batch(dm, "train")
    types = batch.agent_type.numpy()  # [B]
    assert {int(AgentType.CAR), int(AgentType.PEDESTRIAN)} <= set(types.tolist())
    torch.manual_seed(0)
    plain = forecaster(dm, "lstm").eval()
    with torch.no_grad():
        traj = plain(batch).traj[:, 0].double().numpy()  # [B, Tf, 2]
    err = np.linalg.norm(traj - batch.fut.double().numpy(), axis=-1)  # [B, Tf]
    mask = batch.fut_mask.numpy()  # [B, Tf]
    n = mask.sum(1)  # [B]
    per_sample = (err * mask).sum(1) / np.maximum(n, 1)  # [B]
    valid = int((n > 0).sum())
    weights = [0.5, 1.0, 2.0, 4.0, 0.25, 0.0]
    for spec in ("", "2,2,2,2,2,2", ",".join(map(str, weights)), "0,0,0,1,0,0"):
        model = forecaster(dm, "lstm", type_weights=spec)
        model.load_state_dict(plain.state_dict())  # the weight buffer is not persistent: same net, new weights
        model.eval()
        with torch.no_grad():
            loss = float(model.training_step(batch, 0))
        w = np.asarray(parse_type_weights(spec))[types]  # [B]
        want = float((w * per_sample).sum() / valid)
        assert loss == pytest.approx(want, rel=1e-5), spec
    base = forecaster(dm, "lstm").eval()
    base.load_state_dict(plain.state_dict())
    with torch.no_grad():
        l1 = float(base.training_step(batch, 0))
        ref = float(masked_l2(plain(batch).traj[:, 0], batch.fut, batch.fut_mask))
    assert l1 == pytest.approx(ref, rel=1e-6)


def test_cli_wsade_type_weights_follow_the_leaderboard_weights(raw_root: Path, cache_root: Path) -> None:
    """``train --type-weights wsade``: the total weight of each metric class is proportional to its leaderboard
    weight (0.20 / 0.58 / 0.22), type OTHER gets 0, and the mean weight over training samples is 1."""
    from ust_bench.bench.runner import class_weights as type_weights_arg

    dm = make_dm("apolloscape", raw_root, cache_root)
    per_type = dm.manifest["splits"]["train"]["per_type"]
    w = parse_type_weights(type_weights_arg("wsade", dm.manifest, classes=dm.spec.metric_classes))
    count = {t: per_type[AgentType(t).name.lower()] for t in range(NUM_AGENT_TYPES)}
    total = sum(count.values())
    assert w[int(AgentType.OTHER)] == 0.0
    assert sum(w[t] * count[t] for t in count) / total == pytest.approx(1.0, rel=1e-3)
    mass = {c: sum(w[int(t)] * count[int(t)] for t in types) for c, (types, _) in METRIC_CLASSES.items()}
    norm = sum(mass.values())
    for c, (_, weight) in METRIC_CLASSES.items():
        assert mass[c] / norm == pytest.approx(weight, rel=1e-3), c
    assert type_weights_arg("none", dm.manifest) == ""


# ---------------------------------------------------------------------------------------------------------------
# runner.train: reproducibility, best/last checkpoints, resume
# ---------------------------------------------------------------------------------------------------------------
def train_small(
    raw_root: Path, cache_root: Path, run_dir: Path, *, seed: int = 0, epochs: int = 1, resume: bool = False
) -> runner.TrainResult:
    """Two training batches of 64 per epoch, with rotation augmentation (so its seeding is tested too)."""
    dm = make_dm("apolloscape", raw_root, cache_root, batch_size=64, augment_rotation=True, seed=seed)
    cfg = TrainConfig(dataset="apolloscape", epochs=epochs, seed=seed, limit_train_batches=2, **SMALL)
    return runner.train(dm, run_dir, cfg, resume=resume, progress=False)


def state_dict(path: Path) -> dict[str, torch.Tensor]:
    """The model weights stored in a Lightning checkpoint."""
    return torch.load(path, map_location="cpu", weights_only=False)["state_dict"]


def test_seeded_runs_are_reproducible(raw_root: Path, cache_root: Path, tmp_path: Path) -> None:
    a = train_small(raw_root, cache_root, tmp_path / "a", seed=7)
    b = train_small(raw_root, cache_root, tmp_path / "b", seed=7)
    c = train_small(raw_root, cache_root, tmp_path / "c", seed=8)
    sa, sb, sc = state_dict(a.last), state_dict(b.last), state_dict(c.last)
    assert sa.keys() == sb.keys()
    assert all(torch.equal(sa[k], sb[k]) for k in sa), "same seed, different weights"
    assert a.best_score is not None and a.best_score == b.best_score
    assert any(not torch.equal(sa[k], sc[k]) for k in sa if sa[k].is_floating_point()), "the seed has no effect"


def val_rows(run_dir: Path) -> list[dict[str, str]]:
    """Every CSV log row with a validation value, from any metrics CSV under the run's ``logs/``."""
    rows = []
    for path in sorted((run_dir / "logs").rglob("*.csv")):
        with path.open(newline="") as f:
            rows += [r for r in csv.DictReader(f) if r.get("val/wsade")]
    return rows


def test_checkpoints_hold_best_and_last_and_resume_continues(raw_root: Path, cache_root: Path, tmp_path: Path) -> None:
    run = tmp_path / "run"
    with pytest.raises(FileNotFoundError, match="resume"):
        train_small(raw_root, cache_root, run, resume=True)
    first = train_small(raw_root, cache_root, run, epochs=1)
    assert first.best.name == "best.ckpt" and first.last.name == "last.ckpt"
    assert first.best.is_file() and first.last.is_file()
    last = torch.load(first.last, map_location="cpu", weights_only=False)
    assert (last["epoch"], last["global_step"]) == (0, 2)
    assert (run / "run.json").is_file()

    with pytest.raises(FileExistsError, match="--resume"):
        train_small(raw_root, cache_root, run, epochs=2)  # no resume into an existing run directory

    second = train_small(raw_root, cache_root, run, epochs=2, resume=True)
    last = torch.load(second.last, map_location="cpu", weights_only=False)
    assert (last["epoch"], last["global_step"]) == (1, 4), "the epoch counter did not continue"
    assert second.best_score is not None and first.best_score is not None
    assert second.best_score <= first.best_score
    best = torch.load(second.best, map_location="cpu", weights_only=False)
    assert best["epoch"] == (0 if second.best_score == first.best_score else 1)

    epochs = sorted({int(r["epoch"]) for r in val_rows(run)})
    assert epochs == [0, 1], (
        f"validation rows of epochs {epochs} in {run / 'logs'}: resuming deleted the first epoch's CSV log "
        "(CSVLogger(version='') removes an existing metrics.csv)"
    )


def test_last_checkpoint_is_the_last_epoch_when_it_does_not_improve(
    raw_root: Path, cache_root: Path, tmp_path: Path
) -> None:
    """``last.ckpt`` is the run's last epoch, not the last improvement: with a learning rate of 0 the second
    epoch's validation equals the first's, so ``best.ckpt`` stays at epoch 0 while ``last.ckpt`` moves to epoch 1
    (Lightning's own ``save_last`` would have left it at epoch 0 too, and ``--resume`` would have gone back there)."""
    dm = make_dm("apolloscape", raw_root, cache_root, batch_size=64)
    cfg = TrainConfig(dataset="apolloscape", epochs=2, limit_train_batches=2, network="lstm", lr=0.0, **SMALL)
    result = runner.train(dm, tmp_path / "run", cfg, progress=False)
    scores = [float(r["val/wsade"]) for r in val_rows(tmp_path / "run")]
    assert len(scores) == 2 and scores[0] == scores[1]
    best = torch.load(result.best, map_location="cpu", weights_only=False)
    last = torch.load(result.last, map_location="cpu", weights_only=False)
    assert (best["epoch"], best["global_step"]) == (0, 2)
    assert (last["epoch"], last["global_step"]) == (1, 4)
    assert result.best_score == pytest.approx(scores[0])


@pytest.mark.parametrize("case", ["plain", "rotation", "variety", "dropout"])
def test_resumed_run_equals_an_uninterrupted_one(raw_root: Path, cache_root: Path, tmp_path: Path, case: str) -> None:
    """Interrupt after epoch 1 and resume to 2: the same weights as two epochs straight.

    Fails while the single-process training loader shuffles with ``DataLoader(shuffle=True)``, whose order comes
    from the global torch RNG (not checkpointed); a ``DistributedSampler(seed=...)`` kept at world size 1 is
    re-seeded by Lightning's ``set_epoch`` and gives the same order after a resume. ``rotation`` fails while the
    angles come from a generator's state (restarted on resume); ``variety`` (training noise) and ``dropout`` fail
    while the global RNGs they draw from are not checkpointed, or are restored after the training iterator drew.
    """
    noisy = case == "rotation"
    model_kw = SMALL | {"variety": {"decoder": "variety"}, "dropout": {"context_dropout": 0.2}}.get(case, {})

    def run(run_dir: Path, epochs: int, resume: bool = False) -> runner.TrainResult:
        dm = make_dm("apolloscape", raw_root, cache_root, batch_size=64, seed=0, augment_rotation=noisy)
        cfg = TrainConfig(dataset="apolloscape", epochs=epochs, seed=0, limit_train_batches=2, **model_kw)
        return runner.train(dm, run_dir, cfg, resume=resume, progress=False)

    straight = state_dict(run(tmp_path / "straight", 2).last)
    run(tmp_path / "resumed", 1)
    resumed = state_dict(run(tmp_path / "resumed", 2, resume=True).last)
    assert all(torch.equal(straight[k], resumed[k]) for k in straight), "the resumed run diverged"


def test_prediction_matches_the_checkpoint_everywhere(raw_root: Path, cache_root: Path, tmp_path: Path) -> None:
    """``runner.load_predictor`` (what eval/predict use) gives the net of the best checkpoint, in eval mode."""
    result = train_small(raw_root, cache_root, tmp_path / "run")
    dm = make_dm("apolloscape", raw_root, cache_root, batch_size=64)
    net, name, info = runner.load_predictor(result.best, None, dm.spec.hist_steps, dm.spec.fut_steps)
    assert name == "UST" and info["hparams"]["dataset"] == "apolloscape" and not net.training
    batch = first_batch(dm, "val")
    direct = Forecaster.load_from_checkpoint(result.best)
    traj, _ = predict(direct, batch)
    with torch.no_grad():
        torch.testing.assert_close(net(batch).traj, traj, rtol=0, atol=0)
