"""Library entry points behind the CLI: datamodules, train, evaluate and predict. The CLI only parses and renders."""

from __future__ import annotations

import json
import math
import time
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Final

import lightning as L
import torch
from lightning.pytorch.callbacks import ModelCheckpoint, RichProgressBar
from lightning.pytorch.loggers import CSVLogger

from ust_bench.config import MODEL_FIELDS, TrainConfig
from ust_bench.data.batch import Batch
from ust_bench.data.datamodule import PointSetDataModule
from ust_bench.data.spec import DatasetSpec
from ust_bench.datasets import DATASETS, get_dataset
from ust_bench.metrics import DEFAULT_K, build_metrics, metric_kwargs
from ust_bench.models.baselines import BASELINES, build_baseline
from ust_bench.models.forecaster import NETWORKS, Forecaster


def make_datamodule(
    dataset: str,
    raw: list[Path] | Path | None,
    data: Path | None,
    *,
    context_range: float | None = None,
    align_heading: bool = False,
    max_neighbours: int | None = None,
    batch_size: int = TrainConfig.batch_size,
    augment_rotation: bool = False,
    augment_drop: float = 0.0,
    train_full_tracks: bool = False,
    seed: int = TrainConfig.seed,
    cache: Path | None = None,
    map_dir: Path | None = None,
    fold: str | None = None,
    final_fit: bool = False,
    workers: int | None = None,
    val_raw: list[Path] | None = None,
) -> PointSetDataModule:
    """The datamodule of a registry dataset from the CLI's options (``context_range`` in the store's unit;
    ``workers`` converting processes, None for every core; ``val_raw`` a separate validation source, the
    ``heldout`` split).

    Raises:
        ValueError: an unknown dataset, ``--map-dir`` for a dataset that takes none, or a missing or unknown fold
            (datasets with folds need one).
    """
    entry = get_dataset(dataset)
    if isinstance(raw, list):
        raw = raw[0] if len(raw) == 1 else list(raw)
    return PointSetDataModule(
        entry,
        raw=raw or None,
        data_dir=data,
        cache_root=cache,
        params=entry.store.params(entry.spec, context_range, align_heading, max_neighbours),
        batch_size=batch_size,
        augment_rotation=augment_rotation,
        augment_drop=augment_drop,
        train_full_tracks=train_full_tracks,
        seed=seed,
        map_dir=map_dir,
        fold=fold,
        final_fit=final_fit,
        workers=workers,
        val_raw=list(val_raw) if val_raw else None,
    )


def datamodule_for(
    cfg: TrainConfig,
    raw: list[Path] | Path | None,
    data: Path | None,
    *,
    map_dir: Path | None = None,
    cache: Path | None = None,
    workers: int | None = None,
    val_raw: list[Path] | None = None,
) -> PointSetDataModule:
    """The training datamodule of a resolved :class:`~ust_bench.config.TrainConfig` (``val_raw``: a separate
    validation source, prepared as the ``heldout`` split and never trained or validated on)."""
    return make_datamodule(
        cfg.dataset,
        raw,
        data,
        context_range=cfg.context_range,
        align_heading=cfg.align_heading,
        max_neighbours=cfg.max_neighbours,
        batch_size=cfg.batch_size,
        augment_rotation=cfg.augment_rotation,
        augment_drop=cfg.augment_drop,
        train_full_tracks=cfg.train_full_tracks,
        seed=cfg.seed,
        cache=cache,
        map_dir=map_dir,
        fold=cfg.fold,
        final_fit=cfg.final_fit,
        workers=workers,
        val_raw=val_raw,
    )


def model_options(dm: PointSetDataModule, cfg: TrainConfig) -> dict[str, Any]:
    """The Forecaster hyper-parameters of a training run of ``cfg`` on ``dm``: the config's model fields as they
    stand, the ones resolved against the data (class weights, modes, the windowing it was prepared with), and the
    whole resolved config (``run_config``), which the checkpoint keeps."""
    spec = dm.spec
    return {name: getattr(cfg, name) for name in MODEL_FIELDS} | {
        "type_weights": class_weights(cfg.type_weights, dm.manifest, dm.train_splits(), spec.metric_classes),
        "context_range": dm.context_option(),
        "align_heading": dm.entry.store.align_heading(dm.params),
        "max_neighbours": dm.entry.store.max_neighbours(dm.params),
        "num_modes": cfg.num_modes or spec.num_modes,
        "fold": cfg.fold or "",
        "final_fit": dm.final_fit,
        "sources": data_sources(dm),
        "metrics": ",".join(spec.metrics),
        "primary_metric": spec.primary_metric,
        "dataset": spec.name,
        "max_epochs": cfg.epochs,
        "run_config": cfg.to_dict(),
    }


def data_sources(dm: PointSetDataModule) -> str:
    """Which origins a run's data came from, per split (``train=forecasting_3k+tnt_train;heldout=tnt_val``), as
    its checkpoint records them; empty for one origin (the common case: names are then the files' own)."""
    if dm.raw is None or not dm.origins():
        return ""
    origins = dm.origins()
    parts = []
    for split, sources in dm.splits().items():
        labels = sorted({origins[s] for s in sources if s in origins})
        if labels:
            parts.append(f"{split}={'+'.join(labels)}")
    return ";".join(parts)


def class_weights(value: str, manifest: dict[str, Any], splits: list[str] | None = None, classes: Any = None) -> str:
    """Per-type loss weights for ``Forecaster(type_weights=...)``.

    Args:
        value: ``none``, ``wsade`` (leaderboard class weight / class frequency in the training split, normalised to
            a mean of 1 over the training samples), or six comma-separated numbers (returned as given).
        manifest: the prepared dataset's manifest (its training split's per-type counts).
        splits: the splits trained on (default ``["train"]``; a final fit adds ``"val"``).
        classes: the leaderboard's metric classes (``DatasetSpec.metric_classes``: name -> (agent types, weight)).

    Raises:
        ValueError: ``wsade`` for a dataset without weighted metric classes.
    """
    from ust_bench.data.spec import AgentType

    if value in ("", "none"):
        return ""
    if value != "wsade":
        return value
    if not classes:
        raise ValueError("--type-weights wsade needs a dataset with weighted metric classes (ApolloScape)")
    per_type: dict[str, int] = {}
    for split in splits or ["train"]:
        for name, n in manifest["splits"][split]["per_type"].items():
            per_type[name] = per_type.get(name, 0) + n
    weights = [0.0] * len(AgentType)
    total = sum(per_type.values())
    for _, (types, w) in classes.items():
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
    cfg: TrainConfig,
    *,
    resume: bool = False,
    accelerator: str = "cpu",
    progress: bool = True,
) -> TrainResult:
    """Train a Forecaster of ``cfg`` on a datamodule; checkpoints (best and last) go to ``run_dir/checkpoints``.

    Args:
        dm: the data (prepared or raw), as :func:`datamodule_for` builds it from ``cfg``.
        run_dir: the run directory (checkpoints, CSV logs, ``run.json``).
        cfg: the resolved settings (epochs, seed, the model, Lightning's devices, num_nodes and strategy); the seed
            seeds torch, numpy and Python, and the data order, so CPU runs are reproducible.
        resume: continue from ``run_dir/checkpoints/last.ckpt``.
        accelerator: passed to ``lightning.Trainer``.
        progress: show a rich progress bar (on stderr).
    """
    t0 = time.perf_counter()
    _quiet_lightning()
    epochs, seed, limit_train_batches = cfg.epochs, cfg.seed, cfg.limit_train_batches
    L.seed_everything(seed, workers=True, verbose=False)
    spec = dm.spec
    kw = model_options(dm, cfg)
    ckpt_dir = run_dir / "checkpoints"
    last = ckpt_dir / "last.ckpt"
    if resume and not last.is_file():
        raise FileNotFoundError(f"--resume: no {last} to resume from")
    if not resume and last.is_file():
        raise FileExistsError(f"{run_dir} already holds a run; pass --resume to continue it or choose another --out")
    model = Forecaster(spec.hist_steps, spec.fut_steps, **kw)
    monitor = f"val/{kw['primary_metric']}"
    # last.ckpt is written after every epoch by a checkpoint of its own: Lightning's ``save_last`` only follows
    # the saves of the monitored checkpoint, so it would stay at the best epoch, and ``--resume`` would go back there.
    latest = ModelCheckpoint(dirpath=ckpt_dir, filename=last.stem, save_top_k=1, enable_version_counter=False)
    callbacks: list[Any] = [latest]
    checkpoint = latest  # a final fit validates nothing: the last epoch is the model (``best`` is then ``last.ckpt``)
    if not dm.final_fit:
        checkpoint = ModelCheckpoint(dirpath=ckpt_dir, filename="best", monitor=monitor, mode="min", save_top_k=1)
        callbacks.insert(0, checkpoint)
    if progress:
        callbacks.append(RichProgressBar(console_kwargs={"stderr": True}))  # stdout carries only results
    trainer = L.Trainer(
        max_epochs=epochs,
        accelerator=accelerator,
        devices=int(cfg.devices) if cfg.devices.isdigit() else cfg.devices,
        num_nodes=cfg.num_nodes,
        strategy=cfg.strategy,
        callbacks=callbacks,
        logger=_loggers(run_dir, resume),
        use_distributed_sampler=False,  # the datamodule shards itself, never repeating an evaluation sample
        deterministic=True,
        enable_progress_bar=progress,
        enable_model_summary=False,
        log_every_n_steps=_log_interval(dm, limit_train_batches),
        limit_train_batches=limit_train_batches,
        num_sanity_val_steps=0,
        limit_val_batches=0 if dm.final_fit else None,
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
        score = next(
            (v.get("best_model_score") for k, v in state.items() if "ModelCheckpoint" in k and v["monitor"] == monitor),
            None,
        )
    if trainer.is_global_zero:
        info = {
            "dataset": spec.name,
            "data": str(dm.resolve_dir()),
            "epochs": epochs,
            "seed": seed,
            "config": cfg.to_dict(),
            "hparams": {k: v for k, v in model.hparams.items() if k != "run_config"},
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
    "cv_mean": "CV (mean velocity)",
    "cv_kf": "CV (Kalman)",
    "linear": "Linear",
}


def display_name(key: str) -> str:
    return DISPLAY_NAMES.get(key, key.upper())


#: The context control's name: UST fed only the target's own points (``--context-range 0``).
NO_CONTEXT: Final[str] = "without context"


def loss_weights(hp: dict[str, Any]) -> str:
    """A checkpoint's ``--type-weights`` as given (``none``, ``wsade`` or six numbers), from its resolved config, or
    for a checkpoint without one the weights it trained with."""
    return (hp.get("run_config") or {}).get("type_weights", hp.get("type_weights") or "none")


def checkpoint_name(hp: dict[str, Any]) -> str:
    """The table row of a checkpoint: its network, and every setting that makes it a variant.

    ``UST``, ``UST-variety``, ``UST-displacement`` (an output other than the residual), ``UST without
    context`` (context range 0), ``UST-180`` (another range), ``UST [xy,t]`` (other input features), ``UST (3
    iterations)``, ``UST no-state`` (no last-state input), ``UST +drop-aug 0.3`` (trained with dropped
    observations), ``UST (wsade-weighted loss)`` (``--type-weights``), ``UST +gate`` (the zero-initialised context
    gate); a trained baseline is just its name (``LSTM``).
    """
    from ust_bench.models.encoder import DEFAULT_FEATURES, parse_features

    name = display_name(hp["network"])
    if hp["network"] != "ust":  # a trained baseline: no decoder, no point set
        return name
    if hp["decoder"] != "lstm":
        name += f"-{hp['decoder']}"
    entry = DATASETS.get(hp.get("dataset"))
    if hp.get("dec_output", "residual") != "residual":
        name += f"-{hp['dec_output']}"  # e.g. UST-displacement: a variant gets its own table row
    context = hp.get("context_range")
    if context == 0:
        name += f" {NO_CONTEXT}"
    elif entry is not None and context is not None and context != entry.store.default_context(entry.spec):
        name += f"-{context:g}"  # e.g. the paper's UST-180 on NGSIM
    features = ",".join(parse_features(hp.get("features", DEFAULT_FEATURES)))
    if features != DEFAULT_FEATURES:
        name += f" [{features}]"
    if int(hp.get("iterations", 2)) != 2:
        name += f" ({hp['iterations']} iteration{'' if int(hp['iterations']) == 1 else 's'})"
    if not hp.get("dec_state", True):
        name += " no-state"
    if hp.get("augment_drop", 0.0):
        name += f" +drop-aug {hp['augment_drop']:g}"
    if hp.get("train_full_tracks", False):
        name += " +all-tracks"
    weights = loss_weights(hp)
    if weights not in ("", "none"):  # the paper's pedestrian model: "increasing the pedestrians' weight in the loss"
        name += " (wsade-weighted loss)" if weights == "wsade" else " (weighted loss)"
    if hp.get("context_gate", False):
        name += " +gate"
    if hp.get("max_neighbours") is not None:
        name += f" (nearest {hp['max_neighbours']})"
    if hp.get("final_fit", False):
        name += " (final fit: train+val)"
    return name


def load_predictor(
    checkpoint: Path | None, baseline: str | None, hist_steps: int, fut_steps: int
) -> tuple[torch.nn.Module, str, dict[str, Any]]:
    """A model mapping Batch -> Prediction, its display name and its description."""
    if checkpoint is not None:
        model = Forecaster.load_from_checkpoint(str(checkpoint), map_location="cpu")
        hp = dict(model.hparams)
        name = checkpoint_name(hp)
        model.eval()
        info: dict[str, Any] = {"checkpoint": str(Path(checkpoint).resolve()), "hparams": hp}  # absolute: one id
        run = Path(checkpoint).parent.parent / "run.json"  # train's record of the run: seed, seconds
        if run.is_file():
            recorded = json.loads(run.read_text())
            info["seed"] = recorded.get("seed")
            info["train_seconds"] = recorded.get("seconds")
        return model.net, name, info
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
    """Score a model with registry metrics; returns ({name: value}, sample count). Counts stay ints."""
    fut_steps = loader.dataset.fut_steps
    metrics = build_metrics(metric_names, **(metric_kwargs(metric_names, fut_steps) | metric_kw))
    model.eval()
    count = 0
    for batch in loader:
        pred = model(batch)
        traj = pred.traj  # [B, K, Tf, 2]
        metrics.update(traj, batch.fut, batch.fut_mask, agent_type=batch.agent_type, prob=pred.prob, group=batch.group)
        count += batch.batch_size
    values = {}
    for k, v in metrics.compute().items():
        values[k] = v.tolist() if v.dim() else (int(v) if not v.is_floating_point() else float(v))
    return values, count


def predict_submission(
    model: torch.nn.Module,
    dm: PointSetDataModule,
    raw: Path | list[Path],
    out_dir: Path,
    dataset: Any = None,
    batch_size: int = 256,
) -> list[Path]:
    """Predict every input sequence and write the dataset's submission files; returns their paths.

    ``dataset`` replaces the input's own samples (``dm.prediction_dataset(raw)``) with others of the same
    sequences, e.g. the perturbed ones of ``robustness``.

    Raises:
        ValueError: the dataset has no submission format.
    """
    import numpy as np

    from ust_bench.data.dataset import identity_collate

    board = dm.entry.leaderboard
    if board is None or board.write_submission is None:
        have = sorted(k for k, e in DATASETS.items() if e.leaderboard and e.leaderboard.write_submission)
        raise ValueError(f"no submission format for {dm.entry.name!r}; have: {have}")
    ds = dataset if dataset is not None else dm.prediction_dataset(raw)
    loader = torch.utils.data.DataLoader(ds, batch_size=batch_size, collate_fn=identity_collate)
    worlds, probs = [], []
    with torch.no_grad():
        model.eval()
        for batch in loader:
            world, prob = predict_world(model, batch)  # [B, K, Tf, 2], [B, K]
            worlds.append(world.numpy())
            probs.append(prob.numpy())
    return board.write_submission(np.concatenate(worlds), np.concatenate(probs), ds.meta, dm.spec, out_dir)


def predict_world(model: torch.nn.Module, batch: Batch) -> tuple[torch.Tensor, torch.Tensor]:
    """One batch of the predict path (``predict_submission``; timed by ``benchmarks/latency.py``): the model, its
    modes ordered most likely first (uniform when it ranks none; a stable sort keeps their order), in world
    coordinates.

    Args:
        model: a Batch -> Prediction module in eval mode (called as is: the caller disables autograd).
        batch: a prepared batch.

    Returns:
        world: [B, K, Tf, 2] float64 world positions (m); prob: [B, K] in the same mode order.
    """
    pred = model(batch)
    k = pred.traj.shape[1]
    prob = pred.prob if pred.prob is not None else torch.full(pred.traj.shape[:2], 1.0 / k)  # [B, K]
    order = torch.argsort(prob, dim=1, descending=True, stable=True)  # [B, K] most likely mode first
    traj = torch.gather(pred.traj, 1, order[..., None, None].expand_as(pred.traj))  # [B, K, Tf, 2]
    return batch.to_world(traj), torch.gather(prob, 1, order)  # [B, K, Tf, 2] float64, [B, K]


def predictor_with_data(
    dataset: str,
    checkpoint: Path | None,
    baseline: str | None,
    raw: list[Path] | Path | None,
    data: Path | None,
    map_dir: Path | None = None,
    fold: str | None = None,
    reuse: PointSetDataModule | None = None,
    val_raw: list[Path] | None = None,
) -> tuple[torch.nn.Module, str, dict[str, Any], PointSetDataModule]:
    """A model (checkpoint or baseline) and a datamodule windowed as the checkpoint's training data was
    (``reuse``, e.g. the training run's own, when its windowing and fold are those: nothing is discovered twice).

    Every recorded windowing value is honoured, a context range of 0 included (the context control); a checkpoint
    that recorded none (or a baseline) gets the dataset's default. On a dataset with folds, ``fold`` defaults to the
    checkpoint's, and a checkpoint is only ever scored on the fold it was trained on (the others' test scenes were
    its training data).

    Raises:
        ValueError: a checkpoint trained on another fold than ``fold``.
    """
    entry = get_dataset(dataset)
    spec = entry.spec
    model, name, info = load_predictor(checkpoint, baseline, spec.hist_steps, spec.fut_steps)
    hp = info.get("hparams", {})
    if spec.folds and checkpoint is not None:
        trained = hp.get("fold") or None
        if fold is not None and trained != fold:
            raise ValueError(f"{checkpoint} was trained on fold {trained!r}, not {fold!r} (its held-out scene)")
        fold = trained
    context_range, align_heading, max_neighbours = recorded_windowing(hp)
    if (
        reuse is not None
        and reuse.fold == fold
        and reuse.params == entry.store.params(spec, context_range, align_heading, max_neighbours)
    ):
        return model, name, info, reuse
    dm = make_datamodule(
        dataset, raw, data, context_range=context_range, align_heading=align_heading, max_neighbours=max_neighbours,
        map_dir=map_dir, fold=fold, val_raw=val_raw,
    )  # fmt: skip
    return model, name, info, dm


def recorded_windowing(hp: dict[str, Any]) -> tuple[float | None, bool, int | None]:
    """The windowing a checkpoint's hyper-parameters record: (context range in the store's unit or None for the
    dataset's default, heading-aligned, the cap on context agents or None); a baseline's empty hyper-parameters
    give the defaults."""
    return hp.get("context_range"), bool(hp.get("align_heading", False)), hp.get("max_neighbours")


#: ``eval --split all-folds``: every fold's test split, and their mean.
ALL_FOLDS = "all-folds"


def fold_runs(spec: DatasetSpec, split: str, fold: str | None) -> list[tuple[str | None, str]]:
    """The (fold, split) pairs that eval's ``--split`` and ``--fold`` name.

    On a dataset with folds, ``--split <fold>`` is that fold's held-out test scene (``--split eth`` is
    ``--fold eth --split test``) and ``--split all-folds`` every fold's; otherwise ``(fold, split)`` as given.

    Raises:
        ValueError: a fold name or ``all-folds`` on a dataset without folds, or ``--split`` and ``--fold`` naming
            different folds.
    """
    if split == ALL_FOLDS:
        if not spec.folds:
            raise ValueError(f"{spec.name} has no folds; --split {ALL_FOLDS} needs a dataset with folds")
        if fold is not None:
            raise ValueError(f"--split {ALL_FOLDS} scores every fold; drop --fold {fold}")
        return [(f, "test") for f in spec.folds]
    if split in spec.folds:
        if fold not in (None, split):
            raise ValueError(f"--split {split} is fold {split}'s test scene, but --fold says {fold}")
        return [(split, "test")]
    return [(fold, split)]


def split_label(fold: str | None, split: str) -> str:
    """A result record's split: the split, or with a fold the fold (its test scene) or ``<fold>/<split>``."""
    if fold is None:
        return split
    return fold if split == "test" else f"{fold}/{split}"


def fold_checkpoint(run_dir: Path, fold: str) -> Path:
    """The checkpoint of one fold in a folds' run directory (``train --fold all-folds``): the one selected on the
    fold's validation split, ``<run_dir>/<fold>/checkpoints/best.ckpt``.

    Raises:
        FileNotFoundError: the fold has no such checkpoint.
    """
    path = Path(run_dir) / fold / "checkpoints" / "best.ckpt"
    if not path.is_file():
        raise FileNotFoundError(f"fold {fold}: no {path} (train it with --fold {fold} --out {Path(run_dir) / fold})")
    return path


def fold_mean(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """The folds' average row: the mean of each metric over the folds (Social-GAN's AVG), counts summed."""
    out: dict[str, Any] = {}
    for key in rows[0]:
        vals = [r[key] for r in rows]
        if all(isinstance(v, int) for v in vals):
            out[key] = sum(vals)
        elif all(isinstance(v, (int, float)) for v in vals):
            out[key] = sum(vals) / len(vals)
    return out


def score_submission(
    model: torch.nn.Module,
    dm: PointSetDataModule,
    raw: Path | list[Path],
    gt: Path,
    out_dir: Path,
    considered: Path | None = None,
    dataset: Any = None,
    batch_size: int = 256,
) -> tuple[dict[str, Any], int]:
    """Predict the test input ``raw``, write the dataset's submission and score it with the official file scorer.

    This is how the test rows are made: the exact leaderboard path (submission files, then the official semantics),
    not the in-memory metrics.

    Args:
        model: a Batch -> Prediction module.
        dm: the dataset's datamodule (windowing as the model was trained).
        raw: the test input (e.g. ApolloScape's ``prediction_test.txt``).
        gt: the ground truth (ApolloScape: ``prediction_gt.txt``; Argoverse: the sequence CSV directory).
        out_dir: where the submission files go (kept, so a row can be audited).
        considered: ApolloScape's ``considered_objects.txt``; default: the one the submission writer derives from
            the input (the objects present in each sequence's last observed frame, the official rule).
        dataset, batch_size: as :func:`predict_submission`.

    Returns:
        (metric name -> value, flattened as the record's metric keys, e.g. ``ade_vehicle``; scored sample count).

    Raises:
        ValueError: the dataset has no official file scorer.
    """
    from ust_bench.bench.records import flatten_scores

    board = dm.entry.leaderboard
    if board is None or board.score is None:
        have = sorted(k for k, e in DATASETS.items() if e.leaderboard and e.leaderboard.score)
        raise ValueError(f"no official file scorer for {dm.entry.name!r}; have: {have}")
    written = predict_submission(model, dm, raw, out_dir, dataset, batch_size)
    options = {
        "result": written[0],
        "pred": written[0],
        "gt": gt,
        "considered": considered or (written[1] if len(written) > 1 else None),
        "k": DEFAULT_K,
    }
    scores = board.score(options)
    count = int(scores.get("count", len(dataset if dataset is not None else dm.prediction_dataset(raw))))
    return flatten_scores(scores), count
