"""Leaderboard-file scoring for Argoverse 1 motion forecasting, exactly as argoverse-api computes it.

Implements ``argoverse/evaluation/eval_forecasting.py::get_displacement_errors_and_miss_rate`` (paper section IV-A,
Table II; see PROTOCOLS.md), vectorised with numpy, for a predictions file against the ground-truth CSVs:

- **Prediction file.** An ``.npz`` holding, for each sequence id (the CSV file stem), an array ``<id>`` of shape
  ``[K, 30, 2]`` (K >= 1 modes, the 30 future steps, x/y in city metres) and optionally ``prob_<id>`` of shape
  ``[K]``. ``ust-bench predict argoverse`` writes it with :func:`write_argoverse_predictions`.
- **Ground truth.** The ``AGENT`` track of every ``*.csv`` in the directory (read with
  :func:`~ust_bench.datasets.argoverse.av1.read_av1_csv`); its future is steps 20..49 (the 30 timestamps after the 20
  observed ones).
- **Choosing the modes.** With probabilities: a stable sort by descending probability, the first ``k`` kept (and
  renormalised; that only matters to the probability-weighted variants, which are not returned). Without: the first
  ``k`` in file order. The official function takes one probability dict for all sequences; here each sequence uses
  its own ``prob_<id>`` when the file has one.
- **min-metrics.** FDE is the distance at the last (30th) step, ADE the mean distance over the 30 steps. The best
  mode is the one with the lowest FDE, the first winning ties (the official loop's strict ``<``); minFDE is its FDE
  and minADE **its** ADE (not the lowest ADE over the modes). A miss is minFDE > ``miss_threshold`` (2.0 m).
- **Averages.** Plain means over the sequences of the ground-truth directory.

Stricter than the official script, which would crash or silently misbehave: every ground-truth sequence needs a
prediction (the error names the missing ids); arrays of the wrong shape or dtype, NaN/inf, negative
probabilities, a ``prob_<id>`` without its ``<id>`` or with another K, a ground-truth file without an AGENT or
without its 30 future steps are :class:`~ust_bench.errors.InputError`\\ s naming the file and the key. Predictions
for ids absent from the ground truth are ignored, as the official loop over the ground truth ignores them.
"""

from __future__ import annotations

import math
import os
import zipfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any, Final

import numpy as np
from rich.table import Table

from ust_bench.atomic import atomic_open
from ust_bench.datasets.argoverse.av1 import read_av1_csv
from ust_bench.datasets.argoverse.spec import ARGOVERSE1
from ust_bench.errors import InputError, SkipRecording

__all__ = [
    "FUTURE_STEPS",
    "PROB_PREFIX",
    "load_argoverse_predictions",
    "read_argoverse_ground_truth",
    "score_argoverse",
    "select_modes",
    "write_argoverse_predictions",
]

#: Scored future steps: 3 s at 10 Hz (argoverse-api ``horizon = 30``).
FUTURE_STEPS: Final[int] = ARGOVERSE1.fut_steps
#: Key prefix of the optional per-sequence probabilities in the predictions file.
PROB_PREFIX: Final[str] = "prob_"


# ----------------------------------------------------------------------------------------------------------------
# Prediction files


def _check_trajectories(path: Path | None, key: str, arr: np.ndarray, steps: int = FUTURE_STEPS) -> np.ndarray:
    where = path if path is not None else Path("<predictions>")
    if arr.dtype.kind not in "fiu" or arr.dtype == np.bool_:
        raise InputError(where, None, key, f"expected a numeric array, got dtype {arr.dtype}")
    if arr.ndim != 3 or arr.shape[0] < 1 or arr.shape[1:] != (steps, 2):
        raise InputError(where, None, key, f"expected shape [K, {steps}, 2] with K >= 1, got {list(arr.shape)}")
    arr = arr.astype(np.float64)
    if not np.isfinite(arr).all():
        m, t, c = (int(v) for v in np.argwhere(~np.isfinite(arr))[0])
        raise InputError(where, None, key, f"not finite at mode {m}, step {t}, coordinate {'xy'[c]}: {arr[m, t, c]}")
    return arr


def _check_probs(path: Path | None, key: str, arr: np.ndarray, modes: int) -> np.ndarray:
    where = path if path is not None else Path("<predictions>")
    if arr.dtype.kind not in "fiu" or arr.dtype == np.bool_:
        raise InputError(where, None, key, f"expected a numeric array, got dtype {arr.dtype}")
    if arr.shape != (modes,):
        raise InputError(
            where, None, key, f"expected shape [{modes}] (one probability per mode), got {list(arr.shape)}"
        )
    arr = arr.astype(np.float64)
    if not np.isfinite(arr).all() or (arr < 0).any():
        m = int(np.argmax(~np.isfinite(arr) | (arr < 0)))
        raise InputError(where, None, key, f"probabilities must be finite and >= 0, mode {m} is {arr[m]}")
    return arr


def load_argoverse_predictions(
    path: str | os.PathLike[str], *, steps: int = FUTURE_STEPS
) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """Read and validate a predictions ``.npz``.

    Args:
        path: the file.
        steps: Tf, future steps each trajectory must have (30 for Argoverse 1; 60 for Argoverse 2 files).

    Returns:
        (trajectories: id -> [K, Tf, 2] float64 city metres, probabilities: id -> [K] float64, for the ids that
        have them).

    Raises:
        InputError: naming the file and the key, for an unreadable or non-npz file, object arrays, a wrong shape
            or dtype, NaN/inf values, negative probabilities or a ``prob_<id>`` without ``<id>``.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(path, None, None, "no such file")
    try:
        archive = np.load(path, allow_pickle=False)
    except (ValueError, OSError, zipfile.BadZipFile) as exc:
        raise InputError(path, None, None, f"not a readable .npz file: {exc}") from None
    if not isinstance(archive, np.lib.npyio.NpzFile):
        raise InputError(path, None, None, "expected an .npz archive of arrays, got a single .npy array")
    trajs: dict[str, np.ndarray] = {}
    raw_probs: dict[str, np.ndarray] = {}
    with archive:
        for key in archive.files:
            try:
                arr = archive[key]
            except ValueError as exc:  # object arrays need pickle, which is refused
                raise InputError(path, None, key, f"cannot read array: {exc}") from None
            if key.startswith(PROB_PREFIX):
                raw_probs[key[len(PROB_PREFIX) :]] = arr
            else:
                trajs[key] = _check_trajectories(path, key, arr, steps)
    probs = {}
    for seq, arr in raw_probs.items():
        if seq not in trajs:
            raise InputError(
                path, None, PROB_PREFIX + seq, f"probabilities for sequence {seq!r} without its trajectories"
            )
        probs[seq] = _check_probs(path, PROB_PREFIX + seq, arr, len(trajs[seq]))
    return trajs, probs


def write_argoverse_predictions(
    path: str | os.PathLike[str],
    preds: Mapping[str, np.ndarray],
    probs: Mapping[str, np.ndarray] | None = None,
    *,
    steps: int = FUTURE_STEPS,
) -> Path:
    """Write a predictions ``.npz`` atomically (a temporary file in the same directory, then ``os.replace``).

    Args:
        path: the output file (conventionally ``*.npz``; parent directories are created).
        preds: sequence id (CSV stem) -> [K, Tf, 2] predicted positions, city metres.
        probs: sequence id -> [K] mode probabilities, or None; ids may be a subset of ``preds``.
        steps: Tf, future steps each trajectory must have (30 for Argoverse 1, which :func:`score_argoverse`
            scores; 60 for Argoverse 2 scenarios, keyed by scenario id).

    Returns:
        The path written.

    Raises:
        ValueError: an empty ``preds``, an id starting with ``prob_`` or empty, or an array that
            :func:`load_argoverse_predictions` would reject (the message names the key).
    """
    path = Path(path)
    if not preds:
        raise ValueError("no predictions to write")
    arrays: dict[str, np.ndarray] = {}
    for seq, arr in preds.items():
        if not seq or seq.startswith(PROB_PREFIX):
            raise ValueError(f"sequence id {seq!r} is empty or starts with {PROB_PREFIX!r}, which marks probabilities")
        try:
            arrays[seq] = _check_trajectories(None, seq, np.asarray(arr), steps)
        except InputError as exc:
            raise ValueError(str(exc)) from None
    for seq, arr in (probs or {}).items():
        if seq not in arrays:
            raise ValueError(f"probabilities for sequence {seq!r}, which has no prediction")
        try:
            arrays[PROB_PREFIX + seq] = _check_probs(None, PROB_PREFIX + seq, np.asarray(arr), len(arrays[seq]))
        except InputError as exc:
            raise ValueError(str(exc)) from None
    with atomic_open(path, "wb") as fh:
        np.savez(fh, **arrays)
    return path


# ----------------------------------------------------------------------------------------------------------------
# Ground truth


def read_argoverse_ground_truth(gt_dir: str | os.PathLike[str]) -> dict[str, np.ndarray]:
    """The AGENT's future of every sequence CSV in a directory.

    Args:
        gt_dir: a directory of argoverse-api forecasting CSVs (searched recursively), or one CSV.

    Returns:
        Sequence id (file stem) -> [30, 2] float64 future positions (steps 20..49), city metres, sorted by id.

    Raises:
        InputError: no such directory, no CSV in it, two files with one stem, a malformed CSV (from the reader), a
            file without an AGENT track or whose AGENT lacks some of the 30 future steps.
    """
    gt_dir = Path(gt_dir)
    if gt_dir.is_file():
        files = [gt_dir]
    elif gt_dir.is_dir():
        files = sorted(gt_dir.rglob("*.csv"))
        if not files:
            raise InputError(gt_dir, None, None, "no *.csv ground-truth files in this directory")
    else:
        raise InputError(gt_dir, None, None, "no such directory")
    th, tf = ARGOVERSE1.hist_steps, FUTURE_STEPS
    out: dict[str, np.ndarray] = {}
    seen: dict[str, Path] = {}
    for path in files:
        if path.stem in seen:
            raise InputError(path, None, None, f"sequence id {path.stem!r} also names {seen[path.stem]}")
        seen[path.stem] = path
        try:
            rec, info = read_av1_csv(path)
        except SkipRecording as skip:
            raise InputError(path, None, "OBJECT_TYPE", f"cannot score this sequence: {skip.reason}") from None
        agent = rec.track == info.target_track
        steps = rec.step[agent]
        fut = np.full((tf, 2), np.nan)
        inside = (steps >= th) & (steps < th + tf)
        fut[steps[inside] - th, 0] = rec.x[agent][inside]
        fut[steps[inside] - th, 1] = rec.y[agent][inside]
        missing = np.flatnonzero(np.isnan(fut[:, 0]))
        if len(missing):
            raise InputError(
                path,
                None,
                "TIMESTAMP",
                f"the AGENT has {tf - len(missing)} of the {tf} future steps (first missing: step {th + missing[0]}); "
                "test-split files cannot be scored",
            )
        out[path.stem] = fut
    return dict(sorted(out.items()))


# ----------------------------------------------------------------------------------------------------------------
# The official metric


def select_modes(modes: int, k: int, prob: np.ndarray | None) -> np.ndarray:
    """Indices of the modes the official evaluator keeps, in its order.

    Args:
        modes: K, the number of predicted modes.
        k: the number kept at most (``max_guesses``).
        prob: [K] probabilities, or None.

    Returns:
        [min(k, K)] int64: by descending probability with a stable sort (``np.argsort(-p, kind="stable")``), or
        the first ``k`` without probabilities.
    """
    keep = min(k, modes)
    if prob is None:
        return np.arange(keep)
    return np.argsort(-np.asarray(prob, dtype=np.float64), kind="stable")[:keep]


def score_argoverse(
    pred_npz: str | os.PathLike[str],
    gt_dir: str | os.PathLike[str],
    k: int = 6,
    miss_threshold: float = 2.0,
) -> dict[str, float | int]:
    """Score an Argoverse 1 predictions file against the sequence CSVs (argoverse-api ``eval_forecasting``).

    Args:
        pred_npz: the predictions ``.npz`` (see the module docstring).
        gt_dir: directory of ground-truth sequence CSVs (train/val files, with the 30 future steps).
        k: modes kept per sequence (the leaderboard uses 6; K = 1 is also reported).
        miss_threshold: m; a sequence is a miss when its minFDE exceeds it.

    Returns:
        ``{"min_ade": m, "min_fde": m, "miss_rate": fraction, "k": k, "count": sequences}``.

    Raises:
        InputError: a bad predictions or ground-truth file, or ground-truth sequences without a prediction
            (the message names them).
        ValueError: ``k`` < 1 or a negative ``miss_threshold``.
    """
    if isinstance(k, bool) or not isinstance(k, int) or k < 1:
        raise ValueError(f"k must be a positive int, got {k!r}")
    if not (miss_threshold >= 0 and math.isfinite(miss_threshold)):
        raise ValueError(f"miss_threshold must be a finite number >= 0 m, got {miss_threshold!r}")
    pred_path = Path(pred_npz)
    gt = read_argoverse_ground_truth(gt_dir)
    trajs, probs = load_argoverse_predictions(pred_path)
    missing = [seq for seq in gt if seq not in trajs]
    if missing:
        shown = ", ".join(missing[:10]) + (f" ... ({len(missing)} in all)" if len(missing) > 10 else "")
        raise InputError(pred_path, None, None, f"no prediction for {len(missing)} ground-truth sequence(s): {shown}")
    ades, fdes = np.empty(len(gt)), np.empty(len(gt))
    for n, (seq, fut) in enumerate(gt.items()):
        cand = trajs[seq][select_modes(len(trajs[seq]), k, probs.get(seq))]  # [k, 30, 2]
        err = np.hypot(cand[..., 0] - fut[:, 0], cand[..., 1] - fut[:, 1])  # [k, 30]
        best = int(np.argmin(err[:, -1]))  # argmin returns the first minimum: the official strict "<" loop
        fdes[n] = err[best, -1]
        ades[n] = err[best].mean()
    return {
        "min_ade": float(ades.mean()),
        "min_fde": float(fdes.mean()),
        "miss_rate": float((fdes > miss_threshold).mean()),
        "k": k,
        "count": len(gt),
    }


# ------------------------------------------------------------------------------------------------ submission
def write_submission(world: np.ndarray, prob: np.ndarray, meta: Any, spec: Any, out_dir: Path) -> list[Path]:
    """The ``.npz`` of ``ust-bench score argoverse``: ``<seq_id>`` [K, Tf, 2] city frame and ``prob_<seq_id>`` [K]."""
    names = meta.column("recording").to_pylist()
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / "predictions.npz"
    preds, probs = dict(zip(names, world, strict=True)), dict(zip(names, prob, strict=True))
    write_argoverse_predictions(path, preds, probs, steps=spec.fut_steps)
    return [path]


def render_scores(scores: dict[str, Any], options: dict[str, Any]) -> Table:
    """``score argoverse``'s table: minADE, minFDE and miss rate at the chosen K."""
    t = Table(title=f"Argoverse forecasting metric (K = {scores['k']}, {scores['count']} sequences)")
    for col in ("minADE", "minFDE", "miss rate"):
        t.add_column(col, justify="right")
    t.add_row(f"{scores['min_ade']:.4f}", f"{scores['min_fde']:.4f}", f"{scores['miss_rate']:.4f}")
    return t
