"""Argoverse conversion speed: read + window the real Argoverse 1 CSVs, and time candidate centerlines apart.

Issue 4 targets >= 300 sequences/s on 2 cores for reading and windowing (map work excluded) so that the
205,942 training sequences take minutes, not the 38 hours of the official baseline's feature script. The reader
streams one file at a time; peak RSS (``resource.getrusage``) is printed after the first pass over a quarter of
the files and at the end, so that growth with the number of files would show.

Map work is timed separately on the real Argoverse 2 map (no Argoverse 1 map is stored): candidate centerlines
for every moving vehicle of the AV2 scenario, at Argoverse 1 window lengths.

Usage: ``python benchmarks/prepare_argoverse.py [--raw DIR] [--repeat N] [--json]``.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import time
from pathlib import Path

import numpy as np

from ust_bench.data.windows import WindowParams, window_recording
from ust_bench.datasets.argoverse.maps import candidate_centerlines, read_av2_map
from ust_bench.datasets.argoverse.reader import ARGOVERSE1, SkipRecording, read_av1_csv, read_av2_scenario
from ust_bench.paths import real_data_root

DATA = real_data_root()
AV2_DIR = DATA / "argoverse2" / "forecasting_scenarios" / "0a1e6f0a-1817-4a98-b02e-db8c9327d151"


def _peak_rss_mib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # Linux reports KiB


def convert_pass(files: list[Path], params: WindowParams) -> dict[str, float]:
    """One streaming pass: read and window every file, keeping nothing but counts."""
    samples = skipped = points = 0
    read_s = 0.0
    rss_quarter = 0.0
    per_file = np.zeros(len(files))
    start, cpu_start = time.perf_counter(), time.process_time()
    for i, path in enumerate(files):
        t0 = time.perf_counter()
        try:
            rec, _ = read_av1_csv(path)
        except SkipRecording:
            skipped += 1
            continue
        read_s += time.perf_counter() - t0
        out = window_recording(rec, ARGOVERSE1, params)
        per_file[i] = time.perf_counter() - t0
        samples += len(out)
        points += int(sum(int(n.sum()) for n in out.num_points))
        if i + 1 == max(1, len(files) // 4):
            rss_quarter = _peak_rss_mib()
    total = time.perf_counter() - start
    cpu = time.process_time() - cpu_start
    return {
        "files": len(files),
        "samples": samples,
        "skipped": skipped,
        "points": points,
        "seconds": total,
        "sequences_per_s": len(files) / total,
        # CPU time of this process: what the rate would be without other processes on the machine
        "sequences_per_cpu_s": len(files) / cpu,
        "read_ms_per_file": 1e3 * read_s / max(1, len(files) - skipped),
        # robust to other processes stealing the CPU for a few files (a shared 2-core machine)
        "median_ms_per_file": 1e3 * float(np.median(per_file)),
        "peak_rss_mib_quarter": rss_quarter,
    }


def map_pass() -> dict[str, float]:
    """Candidate centerlines for every moving AV2 vehicle at AV1 window lengths (20 observed, 30 future)."""
    t0 = time.perf_counter()
    lane_map = read_av2_map(AV2_DIR / "log_map_archive_0a1e6f0a-1817-4a98-b02e-db8c9327d151.json")
    read_s = time.perf_counter() - t0
    rec, _ = read_av2_scenario(AV2_DIR / "scenario_0a1e6f0a-1817-4a98-b02e-db8c9327d151.parquet")
    th, tf = ARGOVERSE1.hist_steps, ARGOVERSE1.fut_steps
    queries, found, seconds = 0, 0, 0.0
    for tr in np.unique(rec.track):
        sel = (rec.track == tr) & (rec.raw_type == 0)
        st, xy = rec.step[sel], np.stack([rec.x[sel], rec.y[sel]], axis=-1)
        for a in range(th - 1, 110 - tf):
            h = (st > a - th) & (st <= a)
            if h.sum() != th:
                continue
            t1 = time.perf_counter()
            cands = candidate_centerlines(lane_map, xy[h], tf, ARGOVERSE1.dt, 6, lane_types={"VEHICLE", "BUS"})
            seconds += time.perf_counter() - t1
            queries += 1
            found += len(cands)
    return {
        "map_lanes": len(lane_map.lanes),
        "map_read_ms": 1e3 * read_s,
        "queries": queries,
        "mean_candidates": found / max(1, queries),
        "ms_per_query": 1e3 * seconds / max(1, queries),
        "queries_per_s": queries / seconds if seconds else float("nan"),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--raw", type=Path, default=DATA / "argoverse1" / "forecasting_sample")
    parser.add_argument("--repeat", type=int, default=3, help="passes over the files; the best is reported")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    args = parser.parse_args()
    files = sorted(args.raw.glob("*.csv"))
    if not files:
        raise SystemExit(f"no CSV files in {args.raw}")
    params = WindowParams()
    rss_start = _peak_rss_mib()  # after imports (torch comes with the geometry module)
    window_recording(read_av1_csv(files[0])[0], ARGOVERSE1, params)  # one-time initialisation, not timed
    passes = [convert_pass(files, params) for _ in range(max(1, args.repeat))]
    best = max(passes, key=lambda p: p["sequences_per_s"])
    result = {
        **best,
        "sequences_per_s_all_passes": [round(p["sequences_per_s"], 1) for p in passes],
        "peak_rss_mib_start": rss_start,
        "peak_rss_mib": _peak_rss_mib(),
        "load_average_1min": os.getloadavg()[0],
        "cpu_count": os.cpu_count(),
        **map_pass(),
    }
    if args.json:
        print(json.dumps(result))
        return
    print(
        f"Argoverse 1: {best['files']} CSVs -> {best['samples']} samples ({best['skipped']} skipped), "
        f"{best['points']} points"
    )
    print(
        f"  read + window: {best['sequences_per_s']:.0f} sequences/s wall, {best['sequences_per_cpu_s']:.0f} per CPU "
        f"second, one process (wall passes: {result['sequences_per_s_all_passes']})"
    )
    print(
        f"  per file: median {best['median_ms_per_file']:.2f} ms read + window, mean {best['read_ms_per_file']:.2f} ms "
        f"read alone (1-min load average {result['load_average_1min']:.1f} on {result['cpu_count']} CPUs)"
    )
    print(
        f"  peak RSS: {result['peak_rss_mib_start']:.0f} MiB after imports, {best['peak_rss_mib_quarter']:.0f} MiB "
        f"after 1/4 of a pass, {result['peak_rss_mib']:.0f} MiB at the end"
    )
    print(f"Map work (AV2 map, {result['map_lanes']} lanes, read in {result['map_read_ms']:.1f} ms):")
    print(
        f"  candidate centerlines: {result['ms_per_query']:.2f} ms/query, {result['queries_per_s']:.0f} queries/s "
        f"over {result['queries']} queries, {result['mean_candidates']:.2f} candidates each"
    )


if __name__ == "__main__":
    main()
