"""Figures of the learned partition of space-time: the paper's Fig. 2 (section III-B), from an explanation directory.

Per dimension (``dim_<d>.png``, one row as in Fig. 2): the density of the points that win the dimension's max-pool
over the split, in the target frame and coloured by their time, then the dimension's most activating scenes, each
titled with its activation value (Fig. 2 (b)-(e)). Over all explained dimensions (``summary.png``): the density
panels as small multiples.

In every panel the origin (black ``+``) is the target's last observed position; x and y are target-frame metres
(rotated to the target's heading only if the data was prepared with ``align_heading``), time is relative to the last
observed step, in seconds (0 = now, yellow; the oldest history step is dark). Only *active* winners are drawn: a
dimension that is 0 at every point of a sample (after the last ReLU) has a tie, not a winner.

Rendering uses matplotlib's object API on an Agg canvas, like ``bench/plots.py``, and every PNG is written atomically.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Final

import numpy as np
import pyarrow as pa
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.cm import ScalarMappable
from matplotlib.colors import Normalize
from matplotlib.figure import Figure

from ust_bench.atomic import atomic_open
from ust_bench.bench.explain import read_explanation
from ust_bench.data.schema import F_IS_TARGET, F_T, F_X, F_Y, NUM_POINT_FIELDS

__all__ = ["plot_partition", "plot_partition_summary", "write_partition_figures"]

_CMAP: Final[str] = "viridis"
_WINNER: Final[str] = "#d62728"
_HISTORY: Final[str] = "#1f4e9c"
_FUTURE: Final[str] = "#d62728"
_PANEL: Final[float] = 2.8  # inches per panel side
_MAX_POINTS: Final[int] = 20_000  # density panels subsample beyond this (seeded), to keep the PNG and its draw small
_MIN_SPAN: Final[float] = 10.0  # m; the smallest side of a panel's view
_DPI: Final[int] = 90


def _dim_rows(winners: pa.Table, dim: int) -> dict[str, np.ndarray]:
    """The active winners of one dimension: x, y, t (float64) and is_target (bool), each [N_active]."""
    dims = winners.column("dim").to_numpy()
    ok = (dims == dim) & winners.column("active").to_numpy(zero_copy_only=False)
    cols = {k: winners.column(k).to_numpy(zero_copy_only=False)[ok] for k in ("x", "y", "t", "is_target")}
    return {k: v.astype(np.float64) if k != "is_target" else v for k, v in cols.items()}


def _time_norm(winners: pa.Table) -> Normalize:
    """One colour scale for every panel: from the oldest winning time to 0 (now)."""
    t = winners.column("t").to_numpy(zero_copy_only=False)
    t = t[np.isfinite(t)]
    lo = float(t.min()) if len(t) and t.min() < 0 else -1.0
    return Normalize(vmin=lo, vmax=0.0)


def _square_view(ax: Axes, x: np.ndarray, y: np.ndarray, robust: bool) -> None:
    """Equal-aspect square limits around (x, y) and the origin: the 1st-99th percentiles when ``robust``."""
    xs, ys = np.append(x, 0.0), np.append(y, 0.0)
    q = (1.0, 99.0) if robust and len(x) > 50 else (0.0, 100.0)
    (x0, x1), (y0, y1) = np.percentile(xs, q), np.percentile(ys, q)
    cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
    half = max(x1 - x0, y1 - y0, _MIN_SPAN) / 2 * 1.1
    ax.set_xlim(cx - half, cx + half)
    ax.set_ylim(cy - half, cy + half)
    ax.set_aspect("equal", adjustable="box")


def _style(ax: Axes, title: str, labels: bool) -> None:
    ax.set_facecolor("#fafafa")
    ax.grid(True, color="#e6e6e6", linewidth=0.5)
    ax.set_axisbelow(True)
    ax.plot(0.0, 0.0, marker="+", color="black", markersize=9, markeredgewidth=1.2, zorder=6)
    ax.tick_params(labelsize=7)
    if labels:
        ax.set_xlabel("x (m)", fontsize=8)
        ax.set_ylabel("y (m)", fontsize=8)
    ax.set_title(title, fontsize=8)


def _density(ax: Axes, winners: pa.Table, dim: int, norm: Normalize, part: str, labels: bool = True) -> None:
    """The density of one dimension's active winners (Fig. 2 (a)), translucent points coloured by time."""
    rows = _dim_rows(winners, dim)
    n_all = int(np.sum(winners.column("dim").to_numpy() == dim))
    x, y, t = rows["x"], rows["y"], rows["t"]
    on_target = float(rows["is_target"].mean()) if len(x) else 0.0
    keep = np.arange(len(x))
    if len(x) > _MAX_POINTS:
        keep = np.sort(np.random.default_rng(dim).choice(len(x), _MAX_POINTS, replace=False))
    alpha = float(np.clip(300.0 / max(len(keep), 1), 0.08, 0.8))  # denser clouds get fainter points
    ax.scatter(x[keep], y[keep], c=t[keep], cmap=_CMAP, norm=norm, s=5, alpha=alpha, edgecolors="none")
    if len(x):
        _square_view(ax, x, y, robust=True)
    active = len(x) / max(n_all, 1)
    _style(ax, f"dim {dim} ({part})\n{active:.0%} active, {on_target:.0%} on the target", labels)


def _scene(ax: Axes, scene: dict[str, Any], norm: Normalize, hist_steps: int, fut_steps: int) -> None:
    """One top-activating scene (Fig. 2 (b)-(e)): its points by time, the target's history and future, the winner
    ringed, and the activation value as the title."""
    pts = np.asarray(scene["points"], dtype=np.float64).reshape(-1, NUM_POINT_FIELDS)  # [n, F]
    own = pts[:, F_IS_TARGET] > 0.5  # [n]
    ax.scatter(pts[~own, F_X], pts[~own, F_Y], c=pts[~own, F_T], cmap=_CMAP, norm=norm, s=9, edgecolors="none")
    ax.scatter(pts[own, F_X], pts[own, F_Y], c=pts[own, F_T], cmap=_CMAP, norm=norm, s=16, marker="s",
               edgecolors=_HISTORY, linewidths=0.6, zorder=4)  # fmt: skip
    for name, colour, steps in (("hist", _HISTORY, hist_steps), ("fut", _FUTURE, fut_steps)):
        xy = np.asarray(scene[name], dtype=np.float64).reshape(steps, 2)  # [T, 2]
        xy[~np.asarray(scene[f"{name}_mask"], dtype=bool)] = np.nan
        ax.plot(xy[:, 0], xy[:, 1], color=colour, linewidth=1.0, alpha=0.8 if name == "hist" else 0.4, zorder=3)
    view = pts[:, [F_X, F_Y]]
    point = int(scene["point"])
    if 0 <= point < len(pts):
        wx, wy = pts[point, F_X], pts[point, F_Y]
        ax.scatter([wx], [wy], s=110, facecolors="none", edgecolors=_WINNER, linewidths=1.8, zorder=7)
    _square_view(ax, view[:, 0], view[:, 1], robust=False)
    _style(ax, f"{scene['activation']:.2f}\n{scene['recording']} @ frame {scene['frame']}", labels=False)


def plot_partition(directory: Path, dim: int, out: Path, *, dpi: int = _DPI) -> Path:
    """One dimension as the paper's Fig. 2 row: winners' density, then its most activating scenes.

    Args:
        directory: an explanation directory (``bench.explain.explain``).
        dim: one of its dimensions.
        out: the PNG path (written atomically).
        dpi: resolution; each panel is 2.8 inches square.

    Returns:
        ``out``.

    Raises:
        FileNotFoundError: not an explanation directory.
        ValueError: ``dim`` was not explained there.
    """
    winners, scenes, summary = read_explanation(directory)
    return _plot_partition(winners, scenes, summary, dim, Path(out), dpi)


def _plot_partition(
    winners: pa.Table, scenes: pa.Table, summary: dict[str, Any], dim: int, out: Path, dpi: int
) -> Path:
    if dim not in summary["dims"]:
        raise ValueError(f"dimension {dim} was not explained; have {summary['dims']}")
    part = "target" if dim >= summary["width"] else "scene"
    rows = [r for r in scenes.to_pylist() if r["dim"] == dim]
    rows.sort(key=lambda r: r["rank"])
    norm = _time_norm(winners)
    fig = Figure(figsize=(_PANEL * (1 + len(rows)), _PANEL + 0.3), dpi=dpi, layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(1, 1 + len(rows), squeeze=False)[0]
    _density(axes[0], winners, dim, norm, part)
    for ax, row in zip(axes[1:], rows, strict=True):
        _scene(ax, row, norm, len(row["hist_mask"]), len(row["fut_mask"]))
    _time_bar(fig, norm, list(axes))
    return _save(fig, out, dpi)


def _time_bar(fig: Figure, norm: Normalize, axes: list[Axes]) -> None:
    """The time colour bar shared by ``axes``, opaque (the density scatters are drawn translucent)."""
    bar = fig.colorbar(ScalarMappable(norm=norm, cmap=_CMAP), ax=axes, label="t (s)", fraction=0.02, pad=0.01)
    bar.ax.tick_params(labelsize=7)


def _save(fig: Figure, out: Path, dpi: int) -> Path:
    """Write a PNG atomically; ``bbox_inches="tight"`` fits the colour bar shared by several axes."""
    with atomic_open(out, "wb") as fh:
        fig.savefig(fh, format="png", dpi=dpi, bbox_inches="tight")
    return out


def plot_partition_summary(
    directory: Path, out: Path, *, dims: list[int] | None = None, cols: int = 4, dpi: int = _DPI
) -> Path:
    """Small multiples: the winners' density of each explained dimension (or of ``dims``), ``cols`` per row.

    Args:
        directory: an explanation directory.
        out: the PNG path (written atomically).
        dims: dimensions to draw, in order (default: all explained, in the explanation's order).
        cols: panels per row.
        dpi: resolution.

    Returns:
        ``out``.

    Raises:
        FileNotFoundError: not an explanation directory.
        ValueError: a dimension that was not explained.
    """
    winners, _, summary = read_explanation(directory)
    return _plot_summary(winners, summary, dims, Path(out), cols, dpi)


def _plot_summary(
    winners: pa.Table, summary: dict[str, Any], dims: list[int] | None, out: Path, cols: int, dpi: int
) -> Path:
    dims = list(summary["dims"]) if dims is None else list(dims)
    unknown = [d for d in dims if d not in summary["dims"]]
    if unknown or not dims:
        raise ValueError(f"dimensions {unknown or dims} were not explained; have {summary['dims']}")
    cols = max(1, min(cols, len(dims)))
    nrows = math.ceil(len(dims) / cols)
    norm = _time_norm(winners)
    fig = Figure(figsize=(_PANEL * cols, _PANEL * nrows + 0.4), dpi=dpi, layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(nrows, cols, squeeze=False)
    for i, ax in enumerate(axes.flat):
        if i >= len(dims):
            ax.set_axis_off()
            continue
        d = dims[i]
        _density(ax, winners, d, norm, "target" if d >= summary["width"] else "scene", labels=i % cols == 0)
    fig.suptitle(
        f"learned partitions: {summary['dataset']} {summary['split']}, {summary['samples']:,} samples "
        f"(dims by {summary['dims_from']})",
        fontsize=9,
    )
    _time_bar(fig, norm, list(axes.flat))
    return _save(fig, out, dpi)


def write_partition_figures(
    directory: Path, out_dir: Path | None = None, *, dims: list[int] | None = None, dpi: int = _DPI
) -> list[Path]:
    """Every figure of an explanation: ``summary.png`` and one ``dim_<d>.png`` per dimension.

    Args:
        directory: an explanation directory.
        out_dir: where the PNGs go (default: ``directory/figures``).
        dims: only these explained dimensions, in this order (default: all, in the explanation's order).
        dpi: resolution.

    Returns:
        The written paths, the summary first.

    Raises:
        FileNotFoundError: not an explanation directory.
        ValueError: a dimension that was not explained.
    """
    winners, scenes, summary = read_explanation(directory)
    out_dir = Path(directory) / "figures" if out_dir is None else Path(out_dir)
    dims = list(summary["dims"]) if dims is None else list(dims)
    written = [_plot_summary(winners, summary, dims, out_dir / "summary.png", 4, dpi)]
    for d in dims:
        written.append(_plot_partition(winners, scenes, summary, d, out_dir / f"dim_{d:03d}.png", dpi))
    return written
