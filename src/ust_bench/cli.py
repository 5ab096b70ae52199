"""The ``ust-bench`` command line (Typer). Commands stay thin: they parse, call the library, and render."""

from __future__ import annotations

import enum
import inspect
import sys
import time
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console
from rich.markup import escape
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

from ust_bench import paths
from ust_bench.data.datamodule import DATAMODULES
from ust_bench.errors import InputError
from ust_bench.metrics import METRICS
from ust_bench.models.baselines import BASELINES
from ust_bench.models.decoders import DECODERS
from ust_bench.models.forecaster import NETWORKS

app = typer.Typer(add_completion=False, no_args_is_help=True, help="UST trajectory-prediction benchmark.")
console = Console(stderr=True)
stdout = Console() if sys.stdout.isatty() else Console(width=180)  # pipes and logs get whole tables

# str Enums built from the registries, so the CLI cannot drift from the code.
DatasetName = enum.Enum("DatasetName", {k: k for k in DATAMODULES}, type=str)
DecoderName = enum.Enum("DecoderName", {k: k for k in DECODERS}, type=str)
NetworkName = enum.Enum("NetworkName", {k: k for k in NETWORKS}, type=str)
BaselineName = enum.Enum("BaselineName", {k: k for k in BASELINES if not BASELINES[k].trainable}, type=str)
MetricName = enum.Enum("MetricName", {k: k for k in METRICS}, type=str)
#: Leaderboard file formats that ``score`` reads (scoring.py, scoring_argoverse.py).
ScoreFormat = enum.Enum("ScoreFormat", {"apolloscape": "apolloscape", "argoverse": "argoverse"}, type=str)
RawOpt = Annotated[list[Path] | None, typer.Option("--raw", help="raw directory or files (repeatable)")]
MapOpt = Annotated[Path | None, typer.Option("--map-dir", help="argoverse: directory of vector-map XML files")]
DataOpt = Annotated[Path | None, typer.Option("--data", help="a prepared dataset directory")]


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


def _raw_arg(raw: list[Path]) -> Path | list[Path]:
    return raw[0] if len(raw) == 1 else list(raw)


def make_datamodule(
    dataset: str,
    raw: list[Path] | None,
    data: Path | None,
    *,
    context_range: float | None = None,
    align_heading: bool = False,
    batch_size: int = 128,
    augment_rotation: bool = False,
    seed: int = 0,
    cache: Path | None = None,
    map_dir: Path | None = None,
):
    cls = DATAMODULES[dataset]
    params = cls.make_params(context_range, align_heading)
    extra = {}
    if map_dir is not None:
        if "map_dir" not in inspect.signature(cls.__init__).parameters:
            fail(f"{dataset} has no lane maps; --map-dir is for argoverse")
        extra["map_dir"] = map_dir
    return cls(
        raw=_raw_arg(raw) if raw else None,
        data_dir=data,
        cache_root=cache,
        params=params,
        batch_size=batch_size,
        augment_rotation=augment_rotation,
        seed=seed,
        **extra,
    )


def prepare_with_progress(dm) -> tuple[Path, dict, bool, float]:
    """Run ``prepare_data`` with a progress bar; returns (dir, manifest, reused, seconds)."""
    t0 = time.perf_counter()
    splits = dm.splits()
    n_files = sum(len(v) for v in splits.values())
    with _progress() as bar:
        task = bar.add_task(f"prepare {dm.spec.name}", total=n_files, file="")

        def tick(path: Path) -> None:
            bar.update(task, advance=1, file=path.name)

        directory, manifest, reused = dm.run_prepare(splits, progress=tick)
        if reused:
            bar.update(task, completed=n_files, file="(cached)")
    return directory, manifest, reused, time.perf_counter() - t0


@app.command("prepare")
def prepare_cmd(
    dataset: Annotated[DatasetName, typer.Argument(help="dataset to prepare")],
    raw: Annotated[list[Path], typer.Option("--raw", help="raw directory or files (repeat for several)")],
    out_dir: Annotated[Path | None, typer.Option("--out", help="cache root (default: $UST_BENCH_CACHE)")] = None,
    context_range: Annotated[float | None, typer.Option(help="neighbour range (m; ngsim: ft, 90 or 180)")] = None,
    align_heading: Annotated[bool, typer.Option(help="rotate samples to the target's heading")] = False,
    map_dir: MapOpt = None,
) -> None:
    """Convert raw files into parquet point-set shards and print a summary."""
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
        directory, manifest, reused, seconds = prepare_with_progress(dm)
    except InputError as e:
        fail(str(e))
    render_manifest(manifest, directory, reused, seconds)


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
    if manifest.get("layout") == "lane-recordings":
        stdout.print(
            "point sets are cut per batch from the stored rows, with the context box of train/eval "
            "(--context-range): one prepared directory serves UST and UST-180"
        )


# ---------------------------------------------------------------------------------------------------------------
# train / eval / predict
# ---------------------------------------------------------------------------------------------------------------


def type_weights_arg(value: str, manifest: dict) -> str:
    """``none``, ``wsade`` (leaderboard class weight / class frequency) or six comma-separated numbers."""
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
    from ust_bench.runner import train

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
        if getattr(DECODERS[decoder_name], "needs_lanes", False) and not dm.has_lanes():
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
            "type_weights": type_weights_arg(type_weights, dm.manifest),
            "schedule": schedule,
            "context_range": dm.context_option(),
            "align_heading": getattr(dm.params, "align_heading", False),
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
    except (InputError, FileNotFoundError, FileExistsError, ValueError) as e:
        fail(str(e))
    score = "n/a" if result.best_score is None else f"{result.best_score:.4f}"
    console.print(f"trained in {result.seconds:.1f} s; best val/{dm.spec.primary_metric} {score}")
    stdout.print(str(result.best))


def _data_label(raw: list[Path] | None, data: Path | None) -> str:
    if raw:
        return ", ".join(str(p) for p in raw)
    return str(data)


def _predictor_with_data(
    dataset: str,
    checkpoint: Path | None,
    baseline: str | None,
    raw: list[Path] | None,
    data: Path | None,
    map_dir: Path | None,
):
    """A model (checkpoint or baseline) and a datamodule windowed as the checkpoint's training data was."""
    from ust_bench.runner import load_predictor

    spec = DATAMODULES[dataset].spec
    model, name, info = load_predictor(checkpoint, baseline, spec.hist_steps, spec.fut_steps)
    hp = info.get("hparams", {})
    dm = make_datamodule(
        dataset,
        raw,
        data,
        context_range=hp.get("context_range") or None,
        align_heading=bool(hp.get("align_heading", False)),
        map_dir=map_dir,
    )
    return model, name, info, dm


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

    from ust_bench.results import append_record
    from ust_bench.runner import evaluate

    if (checkpoint is None) == (baseline is None):
        fail("give exactly one of --checkpoint or --baseline")
    if (raw is None) == (data is None):
        fail("give exactly one of --raw or --data")
    try:
        spec = DATAMODULES[dataset.value].spec
        model, name, info, dm = _predictor_with_data(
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
    except (InputError, FileNotFoundError, KeyError, ValueError) as e:
        fail(e.args[0] if isinstance(e, KeyError) else str(e))
    result = _shape_metrics(values, spec)
    if record:
        append_record(
            {
                "dataset": dataset.value,
                "model": name,
                "split": split,
                "data": _data_label(raw, data),
                "data_label": _short_label(raw, data),
                "metrics": values,
                "count": count,
                **info,
            }
        )
    if as_json:
        print(dumps(result | {"count": count}))
        return
    t = Table(title=f"{name} on {dataset.value} {split} ({count:,} samples)")
    t.add_column("metric")
    t.add_column("value", justify="right")
    for k, v in values.items():
        t.add_row(k, ", ".join(f"{x:.3f}" for x in v) if isinstance(v, list) else f"{v:.4f}")
    stdout.print(t)


def _short_label(raw: list[Path] | None, data: Path | None) -> str:
    if raw:
        p = raw[0]
        return (p.parent.name + "/" + p.name) if len(raw) == 1 else f"{len(raw)} files"
    return data.name if data else "?"


def _shape_metrics(values: dict, spec) -> dict:
    """Lower-case keys as ``score --json`` prints them: per-class ADE/FDE grouped (ApolloScape), ``k`` beside the
    best-of-K metrics (Argoverse), RMSE at whole seconds (NGSIM)."""
    from ust_bench.metrics import DEFAULT_K

    shaped: dict = {}
    values = dict(values)
    if "rmse" in values:
        per_step = values.pop("rmse")
        secs = {round((i + 1) * spec.dt, 6): v for i, v in enumerate(per_step)}
        shaped["rmse"] = {f"{int(s)}s": v for s, v in secs.items() if float(s).is_integer()}
    if any(k.startswith("min_") or k == "miss_rate" for k in values):
        shaped["k"] = DEFAULT_K
    for k, v in values.items():
        for prefix in ("ade_", "fde_"):
            if k.startswith(prefix):
                group = shaped.setdefault(prefix[:-1], {})
                if not isinstance(group, dict):  # plain "ade" was asked for too
                    group = shaped[prefix[:-1]] = {"all": group}
                group[k[len(prefix) :]] = v
                break
        else:
            if isinstance(shaped.get(k), dict):
                shaped[k]["all"] = v
            else:
                shaped[k] = v
    return shaped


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
    from ust_bench.runner import predict_submission

    if (checkpoint is None) == (baseline is None):
        fail("give exactly one of --checkpoint or --baseline")
    try:
        model, _, _, dm = _predictor_with_data(
            dataset.value, checkpoint, baseline.value if baseline else None, raw, None, map_dir
        )
        written = predict_submission(dataset.value, model, dm, _raw_arg(raw), out_dir)
    except (InputError, FileNotFoundError, ValueError) as e:
        fail(str(e))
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
    if gt is None:
        fail("--gt is required")
    try:
        if fmt.value == "apolloscape":
            from ust_bench.scoring import score_apolloscape

            if result is None or considered is None:
                fail("apolloscape needs --result, --gt and --considered")
            scores = score_apolloscape(result, gt, considered)
        else:
            from ust_bench.scoring_argoverse import score_argoverse

            if pred is None:
                fail("argoverse needs --pred FILE.npz and --gt CSV_DIR")
            scores = score_argoverse(pred, gt, k=k)
    except (InputError, ValueError, FileNotFoundError) as e:
        fail(str(e))
    if as_json:
        print(dumps(scores))
        return
    if fmt.value == "argoverse":
        t = Table(title=f"Argoverse forecasting metric (K = {scores['k']}, {scores['count']} sequences)")
        for col in ("minADE", "minFDE", "miss rate"):
            t.add_column(col, justify="right")
        t.add_row(f"{scores['min_ade']:.4f}", f"{scores['min_fde']:.4f}", f"{scores['miss_rate']:.4f}")
        stdout.print(t)
        return
    t = Table(title=f"ApolloScape leaderboard metric: {result.name}")
    for col in ("", "vehicle", "pedestrian", "bicycle", "weighted"):
        t.add_column(col, justify="right")
    for m in ("ade", "fde"):
        t.add_row(
            m.upper(), *(f"{scores[m][c]:.4f}" for c in ("vehicle", "pedestrian", "bicycle")), f"{scores['ws' + m]:.4f}"
        )
    stdout.print(t)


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
    import numpy as np
    import torch

    from ust_bench.data.schema import F_IS_TARGET, F_X, F_Y
    from ust_bench.plots import plot_scene
    from ust_bench.runner import prediction_dataset

    if not raw:
        fail("--raw is required")
    try:
        model, name, _, dm = _predictor_with_data(dataset.value, checkpoint, None, raw, None, map_dir)
        ds = prediction_dataset(dm, _raw_arg(raw))
        meta = ds.meta
        names = meta.column("recording").to_pylist()
        if sequence not in names:
            unique = list(dict.fromkeys(names))
            shown = ", ".join(unique[:10]) + (" ..." if len(unique) > 10 else "")
            fail(f"sequence {sequence!r} not in the input; have: {shown}")
        ok = np.array(names) == sequence
        if track is not None:
            ok &= meta.column("track_id").to_numpy() == track
        if frame is not None:
            ok &= meta.column("frame").to_numpy() == frame
        if not ok.any():
            fail(f"no sample of {sequence!r} with track {track} and frame {frame}")
        batch = ds.__getitems__([int(np.flatnonzero(ok)[0])])
        with torch.no_grad():
            pred = model(batch)
        world = batch.to_world
        hist = world(batch.hist)[0].numpy()  # [Th, 2]
        hist[~batch.hist_mask[0].numpy()] = np.nan
        fut = world(batch.fut)[0].numpy() if bool(batch.fut_mask.any()) else None  # [Tf, 2]
        if fut is not None:
            fut[~batch.fut_mask[0].numpy()] = np.nan
        lanes = []
        if batch.lanes is not None:
            lanes = [world(batch.lanes[:, i])[0].numpy() for i in range(batch.lanes.shape[1]) if batch.lane_mask[0, i]]
        prob = None if pred.prob is None else pred.prob[0].numpy()
        own = batch.points[:, F_IS_TARGET] == 1  # [P]
        ctx = world(batch.points[~own][None, :, [F_X, F_Y]])[0].numpy()  # [N, 2] the encoder's context points
        path = plot_scene(
            out_file,
            history=hist,
            future=fut,
            predictions=world(pred.traj)[0].numpy(),
            probs=prob,
            lanes=lanes,
            context=ctx,
            title=f"{name} on {dataset.value} sequence {sequence} (K = {pred.traj.shape[1]})",
        )
    except (InputError, FileNotFoundError, ValueError) as e:
        fail(str(e))
    stdout.print(str(path))


@app.command("table")
def table_cmd(
    dataset: Annotated[DatasetName | None, typer.Argument(help="one dataset (default: every table with data)")] = None,
) -> None:
    """Render the paper's tables: published rows beside our measured ones (from results/)."""
    from ust_bench.results import read_records
    from ust_bench.tables import TABLES

    names = [dataset.value] if dataset else list(TABLES)
    shown = 0
    for name in names:
        if name not in TABLES:
            fail(f"no table for {name!r}; tables: {sorted(TABLES)}")
        records = read_records(name)
        if dataset is None and not records:
            continue
        stdout.print(TABLES[name](records))
        shown += 1
    if not shown:
        stdout.print(f"no results yet under {paths.results_root()}; run `ust-bench eval` first. Published tables:")
        for name in TABLES:
            stdout.print(TABLES[name]([]))


@app.command("demo")
def demo_cmd(
    workdir: Annotated[Path | None, typer.Option(help="where the synthetic data and run go")] = None,
    epochs: Annotated[int, typer.Option(help="UST training epochs (ApolloScape format)")] = 20,
    argoverse_epochs: Annotated[int, typer.Option(help="centerline-decoder epochs; 0 skips that part")] = 10,
    seed: Annotated[int, typer.Option()] = 0,
) -> None:
    """The main job on the embedded synthetic default: synthesise, prepare, train UST, evaluate UST and CV."""
    import shutil

    from ust_bench.data import synthetic
    from ust_bench.results import append_record
    from ust_bench.runner import evaluate, load_predictor, predict_submission, train
    from ust_bench.scoring import score_apolloscape
    from ust_bench.tables import apolloscape_table

    t0 = time.perf_counter()
    work = workdir or paths.home() / "demo"
    raw_dir, test_dir, run_dir = work / "raw" / "apolloscape", work / "raw" / "apolloscape_test", work / "run"
    for d in (raw_dir, test_dir, run_dir):
        shutil.rmtree(d, ignore_errors=True)
    console.rule("1/6 synthesise ApolloScape-format traffic")
    files = synthetic.write_apolloscape(raw_dir, n_files=6, frames_per_file=100, seed=seed)  # ~12k samples
    test_input, test_gt, test_considered = synthetic.write_apolloscape_test(test_dir, seed=seed + 1)
    console.print(f"{len(files)} train-format files in {raw_dir}; test input {test_input.name}")
    console.rule("2/6 prepare point-set shards")
    dm = make_datamodule("apolloscape", [raw_dir], None, augment_rotation=True, seed=seed, cache=work / "cache")
    directory, manifest, reused, secs = prepare_with_progress(dm)
    render_manifest(manifest, directory, reused, secs)
    dm.setup()
    console.rule(f"3/6 train UST ({epochs} epochs)")
    result = train(
        dm,
        run_dir,
        epochs=epochs,
        seed=seed,
        model_kw={"target_branch": True, "dec_output": "residual", "context_range": dm.context_option()},
    )
    console.rule("4/6 evaluate UST and constant velocity on the held-out files")
    label = "synthetic demo"
    records = []
    for ckpt, base in ((result.best, None), (None, "cv")):
        model, name, info = load_predictor(ckpt, base, dm.spec.hist_steps, dm.spec.fut_steps)
        values, count = evaluate(model, dm.loader("val", batch_size=256), list(dm.spec.metrics))
        rec = {
            "dataset": "apolloscape",
            "model": name,
            "split": "val",
            "data": str(raw_dir),
            "data_label": label,
            "metrics": values,
            "count": count,
            **info,
        }
        records.append(append_record(rec))
    console.rule("5/6 leaderboard round trip: predict the synthetic test input, score it like the official evaluator")
    model, _, _ = load_predictor(result.best, None, dm.spec.hist_steps, dm.spec.fut_steps)
    sub_dir = work / "submission"
    res_file, _ = predict_submission("apolloscape", model, dm, test_input, sub_dir)
    scores = score_apolloscape(res_file, test_gt, test_considered)
    stdout.print(apolloscape_table(records))
    ust, cv = (r["metrics"] for r in records)
    stdout.print(
        f"ApolloScape-format: UST WSADE {ust['wsade']:.3f} vs CV {cv['wsade']:.3f} "
        f"(ratio {ust['wsade'] / cv['wsade']:.2f}); "
        f"vehicles, where the leader's braking is only visible in the context: ADE {ust['ade_vehicle']:.3f} vs "
        f"{cv['ade_vehicle']:.3f}. Test submission scored WSADE {scores['wsade']:.3f}, WSFDE {scores['wsfde']:.3f}."
    )
    if argoverse_epochs > 0:
        _demo_argoverse(work, argoverse_epochs, seed)
    console.print(f"demo finished in {time.perf_counter() - t0:.0f} s")


def _demo_argoverse(work: Path, epochs: int, seed: int) -> None:
    """Synthetic Argoverse with lane maps: the centerline decoder against CV, NN+map and LSTM+map (the paper's Table II
    baselines; the LSTM is cheap, so it gets 5x the epochs), and one scene figure."""
    import shutil

    import numpy as np
    import torch

    from ust_bench.data.synthetic_argoverse import write_argoverse
    from ust_bench.plots import plot_scene
    from ust_bench.results import append_record
    from ust_bench.runner import evaluate, load_predictor, train
    from ust_bench.tables import argoverse_table

    console.rule("6/6 Argoverse-format sequences with a lane map: the centerline multimodal decoder (K = 6)")
    av_dir, run_dir = work / "raw" / "argoverse", work / "run_argoverse"
    for d in (av_dir, run_dir):
        shutil.rmtree(d, ignore_errors=True)
    csv_dir, map_dir = write_argoverse(av_dir, n_sequences=200, seed=seed)
    dm = make_datamodule("argoverse", [csv_dir], None, seed=seed, cache=work / "cache", map_dir=map_dir)
    prepare_with_progress(dm)
    dm.setup()
    result = train(
        dm,
        run_dir,
        epochs=epochs,
        seed=seed,
        model_kw={"decoder": "centerline", "target_branch": True, "dec_output": "residual", "context_range": 50.0},
    )
    lstm_map = train(dm, work / "run_argoverse_lstm_map", epochs=5 * epochs, seed=seed, progress=False,
                     model_kw={"network": "lstm_map", "context_range": 50.0})  # fmt: skip
    records = []
    for ckpt, base in ((result.best, None), (lstm_map.best, None), (None, "nn_map"), (None, "cv")):
        model, name, info = load_predictor(ckpt, base, dm.spec.hist_steps, dm.spec.fut_steps)
        if hasattr(model, "fit"):  # nearest neighbour: the training split is its memory
            model.fit(dm.loader("train", batch_size=64))
        values, count = evaluate(model, dm.loader("val", batch_size=64), list(dm.spec.metrics))
        rec = {"dataset": "argoverse", "model": name, "split": "val", "data": str(csv_dir),
               "data_label": "synthetic demo", "metrics": values, "count": count, **info}  # fmt: skip
        records.append(append_record(rec))
    stdout.print(argoverse_table(records))
    model, _, _ = load_predictor(result.best, None, dm.spec.hist_steps, dm.spec.fut_steps)
    val = dm.dataset("val")
    n_lanes = val.data.lanes.num_lanes if val.data.lanes is not None else None
    pick = int(np.argmax(n_lanes >= 2)) if n_lanes is not None and (n_lanes >= 2).any() else 0  # a fork if any
    batch = val.__getitems__([pick])
    with torch.no_grad():
        pred = model(batch)
    world = batch.to_world
    lanes = [world(batch.lanes[:, i])[0].numpy() for i in range(batch.lanes.shape[1]) if batch.lane_mask[0, i]]
    fig = plot_scene(
        work / "argoverse_scene.png",
        history=world(batch.hist)[0].numpy(),
        future=world(batch.fut)[0].numpy(),
        predictions=world(pred.traj)[0].numpy(),
        probs=None if pred.prob is None else pred.prob[0].numpy(),
        lanes=lanes,
        title="UST, centerline decoder: synthetic Argoverse validation scene",
    )
    console.print(f"scene figure: {fig}")


def main() -> None:
    try:
        app()
    except InputError as e:  # pragma: no cover - commands catch their own
        console.print(f"[bold red]error:[/] {escape(str(e))}")
        sys.exit(2)
