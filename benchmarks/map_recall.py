"""Map quality on real Argoverse 1 (issue 17): candidate recall of the rebuilt lane maps on the official
validation sequences of ``tnt_val.tar.xz``.

Prepares the archive with ``map_files_reconstructed/`` (the lane tables ``train --decoder centerline`` decodes in)
and reports, over every sequence (all splits of the prepared data), the fraction whose true final position lies
within 2 m of any candidate centerline and of the first (best-ranked) one (``ust_bench.bench.map_quality``).

Usage: ``python benchmarks/map_recall.py [--raw ARCHIVE] [--map-dir DIR] [--radius 2.0] [--json]``.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

from machine import cpu_model
from ust_bench.bench.map_quality import candidate_recall
from ust_bench.bench.runner import make_datamodule
from ust_bench.paths import real_data_root


def main() -> int:
    root = real_data_root() / "argoverse1"
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--raw", type=Path, default=root / "tnt_val.tar.xz")
    ap.add_argument("--map-dir", type=Path, default=root / "map_files_reconstructed")
    ap.add_argument("--radius", type=float, default=2.0)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    for p in (args.raw, args.map_dir):
        if not p.exists():
            print(f"error: {p}: not found (set UST_BENCH_DATA)", file=sys.stderr)
            return 2
    with tempfile.TemporaryDirectory() as cache:
        t0 = time.perf_counter()
        dm = make_datamodule("argoverse", [args.raw], None, cache=Path(cache), map_dir=args.map_dir)
        dm.prepare_data()
        dm.setup()
        seconds = time.perf_counter() - t0
        data = dm.dataset("all").data
        r = candidate_recall(data.lanes, data.fut, data.fut_mask, args.radius)
    out = {
        "data": args.raw.name,
        "sequences": r.samples,
        "with_candidates": r.with_candidates,
        "recall_any": round(r.any, 4),
        "recall_top": round(r.top, 4),
        "mean_candidates": round(r.mean_candidates, 2),
        "radius_m": r.radius,
        "prepare_seconds": round(seconds, 1),
        "machine": cpu_model(),
    }
    print(json.dumps(out) if args.json else "\n".join(f"{k}: {v}" for k, v in out.items()))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
