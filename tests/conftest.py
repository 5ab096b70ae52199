"""Shared fixtures: the real data root (fail, not skip, under CI) and an isolated working home."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from ust_bench.paths import real_data_root

IN_CI = os.environ.get("CI", "").lower() == "true"


def require_path(path: Path) -> Path:
    """``path`` if it exists; otherwise skip locally, and FAIL under CI=true (real data must be there)."""
    if not path.exists():
        msg = f"real data missing: {path} (set UST_BENCH_DATA)"
        if IN_CI:
            pytest.fail(msg)
        pytest.skip(msg)
    return path


def require_data(*parts: str) -> Path:
    """Path under the real data root (see :func:`require_path`)."""
    return require_path(real_data_root().joinpath(*parts))


@pytest.fixture
def data_root() -> Path:
    return require_data()


@pytest.fixture
def apollo_train() -> Path:
    return require_data("apolloscape", "prediction_train")


@pytest.fixture
def apollo_eval() -> Path:
    return require_data("apolloscape", "official_test_eval_data")


@pytest.fixture(autouse=True)
def isolated_home(tmp_path_factory: pytest.TempPathFactory, monkeypatch: pytest.MonkeyPatch) -> Path:
    """Caches, runs and results of every test go to a temporary directory, never into the repository."""
    home = tmp_path_factory.mktemp("home")
    monkeypatch.setenv("UST_BENCH_HOME", str(home))
    for var in ("UST_BENCH_CACHE", "UST_BENCH_RUNS", "UST_BENCH_RESULTS"):
        monkeypatch.delenv(var, raising=False)
    return home


def write_scene(path: Path, *, n_agents: int = 8, n_frames: int = 30, seed: int = 0, drop: float = 0.1) -> Path:
    """Write an ApolloScape-format (10-column) file of agents moving in straight lines with random dropouts.

    Args:
        path: file to write.
        n_agents: agents, of types cycling 1..5.
        n_frames: frames, ids starting at 100.
        seed: numpy seed.
        drop: probability that an observation is missing.

    Returns:
        ``path``.
    """
    rng = np.random.default_rng(seed)
    start = rng.uniform(-30.0, 30.0, size=(n_agents, 2))  # m
    vel = rng.uniform(-3.0, 3.0, size=(n_agents, 2))  # m per frame
    lines = []
    for f in range(n_frames):
        for a in range(n_agents):
            if rng.random() < drop:
                continue
            x, y = start[a] + f * vel[a]
            lines.append(f"{100 + f} {a + 1} {a % 5 + 1} {x:.3f} {y:.3f} 0.0 1.0 1.0 1.0 0.0")
    path.write_text("\n".join(lines) + "\n")
    return path
