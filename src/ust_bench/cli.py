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
from ust_bench.datasets import DATASETS
from ust_bench.errors import InputError

app = typer.Typer(add_completion=False, no_args_is_help=True, help="UST trajectory-prediction benchmark.")
console = Console(stderr=True)
stdout = Console() if sys.stdout.isatty() else Console(width=180)  # pipes and logs get whole tables

# str Enums built from the registries, so the CLI cannot drift from the code.
DatasetName = enum.Enum("DatasetName", {k: k for k in DATASETS}, type=str)
DecoderName = enum.Enum("DecoderName", {k: k for k in registry.DECODERS}, type=str)
NetworkName = enum.Enum("NetworkName", {k: k for k in registry.NETWORKS}, type=str)
BaselineName = enum.Enum("BaselineName", {k: k for k, (_, t) in registry.BASELINES.items() if not t}, type=str)
MetricName = enum.Enum("MetricName", {k: k for k in registry.METRICS}, type=str)
#: Datasets whose leaderboard has an official file scorer (``score``).
ScoreFormat = enum.Enum(
    "ScoreFormat", {k: k for k, e in DATASETS.items() if e.leaderboard and e.leaderboard.score}, type=str
)
RawOpt = Annotated[list[Path] | None, typer.Option("--raw", help="raw directory, archive or files (repeatable)")]
MapOpt = Annotated[Path | None, typer.Option("--map-dir", help="argoverse: directory of vector-map XML files")]
DataOpt = Annotated[Path | None, typer.Option("--data", help="a prepared dataset directory")]
#: What a command reports as a one-line error (exit 2) instead of a traceback.
USER_ERRORS = (InputError, FileNotFoundError, FileExistsError, KeyError, ValueError)


@app.callback()
def root() -> None:
    """UST trajectory-prediction benchmark: prepare, train, eval, predict, score, table, plot, demo."""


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


def fail(message: str, code: int = 2) -> None:
    console.print(f"[bold red]error:[/] {escape(message)}")  # escape: "[field]" is not rich markup
    raise typer.Exit(code)


def _message(e: Exception) -> str:
    return e.args[0] if isinstance(e, KeyError) and e.args else str(e)


def _progress() -> Progress:
    return Progress(
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        TextColumn("{task.fields[file]}"),
        console=console,
        transient=False,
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
    context_range: Annotated[float | None, typer.Option(help="neighbour range (m; ngsim: ft, 90 or 180)")] = None,
    align_heading: Annotated[bool, typer.Option(help="rotate samples to the target's heading")] = False,
    map_dir: MapOpt = None,
) -> None:
    """Convert raw files into parquet point-set shards and print a summary."""
    from ust_bench.bench.runner import make_datamodule

    try:
        dm = make_datamodule(
            dataset.value,
            raw,
            None,
            context_range=context_range,
            align_heading=align_heading,
            cache=out_dir,
            map_dir=map_dir,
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


@app.command("train")
def train_cmd(
    dataset: Annotated[DatasetName, typer.Argument()],
    raw: RawOpt = None,
    data: DataOpt = None,
    map_dir: MapOpt = None,
    decoder: Annotated[DecoderName, typer.Option(help="UST decoder")] = "lstm",
    network: Annotated[NetworkName, typer.Option(help="ust, or a trainable baseline")] = "ust",
    epochs: Annotated[int, typer.Option(help="epochs (paper: 50)")] = 50,
    batch_size: Annotated[int, typer.Option(help="batch size (paper: 128)")] = 128,
    lr: Annotated[float, typer.Option(help="Adam learning rate (paper: 3e-4)")] = 3e-4,
    seed: Annotated[int, typer.Option()] = 0,
    out: Annotated[Path | None, typer.Option("--out", help="run directory")] = None,
    resume: Annotated[bool, typer.Option(help="continue the run in --out from its last checkpoint")] = False,
    devices: Annotated[str, typer.Option(help="Lightning devices")] = "1",
    num_nodes: Annotated[int, typer.Option(help="Lightning num_nodes")] = 1,
    strategy: Annotated[str, typer.Option(help="Lightning strategy (auto, ddp, ...)")] = "auto",
    context_range: Annotated[float | None, typer.Option(help="neighbour range (m; ngsim: ft, 90 or 180)")] = None,
    align_heading: Annotated[bool, typer.Option(help="heading-aligned target frame")] = False,
    augment_rotation: Annotated[bool, typer.Option(help="random-rotation augmentation")] = True,
    target_branch: Annotated[bool, typer.Option(help="pool the target's own points separately too")] = True,
    context_dropout: Annotated[float, typer.Option(help="dropout on the pooled context")] = 0.0,
    dec_output: Annotated[str, typer.Option(help="decoder output: displacement | residual | position")] = "residual",
    type_weights: Annotated[str, typer.Option(help="loss weights: none | wsade | six numbers")] = "none",
    schedule: Annotated[str, typer.Option(help="constant (paper) | cosine")] = "constant",
    limit_train_batches: Annotated[int | None, typer.Option(help="batches per epoch (quick runs)")] = None,
    progress: Annotated[bool, typer.Option(help="show a progress bar")] = True,
) -> None:
    """Train UST (or the LSTM baseline) and print the checkpoint path."""
    from ust_bench.bench.runner import class_weights, make_datamodule, train
    from ust_bench.models.decoders import DECODERS

    if (raw is None) == (data is None):
        fail("give exactly one of --raw or --data")
    try:
        dm = make_datamodule(
            dataset.value,
            raw,
            data,
            context_range=context_range,
            align_heading=align_heading,
            batch_size=batch_size,
            augment_rotation=augment_rotation,
            seed=seed,
            map_dir=map_dir,
        )
        if raw is not None:
            prepare_with_progress(dm)
        dm.setup()
        decoder_name = decoder.value
        if "val" not in dm.available_splits():
            console.print("[yellow]warning:[/] no validation samples in this data: checkpoints are not selected, "
                          "the last epoch is kept")  # fmt: skip
        if DECODERS[decoder_name].needs_lanes and not dm.has_lanes():
            console.print(
                f"[yellow]warning:[/] {dataset.value} has no lane maps here (pass --map-dir), so the "
                f"{decoder_name!r} decoder cannot run; falling back to the map-free 'variety' decoder (K = 6)."
            )
            decoder_name = "variety"
        run_dir = out or paths.runs_root() / f"{dataset.value}-{network.value}-{decoder_name}-s{seed}"
        model_kw = {
            "network": network.value,
            "decoder": decoder_name,
            "lr": lr,
            "target_branch": target_branch,
            "context_dropout": context_dropout,
            "dec_output": dec_output,
            "type_weights": class_weights(type_weights, dm.manifest),
            "schedule": schedule,
            "context_range": dm.context_option(),
            "align_heading": dm.entry.store.align_heading(dm.params),
        }
        dev: int | str = int(devices) if devices.isdigit() else devices
        result = train(
            dm,
            run_dir,
            epochs=epochs,
            seed=seed,
            resume=resume,
            devices=dev,
            num_nodes=num_nodes,
            strategy=strategy,
            progress=progress,
            limit_train_batches=limit_train_batches,
            model_kw=model_kw,
        )
    except USER_ERRORS as e:
        fail(_message(e))
    score = "n/a" if result.best_score is None else f"{result.best_score:.4f}"
    console.print(f"trained in {result.seconds:.1f} s; best val/{dm.spec.primary_metric} {score}")
    stdout.print(str(result.best))


def _data_label(raw: list[Path] | None, data: Path | None) -> str:
    if raw:
        return ", ".join(str(p) for p in raw)
    return str(data)


def _short_label(raw: list[Path] | None, data: Path | None) -> str:
    if raw:
        p = raw[0]
        return (p.parent.name + "/" + p.name) if len(raw) == 1 else f"{len(raw)} files"
    return data.name if data else "?"


@app.command("eval")
def eval_cmd(
    dataset: Annotated[DatasetName, typer.Argument()],
    checkpoint: Annotated[Path | None, typer.Option(help="a trained checkpoint")] = None,
    baseline: Annotated[BaselineName | None, typer.Option(help="a parameter-free baseline")] = None,
    raw: RawOpt = None,
    data: DataOpt = None,
    map_dir: MapOpt = None,
    split: Annotated[str, typer.Option(help="train | val | test | all")] = "val",
    metric: Annotated[list[MetricName] | None, typer.Option("--metric", help="metrics (repeatable)")] = None,
    as_json: Annotated[bool, typer.Option("--json", help="print one JSON object")] = False,
    batch_size: Annotated[int, typer.Option()] = 256,
    record: Annotated[bool, typer.Option(help="append a record under results/")] = True,
) -> None:
    """Evaluate a checkpoint or a baseline on a split; prints a table (or JSON) and records the result."""
    from ust_bench.bench.records import append_record, make_record, shape_metrics
    from ust_bench.bench.runner import evaluate, predictor_with_data

    if (checkpoint is None) == (baseline is None):
        fail("give exactly one of --checkpoint or --baseline")
    if (raw is None) == (data is None):
        fail("give exactly one of --raw or --data")
    spec = DATASETS[dataset.value].spec
    try:
        model, name, info, dm = predictor_with_data(
            dataset.value, checkpoint, baseline.value if baseline else None, raw, data, map_dir
        )
        if raw is not None:
            if as_json:
                dm.prepare_data()
            else:
                prepare_with_progress(dm)
        dm.setup()
        names = [m.value for m in metric] if metric else list(spec.metrics)
        if hasattr(model, "fit"):  # nearest neighbour: its training set is the train split of the same data
            model.fit(dm.loader("train", batch_size=batch_size))
        values, count = evaluate(model, dm.loader(split, batch_size=batch_size), names)
    except USER_ERRORS as e:
        fail(_message(e))
    if record:
        data_id, label = _data_label(raw, data), _short_label(raw, data)
        append_record(make_record(dataset.value, name, split, data_id, label, values, count, info))
    if as_json:
        print(dumps(shape_metrics(values, spec) | {"count": count}))
        return
    t = Table(title=f"{name} on {dataset.value} {split} ({count:,} samples)")
    t.add_column("metric")
    t.add_column("value", justify="right")
    for k, v in values.items():
        t.add_row(k, ", ".join(f"{x:.3f}" for x in v) if isinstance(v, list) else f"{v:.4f}")
    stdout.print(t)


@app.command("predict")
def predict_cmd(
    dataset: Annotated[DatasetName, typer.Argument()],
    raw: Annotated[list[Path], typer.Option("--raw", help="input file(s), e.g. prediction_test.txt")],
    out_dir: Annotated[Path, typer.Option("--out", help="output directory")],
    checkpoint: Annotated[Path | None, typer.Option(help="a trained checkpoint")] = None,
    baseline: Annotated[BaselineName | None, typer.Option(help="a parameter-free baseline")] = None,
    map_dir: MapOpt = None,
) -> None:
    """Write a leaderboard submission for the input sequences."""
    from ust_bench.bench.runner import predict_submission, predictor_with_data

    if (checkpoint is None) == (baseline is None):
        fail("give exactly one of --checkpoint or --baseline")
    board = DATASETS[dataset.value].leaderboard
    if board is None or board.write_submission is None:  # before any preparing
        have = sorted(k for k, e in DATASETS.items() if e.leaderboard and e.leaderboard.write_submission)
        fail(f"no submission format for {dataset.value!r}; have: {have}")
    try:
        model, _, _, dm = predictor_with_data(
            dataset.value, checkpoint, baseline.value if baseline else None, raw, None, map_dir
        )
        written = predict_submission(model, dm, raw[0] if len(raw) == 1 else list(raw), out_dir)
    except USER_ERRORS as e:
        fail(_message(e))
    for p in written:
        stdout.print(str(p))


@app.command("score")
def score_cmd(
    fmt: Annotated[ScoreFormat, typer.Argument(metavar="DATASET", help="leaderboard format")],
    result: Annotated[Path | None, typer.Option(help="apolloscape: result file (5 columns)")] = None,
    gt: Annotated[Path | None, typer.Option(help="ground truth: 5-column file, or argoverse CSV directory")] = None,
    considered: Annotated[Path | None, typer.Option(help="apolloscape: considered_objects.txt")] = None,
    pred: Annotated[Path | None, typer.Option(help="argoverse: predictions .npz")] = None,
    k: Annotated[int, typer.Option(help="argoverse: modes kept (6 leaderboard, 1)")] = 6,
    as_json: Annotated[bool, typer.Option("--json", help="print one JSON object")] = False,
) -> None:
    """Score leaderboard-format files exactly as the official evaluator does."""
    board = DATASETS[fmt.value].leaderboard
    options = {"result": result, "gt": gt, "considered": considered, "pred": pred, "k": k}
    if gt is None:
        fail("--gt is required")
    missing = [f"--{o}" for o in board.score_options if options[o] is None]
    if missing:
        fail(f"{fmt.value} needs " + ", ".join(f"--{o}" for o in board.score_options) + f" (missing: {missing})")
    try:
        scores = board.score(options)
    except USER_ERRORS as e:
        fail(_message(e))
    if as_json:
        print(dumps(scores))
        return
    stdout.print(board.render_scores(scores, options))


@app.command("plot")
def plot_cmd(
    dataset: Annotated[DatasetName, typer.Argument()],
    checkpoint: Annotated[Path, typer.Option(help="a trained checkpoint")],
    raw: RawOpt = None,
    sequence: Annotated[str, typer.Option(help="sequence id (CSV stem / recording name)")] = "",
    track: Annotated[int | None, typer.Option(help="target track id (default: the sequence's first sample)")] = None,
    frame: Annotated[int | None, typer.Option(help="last observed frame of the target (default: the first)")] = None,
    out_file: Annotated[Path, typer.Option("--out", help="PNG to write")] = Path("fig.png"),
    map_dir: MapOpt = None,
) -> None:
    """Draw one scene: history, ground truth, the K predicted futures and the candidate centerlines (Fig. 4)."""
    from ust_bench.bench.plots import plot_sample, select_sample
    from ust_bench.bench.runner import predictor_with_data

    if not raw:
        fail("--raw is required")
    try:
        model, name, _, dm = predictor_with_data(dataset.value, checkpoint, None, raw, None, map_dir)
        ds = dm.prediction_dataset(raw[0] if len(raw) == 1 else list(raw))
        batch = ds.__getitems__([select_sample(ds.meta, sequence, track, frame)])
        k = model.num_modes if hasattr(model, "num_modes") else 1
        path = plot_sample(model, batch, out_file, title=f"{name} on {dataset.value} sequence {sequence} (K = {k})")
    except USER_ERRORS as e:
        fail(_message(e))
    stdout.print(str(path))


@app.command("table")
def table_cmd(
    dataset: Annotated[DatasetName | None, typer.Argument(help="one dataset (default: every table with data)")] = None,
) -> None:
    """Render the paper's tables: published rows beside our measured ones (from results/)."""
    from ust_bench.bench.records import read_records

    tables = {k: e.leaderboard.table for k, e in DATASETS.items() if e.leaderboard is not None}
    names = [dataset.value] if dataset else list(tables)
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
        stdout.print(tables[name](records))
        shown += 1
    if not shown:
        stdout.print(f"no results yet under {paths.results_root()}; run `ust-bench eval` first. Published tables:")
        for name in tables:
            stdout.print(tables[name]([]))


@app.command("demo")
def demo_cmd(
    workdir: Annotated[Path | None, typer.Option(help="where the synthetic data and run go")] = None,
    epochs: Annotated[int, typer.Option(help="UST training epochs (ApolloScape format)")] = 20,
    argoverse_epochs: Annotated[int, typer.Option(help="centerline-decoder epochs; 0 skips that part")] = 10,
    seed: Annotated[int, typer.Option()] = 0,
) -> None:
    """The main job on the embedded synthetic default: synthesise, prepare, train UST, evaluate UST and CV."""
    from ust_bench.bench.demo import run_demo

    seconds = run_demo(
        workdir or paths.home() / "demo",
        epochs=epochs,
        argoverse_epochs=argoverse_epochs,
        seed=seed,
        console=console,
        out=stdout,
        prepare=prepare_with_progress,
    )
    console.print(f"demo finished in {seconds:.0f} s")


def main() -> None:
    try:
        app()
    except InputError as e:  # pragma: no cover - commands catch their own
        console.print(f"[bold red]error:[/] {escape(str(e))}")
        sys.exit(2)
