"""Speed of the ApolloScape data layer (issue 2, "Speed"): conversion of the real train set, and shard decoding.

Three measurements, each into a fresh temporary cache root so nothing is reused:

1. ``ust-bench prepare apolloscape --raw RAW --out TMP`` as a subprocess: the whole user-visible cost, Python start
   and imports included. Target: under 15 s on the 2-core development machine.
2. The same conversion in-process (``PointSetDataModule.prepare_data``, the code path the CLI calls): the
   conversion alone, without start-up.
3. Decoding the prepared shards: ``read_split`` of every split, then gathering every batch of a shuffled epoch with
   ``PointSetDataset.__getitems__``. Target: over 10M points/s (the figure issue 2 quotes for this layout).

Usage::

    python benchmarks/prepare_apolloscape.py [--raw DIR] [--json] [--decode-repeats 3]

Exits 1 when a target is missed, 2 when the two conversions disagree.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any, Final

import numpy as np

from ust_bench.data.datamodule import PointSetDataModule
from ust_bench.data.dataset import PointSetDataset
from ust_bench.data.shards import read_split
from ust_bench.datasets import DATASETS
from ust_bench.paths import real_data_root

PREPARE_TARGET_S: Final[float] = 15.0  # issue 2: the whole real train set, Python start included
DECODE_TARGET_PTS: Final[float] = 10e6  # issue 2: points/s the one-row-per-sample layout decodes at
BATCH_SIZE: Final[int] = 128  # the paper's batch size


def cli_executable() -> list[str]:
    """The installed ``ust-bench`` entry point beside this interpreter (falls back to the one on PATH)."""
    beside = Path(sys.executable).with_name("ust-bench")
    if beside.is_file():
        return [str(beside)]
    found = shutil.which("ust-bench")
    if found is None:
        raise SystemExit("ust-bench is not installed (pip install -e .)")
    return [found]


def time_subprocess(raw: Path, root: Path) -> tuple[float, float]:
    """Wall seconds of ``ust-bench prepare`` in a fresh process, and the CPU seconds (user + system) it used."""
    cmd = [*cli_executable(), "prepare", "apolloscape", "--raw", str(raw), "--out", str(root)]
    env = os.environ | {"COLUMNS": "200"}
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env)
    seconds = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    if proc.returncode != 0:
        raise SystemExit(f"ust-bench prepare failed ({proc.returncode}):\n{proc.stderr}")
    return seconds, cpu


def time_in_process(raw: Path, root: Path) -> tuple[float, float, PointSetDataModule]:
    """Wall and CPU seconds of the in-process conversion (imports already done).

    CPU seconds (this process, all threads) tell how much of the wall time other load on a shared machine took.
    """
    dm = PointSetDataModule(DATASETS["apolloscape"], raw=raw, cache_root=root)
    t0, c0 = time.perf_counter(), time.process_time()
    dm.prepare_data()
    seconds, cpu = time.perf_counter() - t0, time.process_time() - c0
    dm.setup()
    return seconds, cpu, dm


def time_decode(directory: Path, splits: list[str], seed: int = 0) -> dict[str, float]:
    """Seconds to decode every split and to gather one shuffled epoch of batches; points counted once."""
    t0 = time.perf_counter()
    decoded = [read_split(directory / s) for s in splits]
    t_read = time.perf_counter() - t0
    rng = np.random.default_rng(seed)
    t0 = time.perf_counter()
    gathered = 0
    for arrays in decoded:
        ds = PointSetDataset(arrays)
        order = rng.permutation(len(ds))
        for i in range(0, len(order), BATCH_SIZE):
            gathered += ds.__getitems__(order[i : i + BATCH_SIZE]).points.shape[0]
    t_gather = time.perf_counter() - t0
    points = int(sum(a.offsets[-1] for a in decoded))
    assert gathered == points, (gathered, points)
    return {"points": points, "read_s": t_read, "gather_s": t_gather}


def run(raw: Path, decode_repeats: int) -> dict[str, Any]:
    with tempfile.TemporaryDirectory(prefix="ust_bench_bench_") as tmp:
        sub_s, sub_cpu = time_subprocess(raw, Path(tmp) / "subprocess")
        inproc_s, inproc_cpu, dm = time_in_process(raw, Path(tmp) / "inprocess")
        m = dm.manifest
        assert m is not None
        splits = [s for s, st in m["splits"].items() if st["samples"] > 0]
        sub_dirs = list((Path(tmp) / "subprocess" / "apolloscape").iterdir())
        sub_manifest = json.loads((sub_dirs[0] / "manifest.json").read_text())
        agree = sub_manifest["splits"] == m["splits"] and sub_manifest["totals"] == m["totals"]
        runs = [time_decode(dm.resolve_dir(), splits, seed=r) for r in range(decode_repeats)]
    best = min(runs, key=lambda r: r["read_s"] + r["gather_s"])
    rows = m["totals"]["rows"]
    samples = sum(st["samples"] for st in m["splits"].values())
    decode_s = best["read_s"] + best["gather_s"]
    result = {
        "files": m["totals"]["files"],
        "rows": rows,
        "samples": samples,
        "points": best["points"],
        "subprocess_s": round(sub_s, 3),
        "subprocess_rows_per_s": round(rows / sub_s),
        "subprocess_samples_per_s": round(samples / sub_s),
        "subprocess_cpu_s": round(sub_cpu, 3),
        "in_process_s": round(inproc_s, 3),
        "in_process_rows_per_s": round(rows / inproc_s),
        "in_process_samples_per_s": round(samples / inproc_s),
        "in_process_cpu_s": round(inproc_cpu, 3),
        "manifest_seconds": m["seconds"],
        "prepare_target_s": PREPARE_TARGET_S,
        "prepare_ok": sub_s < PREPARE_TARGET_S,
        "decode_read_s": round(best["read_s"], 4),
        "decode_gather_s": round(best["gather_s"], 4),
        "decode_read_points_per_s": round(best["points"] / best["read_s"]),
        "decode_gather_points_per_s": round(best["points"] / best["gather_s"]),
        "decode_points_per_s": round(best["points"] / decode_s),
        "decode_repeats": decode_repeats,
        "decode_target_points_per_s": DECODE_TARGET_PTS,
        "decode_ok": best["points"] / decode_s > DECODE_TARGET_PTS,
        "conversions_agree": agree,
        "cpus": os.cpu_count(),
        "load_avg_1m": round(os.getloadavg()[0], 2),
    }
    return result


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--raw", type=Path, default=real_data_root() / "apolloscape" / "prediction_train")
    parser.add_argument("--json", action="store_true", help="print one JSON object and nothing else")
    parser.add_argument("--decode-repeats", type=int, default=3, help="decode passes; the fastest is reported")
    args = parser.parse_args()
    if not args.raw.is_dir():
        print(f"error: {args.raw}: no such directory (set UST_BENCH_DATA or pass --raw)", file=sys.stderr)
        return 2
    r = run(args.raw, args.decode_repeats)
    if args.json:
        print(json.dumps(r))
    else:
        mark = {True: "ok", False: "MISSED"}
        print(f"ApolloScape train set: {r['files']} files, {r['rows']:,} rows -> {r['samples']:,} samples")
        print(
            f"ust-bench prepare (subprocess, Python start included): {r['subprocess_s']:.2f} s, "
            f"{r['subprocess_rows_per_s']:,} rows/s, {r['subprocess_samples_per_s']:,} samples/s "
            f"({r['subprocess_cpu_s']:.2f} s CPU) "
            f"[target < {PREPARE_TARGET_S:.0f} s: {mark[r['prepare_ok']]}]"
        )
        print(
            f"in-process conversion: {r['in_process_s']:.2f} s, {r['in_process_rows_per_s']:,} rows/s, "
            f"{r['in_process_samples_per_s']:,} samples/s ({r['in_process_cpu_s']:.2f} s CPU)"
        )
        print(
            f"decode {r['points']:,} points (best of {r['decode_repeats']}): read_split {r['decode_read_s']:.3f} s "
            f"({r['decode_read_points_per_s'] / 1e6:.1f}M points/s), gather {r['decode_gather_s']:.3f} s "
            f"({r['decode_gather_points_per_s'] / 1e6:.1f}M points/s), together "
            f"{r['decode_points_per_s'] / 1e6:.1f}M points/s [target > {DECODE_TARGET_PTS / 1e6:.0f}M: "
            f"{mark[r['decode_ok']]}]"
        )
        print(f"machine: {r['cpus']} CPUs, 1-min load average {r['load_avg_1m']} (wall times grow with the load)")
    if not r["conversions_agree"]:
        print("error: the subprocess and in-process conversions disagree", file=sys.stderr)
        return 2
    return 0 if r["prepare_ok"] and r["decode_ok"] else 1


if __name__ == "__main__":
    sys.exit(main())
