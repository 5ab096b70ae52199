"""The ``ust-bench`` command line (Typer). Commands parse, call the library (``ust_bench.bench``), and render.

Start-up imports no torch, Lightning or numpy: the Enums are built from the light registries
(``ust_bench.datasets.DATASETS``, ``ust_bench.registry``), and each command imports what it needs when it runs.
"""

from __future__ import annotations

import enum
import sys
import time
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.console import Console
from rich.markup import escape
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

from ust_bench import paths, registry
from ust_bench.bench.ablate import ABLATIONS
from ust_bench.config import DemoConfig, EvalConfig
from ust_bench.data.spec import HELDOUT
from ust_bench.datasets import DATASETS
from ust_bench.errors import InputError

app = typer.Typer(add_completion=False, no_args_is_help=True, help="UST trajectory-prediction benchmark.")
console = Console(stderr=True, soft_wrap=True)  # a path in a message is never cut in two
stdout = Console() if sys.stdout.isatty() else Console(width=180)  # pipes and logs get whole tables

# str Enums built from the registries, so the CLI cannot drift from the code.
DatasetName = enum.Enum("DatasetName", {k: k for k in DATASETS}, type=str)
DecoderName = enum.Enum("DecoderName", {k: k for k in registry.DECODERS}, type=str)
NetworkName = enum.Enum("NetworkName", {k: k for k in registry.NETWORKS}, type=str)
BaselineName = enum.Enum("BaselineName", {k: k for k, (_, t) in registry.BASELINES.items() if not t}, type=str)
MetricName = enum.Enum("MetricName", {k: k for k in registry.METRICS}, type=str)
ExportFormat = enum.Enum("ExportFormat", {k: k for k in registry.EXPORT_FORMATS}, type=str)
AblationName = enum.Enum("AblationName", {k: k for k in ABLATIONS}, type=str)
DecOutput = enum.Enum("DecOutput", {k: k for k in registry.DEC_OUTPUTS}, type=str)
Schedule = enum.Enum("Schedule", {k: k for k in registry.SCHEDULES}, type=str)
#: Datasets whose leaderboard has an official file scorer (``score``).
ScoreFormat = enum.Enum(
    "ScoreFormat", {k: k for k, e in DATASETS.items() if e.leaderboard and e.leaderboard.score}, type=str
)


def _who(has: Any) -> str:
    """The registry datasets for which ``has(entry)`` holds, for help texts (the CLI names no dataset itself)."""
    return "/".join(k for k, e in DATASETS.items() if has(e)) or "none"


_MAP_DATASETS = _who(lambda e: e.maps is not None and e.maps.needs_dir)
_FT_DATASETS = _who(lambda e: e.store.context_unit == "ft")
_CONTEXT_HELP = f"neighbour range (m; {_FT_DATASETS}: ft, as its protocol states it)"


def _scorer_help(option: str, what: str) -> str:
    return f"{_who(lambda e: e.leaderboard is not None and option in e.leaderboard.score_options)}: {what}"


RawOpt = Annotated[list[Path] | None, typer.Option("--raw", help="raw directory, archive or files (repeatable)")]
MapOpt = Annotated[Path | None, typer.Option("--map-dir", help=f"{_MAP_DATASETS}: directory of the lane-map files")]
DataOpt = Annotated[Path | None, typer.Option("--data", help="a prepared dataset directory")]
ValRawOpt = Annotated[
    list[Path] | None,
    typer.Option(
        "--val-raw",
        help="a separate validation source (repeatable), prepared whole as the heldout split: never trained or "
        "validated on; --split heldout scores it",
    ),
]
_FOLD_DATASETS = _who(lambda e: bool(e.spec.folds))
FoldOpt = Annotated[
    str | None, typer.Option(help=f"{_FOLD_DATASETS}: the cross-validation fold (its test scene is held out)")
]
CheckpointOpt = Annotated[
    Path | None, typer.Option(help="a trained checkpoint, or a run directory (its best checkpoint)")
]
EnsembleOpt = Annotated[
    list[Path] | None,
    typer.Option("--ensemble", help="further checkpoints averaged with --checkpoint's prediction (repeatable)"),
]
RotationsOpt = Annotated[int, typer.Option(min=1, help="test-time rotation averaging over this many angles (1: off)")]
ClassModelOpt = Annotated[
    list[str] | None,
    typer.Option(
        "--class-model",
        help="CLASS=CKPT[,CKPT...]: that metric class's objects are predicted by CKPT (several: their seed "
        "ensemble); repeatable; e.g. pedestrian=RUN, the paper's separate pedestrian model",
    ),
]
CombinationOpt = Annotated[
    Path | None,
    typer.Option(
        "--combination",
        help="the combination.json of train --combination (or its directory): its checkpoints, class models and "
        "rotations, in place of --checkpoint, --ensemble, --class-model and --rotations",
    ),
]
GtOpt = Annotated[
    Path | None, typer.Option(help="score --raw (the test input) against this ground truth, official scorer")
]
ConsideredOpt = Annotated[Path | None, typer.Option(help=_scorer_help("considered", "with --gt, considered objects"))]
#: What a command reports as a one-line error (exit 2) instead of a traceback.
USER_ERRORS = (InputError, FileNotFoundError, FileExistsError, KeyError, ValueError)


def _version(value: bool) -> None:
    if value:
        from ust_bench import __version__

        print(f"ust-bench {__version__}")
        raise typer.Exit(0)


@app.callback()
def root(
    version: Annotated[
        bool, typer.Option("--version", callback=_version, is_eager=True, help="print the version and exit")
    ] = False,
) -> None:
    """UST trajectory-prediction benchmark: prepare, train, eval, robustness, compare, predict, export, score,
    explain, ablate, reproduce, table, plot, demo, runs, info."""


def dumps(obj: object) -> str:
    """Strict JSON: NaN (an empty metric class) becomes null."""
    import json
    import math

    def clean(v: object) -> object:
        if isinstance(v, float) and not math.isfinite(v):
            return None
        if isinstance(v, dict):
            return {k: clean(x) for k, x in v.items()}
        if isinstance(v, list):
            return [clean(x) for x in v]
        return v

    return json.dumps(clean(obj), allow_nan=False)


def _error_line(message: str) -> None:
    """``error: <message>`` as exactly one line on stderr, whatever the terminal width or pipe."""
    one_line = " ".join(str(message).split())
    sys.stderr.write(f"error: {one_line}\n")
    sys.stderr.flush()


def fail(message: str, code: int = 2) -> None:
    """Print the one-line error and exit with ``code`` (2: a user error)."""
    _error_line(message)
    raise typer.Exit(code)


def _message(e: BaseException) -> str:
    """The user-facing text of an error: a KeyError's own message (not its repr), else ``str(e)``."""
    if isinstance(e, KeyError) and e.args:
        return str(e.args[0])
    return str(e) or type(e).__name__


def _progress() -> Progress:
    return Progress(
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        TextColumn("{task.fields[file]}"),
        console=console,
        transient=True,  # no half-drawn bar stays behind an error; results follow on stdout
        disable=not console.is_terminal,  # a pipe or a log gets no bar (it would leave an empty line)
    )


def prepare_with_progress(dm: Any, show: bool = False) -> tuple[Path, dict, bool, float]:
    """Run the datamodule's prepare with a progress bar; returns (dir, manifest, reused, seconds).

    Args:
        dm: a :class:`~ust_bench.data.datamodule.PointSetDataModule`.
        show: also print the manifest summary.
    """
    t0 = time.perf_counter()
    n_files = sum(len(v) for v in dm.splits().values())
    with _progress() as bar:
        task = bar.add_task(f"prepare {dm.spec.name}", total=n_files, file="")

        def tick(path: Path) -> None:
            bar.update(task, advance=1, file=path.name)

        directory, manifest, reused = dm.prepare(progress=tick)
        if reused:
            bar.update(task, completed=n_files, file="(cached)")
    seconds = time.perf_counter() - t0
    if show:
        render_manifest(manifest, directory, reused, seconds)
    return directory, manifest, reused, seconds


@app.command("prepare")
def prepare_cmd(
    dataset: Annotated[DatasetName, typer.Argument(help="dataset to prepare")],
    raw: Annotated[list[Path], typer.Option("--raw", help="raw directory, archive or files (repeat for several)")],
    out_dir: Annotated[Path | None, typer.Option("--out", help="cache root (default: $UST_BENCH_CACHE)")] = None,
    context_range: Annotated[float | None, typer.Option(help=_CONTEXT_HELP)] = None,
    align_heading: Annotated[bool, typer.Option(help="rotate samples to the target's heading")] = False,
    max_neighbours: Annotated[
        int | None, typer.Option(min=0, help="only the N agents nearest the target are context (default: all)")
    ] = None,
    map_dir: MapOpt = None,
    fold: FoldOpt = None,
    val_raw: ValRawOpt = None,
    workers: Annotated[
        int | None,
        typer.Option(
            "--workers",
            min=1,
            help="processes converting raw files (default: every core; ngsim: one, its parser is threaded); "
            "the output is the same for any number",
        ),
    ] = None,
) -> None:
    """Convert raw files (a directory, an archive or files) into the prepared cache and print a summary."""
    from ust_bench.bench.runner import make_datamodule

    try:
        dm = make_datamodule(
            dataset.value,
            raw,
            None,
            context_range=context_range,
            align_heading=align_heading,
            max_neighbours=max_neighbours,
            cache=out_dir,
            map_dir=map_dir,
            fold=fold,
            workers=workers,
            val_raw=val_raw,
        )
        prepare_with_progress(dm, show=True)
    except USER_ERRORS as e:
        fail(_message(e))


def render_manifest(manifest: dict, directory: Path, reused: bool, seconds: float) -> None:
    tot = manifest["totals"]
    title = f"{manifest['dataset']} -> {directory}" + (" (already prepared: no-op)" if reused else "")
    t = Table(title=title)
    for col in ("split", "files", "samples", "points/sample", "car", "truck", "pedestrian", "cyclist", "unknown"):
        t.add_column(col, justify="right" if col != "split" else "left")
    for split, st in manifest["splits"].items():
        pt = st["per_type"]
        t.add_row(
            split,
            str(st["files"]),
            f"{st['samples']:,}",
            "per batch" if st["points"] is None else f"{st['points'] / max(st['samples'], 1):.1f}",
            *(f"{pt.get(k, 0):,}" for k in ("car", "truck", "pedestrian", "cyclist", "unknown")),
        )
    stdout.print(t)
    skipped = manifest.get("skipped") or {}
    stdout.print(
        f"files {tot['files']}, rows {tot['rows']:,}, frames {tot['frames']:,}, agents {tot['agents']:,}; "
        + (f"skipped {sum(skipped.values())} ({skipped}); " if skipped else "")
        + f"{seconds:.2f} s"
    )
    if not DATASETS[manifest["dataset"]].store.stores_points:
        stdout.print(
            "point sets are cut per batch from the stored rows, with the context box of train/eval "
            "(--context-range): one prepared directory serves UST and UST-180"
        )


# ---------------------------------------------------------------------------------------------------------------
# train / eval / predict
# ---------------------------------------------------------------------------------------------------------------


def _default(name: str) -> str:
    """``default: the dataset's recipe, else <the code's default>`` for a train option's help."""
    from ust_bench.config import TrainConfig

    value = getattr(TrainConfig, name)
    fallback = "the dataset's own" if value is None else value
    return f"default: the dataset's recipe, else {fallback}"


def _opt(name: str, text: str, **kw: Any) -> Any:
    return typer.Option(help=f"{text} ({_default(name)})", show_default=False, **kw)


@app.command("train")
def train_cmd(
    dataset: Annotated[DatasetName, typer.Argument()],
    raw: RawOpt = None,
    data: DataOpt = None,
    map_dir: MapOpt = None,
    val_raw: ValRawOpt = None,
    decoder: Annotated[DecoderName | None, _opt("decoder", "UST decoder")] = None,
    network: Annotated[NetworkName | None, _opt("network", "ust, or a trainable baseline")] = None,
    epochs: Annotated[int | None, _opt("epochs", "epochs (paper: 50)", min=1)] = None,
    batch_size: Annotated[int | None, _opt("batch_size", "batch size (paper: 128)", min=1)] = None,
    lr: Annotated[float | None, _opt("lr", "Adam learning rate (paper: 3e-4)")] = None,
    seed: Annotated[int | None, _opt("seed", "seeds the model, the data order and the augmentation")] = None,
    out: Annotated[
        Path | None,
        typer.Option(
            "--out", help="run directory (default: runs/<dataset>-<network>-<decoder>-s<seed> under the home)"
        ),
    ] = None,  # fmt: skip
    resume: Annotated[bool, typer.Option(help="continue the run in --out from its last checkpoint")] = False,
    devices: Annotated[str | None, _opt("devices", "Lightning devices")] = None,
    num_nodes: Annotated[int | None, _opt("num_nodes", "Lightning num_nodes")] = None,
    strategy: Annotated[str | None, _opt("strategy", "Lightning strategy (auto, ddp, ...)")] = None,
    context_range: Annotated[float | None, _opt("context_range", _CONTEXT_HELP)] = None,
    align_heading: Annotated[bool | None, _opt("align_heading", "heading-aligned target frame")] = None,
    max_neighbours: Annotated[
        int | None, _opt("max_neighbours", "only the N agents nearest the target are context", min=0)
    ] = None,
    augment_rotation: Annotated[bool | None, _opt("augment_rotation", "random-rotation augmentation")] = None,
    target_branch: Annotated[bool | None, _opt("target_branch", "pool the target's own points separately too")] = None,
    context_dropout: Annotated[float | None, _opt("context_dropout", "dropout on the pooled context")] = None,
    context_gate: Annotated[
        bool | None, _opt("context_gate", "scale the scene context by a learned gate that starts at 0")
    ] = None,
    dec_output: Annotated[
        DecOutput | None, _opt("dec_output", "decoder output: displacement | residual | position")
    ] = None,
    type_weights: Annotated[str | None, _opt("type_weights", "loss weights: none | wsade | six numbers")] = None,
    schedule: Annotated[Schedule | None, _opt("schedule", "learning-rate schedule: constant | cosine")] = None,
    limit_train_batches: Annotated[
        int | None, typer.Option(min=1, help="batches per epoch (quick runs; default: the whole split)")
    ] = None,
    progress: Annotated[bool, typer.Option(help="show a progress bar (stderr)")] = True,
    fold: Annotated[
        str | None, typer.Option(help=f"{_FOLD_DATASETS}: the fold to train (its test scene held out), or all-folds")
    ] = None,
    num_modes: Annotated[int | None, _opt("num_modes", "K of a stochastic decoder", min=1)] = None,
    features: Annotated[str | None, _opt("features", "point features: xy,t,v,type,id or a subset with xy")] = None,
    iterations: Annotated[int | None, _opt("iterations", "embed-and-pool stages (paper: 2)", min=1)] = None,
    width: Annotated[int | None, _opt("width", "encoder width D (paper: 128)", min=1)] = None,
    n_layers: Annotated[int | None, _opt("n_layers", "Linear-BN-ReLU blocks per stage (paper: 2)", min=1)] = None,
    hidden: Annotated[int | None, _opt("hidden", "decoder LSTM hidden size (paper: 128)", min=1)] = None,
    dec_state: Annotated[bool | None, _opt("dec_state", "feed the target's last state (position, velocity)")] = None,
    augment_drop: Annotated[
        float | None, _opt("augment_drop", "drop each sample's history points at a rate in [0, P]", min=0.0, max=1.0)
    ] = None,
    train_full_tracks: Annotated[
        bool | None, _opt("train_full_tracks", "train also on every other fully observed track (Argoverse)")
    ] = None,
    final_fit: Annotated[
        bool | None, _opt("final_fit", "train on the training and validation files together; keep the last epoch")
    ] = None,
    show_config: Annotated[
        bool, typer.Option("--show-config", help="print the resolved settings and where each comes from; train nothing")
    ] = False,
    combination: Annotated[
        bool,
        typer.Option(
            "--combination",
            help="train every run of the dataset's chosen combination under --out (resumable) and print its "
            "combination.json, which eval/predict --combination take",
        ),
    ] = False,
) -> None:
    """Train UST (or a trainable baseline) with the dataset's recipe and print the checkpoint path.

    Every setting not given comes from the dataset's recipe (chosen on its validation split; docs/results.md),
    else from the code's defaults (``ust_bench.config.TrainConfig``); ``--show-config`` prints what a run would use.
    The checkpoint keeps the resolved settings (``ust-bench info CKPT``).

    ``--final-fit`` is the last step of the selection protocol: once the recipe and the epochs were chosen on the
    validation files, train once more on every training file (train + val) and keep the last epoch; nothing is
    validated, so choose nothing with it.

    ``--fold all-folds`` trains every fold in turn under ``--out/<fold>`` (a finished fold is kept, an interrupted one
    resumed), then scores each fold's best-on-validation checkpoint once on its test scene and prints the folds'
    table with their mean.

    ``--combination`` trains the several runs of the dataset's chosen prediction (ApolloScape: the recipe's general
    models and the paper's separate pedestrian model, docs/results.md) under ``--out/<member>`` (default
    ``runs/<dataset>-combination``), each with its own seed (``--seed`` is refused), a finished member kept and an
    interrupted one resumed; the other options apply to every member.
    """
    from ust_bench.config import resolve_train_sources

    options = {
        "decoder": decoder, "network": network, "epochs": epochs, "batch_size": batch_size, "lr": lr, "seed": seed,
        "devices": devices, "num_nodes": num_nodes, "strategy": strategy, "context_range": context_range,
        "align_heading": align_heading, "max_neighbours": max_neighbours, "augment_rotation": augment_rotation,
        "target_branch": target_branch,
        "context_dropout": context_dropout, "context_gate": context_gate, "dec_output": dec_output,
        "type_weights": type_weights,
        "schedule": schedule, "limit_train_batches": limit_train_batches, "num_modes": num_modes,
        "features": features, "iterations": iterations, "dec_state": dec_state, "augment_drop": augment_drop,
        "train_full_tracks": train_full_tracks, "final_fit": final_fit, "width": width, "n_layers": n_layers,
        "hidden": hidden,
    }  # fmt: skip
    options = {k: (v.value if isinstance(v, enum.Enum) else v) for k, v in options.items()}
    all_folds = fold == "all-folds"
    options["fold"] = None if all_folds else fold
    spec = DATASETS[dataset.value].spec
    try:
        cfg, sources = resolve_train_sources(dataset.value, **options)
    except USER_ERRORS as e:
        fail(_message(e))
    if show_config:
        render_config(cfg.to_dict(), sources)
        return
    if (raw is None) == (data is None):
        fail("give exactly one of --raw or --data")
    if all_folds:
        _train_all_folds(cfg, raw, data, out, progress)
        return
    if combination:
        _train_combination(cfg, raw, data, out, map_dir, progress, seed_given=seed is not None)
        return
    from ust_bench.bench.workflow import fit

    try:
        result, cfg, _ = fit(
            cfg, raw, data, out=out, map_dir=map_dir, resume=resume, progress=progress,
            prepare=prepare_with_progress, note=_note, val_raw=val_raw,
        )  # fmt: skip
    except USER_ERRORS as e:
        fail(_message(e))
    score = "n/a" if result.best_score is None else f"{result.best_score:.4f}"
    kept = "the last epoch kept (final fit)" if cfg.final_fit else f"best val/{spec.primary_metric} {score}"
    console.print(f"trained in {result.seconds:.1f} s; {kept}")
    stdout.print(str(result.best), soft_wrap=True)


def _note(line: str) -> None:
    """A workflow's warning or progress line, on stderr."""
    if line.startswith("warning: "):
        console.print(f"[yellow]warning:[/] {escape(line[len('warning: ') :])}")
    else:
        console.print(escape(line))


def render_config(values: dict[str, Any], sources: dict[str, str]) -> None:
    """The resolved settings, one row each, with where each value comes from (stdout)."""
    entry = DATASETS[values["dataset"]]
    resolved_later = {  # None: resolved against the dataset when the run starts
        "context_range": f"{entry.store.default_context(entry.spec):g} {entry.store.context_unit} (the dataset's)",
        "num_modes": f"{entry.spec.num_modes} (the dataset's)",
        "fold": "-",
        "limit_train_batches": "the whole split",
        "max_neighbours": "every agent in range",
    }
    t = Table(title=f"{entry.name}: resolved settings")
    for col in ("setting", "value", "from"):
        t.add_column(col)
    for k, v in values.items():
        if k != "dataset":
            t.add_row(k, resolved_later.get(k, "-") if v is None else str(v), sources.get(k, ""))
    stdout.print(t)


def _train_all_folds(cfg: Any, raw: list[Path] | None, data: Path | None, out: Path | None, progress: bool) -> None:
    """``train --fold all-folds``: every fold trained (resumable), then each scored once on its test scene."""
    from ust_bench.bench.workflow import train_folds

    if data is not None:
        fail("--fold all-folds prepares every fold: give --raw")
    try:
        scores, mean = train_folds(cfg, raw, out=out, progress=progress, prepare=prepare_with_progress, note=_note)
    except USER_ERRORS as e:
        fail(_message(e))
    _print_folds(cfg.dataset, scores, mean, as_json=False)


def _train_combination(
    cfg: Any, raw: list[Path] | None, data: Path | None, out: Path | None, map_dir: Path | None, progress: bool,
    *, seed_given: bool,
) -> None:  # fmt: skip
    """``train --combination``: every member trained (resumable); prints the combination file's path."""
    from ust_bench.bench.workflow import train_combination

    if seed_given:
        fail("--combination trains each member with its own seed: give no --seed")
    try:
        path = train_combination(cfg, raw, data, out=out, map_dir=map_dir, progress=progress,
                                 prepare=prepare_with_progress, note=_note)  # fmt: skip
    except USER_ERRORS as e:
        fail(_message(e))
    stdout.print(str(path), soft_wrap=True)


def _print_folds(dataset: str, scores: list[Any], mean: dict[str, Any] | None, as_json: bool) -> None:
    """The folds' table (or JSON): one row per fold, and their mean."""
    from ust_bench.bench.records import shape_metrics

    spec = DATASETS[dataset].spec
    shaped = {sc.split: shape_metrics(sc.values, spec) | {"count": sc.count} for sc in scores}
    if mean is not None:
        shaped["avg"] = mean
    if as_json:
        print(dumps(shaped if len(scores) > 1 else shaped[scores[0].split]))
        return
    first = shaped[scores[0].split]
    keys = [k for k in first if not isinstance(first[k], dict)]
    t = Table(title=f"{scores[0].name} on {dataset} (ADE/FDE in m; min_*_20: best of 20)")
    t.add_column("split")
    for k in keys:
        t.add_column(k, justify="right")
    for label, vals in shaped.items():
        t.add_row(label, *(f"{vals[k]:,}" if isinstance(vals[k], int) else f"{vals[k]:.4f}" for k in keys))
    stdout.print(t)


@app.command("eval")
def eval_cmd(
    dataset: Annotated[DatasetName, typer.Argument()],
    checkpoint: CheckpointOpt = None,
    baseline: Annotated[BaselineName | None, typer.Option(help="a parameter-free baseline")] = None,
    raw: RawOpt = None,
    data: DataOpt = None,
    map_dir: MapOpt = None,
    val_raw: ValRawOpt = None,
    split: Annotated[
        str,
        typer.Option(
            help=f"train | val | test | all | heldout (the --val-raw source); {_FOLD_DATASETS}: also a fold (its "
            "test scene) | all-folds"
        ),
    ] = EvalConfig.split,
    fold: FoldOpt = None,
    metric: Annotated[list[MetricName] | None, typer.Option("--metric", help="metrics (repeatable)")] = None,
    as_json: Annotated[bool, typer.Option("--json", help="print one JSON object")] = False,
    batch_size: Annotated[int, typer.Option(min=1)] = EvalConfig.batch_size,
    record: Annotated[bool, typer.Option(help="append a record under results/")] = EvalConfig.record,
    gt: GtOpt = None,
    considered: ConsideredOpt = None,
    ensemble: EnsembleOpt = None,
    rotations: RotationsOpt = EvalConfig.rotations,
    class_model: ClassModelOpt = None,
    combination: CombinationOpt = None,
) -> None:
    """Evaluate a checkpoint or a baseline on a split; prints a table (or JSON) and records the result.

    With ``--gt`` the ``--raw`` files are the test input: the model predicts them, the submission is written (under
    ``results/submissions/``) and scored by the dataset's official file scorer, and the record's split is ``test``.
    """
    from ust_bench.config import resolve_eval

    if combination is not None:
        checkpoint, ensemble, class_model, rotations = _combination_arg(
            combination, dataset.value, checkpoint, baseline, ensemble, class_model, rotations
        )
    if (checkpoint is None) == (baseline is None):
        fail("give exactly one of --checkpoint or --baseline")
    if (raw is None) == (data is None):
        fail("give exactly one of --raw or --data")
    if gt is not None and raw is None:
        fail("--gt scores the test input: give it with --raw")
    spec = DATASETS[dataset.value].spec
    _check_split(spec, split)
    ecfg = resolve_eval(
        dataset.value,
        split=split,
        fold=fold,
        metrics=[m.value for m in metric] if metric else None,
        batch_size=batch_size,
        record=record,
        rotations=rotations,
        ensemble=[str(_checkpoint_arg(p, dataset.value)) for p in ensemble or []],
        class_models=[_class_model_arg(c, dataset.value) for c in class_model or []],
    )
    from ust_bench.bench.workflow import prepare_only

    prep = prepare_only if as_json else prepare_with_progress
    try:
        folds_dir = bool(spec.folds) and checkpoint is not None and checkpoint.is_dir()
        ckpt = checkpoint if folds_dir or checkpoint is None else _checkpoint_arg(checkpoint, dataset.value)
        base = baseline.value if baseline else None
        if spec.folds or split == "all-folds":  # --split <fold> | all-folds, a checkpoint per fold
            from ust_bench.bench.workflow import score_folds

            scores, mean = score_folds(ecfg, split, checkpoint=ckpt, baseline=base, raw=raw, data=data, prepare=prep)
            _print_folds(dataset.value, scores, mean, as_json)
            return
        from ust_bench.bench.workflow import score

        sc = score(ecfg, checkpoint=ckpt, baseline=base, raw=raw, data=data, map_dir=map_dir, gt=gt,
                   considered=considered, prepare=prep, note=_note, val_raw=val_raw)  # fmt: skip
    except USER_ERRORS as e:
        fail(_message(e))
    from ust_bench.bench.records import shape_metrics

    if as_json:
        print(dumps(shape_metrics(sc.values, spec) | {"count": sc.count}))
        return
    t = Table(title=f"{sc.name} on {dataset.value} {sc.split} ({sc.count:,} samples)")
    t.add_column("metric")
    t.add_column("value", justify="right")
    for k, v in sc.values.items():
        t.add_row(k, ", ".join(f"{x:.3f}" for x in v) if isinstance(v, list) else f"{v:.4f}")
    stdout.print(t)


def _check_split(spec: Any, split: str) -> None:
    """Refuse an unknown ``--split`` before any data is read."""
    valid = ["train", "val", "test", "all", HELDOUT, *spec.folds, *(["all-folds"] if spec.folds else [])]
    if split == "all-folds" and not spec.folds:
        fail(f"{spec.name} has no folds; --split all-folds needs a dataset with folds")
    if split not in valid:
        fail(f"unknown split {split!r} of {spec.name}; valid: {', '.join(valid)}")


def _combination_arg(
    path: Path, dataset: str, checkpoint: Path | None, baseline: Any, ensemble: list[Path] | None,
    class_model: list[str] | None, rotations: int,
) -> tuple[Path, list[Path], list[str], int]:  # fmt: skip
    """``--combination``: the written combination's (checkpoint, ensemble, class models, rotations), refused beside
    any of the options it replaces."""
    from ust_bench.bench.workflow import read_combination

    given = [o for o, v in (("--checkpoint", checkpoint), ("--baseline", baseline), ("--ensemble", ensemble),
                            ("--class-model", class_model), ("--rotations", rotations != 1 or None)) if v]  # fmt: skip
    if given:
        fail(f"--combination names its models and rotations: give no {', '.join(given)}")
    try:
        c = read_combination(path, dataset)
    except USER_ERRORS as e:
        fail(_message(e))
    return c.checkpoint, c.ensemble, c.class_models, c.rotations


def _class_model_arg(pair: str, dataset: str) -> str:
    """``--class-model CLASS=CKPT`` with CKPT resolved and checked (:func:`_checkpoint_arg`); the class is checked
    against the dataset's metric classes when the combination is built."""
    cls, sep, paths = pair.partition("=")
    if not sep or not paths:
        fail(f"--class-model {pair!r}: give CLASS=CKPT, e.g. pedestrian=runs/ped")
    return f"{cls}=" + ",".join(str(_checkpoint_arg(Path(p), dataset)) for p in paths.split(","))


def _checkpoint_arg(path: Path, dataset: str) -> Path:
    """``--checkpoint``: a checkpoint file, or a run directory (its best checkpoint, said on stderr); checked to be a
    checkpoint of ``dataset`` before any data is read."""
    from ust_bench.bench.inventory import check_checkpoint, resolve_checkpoint

    resolved = resolve_checkpoint(path)
    if resolved != path:
        console.print(f"{path} is a run directory: using {resolved}")
    check_checkpoint(resolved, dataset)
    return resolved


def _levels(option: str, text: str | None) -> list[float] | None:
    """``--drops``/``--jitters``: comma-separated numbers ("" for none), or None for the library's defaults."""
    if text is None:
        return None
    try:
        return [float(x) for x in text.split(",") if x.strip()]
    except ValueError:
        fail(f"{option} takes comma-separated numbers, got {text!r}")


@app.command("robustness")
def robustness_cmd(
    dataset: Annotated[DatasetName, typer.Argument()],
    checkpoint: CheckpointOpt = None,
    baseline: Annotated[BaselineName | None, typer.Option(help="a parameter-free baseline")] = None,
    raw: RawOpt = None,
    data: DataOpt = None,
    map_dir: MapOpt = None,
    split: Annotated[str, typer.Option(help="the split scored: val | test | ... (with --gt: the test input)")] = "val",
    fold: FoldOpt = None,
    drops: Annotated[
        str | None, typer.Option(help="comma-separated drop rates in [0, 1] (default 0,0.1,0.2,0.3,0.5; '' none)")
    ] = None,
    jitters: Annotated[
        str | None,
        typer.Option(help="comma-separated time-stamp jitters, fractions of a step in [0, 0.5) (default 0,...,0.4)"),
    ] = None,
    seed: Annotated[int, typer.Option(help="seed of the perturbations (same seed: same perturbed samples)")] = 0,
    metric: Annotated[
        MetricName | None, typer.Option(help="the metric drawn and tabled (default: the dataset's primary)")
    ] = None,
    figure: Annotated[
        Path | None, typer.Option("--figure", help="PNG of the metric against the level, one line per model")
    ] = None,
    as_json: Annotated[bool, typer.Option("--json", help="print one JSON object")] = False,
    batch_size: Annotated[int, typer.Option()] = 256,
    record: Annotated[bool, typer.Option(help="append the records under results/robustness/")] = True,
    gt: GtOpt = None,
    considered: ConsideredOpt = None,
    val_raw: ValRawOpt = None,
) -> None:
    """Score a model on the same samples with missing (--drops) and time-jittered (--jitters) history observations.

    One record per level goes to ``results/robustness/<dataset>.jsonl`` (never into the paper tables). ``--figure``
    draws every model recorded there for the same split, data and seed (this run's records only with
    ``--no-record``).
    """
    from ust_bench.bench.records import shape_metrics
    from ust_bench.bench.robustness import plot_robustness, robustness_records, run_robustness

    if (checkpoint is None) == (baseline is None):
        fail("give exactly one of --checkpoint or --baseline")
    if (raw is None) == (data is None):
        fail("give exactly one of --raw or --data")
    if gt is not None and raw is None:
        fail("--gt scores the test input: give it with --raw")
    spec = DATASETS[dataset.value].spec
    shown = metric.value if metric else spec.primary_metric
    names = list(dict.fromkeys([*spec.metrics, shown]))
    levels = {}  # only the options given: the library holds the default levels
    for key, option, text in (("drops", "--drops", drops), ("jitters", "--jitters", jitters)):
        if (parsed := _levels(option, text)) is not None:
            levels[key] = parsed
    if levels.get("drops") == [] and levels.get("jitters") == []:
        fail("no level to score: give --drops or --jitters")

    def progress(rec: dict) -> None:
        if not as_json:
            value = rec["metrics"].get(shown)
            console.print(
                f"{rec['perturbation']} {rec['level']:g}: {shown} " + ("-" if value is None else f"{value:.4f}")
            )

    try:
        if checkpoint is not None:
            checkpoint = _checkpoint_arg(checkpoint, dataset.value)
        records = run_robustness(
            dataset.value,
            checkpoint=checkpoint,
            baseline=baseline.value if baseline else None,
            raw=raw,
            data=data,
            split=split,
            seed=seed,
            metrics=names,
            batch_size=batch_size,
            map_dir=map_dir,
            fold=fold,
            gt=gt,
            considered=considered,
            record=record,
            on_level=progress,
            prepare=None if as_json else prepare_with_progress,
            val_raw=val_raw,
            **levels,
        )
        if figure is not None:
            drawn = records
            if record:  # every model scored on the same samples
                drawn = robustness_records(
                    dataset.value, split=records[0]["split"], data=records[0]["data"], perturb_seed=seed
                )
            path = plot_robustness(drawn, figure, metric=shown)
            console.print(f"figure written to {path}")
    except USER_ERRORS as e:
        fail(_message(e))
    if as_json:
        out: dict = {}
        for r in records:
            out.setdefault(r["perturbation"], {})[f"{r['level']:g}"] = shape_metrics(r["metrics"], spec) | {
                "count": r["count"]
            }
        print(dumps(out))
        return
    first = records[0]
    t = Table(title=f"{first['model']} on {dataset.value} {first['split']} ({first['count']:,} samples, seed {seed})")
    for col in ("perturbation", "level", shown, f"Δ {shown}"):
        t.add_column(col, justify="left" if col == "perturbation" else "right")
    base = {r["perturbation"]: r["metrics"].get(shown) for r in records if r["level"] == 0}
    for r in records:
        v, b = r["metrics"].get(shown), base.get(r["perturbation"])
        delta = "" if b is None or v is None else f"{v - b:+.4f}"
        t.add_row(r["perturbation"], f"{r['level']:g}", "-" if v is None else f"{v:.4f}", delta)
    stdout.print(t)


@app.command("predict")
def predict_cmd(
    dataset: Annotated[DatasetName, typer.Argument()],
    raw: Annotated[list[Path], typer.Option("--raw", help="input file(s), e.g. prediction_test.txt")],
    out_dir: Annotated[Path, typer.Option("--out", help="output directory")],
    checkpoint: CheckpointOpt = None,
    baseline: Annotated[BaselineName | None, typer.Option(help="a parameter-free baseline")] = None,
    map_dir: MapOpt = None,
    ensemble: EnsembleOpt = None,
    rotations: RotationsOpt = EvalConfig.rotations,
    class_model: ClassModelOpt = None,
    combination: CombinationOpt = None,
) -> None:
    """Write a leaderboard submission for the input sequences (of one model, or of an ensemble, per-class models
    and rotation average of checkpoints: one combined submission; ``--combination``: the runs of
    ``train --combination``)."""
    from ust_bench.bench.runner import predict_submission, predictor_with_data
    from ust_bench.bench.workflow import combine
    from ust_bench.config import resolve_eval

    if combination is not None:
        checkpoint, ensemble, class_model, rotations = _combination_arg(
            combination, dataset.value, checkpoint, baseline, ensemble, class_model, rotations
        )

    if (checkpoint is None) == (baseline is None):
        fail("give exactly one of --checkpoint or --baseline")
    board = DATASETS[dataset.value].leaderboard
    if board is None or board.write_submission is None:  # before any preparing
        have = sorted(k for k, e in DATASETS.items() if e.leaderboard and e.leaderboard.write_submission)
        fail(f"no submission format for {dataset.value!r}; have: {have}")
    try:
        if checkpoint is not None:
            checkpoint = _checkpoint_arg(checkpoint, dataset.value)
        model, name, info, dm = predictor_with_data(
            dataset.value, checkpoint, baseline.value if baseline else None, raw, None, map_dir
        )
        extra = [str(_checkpoint_arg(p, dataset.value)) for p in ensemble or []]
        classes = [_class_model_arg(c, dataset.value) for c in class_model or []]
        ecfg = resolve_eval(dataset.value, rotations=rotations, ensemble=extra, class_models=classes)
        model, _, _ = combine(model, name, info, ecfg)
        written = predict_submission(model, dm, raw[0] if len(raw) == 1 else list(raw), out_dir)
    except USER_ERRORS as e:
        fail(_message(e))
    for p in written:
        stdout.print(str(p))


@app.command("export")
def export_cmd(
    checkpoint: Annotated[Path, typer.Option(help="a trained UST checkpoint")],
    fmt: Annotated[ExportFormat, typer.Option("--format", help="torchscript (torch alone) or onnx (the onnx extra)")],
    out_file: Annotated[Path, typer.Option("--out", help="file to write")],
) -> None:
    """Write the encoder and decoder as one TorchScript or ONNX file: (points, point_sample, hist, hist_mask[, noise])
    -> (traj, prob)."""
    from ust_bench.bench.export import export_checkpoint
    from ust_bench.bench.inventory import load_checkpoint, resolve_checkpoint

    try:
        checkpoint = resolve_checkpoint(checkpoint)
        load_checkpoint(checkpoint)
        path = export_checkpoint(checkpoint, fmt.value, out_file)
    except (*USER_ERRORS, ImportError) as e:  # ImportError: the onnx extra is missing (the message says how)
        fail(_message(e))
    stdout.print(str(path))


@app.command("score")
def score_cmd(
    fmt: Annotated[ScoreFormat, typer.Argument(metavar="DATASET", help="leaderboard format")],
    result: Annotated[Path | None, typer.Option(help=_scorer_help("result", "the result file"))] = None,
    gt: Annotated[
        Path | None, typer.Option(help="the ground truth (file or directory, as the dataset's scorer reads)")
    ] = None,
    considered: Annotated[Path | None, typer.Option(help=_scorer_help("considered", "considered objects file"))] = None,
    pred: Annotated[Path | None, typer.Option(help=_scorer_help("pred", "predictions .npz"))] = None,
    k: Annotated[int, typer.Option(help=_scorer_help("pred", "modes kept (6 leaderboard, 1)"))] = 6,
    as_json: Annotated[bool, typer.Option("--json", help="print one JSON object")] = False,
) -> None:
    """Score leaderboard-format files exactly as the official evaluator does."""
    board = DATASETS[fmt.value].leaderboard
    options = {"result": result, "gt": gt, "considered": considered, "pred": pred, "k": k}
    if gt is None:
        fail("--gt is required")
    missing = [f"--{o}" for o in board.score_options if options[o] is None]
    if missing:
        needs = ", ".join(f"--{o}" for o in board.score_options)
        fail(f"{fmt.value} needs {needs}; missing: {', '.join(missing)}")
    try:
        scores = board.score(options)
    except USER_ERRORS as e:
        fail(_message(e))
    if as_json:
        print(dumps(scores))
        return
    stdout.print(board.render_scores(scores, options))


plot_app = typer.Typer(
    no_args_is_help=True,
    help="Figures: a scene (Fig. 4), the learned partition (Fig. 2), the refinement curve (Fig. 6).",
)
app.add_typer(plot_app, name="plot")


@plot_app.command("scene")
def plot_cmd(
    dataset: Annotated[DatasetName, typer.Argument()],
    checkpoint: Annotated[
        list[Path], typer.Option(help="a trained checkpoint (repeat to draw several models side by side)")
    ],
    raw: RawOpt = None,
    sequence: Annotated[
        list[str] | None, typer.Option(help="sequence id (CSV stem / recording name); repeat for several rows")
    ] = None,
    turning: Annotated[
        int, typer.Option(min=0, help="also draw the N sequences of the input whose target turns most")
    ] = 0,
    track: Annotated[int | None, typer.Option(help="target track id (default: the sequence's first sample)")] = None,
    frame: Annotated[int | None, typer.Option(help="last observed frame of the target (default: the first)")] = None,
    out_file: Annotated[Path, typer.Option("--out", help="PNG to write")] = Path("fig.png"),
    map_dir: MapOpt = None,
) -> None:
    """Draw scenes: history, ground truth, the K predicted futures and the candidate centerlines (Fig. 4); one row
    per sequence, one column per checkpoint."""
    from ust_bench.bench.plots import plot_grid, select_sample, turning_sequences
    from ust_bench.bench.runner import predictor_with_data

    if not raw:
        fail("--raw is required")
    if not sequence and not turning:
        fail("give --sequence ID or --turning N")
    try:
        columns = []
        for ckpt in checkpoint:
            path = _checkpoint_arg(ckpt, dataset.value)
            model, name, _, dm = predictor_with_data(dataset.value, path, None, raw, None, map_dir)
            columns.append((model, name, dm.prediction_dataset(raw[0] if len(raw) == 1 else list(raw))))
        ds = columns[0][2]
        names = list(sequence or [])
        if turning:
            if not hasattr(ds, "data"):
                raise ValueError(
                    f"--turning reads the futures of point-set data; {dataset.value} cuts its samples per batch"
                )
            found = turning_sequences(
                ds.meta,
                ds.data.hist,
                ds.data.fut,
                ds.data.fut_mask,
                turning + len(names),
                DATASETS[dataset.value].spec.dt,
            )
            names += [n for n in found if n not in names][:turning]
        panels = []
        for seq in names:
            row = []
            for model, name, data in columns:
                batch = data.__getitems__([select_sample(data.meta, seq, track, frame)])
                k = model.num_modes if hasattr(model, "num_modes") else 1
                row.append((model, batch, f"{name}, {seq} (K = {k})"))
            panels.append(row)
        out = plot_grid(out_file, panels)
    except USER_ERRORS as e:
        fail(_message(e))
    console.print(f"sequences: {', '.join(names)}")
    stdout.print(str(out))


@plot_app.command("refinement")
def plot_refinement_cmd(
    dataset: Annotated[DatasetName, typer.Argument()],
    out_file: Annotated[Path, typer.Option("--out", help="PNG to write")] = Path("refinement.png"),
    split: Annotated[
        str, typer.Option(help=f"the scored split: val, or {HELDOUT} (ablate --val-raw's separate source)")
    ] = "val",
    source: Annotated[
        Path | None, typer.Option("--from", help="a records folder, e.g. docs/records (default: the results root)")
    ] = None,
) -> None:
    """Fig. 6: top-1 ADE/FDE against the refinement iterations, mean over seeds with a ±1 std band (from the
    records of ``ablate --what iterations``)."""
    from ust_bench.bench.ablate import plot_refinement
    from ust_bench.bench.records import read_records

    try:
        path = plot_refinement(read_records(dataset.value, source), out_file, dataset.value, split)
    except USER_ERRORS as e:
        fail(_message(e))
    stdout.print(str(path))


@plot_app.command("robustness")
def plot_robustness_cmd(
    dataset: Annotated[DatasetName, typer.Argument()],
    out_file: Annotated[Path, typer.Option("--out", help="PNG to write")] = Path("robustness.png"),
    split: Annotated[str | None, typer.Option(help="only the records of this split (default: all)")] = None,
    metric: Annotated[MetricName | None, typer.Option(help="the metric drawn (default: the dataset's primary)")] = None,
    source: Annotated[
        Path | None,
        typer.Option(
            "--from", help="a robustness records folder, e.g. docs/records/robustness (default: the results root)"
        ),
    ] = None,
) -> None:
    """The robustness curves of every run scored by ``ust-bench robustness`` (one line per run, one panel per
    perturbation), from its records."""
    from ust_bench.bench.robustness import plot_robustness, robustness_records

    try:
        records = robustness_records(dataset.value, split=split, root=source)
        if not records:
            raise ValueError(f"no robustness records of {dataset.value}" + (f" on {split}" if split else ""))
        path = plot_robustness(records, out_file, metric=metric.value if metric else None)
    except USER_ERRORS as e:
        fail(_message(e))
    stdout.print(str(path))


@plot_app.command("partition")
def plot_partition_cmd(
    source: Annotated[Path, typer.Option("--from", help="an explanation directory (`ust-bench explain --out`)")],
    out_dir: Annotated[
        Path | None, typer.Option("--out", help="directory for the PNGs (default: FROM/figures)")
    ] = None,
    dims: Annotated[str, typer.Option(help="comma-separated dimensions to draw (default: every explained one)")] = "",
    dpi: Annotated[int, typer.Option(help="resolution (a panel is 2.8 inches square)")] = 90,
) -> None:
    """Fig. 2: per dimension the density of its winning points (target frame, coloured by time) and its most
    activating scenes; summary.png shows the densities of all dimensions side by side."""
    from ust_bench.bench.explain import parse_dims
    from ust_bench.bench.partition import write_partition_figures

    try:
        written = write_partition_figures(source, out_dir, dims=parse_dims(dims), dpi=dpi)
    except USER_ERRORS as e:
        fail(_message(e))
    for p in written:
        stdout.print(str(p))


@app.command("explain")
def explain_cmd(
    dataset: Annotated[DatasetName, typer.Argument()],
    checkpoint: Annotated[Path, typer.Option(help="a trained UST checkpoint (a map-free decoder: lstm, variety)")],
    out: Annotated[Path, typer.Option("--out", help="explanation directory: tables, summary.json, figures/")],
    raw: RawOpt = None,
    data: DataOpt = None,
    split: Annotated[str, typer.Option(help="train | val | test | all")] = "val",
    fold: FoldOpt = None,
    dims: Annotated[
        str, typer.Option(help="comma-separated global-feature dimensions (default: the 12 of largest variance)")
    ] = "",
    top: Annotated[int, typer.Option(help="most activating scenes kept and drawn per dimension")] = 4,
    limit: Annotated[int | None, typer.Option(help="explain only the split's first N samples")] = None,
    batch_size: Annotated[int, typer.Option()] = 256,
    figures: Annotated[bool, typer.Option(help="also draw the figures into OUT/figures")] = True,
) -> None:
    """The learned partition of space-time (paper Fig. 2): which point wins each global-feature dimension's
    max-pool in every sample of a split. Writes winners.parquet, scenes.parquet and summary.json to --out, and
    the figures (``plot partition`` redraws them)."""
    from ust_bench.bench.explain import DEFAULT_NUM_DIMS, explain, parse_dims
    from ust_bench.bench.partition import write_partition_figures
    from ust_bench.bench.runner import predictor_with_data

    if (raw is None) == (data is None):
        fail("give exactly one of --raw or --data")
    try:
        chosen = parse_dims(dims)
        checkpoint = _checkpoint_arg(checkpoint, dataset.value)
        model, name, info, dm = predictor_with_data(dataset.value, checkpoint, None, raw, data, fold=fold)
        if raw is not None:
            prepare_with_progress(dm)
        dm.setup()
        with _progress() as bar:
            tasks: dict[str, Any] = {}

            def tick(phase: str, done: int, total: int) -> None:
                if phase not in tasks:
                    what = "rank dimensions by variance" if phase == "rank" else "find the winning points"
                    tasks[phase] = bar.add_task(what, total=total, file="")
                bar.update(tasks[phase], completed=done)

            result = explain(
                model,
                dm,
                split,
                out,
                dims=chosen,
                num_dims=DEFAULT_NUM_DIMS,
                top=top,
                batch_size=batch_size,
                limit=limit,
                progress=tick,
                info={"model": name, "checkpoint": str(checkpoint)},
            )
        written = write_partition_figures(result.out_dir) if figures else []
    except USER_ERRORS as e:
        fail(_message(e))
    import json

    summary = json.loads(result.summary.read_text())
    t = Table(title=f"{name} on {dataset.value} {split}: {result.samples:,} samples, dims by {summary['dims_from']}")
    for col in ("dim", "part", "variance", "active", "on target", "median x (m)", "median y (m)", "median t (s)"):
        t.add_column(col, justify="left" if col == "part" else "right")

    def num(v: float | None, fmt: str) -> str:
        return "-" if v is None else format(v, fmt)

    for d in summary["per_dim"]:
        t.add_row(
            str(d["dim"]),
            d["part"],
            num(d["variance"], ".4g"),
            num(d["active_fraction"], ".0%"),
            num(d["on_target_fraction"], ".0%"),
            num(d["median_x"], ".1f"),
            num(d["median_y"], ".1f"),
            num(d["median_t"], ".1f"),
        )
    stdout.print(t)
    stdout.print(str(result.out_dir))
    for p in written:
        stdout.print(str(p))


@app.command("compare")
def compare_cmd(
    dataset: Annotated[DatasetName, typer.Argument()],
    checkpoint: Annotated[list[Path], typer.Option("--checkpoint", help="two checkpoints (give the option twice)")],
    raw: RawOpt = None,
    data: DataOpt = None,
    split: Annotated[str, typer.Option(help="the split scored")] = "val",
    as_json: Annotated[bool, typer.Option("--json", help="print one JSON object")] = False,
) -> None:
    """Where the first checkpoint beats the second: ADE of both on the same samples by neighbour density and by
    class, and the error at each whole second (ratio below 1: the first is better)."""
    from ust_bench.bench.compare import compare_checkpoints

    if len(checkpoint) != 2:
        fail("give --checkpoint exactly twice")
    if (raw is None) == (data is None):
        fail("give exactly one of --raw or --data")
    try:
        a, b = (_checkpoint_arg(c, dataset.value) for c in checkpoint)
        first, second, rows = compare_checkpoints(dataset.value, a, b, raw, data, split)
    except USER_ERRORS as e:
        fail(_message(e))
    if as_json:
        print(dumps({"first": first, "second": second} | rows))
        return
    titles = {"density": "neighbour points", "class": "class", "horizon": "error at"}
    for part, part_rows in rows.items():
        t = Table(title=f"{first} vs {second} on {dataset.value} {split}, by {titles[part]}")
        for col in (titles[part], "samples", f"{first} (m)", f"{second} (m)", "ratio"):
            t.add_column(col, justify="left" if col == titles[part] else "right")
        for r in part_rows:
            t.add_row(r["group"], f"{r['n']:,}", f"{r['a']:.3f}", f"{r['b']:.3f}", f"{r['ratio']:.3f}")
        stdout.print(t)


@app.command("ablate")
def ablate_cmd(
    dataset: Annotated[DatasetName, typer.Argument()],
    what: Annotated[AblationName, typer.Option(help="features (Table IV) | iterations (Fig. 6) | context")],
    raw: RawOpt = None,
    data: DataOpt = None,
    seeds: Annotated[str, typer.Option(help="comma-separated seeds, one run each per variant")] = "0,1,2",
    epochs: Annotated[int | None, typer.Option(help="epochs (default: the dataset's recipe)")] = None,
    out: Annotated[Path | None, typer.Option("--out", help="ablation root (default: runs/<dataset>-ablate)")] = None,
    limit_train_batches: Annotated[int | None, typer.Option(help="batches per epoch (quick runs)")] = None,
    variants: Annotated[str | None, typer.Option(help="only these variants, comma-separated (default: all)")] = None,
    map_dir: MapOpt = None,
    val_raw: ValRawOpt = None,
) -> None:
    """Train and score every variant of an ablation with every seed on the validation split, and on the separate
    validation source too where --val-raw gives one (the reported rows); resumable (a run with its records is
    kept, an interrupted one resumed). Prints the tables; ``table`` shows them too."""
    from ust_bench.bench.ablate import ablation_table, parse_seeds, run_ablation, scored_splits

    if (raw is None) == (data is None):
        fail("give exactly one of --raw or --data")
    root = out or paths.runs_root() / f"{dataset.value}-ablate"
    try:
        records = run_ablation(
            dataset.value,
            what.value,
            raw=raw[0] if raw and len(raw) == 1 else raw,
            data=data,
            out=root,
            seeds=parse_seeds(seeds),
            epochs=epochs,
            limit_train_batches=limit_train_batches,
            report=lambda line: console.print(escape(line)),
            variants=[v.strip() for v in variants.split(",") if v.strip()] if variants else None,
            val_raw=val_raw,
            map_dir=map_dir,
        )
    except USER_ERRORS as e:
        fail(_message(e))
    for split in scored_splits(val_raw):
        table = ablation_table(dataset.value, what.value, records, split)
        if table is not None:
            stdout.print(table)


@app.command("reproduce")
def reproduce_cmd(
    quick: Annotated[bool, typer.Option(help="one seed, 2 short epochs: minutes, to see every step run")] = False,
    out: Annotated[Path | None, typer.Option("--out", help="where runs, records and results.md go")] = None,
    dataset: Annotated[list[DatasetName] | None, typer.Option("--dataset", help="only these (repeatable)")] = None,
    seeds: Annotated[str | None, typer.Option(help="comma-separated seeds (default: 0,1,2; quick: 0)")] = None,
    epochs: Annotated[int | None, typer.Option(help="epochs (default: each dataset's recipe; quick: 2)")] = None,
    train: Annotated[bool, typer.Option(help="--no-train: assemble the finished runs in OUT, train nothing")] = True,
) -> None:
    """Run everything the paper reports that the real data here allows, in order and resumable: baselines, the
    context control and the other trained rows with seeds, Table IV and Fig. 6, test-set rows; writes
    ``OUT/results.md`` and its figures."""
    import dataclasses

    from ust_bench.bench.ablate import parse_seeds
    from ust_bench.bench.reproduce import FULL, QUICK, reproduce

    budget = QUICK if quick else FULL
    try:
        if seeds is not None:
            budget = dataclasses.replace(budget, seeds=tuple(parse_seeds(seeds)))
        if epochs is not None:
            budget = dataclasses.replace(budget, epochs=epochs)
        budget = dataclasses.replace(budget, train=train)
        root = out or paths.runs_root() / ("reproduce-quick" if quick else "reproduce")
        path = reproduce(
            root,
            budget=budget,
            datasets=[d.value for d in dataset] if dataset else None,
            report=lambda line: console.print(escape(line)),
        )
    except USER_ERRORS as e:
        fail(_message(e))
    stdout.print(str(path))


@app.command("table")
def table_cmd(
    dataset: Annotated[DatasetName | None, typer.Argument(help="one dataset (default: every table with data)")] = None,
    markdown: Annotated[bool, typer.Option("--markdown", help="print GitHub markdown instead of a rich table")] = False,
    as_csv: Annotated[bool, typer.Option("--csv", help="print CSV instead of a rich table")] = False,
    as_json: Annotated[
        bool, typer.Option("--json", help="print one JSON object: per dataset, the published rows and ours")
    ] = False,
) -> None:
    """Render the paper's tables: published rows beside our measured ones (from results/), one row per run."""
    from ust_bench.bench.ablate import SCORED_SPLITS, ablation_table
    from ust_bench.bench.levers import levers_table
    from ust_bench.bench.records import read_records
    from ust_bench.bench.tables import paper_table, paper_table_json, to_csv, to_markdown

    if markdown + as_csv + as_json > 1:
        fail("give at most one of --markdown, --csv and --json")

    def show(table: Table) -> None:
        if markdown or as_csv:
            sys.stdout.write((to_markdown if markdown else to_csv)(table) + "\n")
        else:
            stdout.print(table)

    tables = {k: e.leaderboard.table for k, e in DATASETS.items() if e.leaderboard is not None}
    names = [dataset.value] if dataset else list(tables)
    as_data: dict[str, dict] = {}  # --json: the paper tables only (the ablation tables are ``ablate``'s)
    shown = 0
    for name in names:
        if name not in tables:
            fail(f"no table for {name!r}; tables: {sorted(tables)}")
        try:
            records = read_records(name)
        except ValueError as e:
            fail(str(e))
        if dataset is None and not records:
            continue
        shown += 1
        if as_json:
            as_data[name] = paper_table_json(tables[name], records)
            continue
        show(paper_table(tables[name], records))
        for what in ABLATIONS:
            for split in SCORED_SPLITS:
                extra = ablation_table(name, what, records, split)
                if extra is not None:
                    show(extra)
        if DATASETS[name].combination is not None:  # a dataset whose chosen prediction combines several models
            for split in ("val", "test"):
                if (levers := levers_table(DATASETS[name], records, split)) is not None:
                    show(levers)
    if as_json:
        as_data = as_data if shown else {name: paper_table_json(tables[name], []) for name in tables}
        sys.stdout.write(dumps(as_data) + "\n")
    elif not shown:
        stdout.print(f"no results yet under {paths.results_root()}; run `ust-bench eval` first. Published tables:")
        for name in tables:
            show(paper_table(tables[name], []))


@app.command("runs")
def runs_cmd(
    root_dir: Annotated[Path | None, typer.Option("--root", help="where to look (default: the home's runs/)")] = None,
    as_json: Annotated[bool, typer.Option("--json", help="print a JSON list")] = False,
) -> None:
    """List the runs under the home: dataset, network and decoder, epochs, seed, best validation metric, checkpoint."""
    from ust_bench.bench.inventory import list_runs

    try:
        rows = list_runs(root_dir)
    except USER_ERRORS as e:
        fail(_message(e))
    if as_json:
        print(dumps(rows))
        return
    t = Table(title=f"runs under {root_dir or paths.runs_root()} ({len(rows)})")
    for col in ("run", "dataset", "network", "decoder", "epochs", "seed", "best val", "checkpoint"):
        t.add_column(col, justify="right" if col in ("epochs", "seed", "best val") else "left")
    for r in rows:
        score = r.get("best_score")
        best = "unfinished" if not r["finished"] else ("-" if score is None else f"{r['metric']} {score:.4f}")
        t.add_row(
            Path(r["path"]).name if root_dir is None else r["path"],
            str(r.get("dataset") or "-"),
            str(r.get("network") or "-"),
            str(r.get("decoder") or "-") + (" (final fit)" if r.get("final_fit") else ""),
            str(r.get("epochs") or "-"),
            str(r.get("seed") if r.get("seed") is not None else "-"),
            best,
            str(r.get("checkpoint") or "-"),
        )
    stdout.print(t)


@app.command("info")
def info_cmd(
    checkpoint: Annotated[Path, typer.Argument(help="a checkpoint, or a run directory (its best checkpoint)")],
    as_json: Annotated[bool, typer.Option("--json", help="print one JSON object")] = False,
) -> None:
    """A checkpoint's settings (the resolved run configuration), data identity and recorded scores."""
    from ust_bench.bench.inventory import checkpoint_info

    try:
        info = checkpoint_info(checkpoint)
    except USER_ERRORS as e:
        fail(_message(e))
    if as_json:
        print(dumps(info))
        return
    t = Table(title=f"{info['checkpoint']} ({info['dataset']}, epoch {info['epoch']}, step {info['global_step']})")
    t.add_column("setting")
    t.add_column("value")
    settings = info["config"] or info["hparams"]
    for k, v in settings.items():
        t.add_row(k, "-" if v is None else str(v))
    if info["hparams"].get("sources"):
        t.add_row("sources", info["hparams"]["sources"])
    for k in ("data", "seed", "train_seconds", "best_val"):
        if k in info:
            t.add_row(k, str(info[k]))
    stdout.print(t)
    if info["scores"]:
        s = Table(title="recorded scores")
        for col in ("date", "split", "data", "samples", "metrics"):
            s.add_column(col)
        for r in info["scores"]:
            shown = ", ".join(f"{k} {v:.4f}" for k, v in r["metrics"].items() if isinstance(v, float))
            s.add_row(str(r["date"]), str(r["split"]), str(r["data_label"]), f"{r['count']:,}", shown)
        stdout.print(s)


@app.command("publish")
def publish_cmd(
    dataset: Annotated[DatasetName, typer.Argument()],
    to: Annotated[Path, typer.Option("--to", help="the committed records folder")] = Path("docs/records"),
    split: Annotated[str | None, typer.Option(help="only records of this split (e.g. test)")] = None,
    model: Annotated[str | None, typer.Option(help="only records whose model name contains this text")] = None,
    source: Annotated[
        Path | None, typer.Option("--from", help="the results root to copy from (default: results/ under the home)")
    ] = None,
    robustness: Annotated[
        bool, typer.Option("--robustness", help="the robustness records: FROM/robustness into TO/robustness")
    ] = False,
) -> None:
    """Copy result records (and the submission files of test rows) into the committed records folder, with machine
    paths replaced by $UST_BENCH_HOME and $UST_BENCH_DATA; prints how many were added."""
    from ust_bench.bench.pages import ROBUSTNESS, BlockSpec, publish
    from ust_bench.bench.records import read_records

    if robustness:
        source, to = (source or paths.results_root()) / ROBUSTNESS, to / ROBUSTNESS
    try:
        chosen = BlockSpec(dataset.value, split, model).select(read_records(dataset.value, source))
        added = publish(chosen, to)
    except USER_ERRORS as e:
        fail(_message(e))
    stdout.print(f"{len(added)} of {len(chosen)} records added to {to / (dataset.value + '.jsonl')}")


@app.command("pages")
def pages_cmd(
    root_dir: Annotated[Path, typer.Option("--root", help="the repository root")] = Path("."),
    records: Annotated[
        Path | None, typer.Option("--records", help="the committed records (default: ROOT/docs/records)")
    ] = None,
) -> None:
    """Rebuild the generated tables of README.md and docs/results.md from the committed records (the blocks between
    the ``BEGIN ust-bench pages`` and ``END ust-bench pages`` markers); prints the pages that changed."""
    from ust_bench.bench.pages import update_pages

    try:
        changed = update_pages(root_dir, records)
    except (*USER_ERRORS, OSError) as e:
        fail(_message(e))
    for p in changed:
        stdout.print(str(p))


@app.command("demo")
def demo_cmd(
    workdir: Annotated[Path | None, typer.Option(help="where the synthetic data and run go")] = None,
    epochs: Annotated[int, typer.Option(min=1, help="UST training epochs (ApolloScape format)")] = DemoConfig.epochs,
    lane_epochs: Annotated[
        int, typer.Option(min=0, help="epochs of the lane-map part (centerline decoder); 0 skips it")
    ] = DemoConfig.lane_epochs,
    seed: Annotated[int, typer.Option(help="seeds the synthetic data and the training")] = DemoConfig.seed,
) -> None:
    """The main job on the embedded synthetic default: synthesise, prepare, train UST, evaluate UST and CV."""
    from dataclasses import replace

    from ust_bench.bench.demo import run_demo

    demo = replace(DemoConfig(), epochs=epochs, lane_epochs=lane_epochs, seed=seed)
    seconds = run_demo(
        workdir or paths.home() / "demo", demo, console=console, out=stdout, prepare=prepare_with_progress
    )
    console.print(f"demo finished in {seconds:.0f} s")


def main() -> None:
    """The ``ust-bench`` entry point: a usage error (an unknown option, a bad value) is one ``error:`` line on stderr
    with exit 2, like every other user error, instead of click's usage box."""
    from typer._click.exceptions import NoArgsIsHelpError, UsageError
    from typer.exceptions import Abort

    try:
        code = app(standalone_mode=False)
    except NoArgsIsHelpError:
        app()  # the help, as a bare command prints it
        return
    except UsageError as e:
        where = f"{e.ctx.command_path}: " if e.ctx is not None else ""
        _error_line(where + e.format_message().replace("Value error, ", ""))
        code = 2
    except typer.Exit as e:
        code = e.exit_code
    except Abort:
        sys.stderr.write("error: aborted\n")
        code = 130
    except InputError as e:  # pragma: no cover - commands catch their own
        _error_line(str(e))
        code = 2
    sys.exit(code if isinstance(code, int) else 0)
