"""Library entry points behind the CLI: datamodules, train, evaluate and predict. The CLI only parses and renders."""

from __future__ import annotations

import json
import math
import time
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import lightning as L
import torch
from lightning.pytorch.callbacks import ModelCheckpoint, RichProgressBar
from lightning.pytorch.loggers import CSVLogger

from ust_bench.data.datamodule import PointSetDataModule
from ust_bench.datasets import DATASETS, get_dataset
from ust_bench.metrics import build_metrics, metric_kwargs
from ust_bench.models.baselines import BASELINES, build_baseline
from ust_bench.models.forecaster import NETWORKS, Forecaster


def make_datamodule(
    dataset: str,
    raw: list[Path] | Path | None,
    data: Path | None,
    *,
    context_range: float | None = None,
    align_heading: bool = False,
    batch_size: int = 128,
    augment_rotation: bool = False,
    seed: int = 0,
    cache: Path | None = None,
    map_dir: Path | None = None,
) -> PointSetDataModule:
    """The datamodule of a registry dataset from the CLI's options (``context_range`` in the store's unit).

    Raises:
        ValueError: an unknown dataset, or ``--map-dir`` for a dataset that takes none.
    """
    entry = get_dataset(dataset)
    if isinstance(raw, list):
        raw = raw[0] if len(raw) == 1 else list(raw)
    return PointSetDataModule(
        entry,
        raw=raw or None,
        data_dir=data,
        cache_root=cache,
        params=entry.store.params(entry.spec, context_range, align_heading),
        batch_size=batch_size,
        augment_rotation=augment_rotation,
        seed=seed,
        map_dir=map_dir,
    )


def class_weights(value: str, manifest: dict[str, Any]) -> str:
    """Per-type loss weights for ``Forecaster(type_weights=...)``.

    Args:
        value: ``none``, ``wsade`` (leaderboard class weight / class frequency in the training split, normalised to
            a mean of 1 over the training samples), or six comma-separated numbers (returned as given).
        manifest: the prepared dataset's manifest (its training split's per-type counts).
    """
    from ust_bench.data.spec import METRIC_CLASSES, AgentType

    if value in ("", "none"):
        return ""
    if value != "wsade":
        return value
    per_type = manifest["splits"]["train"]["per_type"]
    weights = [0.0] * len(AgentType)
    total = sum(per_type.values())
    for _, (types, w) in METRIC_CLASSES.items():
        n = sum(per_type[AgentType(t).name.lower()] for t in types)
        for t in types:
            weights[int(t)] = w * total / max(n, 1)
    mean = sum(weights[int(t)] * per_type[AgentType(int(t)).name.lower()] for t in AgentType) / max(total, 1)
    return ",".join(f"{w / mean:.4f}" for w in weights)


@dataclass
class TrainResult:
    best: Path
    last: Path
    run_dir: Path
    best_score: float | None
    seconds: float


def _loggers(run_dir: Path, resume: bool) -> list[Any]:
    """CSV (and TensorBoard if installed) loggers; a resumed run logs to a new version so the first part stays."""
    version = ""
    if resume:
        n = 1
        while (run_dir / "logs" / f"resumed-{n}").exists():
            n += 1
        version = f"resumed-{n}"
    loggers: list[Any] = [CSVLogger(run_dir, name="logs", version=version)]
    try:
        import tensorboard  # noqa: F401
        from lightning.pytorch.loggers import TensorBoardLogger

        loggers.append(TensorBoardLogger(run_dir, name="tb", version=version))
    except ImportError:
        pass
    return loggers


def _quiet_lightning() -> None:
    """Drop Lightning's start-up chatter (accelerator lines, a logging-service tip) and one deprecation notice of
    its own internals under torch 2.13; warnings about *our* code still show."""
    import logging
    import warnings

    logging.getLogger("lightning.pytorch").setLevel(logging.WARNING)
    warnings.filterwarnings("ignore", message=r".*isinstance\(treespec, LeafSpec\).*")


def _log_interval(dm: PointSetDataModule, limit_train_batches: int | float | None) -> int:
    """Log every 20 steps, or once per epoch when an epoch is shorter (Lightning warns otherwise)."""
    n = math.ceil(len(dm.dataset("train")) / dm.batch_size)
    if isinstance(limit_train_batches, int):
        n = min(n, limit_train_batches)
    elif isinstance(limit_train_batches, float):
        n = math.ceil(n * limit_train_batches)
    return max(1, min(20, n))


def train(
    dm: PointSetDataModule,
    run_dir: Path,
    *,
    epochs: int = 50,
    seed: int = 0,
    resume: bool = False,
    devices: int | str = 1,
    num_nodes: int = 1,
    strategy: str = "auto",
    accelerator: str = "cpu",
    progress: bool = True,
    limit_train_batches: int | float | None = None,
    model_kw: dict[str, Any] | None = None,
) -> TrainResult:
    """Train a Forecaster on a datamodule; checkpoints (best and last) go to ``run_dir/checkpoints``.

    Args:
        dm: the data (prepared or raw).
        run_dir: the run directory (checkpoints, CSV logs, ``run.json``).
        epochs: max epochs (paper: 50).
        seed: seeds torch, numpy and Python, and the data order; CPU runs are reproducible.
        resume: continue from ``run_dir/checkpoints/last.ckpt``.
        devices, num_nodes, strategy, accelerator: passed to ``lightning.Trainer`` (DDP on a cluster).
        progress: show a rich progress bar.
        limit_train_batches: passed to the Trainer (for quick runs).
        model_kw: Forecaster hyper-parameters.
    """
    t0 = time.perf_counter()
    _quiet_lightning()
    L.seed_everything(seed, workers=True, verbose=False)
    spec = dm.spec
    kw = {
        "metrics": ",".join(spec.metrics),
        "primary_metric": spec.primary_metric,
        "dataset": spec.name,
        "max_epochs": epochs,
    } | (model_kw or {})
    ckpt_dir = run_dir / "checkpoints"
    last = ckpt_dir / "last.ckpt"
    if resume and not last.is_file():
        raise FileNotFoundError(f"--resume: no {last} to resume from")
    if not resume and last.is_file():
        raise FileExistsError(f"{run_dir} already holds a run; pass --resume to continue it or choose another --out")
    model = Forecaster(spec.hist_steps, spec.fut_steps, **kw)
    monitor = f"val/{kw['primary_metric']}"
    checkpoint = ModelCheckpoint(
        dirpath=ckpt_dir, filename="best", monitor=monitor, mode="min", save_last=True, save_top_k=1
    )
    callbacks: list[Any] = [checkpoint]
    if progress:
        callbacks.append(RichProgressBar())
    trainer = L.Trainer(
        max_epochs=epochs,
        accelerator=accelerator,
        devices=devices,
        num_nodes=num_nodes,
        strategy=strategy,
        callbacks=callbacks,
        logger=_loggers(run_dir, resume),
        use_distributed_sampler=False,  # the datamodule shards itself, never repeating an evaluation sample
        deterministic=True,
        enable_progress_bar=progress,
        enable_model_summary=False,
        log_every_n_steps=_log_interval(dm, limit_train_batches),
        limit_train_batches=limit_train_batches,
        num_sanity_val_steps=0,
    )
    run_dir.mkdir(parents=True, exist_ok=True)
    with warnings.catch_warnings():
        if resume:  # the checkpoints being resumed from are expected there
            warnings.filterwarnings("ignore", message=r"Checkpoint directory .* exists and is not empty")
        trainer.fit(model, datamodule=dm, ckpt_path=str(last) if resume else None)
    seconds = time.perf_counter() - t0
    best = Path(checkpoint.best_model_path) if checkpoint.best_model_path else last
    score = checkpoint.best_model_score
    if score is None and best.is_file():  # ddp_spawn returns only the path to the main process
        state = torch.load(best, map_location="cpu", weights_only=False).get("callbacks", {})
        score = next((v.get("best_model_score") for k, v in state.items() if "ModelCheckpoint" in k), None)
    if trainer.is_global_zero:
        info = {
            "dataset": spec.name,
            "data": str(dm.resolve_dir()),
            "epochs": epochs,
            "seed": seed,
            "hparams": dict(model.hparams),
            "best": str(best),
            "best_score": None if score is None else float(score),
            "monitor": monitor,
            "seconds": round(seconds, 1),
        }
        (run_dir / "run.json").write_text(json.dumps(info, indent=2, default=str))
    return TrainResult(best, last, run_dir, None if score is None else float(score), seconds)


#: Table names of the networks and baselines (the paper's where it has one).
DISPLAY_NAMES: dict[str, str] = {
    "ust": "UST",
    "lstm": "LSTM",
    "lstm_map": "LSTM+map",
    "nn_map": "NN+map",
    "cv": "CV",
    "cv_kf": "CV (Kalman)",
}


def display_name(key: str) -> str:
    return DISPLAY_NAMES.get(key, key.upper())


def load_predictor(
    checkpoint: Path | None, baseline: str | None, hist_steps: int, fut_steps: int
) -> tuple[torch.nn.Module, str, dict[str, Any]]:
    """A model mapping Batch -> Prediction, its display name and its description."""
    if checkpoint is not None:
        model = Forecaster.load_from_checkpoint(str(checkpoint), map_location="cpu")
        hp = dict(model.hparams)
        name = display_name(hp["network"])
        if hp["network"] == "ust" and hp["decoder"] != "lstm":
            name += f"-{hp['decoder']}"
        if hp.get("dec_output", "residual") != "residual":
            name += f"-{hp['dec_output']}"  # e.g. UST-displacement: a variant gets its own table row
        dataset, context = hp.get("dataset"), hp.get("context_range")
        entry = DATASETS.get(dataset)
        if entry is not None and context is not None and context != entry.store.default_context(entry.spec):
            name += f"-{context:g}"  # e.g. the paper's UST-180 on NGSIM
        model.eval()
        return model.net, name, {"checkpoint": str(checkpoint), "hparams": hp}
    if baseline is None:
        raise ValueError("give a checkpoint or a baseline")
    if baseline not in BASELINES:
        raise ValueError(f"unknown baseline {baseline!r}; valid: {sorted(BASELINES)}")
    if baseline in NETWORKS:
        raise ValueError(f"baseline {baseline!r} is trained: train it with `train --network {baseline}` first")
    model = build_baseline(baseline, hist_steps, fut_steps)
    model.eval()
    return model, display_name(baseline), {"baseline": baseline}


@torch.no_grad()
def evaluate(
    model: torch.nn.Module, loader: Any, metric_names: list[str], **metric_kw: Any
) -> tuple[dict[str, Any], int]:
    """Score a model with registry metrics; returns ({name: value}, sample count)."""
    fut_steps = loader.dataset.fut_steps
    metrics = build_metrics(metric_names, **(metric_kwargs(metric_names, fut_steps) | metric_kw))
    model.eval()
    count = 0
    for batch in loader:
        pred = model(batch)
        metrics.update(pred.traj, batch.fut, batch.fut_mask, agent_type=batch.agent_type, prob=pred.prob)
        count += batch.batch_size
    values = {}
    for k, v in metrics.compute().items():
        values[k] = v.tolist() if v.dim() else float(v)
    return values, count


def predict_submission(
    model: torch.nn.Module, dm: PointSetDataModule, raw: Path | list[Path], out_dir: Path
) -> list[Path]:
    """Predict every input sequence and write the dataset's submission files; returns their paths.

    Raises:
        ValueError: the dataset has no submission format.
    """
    import numpy as np

    from ust_bench.data.dataset import identity_collate

    board = dm.entry.leaderboard
    if board is None or board.write_submission is None:
        have = sorted(k for k, e in DATASETS.items() if e.leaderboard and e.leaderboard.write_submission)
        raise ValueError(f"no submission format for {dm.entry.name!r}; have: {have}")
    ds = dm.prediction_dataset(raw)
    loader = torch.utils.data.DataLoader(ds, batch_size=256, collate_fn=identity_collate)
    worlds, probs = [], []
    with torch.no_grad():
        model.eval()
        for batch in loader:
            pred = model(batch)
            k = pred.traj.shape[1]
            prob = pred.prob if pred.prob is not None else torch.full(pred.traj.shape[:2], 1.0 / k)
            order = torch.argsort(prob, dim=1, descending=True, stable=True)  # most likely mode first
            traj = torch.gather(pred.traj, 1, order[..., None, None].expand_as(pred.traj))  # [B, K, Tf, 2]
            worlds.append(batch.to_world(traj).numpy())  # [B, K, Tf, 2] float64
            probs.append(torch.gather(prob, 1, order).numpy())  # [B, K]
    return board.write_submission(np.concatenate(worlds), np.concatenate(probs), ds.meta, dm.spec, out_dir)


def predictor_with_data(
    dataset: str,
    checkpoint: Path | None,
    baseline: str | None,
    raw: list[Path] | Path | None,
    data: Path | None,
    map_dir: Path | None = None,
) -> tuple[torch.nn.Module, str, dict[str, Any], PointSetDataModule]:
    """A model (checkpoint or baseline) and a datamodule windowed as the checkpoint's training data was.

    Every recorded windowing value is honoured, a context range of 0 included (the context control); a checkpoint
    that recorded none (or a baseline) gets the dataset's default.
    """
    spec = get_dataset(dataset).spec
    model, name, info = load_predictor(checkpoint, baseline, spec.hist_steps, spec.fut_steps)
    hp = info.get("hparams", {})
    dm = make_datamodule(
        dataset,
        raw,
        data,
        context_range=hp.get("context_range"),
        align_heading=bool(hp.get("align_heading", False)),
        map_dir=map_dir,
    )
    return model, name, info, dm
