"""Where one model beats another: per-sample errors of two predictors on the same samples, broken down by how many
neighbours the scene has, by agent class and by horizon (issue: "find out where context fails").

Each model is windowed as it was trained (:func:`~ust_bench.bench.runner.predictor_with_data`), so UST and its
context control (range 0) see the same targets with different point sets; the samples are matched by their
(recording, track, frame) ids, and the neighbour count is taken from the first model's windowing (the points that
are not the target's own).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Final

import numpy as np
import torch

from ust_bench.data.schema import F_IS_TARGET
from ust_bench.data.spec import AgentType

#: Neighbour-point bins (lower edges) of the density breakdown.
DENSITY_BINS: Final[tuple[int, ...]] = (0, 1, 50, 100, 200, 400)


@dataclass(frozen=True)
class SampleErrors:
    """Per-sample errors of one model.

    Attributes:
        keys: [N] (recording, track id, frame) of each sample.
        step_err: [N, Tf] float64 m, displacement error at each future step (NaN where the ground truth is missing).
        neighbours: [N] int64, points in the sample that are not the target's.
        agent_type: [N] int64 AgentType.
    """

    keys: list[tuple[str, int, int]]
    step_err: np.ndarray
    neighbours: np.ndarray
    agent_type: np.ndarray


@torch.no_grad()
def sample_errors(model: torch.nn.Module, dm: Any, split: str, batch_size: int = 256) -> SampleErrors:
    """Most-likely-mode errors of ``model`` on every sample of ``split`` (``dm`` set up)."""
    model.eval()
    loader = dm.loader(split, batch_size=batch_size)
    meta = loader.dataset.meta
    keys = list(
        zip(
            meta.column("recording").to_pylist(),
            meta.column("track_id").to_pylist(),
            meta.column("frame").to_pylist(),
            strict=True,
        )
    )
    errs, neigh, types = [], [], []
    for batch in loader:
        pred = model(batch)
        k = 0 if pred.prob is None else pred.prob.argmax(dim=1)  # [B] most likely mode (the first without prob)
        traj = pred.traj[torch.arange(batch.batch_size), k]  # [B, Tf, 2]
        err = torch.linalg.vector_norm(traj - batch.fut, dim=-1).double()  # [B, Tf]
        errs.append(torch.where(batch.fut_mask, err, torch.nan).numpy())
        others = batch.points[:, F_IS_TARGET] < 0.5  # [P]
        neigh.append(torch.bincount(batch.point_sample[others], minlength=batch.batch_size).numpy())
        types.append(batch.agent_type.numpy())
    return SampleErrors(keys, np.concatenate(errs), np.concatenate(neigh), np.concatenate(types))


def align(a: SampleErrors, b: SampleErrors) -> tuple[np.ndarray, np.ndarray]:
    """Row indices into ``a`` and ``b`` of the samples both scored, in ``a``'s order.

    Raises:
        ValueError: no common sample.
    """
    where = {k: i for i, k in enumerate(b.keys)}
    ia = [i for i, k in enumerate(a.keys) if k in where]
    if not ia:
        raise ValueError("the two models share no sample (different data?)")
    return np.asarray(ia), np.asarray([where[a.keys[i]] for i in ia])


def _ade(step_err: np.ndarray) -> np.ndarray:
    """[N] mean over the valid steps; NaN for a sample without any (left out of every group)."""
    valid = np.isfinite(step_err)  # [N, Tf]
    total = np.where(valid, step_err, 0.0).sum(axis=1)  # [N]
    count = valid.sum(axis=1)  # [N]
    return np.where(count > 0, total / np.maximum(count, 1), np.nan)


def breakdown(a: SampleErrors, b: SampleErrors, dt: float) -> dict[str, list[dict[str, Any]]]:
    """Mean ADE of both models, and their ratio, by neighbour density, by class, and FDE-like error by horizon.

    Returns:
        ``{"density": [...], "class": [...], "horizon": [...]}``, each a list of rows ``{"group", "n", "a", "b",
        "ratio"}`` (``ratio`` = a / b; below 1: the first model is better there).
    """
    ia, ib = align(a, b)
    ea, eb = a.step_err[ia], b.step_err[ib]  # [N, Tf]
    ade_a, ade_b = _ade(ea), _ade(eb)
    ok = np.isfinite(ade_a) & np.isfinite(ade_b)

    def row(group: str, mask: np.ndarray, va: np.ndarray = ade_a, vb: np.ndarray = ade_b) -> dict[str, Any]:
        m = mask & np.isfinite(va) & np.isfinite(vb)
        n = int(m.sum())
        ma, mb = (float(va[m].mean()), float(vb[m].mean())) if n else (float("nan"), float("nan"))
        return {"group": group, "n": n, "a": ma, "b": mb, "ratio": ma / mb if n and mb > 0 else float("nan")}

    neigh = a.neighbours[ia]
    edges = [*DENSITY_BINS, np.inf]
    density = [
        row(_bin_label(lo, hi), ok & (neigh >= lo) & (neigh < hi)) for lo, hi in zip(edges[:-1], edges[1:], strict=True)
    ]
    types = a.agent_type[ia]
    classes = [row(t.name.lower(), ok & (types == int(t))) for t in AgentType if np.any(types == int(t))]
    steps = ea.shape[1]
    horizon = []
    for s in sorted({max(0, round(k / dt) - 1) for k in np.arange(1, steps * dt + 1e-9)} | {steps - 1}):
        horizon.append(row(f"{(s + 1) * dt:g} s", ok, ea[:, s], eb[:, s]))
    return {"density": [r for r in density if r["n"]], "class": classes, "horizon": horizon}


def _bin_label(lo: int, hi: float) -> str:
    if not np.isfinite(hi):
        return f">={lo}"
    return f"{lo}" if int(hi) - 1 == lo else f"{lo}-{int(hi) - 1}"


def compare_checkpoints(
    dataset: str, first: Path, second: Path, raw: Any, data: Path | None, split: str = "val"
) -> tuple[str, str, dict[str, list[dict[str, Any]]]]:
    """(first's name, second's name, :func:`breakdown`) of two checkpoints on ``split`` of the same data."""
    from ust_bench.bench.runner import predictor_with_data

    out = []
    for ckpt in (first, second):
        model, name, _, dm = predictor_with_data(dataset, ckpt, None, raw, data)
        dm.prepare_data()
        dm.setup()
        out.append((name, sample_errors(model, dm, split)))
    (na, ea), (nb, eb) = out
    return na, nb, breakdown(ea, eb, dm.spec.dt)
