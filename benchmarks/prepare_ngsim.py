"""NGSIM conversion speed and memory (issue 5, "Bad input and speed"): parse + window a >= 1M-row raw file.

Issue 5 targets >= 500k rows/s for parsing plus windowing on 2 cores (the 1.5 GB US-101 + I-80 set in under a
minute; conv-social-pooling's MATLAB preprocessing takes about 36 hours). No raw NGSIM file exists here, so the input
is a synthetic highway file in the raw format (``synthetic_highway.write_ngsim``), written once by a child process
so that the simulation's memory does not count in this process's peak RSS.

Stages, timed separately in this process:

1. ``read_table``: streamed parse of the text (byte blocks), feet -> metres, sort check, split, segments, sample
   rule.
2. ``iter_recordings``: the (split, parity, time chunk) recordings.
3. ``build_lane_index`` of every recording: all a lazy, per-batch windowing needs before training (the index plus
   the sample rows; ``window_lane_recording(rec, rows=batch, index=...)`` then cuts one batch in milliseconds).
4. ``window_lane_recording`` on every recording (UST +-90 ft, and UST-180 with ``--context-range 180``): the full
   point sets are materialised, counted and dropped, as a shard writer would consume them chunk by chunk.

Peak RSS (``resource.getrusage``) is printed after each stage. Usage::

    python benchmarks/prepare_ngsim.py [--raw FILE] [--rows-target 1000000] [--context-range 90] [--json]

Exits 1 when the rows/s target is missed.
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any, Final

from ust_bench.data.ngsim import iter_recordings, read_table
from ust_bench.data.windows_lane import LaneWindowParams, build_lane_index, window_lane_recording

ROWS_TARGET_PER_S: Final[float] = 500_000.0  # issue 5: parsing + windowing on 2 cores
ROWS_PER_VEHICLE: Final[float] = 320.0  # rows one synthetic vehicle contributes on the default road, roughly


def peak_rss_mb() -> float:
    """Peak resident set size of this process in MiB (Linux reports KiB)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def make_file(out_dir: Path, rows_target: int, seed: int) -> Path:
    """Write a synthetic raw file of at least ``rows_target`` rows in a child process; returns its path."""
    n_vehicles = int(rows_target / ROWS_PER_VEHICLE * 1.1) + 1
    duration = n_vehicles / 2.7  # the default demand: 400 vehicles in 150 s
    code = (
        "import sys; from pathlib import Path; from ust_bench.data.synthetic_highway import write_ngsim; "
        f"print(write_ngsim(Path(sys.argv[1]), n_vehicles={n_vehicles}, duration_s={duration:.1f}, seed={seed}))"
    )
    done = subprocess.run([sys.executable, "-c", code, str(out_dir)], check=True, capture_output=True, text=True)
    return Path(done.stdout.strip())


def run(raw: Path, params: LaneWindowParams) -> dict[str, Any]:
    """Time the three stages on one file."""
    res: dict[str, Any] = {"file": str(raw), "bytes": raw.stat().st_size, "context_range_ft": params.context_range_ft}
    t0 = time.perf_counter()
    table = read_table(raw)
    t1 = time.perf_counter()
    res.update(rows=len(table), parse_s=t1 - t0, rss_after_parse_mb=peak_rss_mb())
    recs = list(iter_recordings(table))
    t2 = time.perf_counter()
    res.update(recordings=len(recs), chunk_s=t2 - t1)
    for rec in recs:
        build_lane_index(rec)
    t_index = time.perf_counter() - t2
    res.update(index_s=t_index, index_path_rows_per_s=len(table) / (t1 - t0 + t2 - t1 + t_index))
    t2 = time.perf_counter()
    samples = points = 0
    for rec in recs:
        out = window_lane_recording(rec, params=params)
        samples += len(out)
        points += sum(len(p) for p in out.points)
        del out
    t3 = time.perf_counter()
    rows = len(table)
    res.update(
        window_s=t3 - t2,
        samples=samples,
        points_per_sample=points / max(samples, 1),
        rss_peak_mb=peak_rss_mb(),
        parse_rows_per_s=rows / (t1 - t0),
        window_rows_per_s=rows / (t3 - t2),
        total_s=t3 - t0 - t_index,
        total_rows_per_s=rows / (t3 - t0 - t_index),  # parse + chunk + materialised windows (index built inside)
    )
    return res


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--raw", type=Path, default=None, help="raw NGSIM file (default: write a synthetic one)")
    ap.add_argument("--rows-target", type=int, default=1_000_000, help="rows of the synthetic file")
    ap.add_argument("--context-range", type=float, default=90.0, help="context half-range in ft (90 or 180)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        raw = args.raw or make_file(Path(tmp), args.rows_target, args.seed)
        res = run(raw, LaneWindowParams(context_range_ft=args.context_range))
    res["target_rows_per_s"] = ROWS_TARGET_PER_S
    res["target_met"] = res["total_rows_per_s"] >= ROWS_TARGET_PER_S
    if args.json:
        print(json.dumps(res))
    else:
        for k, v in res.items():
            print(f"{k:>22}: {v:,.3f}" if isinstance(v, float) else f"{k:>22}: {v}")
    return 0 if res["target_met"] else 1


if __name__ == "__main__":
    sys.exit(main())
