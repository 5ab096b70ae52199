"""The learned partition of space-time (paper section III-B, "Permutation Invariant Aggregator", Fig. 2).

The encoder max-pools per-point embeddings, so each dimension of the global feature is the largest activation of
one learned feature over a sample's points: a partition of space-time, learnt end to end. The paper shows, for two
dimensions, where the points that activate them lie and a few scenes with their activation values. :func:`explain`
records, over a whole split, which point wins each chosen dimension (:meth:`USTEncoder.pool_winners
<ust_bench.models.encoder.USTEncoder.pool_winners>`) and what that point is; ``bench/partition.py`` draws it.

An explanation directory holds

- ``winners.parquet``: one row per (dimension, sample), dimension-major, the sample order of the split (columns in
  :data:`WINNER_COLUMNS`);
- ``scenes.parquet``: for each dimension its :data:`DEFAULT_TOP` most activating samples (one per target), with
  their points and the target's history and future, so the figures need no data;
- ``summary.json``: the run (dataset, split, model, how the dimensions were chosen) and per-dimension statistics.

Coordinates are the target frame's (m, origin at the target's last observed position; heading-aligned only when
the data was prepared with ``align_heading``), times relative to the last observed step (s, <= 0).
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Final

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import torch

from ust_bench.atomic import atomic_open, atomic_write_text
from ust_bench.data.batch import Batch
from ust_bench.data.datamodule import PointSetDataModule
from ust_bench.data.schema import F_IS_TARGET, F_T, F_TYPE, F_VX, F_VY, F_X, F_Y, NUM_POINT_FIELDS
from ust_bench.data.spec import AgentType
from ust_bench.models.decoders.base import ContextDecoder
from ust_bench.models.ust import UST

#: Dimensions drawn when none are given: a dozen fills the summary figure's 3 x 4 grid (the paper shows two).
DEFAULT_NUM_DIMS: Final[int] = 12
#: Most activating scenes kept per dimension: the paper's Fig. 2 shows four cases per dimension.
DEFAULT_TOP: Final[int] = 4
WINNERS_FILE: Final[str] = "winners.parquet"
SCENES_FILE: Final[str] = "scenes.parquet"
SUMMARY_FILE: Final[str] = "summary.json"
#: Columns of ``winners.parquet``, one row per (dimension, sample).
WINNER_COLUMNS: Final[dict[str, str]] = {
    "dim": "the global-feature dimension",
    "part": "'scene' (the scene pool, dims < width) or 'target' (the target branch, dims >= width)",
    "row": "the sample's row in the explained split (Batch.sample_id)",
    "sample_id": "the sample's id in its split (meta)",
    "recording": "the source recording (meta)",
    "track_id": "the target's id in the raw file (meta)",
    "frame": "raw frame id of the target's last observed step (meta)",
    "target_type": "the target's canonical AgentType code",
    "activation": "the dimension's pooled value for the sample",
    "active": "activation > 0 (a dimension that is 0 at every point has no meaningful winner)",
    "point": "the winning point's index among the sample's points (-1: no point)",
    "x": "m, winning point, target frame",
    "y": "m, winning point, target frame",
    "t": "s, winning point, relative to the last observed step (<= 0)",
    "vx": "m/s, winning point",
    "vy": "m/s, winning point",
    "is_target": "the winning point is one of the target's own points",
    "agent_type": "the winning point's canonical AgentType code",
    "agent_type_name": "the winning point's AgentType name",
}

#: ``progress(phase, samples_done, samples_total)``; phase ``"rank"`` (the variance pass, only when no dimensions
#: are given) or ``"winners"``.
ProgressFn = Callable[[str, int, int], None]


@dataclass(frozen=True)
class ExplainResult:
    """What :func:`explain` wrote.

    Attributes:
        out_dir: the explanation directory.
        winners: its ``winners.parquet``.
        scenes: its ``scenes.parquet``.
        summary: its ``summary.json``.
        dims: the explained dimensions, in table order.
        samples: samples explained.
        seconds: wall time.
    """

    out_dir: Path
    winners: Path
    scenes: Path
    summary: Path
    dims: list[int]
    samples: int
    seconds: float


def parse_dims(text: str) -> list[int] | None:
    """Dimensions from a comma-separated list such as ``"3,17,40"``; None for an empty one (choose by variance).

    Raises:
        ValueError: an entry that is not an integer.
    """
    parts = [p.strip() for p in text.split(",") if p.strip()]
    try:
        return [int(p) for p in parts] or None
    except ValueError:
        raise ValueError(f"dims must be comma-separated integers, got {text!r}") from None


def ust_of(model: torch.nn.Module | Path | str) -> UST:
    """The UST network of a checkpoint path, a Forecaster (``.net``) or a UST, in eval mode.

    Raises:
        ValueError: the model is not a UST, or its decoder does not decode one context per sample (the centerline
            decoder encodes the scene again in each candidate lane's frame, so its contexts are not the target
            frame's).
    """
    if isinstance(model, (str, Path)):
        from ust_bench.models.forecaster import Forecaster

        model = Forecaster.load_from_checkpoint(str(model), map_location="cpu")
    net = getattr(model, "net", model)
    if not isinstance(net, UST):
        raise ValueError(f"explain needs a UST checkpoint; got a {type(net).__name__}")
    if not isinstance(net.decoder, ContextDecoder):
        raise ValueError(
            f"explain reads the one target-frame context per sample that map-free decoders decode; the "
            f"{type(net.decoder).__name__} encodes each candidate lane's frame instead"
        )
    return net.eval()


def explain(
    model: torch.nn.Module | Path | str,
    dm: PointSetDataModule,
    split: str,
    out_dir: Path,
    *,
    dims: Sequence[int] | None = None,
    num_dims: int = DEFAULT_NUM_DIMS,
    top: int = DEFAULT_TOP,
    batch_size: int = 256,
    limit: int | None = None,
    progress: ProgressFn | None = None,
    info: dict[str, Any] | None = None,
) -> ExplainResult:
    """Record, for chosen dimensions of the global feature, the point that wins the max-pool in every sample.

    With ``dims`` None the ``num_dims`` dimensions with the largest variance of their activation over the explained
    samples are chosen (dimensions constant over the split, e.g. never active, are never chosen), which costs one
    more pass over the split (encoding only). Rows are dimension-major, in the order of ``dims`` (given) or of
    decreasing variance (chosen), samples in split order. Everything runs without autograd, in batches, with the
    model put in eval mode (and left there).

    Args:
        model: a UST checkpoint path, a Forecaster or its UST network (map-free decoders only, see :func:`ust_of`).
        dm: the data, windowed as the model was trained (``runner.predictor_with_data`` does that); set up here.
        split: the split to explain (``"all"`` for every split).
        out_dir: the explanation directory (created; existing files of the same names are replaced atomically).
        dims: dimensions in ``[0, encoder.out_dim)`` (target-branch dimensions from ``encoder.width`` on), or None.
        num_dims: dimensions to choose when ``dims`` is None.
        top: most activating samples kept per dimension in ``scenes.parquet``, one per target (recording, track).
        batch_size: samples per batch.
        limit: explain only the split's first ``limit`` samples.
        progress: called after each batch (see :data:`ProgressFn`).
        info: extra JSON-able facts for the summary (e.g. ``{"checkpoint": ...}``).

    Returns:
        The written files and the dimensions.

    Raises:
        ValueError: a model that is not a UST with a map-free decoder, a dimension out of range or repeated, an empty
            split, or (dims None) a split over which every dimension is constant.
        KeyError: an unknown split.
    """
    t0 = time.perf_counter()
    net = ust_of(model)
    encoder = net.encoder
    dm.setup()
    ds = dm.dataset(split)
    n = len(ds) if limit is None else min(int(limit), len(ds))
    if n <= 0:
        raise ValueError(f"split {split!r} has no samples to explain")
    if top < 1 or num_dims < 1 or batch_size < 1:
        raise ValueError(f"top, num_dims and batch_size must be >= 1, got {top}, {num_dims}, {batch_size}")
    if dims is None:
        variance = _activation_variance(encoder, ds, n, batch_size, progress)  # [out_dim]
        order = np.argsort(-variance, kind="stable")  # [out_dim] largest variance first, ties by dimension
        chosen = [int(d) for d in order[:num_dims] if variance[d] > 0]
        if not chosen:
            raise ValueError(f"every dimension of the global feature is constant over {n} samples of {split!r}")
        dims_from = "variance"
    else:
        chosen = [int(d) for d in dims]
        bad = [d for d in chosen if not 0 <= d < encoder.out_dim]
        if bad or len(set(chosen)) != len(chosen):
            raise ValueError(f"dims must be distinct and in [0, {encoder.out_dim}), got {list(dims)}")
        dims_from = "given"
    cols = _collect_winners(encoder, ds, n, chosen, batch_size, progress)
    winners = _winners_table(cols, ds.meta, chosen, encoder.width)
    scenes = _scenes_table(ds, winners, chosen, top)

    out_dir = Path(out_dir)
    paths = {"winners": out_dir / WINNERS_FILE, "scenes": out_dir / SCENES_FILE, "summary": out_dir / SUMMARY_FILE}
    for key in ("winners", "scenes"):
        with atomic_open(paths[key], "wb") as fh:
            pq.write_table(winners if key == "winners" else scenes, fh)
    seconds = time.perf_counter() - t0
    summary = {
        "dataset": dm.spec.name,
        "split": split,
        "data": str(dm.resolve_dir()),
        "samples": n,
        "dims": chosen,
        "dims_from": dims_from,
        "width": encoder.width,
        "out_dim": encoder.out_dim,
        "align_heading": dm.entry.store.align_heading(dm.params),
        "top": top,
        "files": {k: p.name for k, p in paths.items() if k != "summary"},
        "columns": WINNER_COLUMNS,
        "per_dim": [_dim_summary(cols, i, d, encoder.width) for i, d in enumerate(chosen)],
        "seconds": round(seconds, 2),
    } | (info or {})
    atomic_write_text(paths["summary"], json.dumps(_strict(summary), indent=2, allow_nan=False) + "\n")
    return ExplainResult(out_dir, paths["winners"], paths["scenes"], paths["summary"], chosen, n, seconds)


def _batches(ds: Any, n: int, batch_size: int) -> Any:
    """The first ``n`` samples of ``ds`` in order, as ``(start, Batch)``."""
    for start in range(0, n, batch_size):
        yield start, ds.__getitems__(list(range(start, min(start + batch_size, n))))


@torch.no_grad()
def _activation_variance(
    encoder: torch.nn.Module, ds: Any, n: int, batch_size: int, progress: ProgressFn | None
) -> np.ndarray:
    """[out_dim] float64 population variance of each context dimension over the first ``n`` samples.

    Batch means and sums of squared deviations are merged exactly (Chan et al.'s pairwise update), in float64.
    """
    count, mean, m2 = 0, None, None
    for start, batch in _batches(ds, n, batch_size):
        ctx = encoder.encode(batch.points, batch.point_sample, batch.batch_size).double()  # [B, out_dim]
        b = ctx.shape[0]
        b_mean = ctx.mean(dim=0)  # [out_dim]
        b_m2 = ((ctx - b_mean) ** 2).sum(dim=0)  # [out_dim]
        if mean is None or m2 is None:
            mean, m2 = b_mean, b_m2
        else:
            delta = b_mean - mean  # [out_dim]
            mean = mean + delta * b / (count + b)
            m2 = m2 + b_m2 + delta**2 * count * b / (count + b)
        count += b
        if progress is not None:
            progress("rank", start + b, n)
    assert m2 is not None
    return (m2 / count).numpy()


@torch.no_grad()
def _collect_winners(
    encoder: torch.nn.Module, ds: Any, n: int, dims: list[int], batch_size: int, progress: ProgressFn | None
) -> dict[str, np.ndarray]:
    """The winning point of each dimension in ``dims`` for the first ``n`` samples: columns of ``[K, N]`` arrays."""
    sel = torch.tensor(dims, dtype=torch.long)  # [K]
    parts: dict[str, list[np.ndarray]] = {k: [] for k in ("activation", "point", "fields", "row", "target_type")}
    for start, batch in _batches(ds, n, batch_size):
        ctx, win = encoder.pool_winners(batch.points, batch.point_sample, batch.batch_size)  # [B, out_dim] x 2
        act, w = ctx[:, sel], win[:, sel]  # [B, K], [B, K]
        found = w >= 0  # [B, K]
        fields = batch.points[w.clamp_min(0)]  # [B, K, NUM_POINT_FIELDS]
        fields[~found] = float("nan")
        first = _first_rows(batch)  # [B] packed row of each sample's first point
        parts["activation"].append(act.t().numpy())  # [K, B]
        parts["point"].append(torch.where(found, w - first.unsqueeze(1), -1).t().numpy())  # [K, B]
        parts["fields"].append(fields.transpose(0, 1).numpy())  # [K, B, NUM_POINT_FIELDS]
        parts["row"].append(batch.sample_id.numpy())  # [B]
        parts["target_type"].append(batch.agent_type.numpy())  # [B]
        if progress is not None:
            progress("winners", start + batch.batch_size, n)
    return {k: np.concatenate(v, axis=-1 if k in ("row", "target_type") else 1) for k, v in parts.items()}


def _first_rows(batch: Batch) -> torch.Tensor:
    """[B] int64 packed row of each sample's first point (its point count summed over the samples before it)."""
    counts = torch.bincount(batch.point_sample, minlength=batch.batch_size)  # [B]
    return torch.cumsum(counts, 0) - counts


def _type_names(codes: np.ndarray) -> pa.Array:
    """Dictionary-encoded AgentType names of float-coded type codes (``""`` where NaN: no winning point)."""
    names = {int(t): t.name.lower() for t in AgentType}
    ok = np.isfinite(codes)
    vals = [names.get(int(c), str(int(c))) if f else "" for c, f in zip(codes.tolist(), ok.tolist(), strict=True)]
    return pa.array(vals, pa.string()).dictionary_encode()


def _winners_table(cols: dict[str, np.ndarray], meta: pa.Table, dims: list[int], width: int) -> pa.Table:
    """``winners.parquet``: :data:`WINNER_COLUMNS`, dimension-major."""
    k, n = cols["activation"].shape
    rows = cols["row"]  # [N]
    meta_rows = meta.take(pa.array(rows))
    fields = cols["fields"].reshape(k * n, NUM_POINT_FIELDS)  # [K*N, F]
    dim = np.repeat(np.asarray(dims, dtype=np.int32), n)  # [K*N]
    act = cols["activation"].reshape(-1).astype(np.float32)  # [K*N]

    def tiled(name: str, dtype: Any) -> pa.Array:
        return pa.array(np.tile(meta_rows.column(name).to_numpy(), k).astype(dtype))

    return pa.table(
        {
            "dim": pa.array(dim),
            "part": pa.array(np.where(dim >= width, "target", "scene")).dictionary_encode(),
            "row": pa.array(np.tile(rows, k).astype(np.int64)),
            "sample_id": tiled("sample_id", np.int64),
            "recording": pa.concat_arrays([meta_rows.column("recording").combine_chunks()] * k),
            "track_id": tiled("track_id", np.int64),
            "frame": tiled("frame", np.int64),
            "target_type": pa.array(np.tile(cols["target_type"], k).astype(np.int8)),
            "activation": pa.array(act),
            "active": pa.array(act > 0),
            "point": pa.array(cols["point"].reshape(-1).astype(np.int32)),
            "x": pa.array(fields[:, F_X]),
            "y": pa.array(fields[:, F_Y]),
            "t": pa.array(fields[:, F_T]),
            "vx": pa.array(fields[:, F_VX]),
            "vy": pa.array(fields[:, F_VY]),
            "is_target": pa.array(fields[:, F_IS_TARGET] > 0.5),
            "agent_type": pa.array(np.nan_to_num(fields[:, F_TYPE], nan=-1).astype(np.int8)),
            "agent_type_name": _type_names(fields[:, F_TYPE]),
        }
    )


def _scenes_table(ds: Any, winners: pa.Table, dims: list[int], top: int) -> pa.Table:
    """``scenes.parquet``: each dimension's ``top`` most activating samples of distinct targets (a target's
    overlapping windows would otherwise fill the row with one scene; ties: the earlier sample), with the sample's
    points (flat ``[n * NUM_POINT_FIELDS]``) and the target's history and future (flat ``[T * 2]``)."""
    dim = winners.column("dim").to_numpy()
    act = winners.column("activation").to_numpy()
    n = winners.num_rows // len(dims)  # samples; every dimension's block lists them in the same order
    recording, track = winners.column("recording"), winners.column("track_id")
    out: dict[str, list[Any]] = {
        k: [] for k in ("dim", "rank", "row", "activation", "point", "recording", "frame", "points")
    } | {k: [] for k in ("hist", "hist_mask", "fut", "fut_mask")}
    for d in dims:
        idx = np.flatnonzero(dim == d)  # this dimension's rows, in sample order
        best: list[int] = []
        seen: set[tuple[str, int]] = set()
        for r in idx[np.argsort(-act[idx], kind="stable")].tolist():  # most activating first
            key = (recording[r % n].as_py(), track[r % n].as_py())  # read lazily: the loop stops early
            if key not in seen:  # one scene per target: its window where the dimension peaks
                seen.add(key)
                best.append(r)
                if len(best) == top:
                    break
        picked = winners.take(pa.array(best))
        batch = ds.__getitems__(picked.column("row").to_pylist())
        for rank in range(len(best)):
            pts = batch.points[batch.point_sample == rank]  # [n, F]
            out["dim"].append(d)
            out["rank"].append(rank)
            for name in ("row", "activation", "point", "recording", "frame"):
                out[name].append(picked.column(name)[rank].as_py())
            out["points"].append(pts.reshape(-1).numpy())
            for name in ("hist", "fut"):
                out[name].append(getattr(batch, name)[rank].reshape(-1).numpy())
                out[f"{name}_mask"].append(getattr(batch, f"{name}_mask")[rank].numpy())
    f32 = pa.list_(pa.float32())
    types = {"dim": pa.int32(), "rank": pa.int32(), "row": pa.int64(), "activation": pa.float32()}
    types |= {"point": pa.int32(), "recording": pa.string(), "frame": pa.int64(), "points": f32, "hist": f32}
    types |= {"hist_mask": pa.list_(pa.bool_()), "fut": f32, "fut_mask": pa.list_(pa.bool_())}
    return pa.table({k: pa.array(v, types[k]) for k, v in out.items()})


def _dim_summary(cols: dict[str, np.ndarray], i: int, dim: int, width: int) -> dict[str, Any]:
    """Statistics of dimension ``dims[i]``: its activation over the samples, and where its active winners lie."""
    act = cols["activation"][i].astype(np.float64)  # [N]
    fields = cols["fields"][i]  # [N, F]
    active = act > 0
    won = fields[active]  # [N_active, F]
    types = {t.name.lower(): float(np.mean(won[:, F_TYPE] == int(t))) for t in AgentType} if len(won) else {}

    def median(col: int) -> float | None:
        return float(np.median(won[:, col])) if len(won) else None

    return {
        "dim": dim,
        "part": "target" if dim >= width else "scene",
        "mean": float(act.mean()),
        "variance": float(act.var()),
        "max": float(act.max()),
        "active_fraction": float(active.mean()),
        "on_target_fraction": float(np.mean(won[:, F_IS_TARGET] > 0.5)) if len(won) else None,
        "median_x": median(F_X),
        "median_y": median(F_Y),
        "median_t": median(F_T),
        "winner_types": {k: v for k, v in types.items() if v > 0},
    }


def _strict(obj: Any) -> Any:
    """JSON-able with no NaN or infinity (they become null)."""
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if isinstance(obj, dict):
        return {k: _strict(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_strict(v) for v in obj]
    return obj


def read_explanation(directory: Path) -> tuple[pa.Table, pa.Table, dict[str, Any]]:
    """Read an explanation directory written by :func:`explain`.

    Returns:
        (winners table, scenes table, summary).

    Raises:
        FileNotFoundError: the directory lacks one of the files.
    """
    directory = Path(directory)
    missing = [f for f in (WINNERS_FILE, SCENES_FILE, SUMMARY_FILE) if not (directory / f).is_file()]
    if missing:
        raise FileNotFoundError(f"{directory}: not an explanation (missing {', '.join(missing)}); run explain first")
    summary = json.loads((directory / SUMMARY_FILE).read_text())
    return pq.read_table(directory / WINNERS_FILE), pq.read_table(directory / SCENES_FILE), summary
