"""Scene figures: the paper's Fig. 4 (section IV-C, qualitative Argoverse results).

One scene in map metres: the candidate lane centerlines (grey, with their direction of travel), the neighbours'
tracks or the encoder's context points (light grey), the target's observed history (blue, ending in a dot at the
last observed position), its ground-truth future (red) and the K predicted futures (green; opacity and line width
grow with the mode's probability, the most likely mode is drawn on top and labelled with its probability).

Rendering uses matplotlib's object API on an Agg canvas (no pyplot state, no GUI backend) and the PNG is written
atomically (a temporary file in the same directory, then ``os.replace``).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Final

import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.lines import Line2D

from ust_bench.atomic import atomic_open

__all__ = ["plot_grid", "plot_sample", "plot_scene", "turning_sequences"]

_HISTORY: Final[str] = "#1f4e9c"
_TRUTH: Final[str] = "#d62728"
_PREDICTION: Final[str] = "#2ca02c"
_LANE: Final[str] = "#8c8c8c"
_NEIGHBOUR: Final[str] = "#bdbdbd"
_MARGIN: Final[float] = 6.0  # m around the plotted trajectories
_MIN_SPAN: Final[float] = 30.0  # m; the smallest side of the view (a parked car still shows its lane)


def _as_xy(name: str, value: np.ndarray, steps: int | None = None) -> np.ndarray:
    arr = np.asarray(value, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] != 2 or len(arr) < 1:
        raise ValueError(f"{name} must be [T, 2] with T >= 1, got shape {arr.shape}")
    if steps is not None and len(arr) != steps:
        raise ValueError(f"{name} must have {steps} steps to match the predictions, got {len(arr)}")
    return arr


def _view(points: np.ndarray) -> tuple[tuple[float, float], tuple[float, float]]:
    """Square axis limits (x, y) around ``points`` [N, 2], with a margin and a minimum span (fills the figure)."""
    finite = points[np.isfinite(points).all(axis=1)]
    lo, hi = finite.min(axis=0) - _MARGIN, finite.max(axis=0) + _MARGIN
    centre, half = (lo + hi) / 2, max(float((hi - lo).max()) / 2, _MIN_SPAN / 2)
    return (centre[0] - half, centre[0] + half), (centre[1] - half, centre[1] + half)


def plot_scene(
    out: Path,
    *,
    history: np.ndarray,
    future: np.ndarray | None,
    predictions: np.ndarray,
    probs: np.ndarray | None,
    lanes: Sequence[np.ndarray],
    neighbours: Sequence[np.ndarray] | None = None,
    context: np.ndarray | None = None,
    title: str = "",
    dpi: int = 150,
) -> Path:
    """Draw one scene (the paper's Fig. 4) and write it as a PNG.

    All coordinates are in one frame (map metres, or a target frame), x east and y north; the axes keep an equal
    aspect so that turns look like turns. The view frames the target's history, its true and predicted futures
    (lanes and neighbours are clipped to it).

    Args:
        out: the PNG path (parent directories are created; the write is atomic).
        history: [Th, 2] observed positions of the target, m, oldest first (NaN rows are skipped).
        future: [Tf, 2] ground-truth future, m, or None (test sequences).
        predictions: [K, Tf, 2] predicted futures, m.
        probs: [K] mode probabilities (any non-negative scores; normalised for display), or None for equal modes.
        lanes: candidate centerlines, each [S, 2], m, in the direction of travel, best first.
        neighbours: other agents' tracks, each [T, 2], m (NaN rows break the line), or None.
        context: [N, 2] the context points the encoder saw (other agents' observed positions), m, or None.
        title: figure title.
        dpi: resolution; the figure is 6.4 x 6.4 inches.

    Returns:
        ``out``.

    Raises:
        ValueError: for arrays of the wrong shape, a history without a finite position, or probabilities that are
            negative, not finite or all zero.
    """
    out = Path(out)
    scene = _checked_scene(history, future, predictions, probs, lanes, neighbours, context)
    fig = Figure(figsize=(6.4, 6.4), dpi=dpi)
    FigureCanvasAgg(fig)
    _draw(fig.add_subplot(1, 1, 1), scene, title, labelled=probs is not None)
    return _save(fig, out, dpi)


def _draw(ax: Axes, scene: _Scene, title: str, *, labelled: bool) -> None:
    _frame_axes(ax, scene)
    _draw_lanes(ax, scene.lanes)
    _draw_others(ax, scene.neighbours, scene.context)
    _draw_predictions(ax, scene.preds, scene.p, labelled=labelled)
    _draw_target(ax, scene.hist, scene.fut)
    _finish_axes(ax, scene, title)


def _save(fig: Figure, out: Path, dpi: int) -> Path:
    fig.tight_layout()
    with atomic_open(out, "wb") as fh:
        fig.savefig(fh, format="png", dpi=dpi)
    return out


@dataclass(frozen=True)
class _Scene:
    """The validated arrays of one figure, float64, m.

    Attributes:
        hist: [Th, 2] target history.
        fut: [Tf, 2] ground-truth future, or None.
        preds: [K, Tf, 2] predicted futures.
        p: [K] mode probabilities, normalised.
        lanes: candidate centerlines, each [S, 2].
        neighbours: other agents' tracks, each [T, 2].
        context: [N, 2] context points, or None (also for an empty array).
    """

    hist: np.ndarray
    fut: np.ndarray | None
    preds: np.ndarray
    p: np.ndarray
    lanes: list[np.ndarray]
    neighbours: list[np.ndarray]
    context: np.ndarray | None


def _checked_scene(
    history: np.ndarray,
    future: np.ndarray | None,
    predictions: np.ndarray,
    probs: np.ndarray | None,
    lanes: Sequence[np.ndarray],
    neighbours: Sequence[np.ndarray] | None,
    context: np.ndarray | None,
) -> _Scene:
    """Check the shapes and probabilities of :func:`plot_scene`'s inputs (ValueError) and convert them."""
    hist = _as_xy("history", history)
    if not np.isfinite(hist).all(axis=1).any():
        raise ValueError("history has no finite position")
    preds = np.asarray(predictions, dtype=np.float64)
    if preds.ndim != 3 or preds.shape[-1] != 2 or preds.shape[0] < 1:
        raise ValueError(f"predictions must be [K, Tf, 2] with K >= 1, got shape {preds.shape}")
    k, tf, _ = preds.shape
    fut = None if future is None else _as_xy("future", future, tf)
    if probs is None:
        p = np.full(k, 1.0 / k)
    else:
        p = np.asarray(probs, dtype=np.float64).reshape(-1)
        if p.shape != (k,):
            raise ValueError(f"probs must be [K] = [{k}], got shape {np.shape(probs)}")
        if not np.isfinite(p).all() or (p < 0).any() or p.sum() <= 0:
            raise ValueError(f"probs must be finite, non-negative and not all zero, got {p.tolist()}")
        p = p / p.sum()
    lane_arrs = [_as_xy(f"lanes[{i}]", ln) for i, ln in enumerate(lanes)]
    nb_arrs = [_as_xy(f"neighbours[{i}]", nb) for i, nb in enumerate(neighbours or [])]
    ctx = None if context is None or len(context) == 0 else _as_xy("context", context)
    return _Scene(hist=hist, fut=fut, preds=preds, p=p, lanes=lane_arrs, neighbours=nb_arrs, context=ctx)


def _frame_axes(ax: Axes, scene: _Scene) -> None:
    """Square limits around the history and the true and predicted futures; background and grid."""
    focus = [scene.hist, scene.preds.reshape(-1, 2)] + ([scene.fut] if scene.fut is not None else [])
    (x0, x1), (y0, y1) = _view(np.concatenate(focus))
    ax.set_xlim(x0, x1)
    ax.set_ylim(y0, y1)
    ax.set_aspect("equal", adjustable="box")
    ax.set_facecolor("#fafafa")
    ax.grid(True, color="#e6e6e6", linewidth=0.6)
    ax.set_axisbelow(True)


def _draw_lanes(ax: Axes, lane_arrs: list[np.ndarray]) -> None:
    """Candidate centerlines: a wide faint band, a dashed centre line and an arrow for the direction of travel."""
    for i, ln in enumerate(lane_arrs):
        ax.plot(ln[:, 0], ln[:, 1], color=_LANE, linewidth=7.0, alpha=0.18, solid_capstyle="round", zorder=1)
        ax.plot(ln[:, 0], ln[:, 1], color=_LANE, linewidth=1.0, linestyle=(0, (5, 4)), zorder=2)
        if len(ln) >= 2:  # an arrow half-way shows the direction of travel
            cum = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(ln, axis=0).T))])
            j = int(np.clip(np.searchsorted(cum, cum[-1] * (0.55 + 0.05 * i)), 1, len(ln) - 1))
            ax.annotate(
                "",
                xy=ln[j],
                xytext=ln[j - 1],
                arrowprops={"arrowstyle": "-|>", "color": _LANE, "lw": 1.0, "mutation_scale": 12},
                zorder=2,
            )


def _draw_others(ax: Axes, nb_arrs: list[np.ndarray], ctx: np.ndarray | None) -> None:
    """Other agents: their tracks ending in a dot, and the encoder's context points."""
    for nb in nb_arrs:
        ax.plot(nb[:, 0], nb[:, 1], color=_NEIGHBOUR, linewidth=1.2, zorder=3)
        last = nb[np.isfinite(nb).all(axis=1)]
        if len(last):
            ax.plot(*last[-1], marker="o", markersize=3.0, color=_NEIGHBOUR, zorder=3)

    if ctx is not None:
        ax.scatter(ctx[:, 0], ctx[:, 1], s=6, color=_NEIGHBOUR, edgecolors="none", zorder=3)


def _draw_predictions(ax: Axes, preds: np.ndarray, p: np.ndarray, *, labelled: bool) -> None:
    """The K modes, bolder with probability, the most likely on top (labelled with its probability if given)."""
    k = preds.shape[0]
    order = np.argsort(p, kind="stable")  # least likely first, so the most likely is drawn on top
    p_max = float(p.max())
    for rank, m in enumerate(order):
        weight = float(p[m]) / p_max  # 1 for the most likely mode
        ax.plot(
            preds[m, :, 0],
            preds[m, :, 1],
            color=_PREDICTION,
            linewidth=1.2 + 2.6 * weight,
            alpha=0.3 + 0.7 * weight,
            solid_capstyle="round",
            zorder=5 + rank / k,
        )
        ax.plot(*preds[m, -1], marker="o", markersize=3.5 + 2.5 * weight, color=_PREDICTION, alpha=0.3 + 0.7 * weight,
                zorder=5 + rank / k)  # fmt: skip
    if labelled:
        best = int(order[-1])
        ax.annotate(
            f"p={p[best]:.2f}",
            xy=preds[best, -1],
            xytext=(6, 6),
            textcoords="offset points",
            fontsize=8,
            color="#1b5e20",
            zorder=8,
        )


def _draw_target(ax: Axes, hist: np.ndarray, fut: np.ndarray | None) -> None:
    """The ground-truth future ending in a star, then the history ending in a dot at the last observed position."""
    if fut is not None:
        ax.plot(fut[:, 0], fut[:, 1], color=_TRUTH, linewidth=1.8, zorder=6)  # on top, thinner: a mode on it shows
        ax.plot(*fut[-1], marker="*", markersize=11, color=_TRUTH, zorder=6)
    ax.plot(hist[:, 0], hist[:, 1], color=_HISTORY, linewidth=2.4, zorder=7)
    last = hist[np.isfinite(hist).all(axis=1)][-1]
    ax.plot(*last, marker="o", markersize=7, color=_HISTORY, markeredgecolor="white", zorder=7)


def _finish_axes(ax: Axes, scene: _Scene, title: str) -> None:
    """Legend of the layers drawn, axis labels and the title."""
    k = scene.preds.shape[0]
    handles = [
        Line2D([], [], color=_HISTORY, linewidth=2.4, marker="o", markevery=[-1], label="observed history"),
        Line2D([], [], color=_PREDICTION, linewidth=2.4, label=f"predictions (K={k})"),
    ]
    if scene.lanes:
        handles.append(Line2D([], [], color=_LANE, linewidth=1.0, linestyle=(0, (5, 4)), label="candidate centerlines"))
    if scene.fut is not None:
        handles.insert(1, Line2D([], [], color=_TRUTH, linewidth=1.8, marker="*", markevery=[-1], label="ground truth"))
    if scene.neighbours:
        handles.append(Line2D([], [], color=_NEIGHBOUR, linewidth=1.2, label="other agents"))
    if scene.context is not None:
        handles.append(
            Line2D([], [], color=_NEIGHBOUR, marker="o", markersize=3, linestyle="none", label="context points")
        )
    ax.legend(handles=handles, loc="best", fontsize=8, framealpha=0.9)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.ticklabel_format(useOffset=False, style="plain")
    if title:
        ax.set_title(title, fontsize=10)


def plot_sample(model: Any, batch: Any, out: Path, *, title: str = "", context: bool = True) -> Path:
    """Predict the first sample of ``batch`` and draw it with :func:`plot_scene`, everything in world metres.

    Args:
        model: a Batch -> Prediction module (a checkpoint's net or a baseline), put in eval mode here.
        batch: a :class:`~ust_bench.data.batch.Batch`; sample 0 is drawn (missing steps are left out).
        out: the PNG path.
        title: figure title.
        context: also draw the context points the encoder saw.

    Returns:
        The written path.
    """
    return plot_scene(out, **sample_scene(model, batch, context=context), title=title)


def plot_grid(
    out: Path, panels: Sequence[Sequence[tuple[Any, Any, str]]], *, context: bool = True, dpi: int = 110
) -> Path:
    """Several scenes side by side: ``panels`` are rows of (model, batch, title), each drawn as :func:`plot_sample`
    draws it (e.g. one row per sequence, one column per model: the centerline decoder beside the map-free one).

    Raises:
        ValueError: no panel, or rows of different lengths.
    """
    rows = len(panels)
    cols = len(panels[0]) if rows else 0
    if not rows or not cols or any(len(r) != cols for r in panels):
        raise ValueError("plot_grid needs rows of (model, batch, title), all of one length")
    fig = Figure(figsize=(5.2 * cols, 5.2 * rows), dpi=dpi)
    FigureCanvasAgg(fig)
    for i, row in enumerate(panels):
        for j, (model, batch, title) in enumerate(row):
            kw = sample_scene(model, batch, context=context)
            scene = _checked_scene(**kw, neighbours=None)
            _draw(fig.add_subplot(rows, cols, i * cols + j + 1), scene, title, labelled=kw["probs"] is not None)
    return _save(fig, Path(out), dpi)


def sample_scene(model: Any, batch: Any, *, context: bool = True) -> dict[str, Any]:
    """:func:`plot_scene`'s arrays of the first sample of ``batch`` and ``model``'s prediction, in world metres."""
    import torch

    from ust_bench.data.schema import F_IS_TARGET, F_X, F_Y

    model.eval()
    with torch.no_grad():
        pred = model(batch)
    world = batch.to_world
    hist = world(batch.hist)[0].numpy()  # [Th, 2]
    hist[~batch.hist_mask[0].numpy()] = np.nan
    fut = None
    if bool(batch.fut_mask[0].any()):
        fut = world(batch.fut)[0].numpy()  # [Tf, 2]
        fut[~batch.fut_mask[0].numpy()] = np.nan
    lanes = []
    if batch.lanes is not None:
        lanes = [world(batch.lanes[:, i])[0].numpy() for i in range(batch.lanes.shape[1]) if batch.lane_mask[0, i]]
    ctx = None
    if context:
        first = batch.point_sample == 0  # [P] points of sample 0
        other = first & (batch.points[:, F_IS_TARGET] != 1)  # [P]
        ctx = world(batch.points[other][None, :, [F_X, F_Y]])[0].numpy()  # [N, 2] the encoder's context points
    return {
        "history": hist,
        "future": fut,
        "predictions": world(pred.traj)[0].numpy(),  # [K, Tf, 2]
        "probs": None if pred.prob is None else pred.prob[0].numpy(),
        "lanes": lanes,
        "context": ctx,
    }


def turning_sequences(
    meta: Any, hist: np.ndarray, fut: np.ndarray, fut_mask: np.ndarray, n: int, dt: float = 0.1
) -> list[str]:
    """The ``n`` recordings whose target turns most: the angle between its heading over the last observed second and
    over the last future second, among targets with a whole future that move at least 10 m in it and never faster
    than 40 m/s between two steps (a jump in the track is no turn), largest first.

    Args:
        meta: the per-sample table (``recording`` column).
        hist: [N, Th, 2] histories (target frame, m); fut: [N, Tf, 2] futures; fut_mask: [N, Tf].
        n: how many.
        dt: seconds per step (``DatasetSpec.dt``).
    """
    steps = max(1, round(1.0 / dt))  # one second
    before = hist[:, -1] - hist[:, -1 - min(steps, hist.shape[1] - 1)]  # [N, 2]
    after = fut[:, -1] - fut[:, -1 - min(steps, fut.shape[1] - 1)]  # [N, 2]
    turn = np.arctan2(after[:, 1], after[:, 0]) - np.arctan2(before[:, 1], before[:, 0])  # [N]
    angle = np.abs(np.angle(np.exp(1j * turn)))  # [N] in [0, pi]
    path = np.concatenate([hist[:, -1:], fut], axis=1)  # [N, 1 + Tf, 2]
    speed = np.hypot(*np.moveaxis(np.diff(path, axis=1), -1, 0)) / dt  # [N, Tf] m/s
    moving = np.hypot(*(fut[:, -1] - hist[:, -1]).T) >= 10.0  # [N]
    ok = fut_mask.all(axis=1) & moving & (np.hypot(*before.T) > 1.0) & (speed.max(axis=1, initial=0.0) <= 40.0)
    order = [int(i) for i in np.argsort(-np.where(ok, angle, -1.0), kind="stable") if ok[i]]
    names = meta.column("recording").to_pylist()
    return [names[i] for i in order[:n]]


def select_sample(meta: Any, sequence: str, track: int | None = None, frame: int | None = None) -> int:
    """The first sample of a recording (optionally of one target track and last observed frame).

    Args:
        meta: the dataset's per-sample table (``recording``, ``track_id``, ``frame`` columns).
        sequence: the recording name (CSV stem, file stem).
        track: the target's track id, or None for any.
        frame: the target's last observed frame, or None for any.

    Raises:
        ValueError: no such recording (the message lists some), or no sample matches.
    """
    names = meta.column("recording").to_pylist()
    if sequence not in names:
        unique = list(dict.fromkeys(names))
        shown = ", ".join(unique[:10]) + (" ..." if len(unique) > 10 else "")
        raise ValueError(f"sequence {sequence!r} not in the input; have: {shown}")
    ok = np.array(names) == sequence
    if track is not None:
        ok &= meta.column("track_id").to_numpy() == track
    if frame is not None:
        ok &= meta.column("frame").to_numpy() == frame
    if not ok.any():
        raise ValueError(f"no sample of {sequence!r} with track {track} and frame {frame}")
    return int(np.flatnonzero(ok)[0])
