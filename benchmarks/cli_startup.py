"""CLI start-up: wall seconds of the light commands beside ``python -c "import torch"``, measured in one run.

``ust-bench --help``, ``ust-bench score apolloscape`` on the official evaluator's files and ``ust-bench table``
must not import torch or Lightning (the CLI builds its Enums from light registries and imports heavy modules inside
the commands that need them), so each should take well under the torch import, the same-run yardstick. Target: each
of the three under half of ``import torch``. Every command runs in a fresh process, ``--repeat`` times (median).

Usage: ``python benchmarks/cli_startup.py [--repeat 5] [--json]``; ``--json`` prints
``{"help_s", "score_s", "table_s", "import_torch_s"}`` plus the ratios and the machine.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from machine import cpu_model
from ust_bench.paths import real_data_root

EVAL = real_data_root() / "apolloscape" / "official_test_eval_data"
CLI = Path(sys.executable).with_name("ust-bench")


def wall(cmd: list[str], repeat: int, env: dict[str, str]) -> float:
    """Median wall seconds of ``cmd`` in a fresh process (output discarded; a failure stops the benchmark)."""
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env)
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    for name in ("prediction_result.txt", "prediction_gt.txt", "considered_objects.txt"):
        if not (EVAL / name).is_file():
            sys.exit(f"missing {EVAL / name}: set UST_BENCH_DATA to the shared data")
    with tempfile.TemporaryDirectory() as home:
        env = os.environ | {"UST_BENCH_HOME": home}  # an empty results/ dir: table prints the published tables
        score = [str(CLI), "score", "apolloscape", "--result", str(EVAL / "prediction_result.txt")]
        score += ["--gt", str(EVAL / "prediction_gt.txt"), "--considered", str(EVAL / "considered_objects.txt")]
        wall([str(CLI), "--help"], 1, env)  # warm the file cache once
        out = {
            "import_torch_s": wall([sys.executable, "-c", "import torch"], args.repeat, env),
            "help_s": wall([str(CLI), "--help"], args.repeat, env),
            "score_s": wall(score, args.repeat, env),
            "table_s": wall([str(CLI), "table"], args.repeat, env),
        }
    torch_s = out["import_torch_s"]
    out |= {f"{k[:-2]}_over_torch": round(out[k] / torch_s, 3) for k in ("help_s", "score_s", "table_s")}
    out |= {"target": "each command under 0.5 x import torch", "repeat": args.repeat, "machine": cpu_model()}
    out["met"] = all(out[f"{k}_over_torch"] < 0.5 for k in ("help", "score", "table"))
    if args.json:
        print(json.dumps(out))
        return
    print(f"machine: {out['machine']}; median of {args.repeat} fresh processes")
    for k in ("import_torch_s", "help_s", "score_s", "table_s"):
        ratio = "" if k == "import_torch_s" else f"  ({out[k[:-2] + '_over_torch']:.2f} x import torch)"
        print(f"{k:16s} {out[k]:.3f} s{ratio}")
    print("target met" if out["met"] else "target NOT met")


if __name__ == "__main__":
    main()
