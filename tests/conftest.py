"""Shared fixtures: the real data root (fail, not skip, under CI) and an isolated working home."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest
import torch

from ust_bench.data.batch import Batch
from ust_bench.data.schema import F_HAS_VEL, F_IS_TARGET, F_T, F_TYPE, F_VX, F_VY, NUM_POINT_FIELDS
from ust_bench.data.spec import NUM_AGENT_TYPES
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


def pack(src: Path, dest: Path, *, reverse: bool = False) -> Path:
    """Archive the files under ``src`` as members ``<src.name>/<relative path>`` (the kind from ``dest``'s suffix:
    ``.zip``, ``.tar``, ``.tar.gz``/``.tgz``, ``.tar.xz``, ``.tar.bz2``), in sorted order or, with ``reverse``, the
    opposite (an archive whose physical order is not name order)."""
    import tarfile
    import zipfile

    files = sorted(p for p in src.rglob("*") if p.is_file())
    names = [f"{src.name}/{p.relative_to(src).as_posix()}" for p in files]
    pairs = list(zip(files, names, strict=True))[:: -1 if reverse else 1]
    if dest.name.endswith(".zip"):
        with zipfile.ZipFile(dest, "w", zipfile.ZIP_DEFLATED) as zf:
            for p, name in pairs:
                zf.write(p, name)
        return dest
    modes = {".tar": "w", ".tar.gz": "w:gz", ".tgz": "w:gz", ".tar.xz": "w:xz", ".tar.bz2": "w:bz2"}
    mode = next(m for suffix, m in modes.items() if dest.name.endswith(suffix))
    with tarfile.open(dest, mode) as tf:
        for p, name in pairs:
            tf.add(p, name)
    return dest


#: Manifest fields that record when and how long a prepare ran, not what it produced.
TIMING_FIELDS = ("seconds", "created")


def prepared_files(directory: Path) -> dict[str, bytes]:
    """Every file of a prepared directory but its manifest: relative path -> bytes."""
    return {
        p.relative_to(directory).as_posix(): p.read_bytes()
        for p in sorted(directory.rglob("*"))
        if p.is_file() and p.name != "manifest.json"
    }


def manifest_without_timing(directory: Path) -> dict:
    """A prepared directory's manifest without :data:`TIMING_FIELDS`."""
    import json

    manifest = json.loads((directory / "manifest.json").read_text())
    return {k: v for k, v in manifest.items() if k not in TIMING_FIELDS}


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


def random_batch(counts: list[int], seed: int = 0, *, th: int = 6, tf: int = 6, has_vel: float = 1.0) -> Batch:
    """A random but well-formed packed batch for model tests.

    Sample i has ``counts[i]`` points, and its first min(3, n) are the target's. Targets move at constant
    velocity: history and future lie on one line through the origin.

    Args:
        counts: points per sample.
        seed: generator seed.
        th: history steps.
        tf: future steps.
        has_vel: fraction of points with a velocity. Below 1, the others get ``has_vel = 0`` and zero velocity.
    """
    g = torch.Generator().manual_seed(seed)
    b, p = len(counts), sum(counts)
    pts = torch.zeros(p, NUM_POINT_FIELDS)  # [P, F]
    pts[:, :4] = torch.randn(p, 4, generator=g) * torch.tensor([20.0, 20.0, 3.0, 3.0])
    pts[:, F_T] = -0.5 * torch.randint(0, th, (p,), generator=g)
    pts[:, F_TYPE] = torch.randint(0, NUM_AGENT_TYPES, (p,), generator=g).float()
    if has_vel < 1.0:
        pts[:, F_HAS_VEL] = (torch.rand(p, generator=g) < has_vel).float()
        pts[:, [F_VX, F_VY]] *= pts[:, [F_HAS_VEL]]
    else:
        pts[:, F_HAS_VEL] = 1.0
    sample = torch.repeat_interleave(torch.arange(b), torch.tensor(counts, dtype=torch.long))  # [P]
    first = torch.cumsum(torch.tensor([0] + counts[:-1]), 0)  # [B]
    pts[:, F_IS_TARGET] = ((torch.arange(p) - first[sample]) < 3).float()
    vel = torch.randn(b, 1, 2, generator=g)  # [B, 1, 2] m/step
    return Batch(
        points=pts,
        point_sample=sample,
        hist=vel * (torch.arange(th) - (th - 1)).view(1, th, 1).float(),  # [B, Th, 2]
        hist_mask=torch.ones(b, th, dtype=torch.bool),
        fut=vel * torch.arange(1, tf + 1).view(1, tf, 1).float(),  # [B, Tf, 2]
        fut_mask=torch.ones(b, tf, dtype=torch.bool),
        agent_type=torch.ones(b, dtype=torch.long),
        sample_id=torch.arange(b),
        origin=torch.zeros(b, 2, dtype=torch.float64),
        heading=torch.zeros(b),
    )
