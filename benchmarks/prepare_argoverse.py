"""Argoverse conversion speed: the end-to-end ``prepare`` of real Argoverse 1 CSVs on one and on every core, beside
pyarrow's bare CSV read of the same files in the same run, from a directory and straight from a ``.tar.gz``.

Targets (issue 9): the end-to-end prepare (``ust-bench prepare argoverse``'s library call, ``PointSetDataModule.
run_prepare``: discovery, read, window, parquet shards and manifest; the process start and imports excluded) at
least half the rate of pyarrow's bare ``read_csv`` of the same files, and >= 300 sequences/s on 2 cores, so that
the 205,942 training sequences take minutes, not the 38 hours of the official baseline's feature script.

Figures, each the best of ``--repeat`` passes into a fresh cache:

- ``bare_read``: ``pyarrow.csv.read_csv(path)`` of every file, default options (Arrow's threads), one process:
  the yardstick. ``bare_read_all_cores``: the same on every core (the pool ``prepare`` uses), for a like-for-like
  comparison.
- ``prepare_1`` / ``prepare_all``: the end-to-end prepare with ``workers=1`` (one process) and ``workers=None``
  (every core, ``os.cpu_count()``). CPU seconds include the pool workers' (``RUSAGE_CHILDREN``), so
  ``sequences_per_cpu_s`` is what the rate would be on idle cores.
- ``archive``: the same prepare of ``--archive`` (default: the 2,927 real sequences of ``forecasting_3k.tar.gz``)
  read straight from the archive, every core, once; ``seconds`` includes the archive's listing (one decompression
  pass, needed for the cache key) and ``list_seconds`` gives it alone.
- ``scale``: ``bare_read`` and ``prepare_all`` again, interleaved, on every CSV of ``--archive`` extracted into a
  temporary directory (2,927 real sequences by default): a run's fixed cost (forking the workers from a parent that
  holds torch, the pool's start and end, the manifest, the last shard writes; ~50-60 ms) is a fifth of a 200-file
  run but a few percent of this one, so its ratio is the rate the issue's target is about. ``target_met`` takes
  the ratio from ``scale`` when it ran, and from the 200 files otherwise; both are printed.
- ``read_window``: read + window in one process without writing (the earlier benchmark's figure), with peak RSS
  after a quarter of the files and at the end, so that growth with the number of files would show.
- Map work, timed separately on the real Argoverse 2 map (no Argoverse 1 map is stored): candidate centerlines for
  every moving vehicle of the AV2 scenario, at Argoverse 1 window lengths.

Other work on a shared machine slows every figure; the 1-minute load average is printed with them.

Usage: ``python benchmarks/prepare_argoverse.py [--raw DIR] [--archive FILE | --no-archive] [--no-scale] [--repeat N]
[--json]``.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import tarfile
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, Final

import numpy as np
import pyarrow.csv as pacsv

from machine import cpu_model
from ust_bench.data import archives
from ust_bench.data.archives import list_members
from ust_bench.data.datamodule import PointSetDataModule
from ust_bench.data.pool import default_workers, ordered_map
from ust_bench.data.windows import WindowParams, window_recording
from ust_bench.datasets import DATASETS
from ust_bench.datasets.argoverse.av1 import read_av1_csv
from ust_bench.datasets.argoverse.av2 import read_av2_scenario
from ust_bench.datasets.argoverse.av2_map import read_av2_map
from ust_bench.datasets.argoverse.candidates import candidate_centerlines
from ust_bench.datasets.argoverse.spec import ARGOVERSE1
from ust_bench.errors import SkipRecording
from ust_bench.paths import real_data_root

DATA = real_data_root()
AV2_DIR = DATA / "argoverse2" / "forecasting_scenarios" / "0a1e6f0a-1817-4a98-b02e-db8c9327d151"
TARGET_PER_S: Final[float] = 300.0  # sequences/s of the end-to-end prepare on 2 cores
TARGET_OF_BARE: Final[float] = 0.5  # ... and at least half pyarrow's bare read of the same files


def _cpu_s() -> float:
    """CPU seconds of this process and its reaped children (the pool workers)."""
    me, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return me.ru_utime + me.ru_stime + kids.ru_utime + kids.ru_stime


def timed(n: int, run: Callable[[], Any]) -> dict[str, float]:
    """Wall and CPU seconds of ``run()`` over ``n`` sequences, and the rates."""
    wall, cpu = time.perf_counter(), _cpu_s()
    run()
    wall, cpu = time.perf_counter() - wall, _cpu_s() - cpu
    return {"seconds": wall, "sequences_per_s": n / wall, "cpu_s": cpu, "sequences_per_cpu_s": n / cpu}


def best(passes: list[dict[str, float]]) -> dict[str, Any]:
    """The fastest pass, with every pass's rate."""
    top = dict(max(passes, key=lambda p: p["sequences_per_s"]))
    top["sequences_per_s_all_passes"] = [round(p["sequences_per_s"], 1) for p in passes]
    return top


def _bare(_: None, path: Path) -> int:
    return pacsv.read_csv(path).num_rows


def bare_read(files: list[Path], workers: int) -> int:
    """pyarrow's ``read_csv`` of every file with default options; returns the rows read."""
    return sum(ordered_map(_bare, files, workers=workers, chunk=8))


def prepare_once(raw: Any, workers: int | None) -> dict[str, Any]:
    """The end-to-end prepare of ``raw`` into a fresh cache; returns its manifest."""
    with tempfile.TemporaryDirectory() as cache:
        dm = PointSetDataModule(DATASETS["argoverse"], raw=raw, cache_root=Path(cache), workers=workers)
        directory, manifest, reused = dm.run_prepare()
        assert not reused and directory.is_dir()
        return manifest


def compare(files: list[Path], raw: Any, repeat: int, cores: int) -> tuple[dict[str, Any], dict[str, Any]]:
    """Bare reads and prepares of the same files, interleaved ``repeat`` times (so that a change of load hits every
    configuration alike); the best pass of each, and the last prepare's manifest."""
    n = len(files)
    runs: dict[str, list[dict[str, float]]] = {k: [] for k in ("bare_read", "bare_read_all_cores", "prepare_1")}
    runs["prepare_all"] = []
    manifest: dict[str, Any] = {}
    for _ in range(repeat):
        runs["bare_read"].append(timed(n, lambda: bare_read(files, 1)))
        runs["bare_read_all_cores"].append(timed(n, lambda: bare_read(files, cores)))
        runs["prepare_1"].append(timed(n, lambda: manifest.update(prepare_once(raw, 1))))
        runs["prepare_all"].append(timed(n, lambda: manifest.update(prepare_once(raw, None))))
    result = {key: best(passes) for key, passes in runs.items()}
    result["prepare_all_of_bare"] = result["prepare_all"]["sequences_per_s"] / result["bare_read"]["sequences_per_s"]
    result["speedup_all_vs_1"] = result["prepare_all"]["sequences_per_s"] / result["prepare_1"]["sequences_per_s"]
    return result, manifest


def scale_pass(archive: Path, repeat: int, cores: int) -> dict[str, Any]:
    """:func:`compare` on every CSV of ``archive``, extracted into a temporary directory."""
    with tempfile.TemporaryDirectory() as tmp:
        with tarfile.open(archive) as tar:
            tar.extractall(tmp, members=[m for m in tar if m.isfile() and m.name.endswith(".csv")], filter="data")
        files = sorted(Path(tmp).rglob("*.csv"))
        result, _ = compare(files, files, repeat, cores)
    return {"files": len(files), "archive": str(archive)} | result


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


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--raw", type=Path, default=DATA / "argoverse1" / "forecasting_sample")
    parser.add_argument("--archive", type=Path, default=DATA / "argoverse1" / "forecasting_3k.tar.gz")
    parser.add_argument("--no-archive", action="store_true", help="skip the archive figure")
    parser.add_argument("--no-scale", action="store_true", help="skip the comparison on the extracted archive")
    parser.add_argument("--repeat", type=int, default=3, help="passes over the files; the best is reported")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    args = parser.parse_args()
    files = sorted(args.raw.glob("*.csv"))
    if not files:
        raise SystemExit(f"no CSV files in {args.raw}")
    n, repeat, cores = len(files), max(1, args.repeat), default_workers()
    params = WindowParams()
    rss_start = _peak_rss_mib()  # after imports (torch comes with the geometry module)
    window_recording(read_av1_csv(files[0])[0], ARGOVERSE1, params)  # one-time initialisation, not timed
    prepare_once(files[:5], 1)  # and the prepare path's first imports
    load_start = os.getloadavg()[0]
    result: dict[str, Any] = {"cpu_model": cpu_model(), "cpu_count": cores, "files": n}
    figures, manifest = compare(files, args.raw, repeat, cores)
    result |= figures
    result["samples"] = sum(st["samples"] for st in manifest["splits"].values())
    if not args.no_archive and args.archive.is_file():
        m: dict[str, Any] = {}
        arch = timed(1, lambda: m.update(prepare_once(args.archive, None)))  # discovery lists the archive: included
        seqs = m["totals"]["files"]
        archives._list.cache_clear()  # forget the listing, to time it alone
        t0 = time.perf_counter()
        list_members(args.archive)
        result["archive"] = {
            "path": str(args.archive),
            "sequences": seqs,
            "samples": sum(st["samples"] for st in m["splits"].values()),
            "seconds": arch["seconds"],
            "sequences_per_s": seqs / arch["seconds"],
            "sequences_per_cpu_s": seqs / arch["cpu_s"],
            "list_seconds": time.perf_counter() - t0,
        }
    result["read_window"] = best([convert_pass(files, params) for _ in range(repeat)])
    peak_rss = _peak_rss_mib()  # before the scale pass, which holds 2,927 sequences' samples
    if not args.no_archive and not args.no_scale and args.archive.is_file():
        result["scale"] = scale_pass(args.archive, repeat, cores)
    result |= {
        "peak_rss_mib_start": rss_start,
        "peak_rss_mib": peak_rss,
        "load_average_1min_start": load_start,
        "load_average_1min_end": os.getloadavg()[0],
        **map_pass(),
    }
    ratio = result["scale"]["prepare_all_of_bare"] if "scale" in result else result["prepare_all_of_bare"]
    result["target_met"] = result["prepare_all"]["sequences_per_s"] >= TARGET_PER_S and ratio >= TARGET_OF_BARE
    if args.json:
        print(json.dumps(result))
        return 0 if result["target_met"] else 1
    print(f"Argoverse 1: {n} real CSVs -> {result['samples']} samples; {result['cpu_model']}, {cores} CPUs")
    print(f"  1-min load average {load_start:.1f} at the start, {result['load_average_1min_end']:.1f} at the end")
    for key, label in (
        ("bare_read", "pyarrow read_csv, one process"),
        ("bare_read_all_cores", f"pyarrow read_csv, {cores} processes"),
        ("prepare_1", "prepare, workers=1"),
        ("prepare_all", f"prepare, workers={cores}"),
    ):
        r = result[key]
        print(
            f"  {label:>34}: {r['sequences_per_s']:7.0f} sequences/s wall ({r['sequences_per_cpu_s']:.0f} per CPU s; "
            f"passes {r['sequences_per_s_all_passes']})"
        )
    print(
        f"  prepare on every core is {result['prepare_all_of_bare']:.2f}x the bare read of these files, "
        f"{result['speedup_all_vs_1']:.2f}x one worker"
    )
    if "scale" in result:
        sc = result["scale"]
        print(
            f"  at scale, the {sc['files']} CSVs of {Path(sc['archive']).name} extracted: bare read "
            f"{sc['bare_read']['sequences_per_s']:.0f} sequences/s, prepare on every core "
            f"{sc['prepare_all']['sequences_per_s']:.0f} ({sc['prepare_all_of_bare']:.2f}x the bare read; "
            f"workers=1 {sc['prepare_1']['sequences_per_s']:.0f})"
        )
    print(
        f"  target >= {TARGET_PER_S:.0f} sequences/s and >= {TARGET_OF_BARE}x the bare read"
        f"{' (at scale)' if 'scale' in result else ''}: {'met' if result['target_met'] else 'missed'}"
    )
    if "archive" in result:
        a = result["archive"]
        print(
            f"  from {Path(a['path']).name}: {a['sequences']} sequences in {a['seconds']:.2f} s "
            f"({a['sequences_per_s']:.0f} sequences/s, listing {a['list_seconds']:.2f} s of it), {a['samples']} samples"
        )
    rw = result["read_window"]
    print(
        f"  read + window, one process, nothing written: {rw['sequences_per_s']:.0f} sequences/s; peak RSS "
        f"{result['peak_rss_mib_start']:.0f} MiB after imports, {rw['peak_rss_mib_quarter']:.0f} MiB after 1/4 of a "
        f"pass, {result['peak_rss_mib']:.0f} MiB at the end"
    )
    print(f"Map work (AV2 map, {result['map_lanes']} lanes, read in {result['map_read_ms']:.1f} ms):")
    print(
        f"  candidate centerlines: {result['ms_per_query']:.2f} ms/query, {result['queries_per_s']:.0f} queries/s "
        f"over {result['queries']} queries, {result['mean_candidates']:.2f} candidates each"
    )
    return 0 if result["target_met"] else 1


if __name__ == "__main__":
    raise SystemExit(main())
