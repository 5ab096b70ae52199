"""The ``ust-bench`` command line (Typer). Commands stay thin: they parse, call the library, and render."""

from __future__ import annotations

import enum
import sys
import time
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

from ust_bench import paths
from ust_bench.data.datamodule import DATAMODULES
from ust_bench.data.windows import WindowParams
from ust_bench.errors import InputError

app = typer.Typer(add_completion=False, no_args_is_help=True, help="UST trajectory-prediction benchmark.")
console = Console(stderr=True)
out = Console()

DatasetName = enum.Enum("DatasetName", {k: k for k in DATAMODULES}, type=str)  # built from the registry


@app.callback()
def root() -> None:
    """UST trajectory-prediction benchmark: prepare, train, eval, predict, score, table, plot, demo."""


def fail(message: str, code: int = 2) -> None:
    console.print(f"[bold red]error:[/] {message}")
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
):
    cls = DATAMODULES[dataset]
    params = WindowParams(
        context_range=cls.spec.context_range if context_range is None else context_range,
        align_heading=align_heading,
    )
    return cls(
        raw=_raw_arg(raw) if raw else None,
        data_dir=data,
        cache_root=cache,
        params=params,
        batch_size=batch_size,
        augment_rotation=augment_rotation,
        seed=seed,
    )


def prepare_with_progress(dm) -> tuple[Path, dict, bool, float]:
    """Run ``prepare_data`` with a progress bar; returns (dir, manifest, reused, seconds)."""
    from ust_bench.data.shards import prepare

    t0 = time.perf_counter()
    splits = dm.splits()
    n_files = sum(len(v) for v in splits.values())
    with _progress() as bar:
        task = bar.add_task(f"prepare {dm.spec.name}", total=n_files, file="")

        def tick(path: Path) -> None:
            bar.update(task, advance=1, file=path.name)

        directory, manifest, reused = prepare(dm.spec, dm.reader.read, splits, dm.cache_root, dm.params, progress=tick)
        if reused:
            bar.update(task, completed=n_files, file="(cached)")
    return directory, manifest, reused, time.perf_counter() - t0


@app.command("prepare")
def prepare_cmd(
    dataset: Annotated[DatasetName, typer.Argument(help="dataset to prepare")],
    raw: Annotated[list[Path], typer.Option("--raw", help="raw directory or files (repeat for several)")],
    out_dir: Annotated[Path | None, typer.Option("--out", help="cache root (default: $UST_BENCH_CACHE)")] = None,
    context_range: Annotated[float | None, typer.Option(help="neighbour range in metres")] = None,
    align_heading: Annotated[bool, typer.Option(help="rotate samples to the target's heading")] = False,
) -> None:
    """Convert raw files into parquet point-set shards and print a summary."""
    try:
        dm = make_datamodule(
            dataset.value, raw, None, context_range=context_range, align_heading=align_heading, cache=out_dir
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
            f"{st['points'] / max(st['samples'], 1):.1f}",
            *(f"{pt.get(k, 0):,}" for k in ("car", "truck", "pedestrian", "cyclist", "unknown")),
        )
    out.print(t)
    skipped = manifest.get("skipped") or {}
    out.print(
        f"files {tot['files']}, rows {tot['rows']:,}, frames {tot['frames']:,}, agents {tot['agents']:,}; "
        + (f"skipped {sum(skipped.values())} ({skipped}); " if skipped else "")
        + f"{seconds:.2f} s"
    )


def main() -> None:
    try:
        app()
    except InputError as e:  # pragma: no cover - commands catch their own
        console.print(f"[bold red]error:[/] {e}")
        sys.exit(2)


_ = paths  # used by later commands
