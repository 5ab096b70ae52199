"""The one orchestration home: train a run, score a model, train and score, folds, test-input scoring.

``cli``, ``ablate``, ``reproduce`` and ``demo`` all go through these functions. They take resolved settings
(:class:`~ust_bench.config.TrainConfig`, :class:`~ust_bench.config.EvalConfig`), return data (no printing), and
report through callbacks: ``prepare(dm)`` prepares a datamodule (the CLI's shows a progress bar; the default just
prepares) and ``note(line)`` receives the warnings and progress lines a user should see (the CLI prints them on
stderr).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import re
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Final

from ust_bench import paths
from ust_bench.atomic import atomic_write_text
from ust_bench.bench.records import append_record, data_labels, make_record
from ust_bench.bench.runner import (
    ALL_FOLDS,
    TrainResult,
    datamodule_for,
    evaluate,
    fold_checkpoint,
    fold_mean,
    fold_runs,
    loss_weights,
    predictor_with_data,
    recorded_windowing,
    score_submission,
    split_label,
    train,
)
from ust_bench.config import HARDWARE_FIELDS, SIZE_FIELDS, EvalConfig, TrainConfig, resolve_eval
from ust_bench.data.datamodule import PointSetDataModule
from ust_bench.data.spec import HELDOUT
from ust_bench.datasets import get_dataset
from ust_bench.models.decoders import DECODERS

#: ``prepare(dm)``: prepare a datamodule's cache (the CLI's draws a progress bar).
Prepare = Callable[[PointSetDataModule], Any]
#: ``note(line)``: a warning or progress line for the user.
Note = Callable[[str], None]


def prepare_only(dm: PointSetDataModule) -> Any:
    """The default ``prepare``: prepare the cache, with no progress shown."""
    return dm.prepare_data()


def _silent(line: str) -> None:
    return None


def run_name(cfg: TrainConfig) -> str:
    """A run's default directory name: ``<dataset>-<network>-<decoder>-s<seed>``."""
    return f"{cfg.dataset}-{cfg.network}-{cfg.decoder}-s{cfg.seed}"


def default_run_dir(cfg: TrainConfig) -> Path:
    """``runs/<run_name>[/<fold>]`` under the home."""
    return paths.runs_root() / run_name(cfg) / (cfg.fold or "")


def finished(run_dir: Path) -> bool:
    """A run that finished: ``train`` wrote its ``run.json``."""
    return (run_dir / "run.json").is_file()


def interrupted(run_dir: Path) -> bool:
    """A run that started and did not finish: a ``last.ckpt`` and no ``run.json``."""
    return (run_dir / "checkpoints" / "last.ckpt").is_file() and not finished(run_dir)


def finished_result(run_dir: Path) -> TrainResult:
    """The result of a finished run, from its ``run.json``."""
    run = json.loads((run_dir / "run.json").read_text())
    return TrainResult(
        best=Path(run["best"]),
        last=run_dir / "checkpoints" / "last.ckpt",
        run_dir=run_dir,
        best_score=run.get("best_score"),
        seconds=float(run["seconds"]),
    )


def with_lanes_or_fallback(cfg: TrainConfig, dm: PointSetDataModule, note: Note) -> TrainConfig:
    """``cfg``, or with the map-free ``variety`` decoder when its decoder needs lane maps the data lacks (said)."""
    if DECODERS[cfg.decoder].needs_lanes and not dm.has_lanes():
        note(
            f"warning: {cfg.dataset} has no lane maps here (pass --map-dir), so the {cfg.decoder!r} decoder "
            "cannot run; falling back to the map-free 'variety' decoder."
        )
        return dataclasses.replace(cfg, decoder="variety")
    return cfg


def fit(
    cfg: TrainConfig,
    raw: list[Path] | Path | None,
    data: Path | None,
    *,
    out: Path | None = None,
    map_dir: Path | None = None,
    resume: bool | None = False,
    progress: bool = True,
    prepare: Prepare = prepare_only,
    note: Note = _silent,
    val_raw: list[Path] | None = None,
) -> tuple[TrainResult, TrainConfig, PointSetDataModule]:
    """Train one run of ``cfg``.

    Args:
        cfg: the resolved settings.
        raw, data: the training data (raw sources, or a prepared directory).
        out: the run directory (default: :func:`default_run_dir`).
        map_dir: lane maps (Argoverse 1).
        resume: True continues ``out``'s interrupted run; False refuses a directory that holds one; None decides:
            a finished run is kept (its result returned, nothing trained), an interrupted one resumed.
        progress: draw Lightning's progress bar (stderr).
        prepare, note: callbacks (module docstring).
        val_raw: a separate validation source (the official validation split): prepared beside the training data
            as the ``heldout`` split, neither trained nor validated on (``score`` it for the reported rows).

    Returns:
        (the result, the config as trained: the decoder may have fallen back, the datamodule: prepared and set up
        unless a finished run was kept).
    """
    dm = datamodule_for(cfg, raw, data, map_dir=map_dir, val_raw=val_raw)
    run_dir = out or default_run_dir(cfg)
    if resume is None and finished(run_dir):
        note(f"{run_dir}: finished before, kept")
        return finished_result(run_dir), cfg, dm
    if raw is not None:
        prepare(dm)
    dm.setup()
    if cfg.final_fit:
        note(f"final fit: training on {' + '.join(dm.train_splits())}; the last epoch is kept")
    elif "val" not in dm.available_splits():
        note("warning: no validation samples in this data: checkpoints are not selected, the last epoch is kept")
    cfg = with_lanes_or_fallback(cfg, dm, note)
    if out is None:
        run_dir = default_run_dir(cfg)
    go_on = interrupted(run_dir) if resume is None else resume
    if go_on:
        note(f"resuming {run_dir}")
    return train(dm, run_dir, cfg, resume=go_on, progress=progress), cfg, dm


@dataclass
class Score:
    """One model scored on one split.

    Attributes:
        name: the table row's model name.
        split: the split label (``val``, ``test``, a fold's ``eth`` or ``eth/val``).
        values: metric key -> value.
        count: samples scored.
        info: the model's description (checkpoint, hyper-parameters, seed; or the baseline).
        record: the result record (appended when the config asks for it).
        submission: the submission directory of a test-input score.
    """

    name: str
    split: str
    values: dict[str, Any]
    count: int
    info: dict[str, Any]
    record: dict[str, Any] = field(default_factory=dict)
    submission: Path | None = None


def combine(model: Any, name: str, info: dict[str, Any], ecfg: EvalConfig) -> tuple[Any, str, dict[str, Any]]:
    """The predictor an evaluation asks for: ``model`` averaged with the ``ecfg.ensemble`` checkpoints (windowed
    alike), the objects of each ``ecfg.class_models`` class predicted by that class's checkpoint, and all of it
    averaged over ``ecfg.rotations`` rotations; its row name and description say so (``class_sizes``: each class
    model's sizes that differ from ``model``'s, e.g. ``{"pedestrian": {"n_layers": 2}}``; ``class_weights``: each
    class model's loss weights, e.g. ``{"pedestrian": "wsade"}``; both are settings of the row).

    Raises:
        ValueError: an ensemble or class model without a checkpoint, a member windowed differently, a multimodal
            model, or an unknown class.
    """
    from ust_bench.models.ensemble import ByClass, RotationAveraged, SeedEnsemble

    if (ecfg.ensemble or ecfg.class_models) and "checkpoint" not in info:
        raise ValueError("--ensemble and --class-model combine checkpoints with --checkpoint's: give a checkpoint")
    seconds = {info["checkpoint"]: info["train_seconds"]} if info.get("train_seconds") else {}
    if ecfg.ensemble:
        members = [model, *(_member(path, info, ecfg.dataset, seconds)[0] for path in ecfg.ensemble)]
        model = SeedEnsemble(members)
        name += f" (ensemble of {len(members)})"
        info = info | {"ensemble": [info["checkpoint"], *(str(Path(p).resolve()) for p in ecfg.ensemble)]}
    if ecfg.class_models:
        classes = dict(get_dataset(ecfg.dataset).spec.metric_classes or {})
        by_class, chosen, sizes, weights = [], {}, {}, {}
        for pair in ecfg.class_models:
            cls, sep, given = pair.partition("=")
            if not sep or cls not in classes:
                valid = ", ".join(classes) or "none: this dataset has no metric classes"
                raise ValueError(f"--class-model {pair!r}: give CLASS=CKPT with CLASS one of {valid}")
            chosen[cls] = [str(Path(p).resolve()) for p in given.split(",")]
            loaded = [_member(path, info, ecfg.dataset, seconds) for path in chosen[cls]]
            nets = [net for net, _ in loaded]
            if differ := _other_sizes(info["hparams"], [hp for _, hp in loaded]):
                sizes[cls] = differ
            weights[cls] = ",".join(sorted({loss_weights(hp) for _, hp in loaded}))
            by_class.append((classes[cls][0], nets[0] if len(nets) == 1 else SeedEnsemble(nets)))
            name += f" +{cls} model" + (f" (ensemble of {len(nets)})" if len(nets) > 1 else "")
        model = ByClass(model, by_class)
        info = info | {"class_models": chosen, "class_sizes": sizes, "class_weights": weights}
    if ecfg.rotations > 1:
        model = RotationAveraged(model, ecfg.rotations)
        name += f" +rot-avg {ecfg.rotations}"
        info = info | {"rotations": ecfg.rotations}
    if ecfg.ensemble or ecfg.class_models:
        info = info | {"member_seconds": seconds}
    return model, name, info


def _member(path: str, info: dict[str, Any], dataset: str, seconds: dict[str, float]) -> tuple[Any, dict[str, Any]]:
    """A further checkpoint of a combination and its hyper-parameters, refused unless windowed as ``info``'s: the
    members share one data; its training seconds, where its run recorded them, go into ``seconds`` (checkpoint ->
    seconds)."""
    from ust_bench.bench.inventory import check_checkpoint
    from ust_bench.bench.runner import load_predictor

    spec = get_dataset(dataset).spec
    check_checkpoint(Path(path), dataset)
    net, _, net_info = load_predictor(Path(path), None, spec.hist_steps, spec.fut_steps)
    if _windowing(net_info["hparams"]) != _windowing(info["hparams"]):
        raise ValueError(f"{path}: windowed differently from {info['checkpoint']}; a combination shares its data")
    if net_info.get("train_seconds"):
        seconds[net_info["checkpoint"]] = net_info["train_seconds"]
    return net, net_info["hparams"]


def _other_sizes(own: dict[str, Any], members: list[dict[str, Any]]) -> dict[str, Any]:
    """The network sizes of ``members`` (hyper-parameters) that differ from ``own``'s: size -> the members' value,
    or their sorted values where they disagree."""
    out: dict[str, Any] = {}
    for key in SIZE_FIELDS:
        default = getattr(TrainConfig, key)
        values = sorted({hp.get(key, default) for hp in members})
        if values != [own.get(key, default)]:
            out[key] = values[0] if len(values) == 1 else values
    return out


def _windowing(hp: dict[str, Any]) -> tuple[Any, ...]:
    return (*recorded_windowing(hp), hp.get("fold") or "")


def content_key(*files: Path) -> str:
    """A data identity from file contents (the official test input and its ground truth): 16 hex digits."""
    h = hashlib.sha256()
    for f in files:
        for p in sorted(Path(f).rglob("*")) if Path(f).is_dir() else [Path(f)]:
            if p.is_file():
                h.update(p.name.encode())
                h.update(p.read_bytes())
    return h.hexdigest()[:16]


def score(
    ecfg: EvalConfig,
    *,
    checkpoint: Path | None = None,
    baseline: str | None = None,
    raw: list[Path] | None = None,
    data: Path | None = None,
    map_dir: Path | None = None,
    gt: Path | None = None,
    considered: Path | None = None,
    prepare: Prepare = prepare_only,
    note: Note = _silent,
    extra: dict[str, Any] | None = None,
    submissions: Path | None = None,
    reuse: PointSetDataModule | None = None,
    val_raw: list[Path] | None = None,
) -> Score:
    """Score a checkpoint or a baseline on ``ecfg.split`` of the data (windowed as the checkpoint was trained), or,
    with ``gt``, on the test input ``raw`` through the submission files and the official file scorer (split
    ``test``; the submission goes under ``submissions``, default ``results/submissions``, and is kept so that the
    row can be scored again); appends its record when ``ecfg.record``. ``extra`` adds fields to the record;
    ``reuse`` is a datamodule to score on when it is windowed as the checkpoint needs (the training run's);
    ``val_raw`` the separate validation source that ``--split heldout`` scores.

    Raises:
        ValueError: a fitted baseline asked to score a test input alone, an empty split, and the like.
    """
    dataset = ecfg.dataset
    spec = get_dataset(dataset).spec
    model, name, info, dm = predictor_with_data(
        dataset, checkpoint, baseline, raw, data, map_dir, fold=ecfg.fold,
        reuse=reuse if ecfg.split not in ("train", "all") else None,  # a training datamodule augments its train split
        val_raw=val_raw,
    )  # fmt: skip
    model, name, info = combine(model, name, info, ecfg)
    submission = None
    if gt is not None and val_raw:
        raise ValueError("--gt scores the test input in --raw: it takes no --val-raw")
    if gt is not None:
        if raw is None:
            raise ValueError("--gt scores the test input: give it with --raw")
        if hasattr(model, "fit"):
            raise ValueError(f"{name} needs a training split to fit; it cannot score a test input alone")
        slug = re.sub(r"[^A-Za-z0-9_.-]+", "_", name)
        root = submissions or paths.results_root() / "submissions"
        submission = root / f"{spec.name}-{slug}-{time.strftime('%Y%m%d-%H%M%S')}"
        values, count = score_submission(model, dm, raw[0] if len(raw) == 1 else list(raw), gt, submission, considered)
        note(f"submission written to {submission}")
        split, info, key = "test", info | {"gt": str(gt), "submission": str(submission)}, content_key(*raw, gt)
    else:
        if ecfg.split == HELDOUT and raw is not None and not val_raw:
            raise ValueError(f"--split {HELDOUT} scores a separate validation source: give it with --val-raw")
        if raw is not None:
            prepare(dm)
        dm.setup()
        names = list(ecfg.metrics) or list(spec.metrics)
        if hasattr(model, "fit"):  # nearest neighbour: its training set is the train split of the same data
            model.fit(dm.loader("train", batch_size=ecfg.batch_size))
        values, count = evaluate(model, dm.loader(ecfg.split, batch_size=ecfg.batch_size), names)
        if count == 0 and ecfg.fold is not None:
            raise ValueError(f"fold {dm.fold}: no {ecfg.split} samples (are its scene files among --raw?)")
        split, key = split_label(dm.fold if spec.folds else None, ecfg.split), str(dm.manifest.get("key", ""))
    label, short = data_labels(raw, data, val_raw, ecfg.split)
    record = make_record(
        dataset, name, split, label, short, values, count, info, data_key=key, **(extra or {})
    )  # fmt: skip
    if ecfg.record:
        record = append_record(record)
    return Score(name, split, values, count, info, record, submission)


def score_folds(
    ecfg: EvalConfig,
    split: str,
    *,
    checkpoint: Path | None = None,
    baseline: str | None = None,
    raw: list[Path] | None = None,
    data: Path | None = None,
    prepare: Prepare = prepare_only,
) -> tuple[list[Score], dict[str, Any] | None]:
    """``eval`` on a dataset with folds: ``--split <fold>`` (its test scene), ``--split all-folds`` (every fold, and
    their mean: Social-GAN's AVG), or ``--fold F --split train|val|test``. A checkpoint is only scored on the fold it
    was trained on; for several folds ``checkpoint`` is the folds' run directory (``<dir>/<fold>/checkpoints``).

    Returns:
        (one score per fold, the folds' mean row or None for one fold).
    """
    spec = get_dataset(ecfg.dataset).spec
    runs = fold_runs(spec, split, ecfg.fold)
    if len(runs) > 1 and data is not None:
        raise ValueError(f"--split {split} prepares every fold: give --raw")
    scores = []
    for f, s in runs:
        ckpt = checkpoint
        if checkpoint is not None and checkpoint.is_dir():
            ckpt = fold_checkpoint(checkpoint, f) if f is not None else checkpoint
        elif checkpoint is not None and len(runs) > 1:
            raise ValueError(f"--split {split} needs a checkpoint per fold: give their run directory")
        one = dataclasses.replace(ecfg, split=s, fold=f)
        scores.append(score(one, checkpoint=ckpt, baseline=baseline, raw=raw, data=data, prepare=prepare))
    from ust_bench.bench.records import shape_metrics

    mean = None
    if len(scores) > 1:
        mean = fold_mean([shape_metrics(sc.values, spec) | {"count": sc.count} for sc in scores])
    return scores, mean


def train_folds(
    cfg: TrainConfig,
    raw: list[Path],
    *,
    out: Path | None = None,
    progress: bool = True,
    prepare: Prepare = prepare_only,
    note: Note = _silent,
) -> tuple[list[Score], dict[str, Any] | None]:
    """``train --fold all-folds``: every fold under ``<out>/<fold>`` (a finished fold kept, an interrupted one
    resumed), then each fold's best-on-validation checkpoint scored once on its test scene.

    Raises:
        ValueError: the dataset has no folds.
    """
    spec = get_dataset(cfg.dataset).spec
    if not spec.folds:
        raise ValueError(f"{spec.name} has no folds")
    base = out or paths.runs_root() / run_name(cfg)
    for fold in spec.folds:
        run_dir = base / fold
        if finished(run_dir):
            note(f"fold {fold}: already trained ({run_dir}), kept")
            continue
        note(f"fold {fold}: {'resuming' if interrupted(run_dir) else 'training'} in {run_dir}")
        fit(dataclasses.replace(cfg, fold=fold), raw, None, out=run_dir, resume=None, progress=progress,
            prepare=prepare, note=note)  # fmt: skip
    for fold in spec.folds:  # fail before scoring anything if a fold has no checkpoint
        fold_checkpoint(base, fold)
    return score_folds(resolve_eval(cfg.dataset), ALL_FOLDS, checkpoint=base, raw=raw, prepare=prepare)


#: The file ``train --combination`` writes in its directory: each member's checkpoint and the rotations.
COMBINATION_FILE: Final = "combination.json"


def combination_dir(cfg: TrainConfig) -> Path:
    """``runs/<dataset>-combination[-final-fit]`` under the home."""
    return paths.runs_root() / (f"{cfg.dataset}-combination" + ("-final-fit" if cfg.final_fit else ""))


def train_combination(
    cfg: TrainConfig,
    raw: list[Path] | Path | None,
    data: Path | None = None,
    *,
    out: Path | None = None,
    map_dir: Path | None = None,
    progress: bool = True,
    prepare: Prepare = prepare_only,
    note: Note = _silent,
) -> Path:
    """``train --combination``: every run of the dataset's :class:`~ust_bench.data.entry.Combination` under
    ``<out>/<member>`` (``cfg`` with the member's seed and settings; a finished member kept, an interrupted one
    resumed), then ``<out>/combination.json`` (written last, atomically), which names each member's checkpoint:
    the best on validation, or a final fit's last epoch. Returns that file.

    Raises:
        ValueError: the dataset has no combination, or ``cfg`` has a fold.
    """
    comb = get_dataset(cfg.dataset).combination
    if comb is None:
        raise ValueError(f"{cfg.dataset} has no combination: its chosen prediction is one model (train it alone)")
    if cfg.fold is not None:
        raise ValueError("--combination trains on the whole training data: give no --fold")
    base = out or combination_dir(cfg)
    members = comb.members()
    best: dict[str, str] = {}
    for i, (name, seed, settings) in enumerate(members, 1):
        run_dir = base / name
        member = dataclasses.replace(cfg, seed=seed, **settings)
        if finished(run_dir):
            _check_kept(run_dir, member)
            note(f"member {i}/{len(members)} {name}: kept (finished before) in {run_dir}")
            result = finished_result(run_dir)
        else:
            note(f"member {i}/{len(members)} {name}: {'resuming' if interrupted(run_dir) else 'training'} in {run_dir}")
            result, _, _ = fit(member, raw, data, out=run_dir, map_dir=map_dir, resume=None, progress=progress,
                               prepare=prepare, note=note)  # fmt: skip
        best[name] = f"{name}/checkpoints/{Path(result.best).name}"  # relative: the folder may move
    general = [best[name] for name in comb.general_members()]
    written = {
        "dataset": cfg.dataset,
        "final_fit": cfg.final_fit,
        "checkpoint": general[0],
        "ensemble": general[1:],
        "class_models": {cls: [best[name] for name in names] for cls, names in comb.class_members().items()},
        "rotations": comb.rotations,
    }
    path = base / COMBINATION_FILE
    atomic_write_text(path, json.dumps(written, indent=2) + "\n")
    return path


def _check_kept(run_dir: Path, cfg: TrainConfig) -> None:
    """Refuse a finished run directory that was trained with other settings than the member it stands for."""
    trained = json.loads((run_dir / "run.json").read_text()).get("config", {})
    for key, value in cfg.to_dict().items():
        if key not in HARDWARE_FIELDS and trained.get(key) != value:  # where it trained may differ
            raise ValueError(
                f"{run_dir}: trained with {key}={trained.get(key)!r}, not this combination's {value!r}; "
                "give another --out or the same settings"
            )


@dataclass(frozen=True)
class CombinationArgs:
    """A written combination as ``eval``/``predict`` options: ``--checkpoint``, ``--ensemble``, ``--class-model``
    (``CLASS=CKPT,CKPT``) and ``--rotations``, with absolute checkpoint paths."""

    checkpoint: Path
    ensemble: list[Path]
    class_models: list[str]
    rotations: int


def read_combination(path: Path, dataset: str) -> CombinationArgs:
    """The combination ``train --combination`` wrote (its ``combination.json``, or the directory that holds it).

    Raises:
        FileNotFoundError: no such file, or a member checkpoint missing.
        ValueError: not a combination file of ``dataset``.
    """
    file = path / COMBINATION_FILE if path.is_dir() else path
    if not file.is_file():
        raise FileNotFoundError(f"{file}: no combination here (train --combination writes it)")
    try:
        c = json.loads(file.read_text())
        found = c["dataset"]
        members = {"checkpoint": c["checkpoint"], "ensemble": list(c["ensemble"]), "rotations": int(c["rotations"])}
        classes = {str(k): list(v) for k, v in dict(c["class_models"]).items()}
    except (json.JSONDecodeError, KeyError, TypeError, ValueError) as e:
        raise ValueError(f"{file}: not a combination file ({type(e).__name__}: {e})") from None
    if found != dataset:
        raise ValueError(f"{file}: a combination of {found!r}, not of {dataset!r}")

    def at(rel: str) -> Path:
        p = file.parent / rel
        if not p.is_file():
            raise FileNotFoundError(f"{file}: member checkpoint {p} is missing")
        return p

    return CombinationArgs(
        checkpoint=at(members["checkpoint"]),
        ensemble=[at(r) for r in members["ensemble"]],
        class_models=[f"{cls}=" + ",".join(str(at(r)) for r in rels) for cls, rels in classes.items()],
        rotations=members["rotations"],
    )


def train_and_score(
    cfg: TrainConfig,
    raw: list[Path] | Path | None,
    data: Path | None,
    run_dir: Path,
    *,
    splits: tuple[str, ...] = ("val",),
    map_dir: Path | None = None,
    val_raw: list[Path] | None = None,
    record: bool = False,
    extra: dict[str, Any] | None = None,
    prepare: Prepare = prepare_only,
    note: Note = _silent,
) -> list[dict[str, Any]]:
    """Train one run (a finished one reused, an interrupted one resumed) and score its best checkpoint on each of
    ``splits`` (``heldout``: the separate validation source ``val_raw``); returns the result records, one per split
    in order (appended only when ``record``), each with the run's seed, epochs, training seconds and machine."""
    from ust_bench.bench.records import cpu_model

    result, cfg, dm = fit(cfg, raw, data, out=run_dir, map_dir=map_dir, resume=None, progress=False,
                          prepare=prepare, note=note, val_raw=val_raw)  # fmt: skip
    raw_list = [raw] if isinstance(raw, Path) else raw
    fields = {
        "seed": cfg.seed,
        "epochs": cfg.epochs,
        "train_seconds": round(result.seconds, 1),
        "machine": cpu_model(),
        **dict(extra or {}),
    }
    return [
        score(
            resolve_eval(cfg.dataset, split=split, record=record),
            checkpoint=result.best,
            raw=raw_list,
            data=data,
            map_dir=map_dir,
            prepare=prepare,
            reuse=dm,
            extra=fields,
            val_raw=val_raw,
        ).record
        for split in splits
    ]
