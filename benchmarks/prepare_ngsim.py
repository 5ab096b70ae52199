"""NGSIM conversion speed and memory (issue 5, "Bad input and speed") on a >= 1M-row raw file.

Issue 5 targets >= 500k rows/s for parsing plus windowing on 2 cores (the 1.5 GB US-101 + I-80 set in under a
minute; conv-social-pooling's MATLAB preprocessing takes users about 36 hours). No raw NGSIM file exists here, so
the input is a synthetic highway in the raw format (``datasets.ngsim.synthetic.write_ngsim``), written once by a child
process so that the simulation's memory counts nowhere. Two layouts of the same rows are timed: ``single``
(one space between columns, what our generator writes) and ``padded`` (runs of spaces and indented lines, as
NGSIM's own text files are), since whitespace normalisation is a real part of the cost.

What "windowing" means here: NGSIM is prepared lazily (``ust_bench.datasets.ngsim.store``). ``prepare`` parses, applies
the protocol (feet -> metres, split, segments, sample rule) and writes each recording's rows and the sample index;
the point sets are cut per batch when training. So the benchmark times both halves:

1. ``prepare`` (the CLI's ``prepare ngsim``): parse + protocol + sample index + parquet, in a fresh child process
   per layout and worker count (``workers=1``: one process with Arrow's threads; ``workers=N``, default every core:
   text blocks parsed by N forked workers while the child cuts and writes), with the child's peak RSS and its
   workers' largest. The rows/s on every core is compared with the 500k target; CPU seconds include the workers'.
2. per-batch windowing (``HighwaySampleDataset.__getitems__``) of random training batches of 128, UST (+-90 ft) and
   UST-180 (+-180 ft), in samples/s, against the reference it must not slow down: a UST training step
   (forward + backward + Adam, paper model) on the same batches, measured in the same run.
3. opt-in ``--materialise``: windowing every sample at once (what a materialised point-set cache would have to do
   before training), for comparison.

Usage::

    python benchmarks/prepare_ngsim.py [--raw FILE] [--rows-target 1000000] [--layout both] [--workers 1 2]
        [--keep DIR] [--materialise] [--json]

``--keep DIR`` writes the synthetic files into DIR once and reuses them in later runs (writing them takes about a
minute). Exits 1 when ``prepare`` on every core misses the rows/s target on any layout.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any, Final

import numpy as np

from machine import cpu_model

ROWS_TARGET_PER_S: Final[float] = 500_000.0  # issue 5: parsing + windowing on 2 cores
ROWS_PER_VEHICLE: Final[float] = 320.0  # rows one synthetic vehicle contributes on the default road, roughly
BATCH: Final[int] = 128  # the paper's batch size


def peak_rss_mb() -> float:
    """Peak resident set size of this process in MiB (Linux reports KiB)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def make_file(out_dir: Path, rows_target: int, seed: int, padded: bool) -> Path:
    """Write a synthetic raw file of at least ``rows_target`` rows in a child process; returns its path."""
    n_vehicles = int(rows_target / ROWS_PER_VEHICLE * 1.1) + 1
    duration = n_vehicles / 2.7  # the default demand: 400 vehicles in 150 s
    code = (
        "import sys; from pathlib import Path; from ust_bench.datasets.ngsim.synthetic import write_ngsim; "
        f"print(write_ngsim(Path(sys.argv[1]), n_vehicles={n_vehicles}, duration_s={duration:.1f}, seed={seed}, "
        f"padded={padded}))"
    )
    done = subprocess.run([sys.executable, "-c", code, str(out_dir)], check=True, capture_output=True, text=True)
    return Path(done.stdout.strip())


def _cpu_s(who: int) -> float:
    ru = resource.getrusage(who)
    return ru.ru_utime + ru.ru_stime


def _prepare_child(raw: str, cache: str, workers: int, out: Any) -> None:
    """Runs in a fresh process: time ``prepare`` alone and report its peak RSS and CPU time (its workers' too)."""
    from ust_bench.data.datamodule import PointSetDataModule
    from ust_bench.datasets import DATASETS

    dm = PointSetDataModule(DATASETS["ngsim"], raw=Path(raw), cache_root=Path(cache), workers=workers)
    base_rss = peak_rss_mb()
    t0, cpu0 = time.perf_counter(), _cpu_s(resource.RUSAGE_SELF)
    directory, manifest, reused = dm.run_prepare()
    seconds = time.perf_counter() - t0
    cpu = _cpu_s(resource.RUSAGE_SELF) - cpu0 + _cpu_s(resource.RUSAGE_CHILDREN)
    assert not reused
    out.put({
        "workers": workers,
        "seconds": seconds,
        "cpu_s": cpu,
        "rows": manifest["totals"]["rows"],
        "samples": {s: st["samples"] for s, st in manifest["splits"].items()},
        "cache_mb": sum(p.stat().st_size for p in directory.rglob("*") if p.is_file()) / 2**20,
        "rss_before_mb": base_rss,
        "rss_peak_mb": peak_rss_mb(),
        "worker_rss_peak_mb": resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024,
        "directory": str(directory),
    })  # fmt: skip


def time_prepare(raw: Path, cache: Path, workers: int) -> dict[str, Any]:
    ctx = mp.get_context("spawn")
    q = ctx.Queue()
    p = ctx.Process(target=_prepare_child, args=(str(raw), str(cache), workers, q))
    p.start()
    res = q.get()
    p.join()
    if p.exitcode != 0:
        raise RuntimeError(f"prepare child exited with {p.exitcode}")
    res["rows_per_s"] = res["rows"] / res["seconds"]
    res["rows_per_cpu_s"] = res["rows"] / res["cpu_s"]
    res["bytes"] = raw.stat().st_size
    return res


def time_batches(directory: Path, n_batches: int, seed: int) -> dict[str, Any]:
    """Per-batch windowing of random training batches, and a UST training step on the same batches."""
    import torch

    from ust_bench.datasets.ngsim.highway import UST180_CONTEXT, UST_CONTEXT
    from ust_bench.datasets.ngsim.spec import NGSIM
    from ust_bench.datasets.ngsim.store import HighwaySampleDataset, read_highway_split
    from ust_bench.models import build_ust

    t0 = time.perf_counter()
    split = read_highway_split(directory, "train")
    res: dict[str, Any] = {"load_train_s": time.perf_counter() - t0, "train_samples": len(split)}
    rng = np.random.default_rng(seed)
    picks = [rng.choice(len(split), BATCH, replace=False) for _ in range(n_batches)]
    batches = None
    for name, params in (("ust", UST_CONTEXT), ("ust180", UST180_CONTEXT)):
        ds = HighwaySampleDataset([split], params)
        t0 = time.perf_counter()
        for r in range(len(ds.recordings)):
            ds.index(r)
        res[f"{name}_index_s"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        got = [ds.__getitems__(p) for p in picks]
        dt = time.perf_counter() - t0
        res[f"{name}_window_ms_per_batch"] = dt / n_batches * 1e3
        res[f"{name}_window_samples_per_s"] = n_batches * BATCH / dt
        res[f"{name}_points_per_sample"] = sum(b.points.shape[0] for b in got) / (n_batches * BATCH)
        if name == "ust":
            batches = got
    torch.manual_seed(seed)
    model = build_ust(NGSIM.hist_steps, NGSIM.fut_steps)
    model.train()
    opt = torch.optim.Adam(model.parameters(), lr=3e-4, weight_decay=1e-4)

    def step(b: Any) -> None:
        opt.zero_grad(set_to_none=True)
        model.loss(model(b), b).backward()
        opt.step()

    step(batches[0])  # warm-up
    t0 = time.perf_counter()
    for b in batches:
        step(b)
    dt = time.perf_counter() - t0
    res["ust_train_samples_per_s"] = n_batches * BATCH / dt
    res["window_share_of_step_pct"] = 100 * res["ust_window_ms_per_batch"] / (dt / n_batches * 1e3)
    return res


def time_materialise(raw: Path) -> dict[str, Any]:
    """Window every sample of every recording at once (UST box), counting and dropping the point sets."""
    from ust_bench.datasets.ngsim.highway import UST_CONTEXT, window_highway_recording
    from ust_bench.datasets.ngsim.reader import iter_recordings, read_table

    t0 = time.perf_counter()
    table = read_table(raw)
    samples = points = 0
    for rec in iter_recordings(table):
        out = window_highway_recording(rec, params=UST_CONTEXT)
        samples += len(out)
        points += sum(len(p) for p in out.points)
        del out
    dt = time.perf_counter() - t0
    return {"seconds": dt, "rows_per_s": len(table) / dt, "samples": samples, "float32_points_gb": points * 32 / 1e9}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--raw", type=Path, default=None, help="a raw NGSIM file (default: write synthetic ones)")
    ap.add_argument("--rows-target", type=int, default=1_000_000, help="rows of the synthetic file")
    ap.add_argument("--layout", choices=("single", "padded", "both"), default="both", help="synthetic text layout")
    ap.add_argument("--workers", type=int, nargs="+", default=None, help="worker counts (default: 1 and every core)")
    ap.add_argument("--keep", type=Path, default=None, help="write the synthetic files here once, reuse them later")
    ap.add_argument("--batches", type=int, default=40, help="random training batches for the per-batch figures")
    ap.add_argument("--materialise", action="store_true", help="also window every sample at once")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    args = ap.parse_args()
    cores = os.cpu_count() or 1
    counts = args.workers or sorted({1, cores})
    res: dict[str, Any] = {
        "target_rows_per_s": ROWS_TARGET_PER_S,
        "cpu_model": cpu_model(),
        "cpu_count": cores,
        "load_avg_1min_start": os.getloadavg()[0],
    }
    with tempfile.TemporaryDirectory() as tmp:
        layouts = ["given"] if args.raw else (["single", "padded"] if args.layout == "both" else [args.layout])
        for layout in layouts:
            home = (args.keep or Path(tmp)) / layout
            raw = args.raw or next(home.glob("*.txt"), None)
            if raw is None:
                raw = make_file(home, args.rows_target, args.seed, layout == "padded")
            for w in counts:  # a fresh process and cache for each
                res[f"prepare_{layout}_w{w}"] = time_prepare(raw, Path(tmp) / f"cache-{layout}-{w}", w)
        first = f"prepare_{layouts[0]}_w{counts[-1]}"
        res["batches"] = time_batches(Path(res[first]["directory"]), args.batches, args.seed)
        if args.materialise:
            raw = args.raw or next(((args.keep or Path(tmp)) / layouts[0]).glob("*.txt"))
            res["materialise"] = time_materialise(raw)
    res["load_avg_1min_end"] = os.getloadavg()[0]
    top = max(counts)
    res["target_met"] = all(res[f"prepare_{lay}_w{top}"]["rows_per_s"] >= ROWS_TARGET_PER_S for lay in layouts)
    if args.json:
        print(json.dumps(res))
    else:
        for k, v in res.items():
            if isinstance(v, dict):
                print(f"{k}:")
                for kk, vv in v.items():
                    print(f"  {kk:>28}: {vv:,.3f}" if isinstance(vv, float) else f"  {kk:>28}: {vv}")
            else:
                print(f"{k}: {v}")
    return 0 if res["target_met"] else 1


if __name__ == "__main__":
    sys.exit(main())
