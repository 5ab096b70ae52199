"""Where ust-bench keeps its working files (all outside git; see .gitignore).

``UST_BENCH_HOME`` (default: the current directory) holds ``.ust_bench_cache/`` (prepared shards), ``runs/``
(checkpoints and logs) and ``results/`` (evaluation records read by ``ust-bench table``). ``UST_BENCH_CACHE``,
``UST_BENCH_RUNS`` and ``UST_BENCH_RESULTS`` override each one.
"""

from __future__ import annotations

import os
from pathlib import Path


def home() -> Path:
    return Path(os.environ.get("UST_BENCH_HOME", "."))


def cache_root() -> Path:
    return Path(os.environ.get("UST_BENCH_CACHE", home() / ".ust_bench_cache"))


def runs_root() -> Path:
    return Path(os.environ.get("UST_BENCH_RUNS", home() / "runs"))


def results_root() -> Path:
    return Path(os.environ.get("UST_BENCH_RESULTS", home() / "results"))


def real_data_root() -> Path:
    """The shared real data: ``UST_BENCH_DATA``, else ``../shared/data`` beside the repository."""
    env = os.environ.get("UST_BENCH_DATA")
    if env:
        return Path(env)
    return Path(__file__).resolve().parents[2].parent / "shared" / "data"  # <repo>/src/ust_bench -> ../shared
