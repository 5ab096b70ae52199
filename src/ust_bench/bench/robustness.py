"""Robustness to missing and jittered observations (issue 12): one model scored at several perturbation levels.

The same samples of a split (or of the official test input) are scored once per level of each perturbation of
:mod:`ust_bench.data.perturb`, applied to the history at test time only (the ground truth is untouched):

- ``drop``: each history observation of each agent is missing with probability ``level`` (the target's last one
  is kept); the velocities are those of the thinned tracks and the target's ``hist``/``hist_mask`` lose the same
  steps, so history-only baselines see the same loss of data as UST.
- ``jitter``: each history time stamp but the target's last moves by uniform noise of ``level`` steps at most, and
  the velocities are recomputed over the jittered times. Baselines that read only ``hist`` (CV, Linear, the LSTM)
  index steps, not times, so their scores do not move: this isolates what UST's time and velocity inputs cost.

Levels are seeded and nested: a sample is perturbed the same way whatever its batch, and the observations dropped
at one rate are among those dropped at every higher rate, so a curve over levels is smooth. Each level gives one
result record (:func:`~ust_bench.bench.records.make_record`, plus ``perturbation``, ``level`` and
``perturb_seed``), appended to ``results/robustness/<dataset>.jsonl``: a file of its own, so ``table`` never
mistakes a perturbed score for a paper row. :func:`plot_robustness` draws the metric against the level, one line
per model.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, Final

import numpy as np
import pyarrow as pa
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from rich.table import Table
from torch.utils.data import DataLoader, Dataset

from ust_bench import paths
from ust_bench.atomic import atomic_open
from ust_bench.data.batch import Batch
from ust_bench.data.dataset import PointSetDataset, gather_batch, identity_collate
from ust_bench.data.perturb import drop_observations, jitter_timestamps, select_samples
from ust_bench.data.shards import SplitArrays
from ust_bench.data.spec import HELDOUT
from ust_bench.datasets import get_dataset

#: Drop rates scored by default: from none to every other observation missing.
DEFAULT_DROPS: Final[tuple[float, ...]] = (0.0, 0.1, 0.2, 0.3, 0.5)
#: Jitter amplitudes scored by default, as fractions of a step (below 0.5, so time stamps stay ordered).
DEFAULT_JITTERS: Final[tuple[float, ...]] = (0.0, 0.1, 0.2, 0.3, 0.4)
#: The perturbations, in the order they are scored and drawn.
PERTURBATIONS: Final[tuple[str, ...]] = ("drop", "jitter")
#: Axis labels of the figure.
_LEVEL_LABELS: Final[dict[str, str]] = {
    "drop": "drop rate (fraction of history observations missing)",
    "jitter": "time-stamp jitter (fraction of a step)",
}

#: A perturbation of decoded samples: (arrays, [N] sample ids keying the draws) -> arrays.
Transform = Callable[[SplitArrays, np.ndarray], SplitArrays]


def robustness_root() -> Path:
    """Where robustness records go: ``<results>/robustness/`` (one ``<dataset>.jsonl`` each)."""
    return paths.results_root() / "robustness"


def perturbation(kind: str, level: float, seed: int, dt: float) -> Transform:
    """The transform of one perturbation level.

    Args:
        kind: ``"drop"`` (``level`` a rate in [0, 1]) or ``"jitter"`` (``level`` a fraction of a step in [0, 0.5)).
        level: its strength.
        seed: the perturbation's seed.
        dt: seconds between steps (``DatasetSpec.dt``).

    Raises:
        ValueError: an unknown kind or a level out of range.
    """
    if kind == "drop":
        if not 0.0 <= level <= 1.0:
            raise ValueError(f"drop rate must lie in [0, 1], got {level}")
        return lambda d, ids: drop_observations(d, level, seed, dt, ids)
    if kind == "jitter":
        if not 0.0 <= level < 0.5:
            raise ValueError(f"jitter must lie in [0, 0.5) of a step, got {level}")
        return lambda d, ids: jitter_timestamps(d, level, dt, seed, ids)
    raise ValueError(f"unknown perturbation {kind!r}; valid: {list(PERTURBATIONS)}")


class PerturbedDataset(Dataset):
    """A point-set dataset whose batches are perturbed as they are gathered.

    Each batch's samples are taken from the decoded split, perturbed with their split rows as sample ids (so a
    sample is perturbed alike in any batch) and gathered as usual; nothing is copied up front.

    Args:
        base: the split (:class:`~ust_bench.data.dataset.PointSetDataset`, without augmentation).
        transform: the perturbation (:func:`perturbation`).
    """

    def __init__(self, base: PointSetDataset, transform: Transform) -> None:
        self.base, self.transform = base, transform

    def __len__(self) -> int:
        return len(self.base)

    @property
    def meta(self) -> pa.Table:
        return self.base.meta

    @property
    def fut_steps(self) -> int:
        return self.base.fut_steps

    def __getitem__(self, index: int) -> Batch:
        return self.__getitems__([index])

    def __getitems__(self, indices: Sequence[int]) -> Batch:
        idx = np.asarray(indices, dtype=np.int64)  # [B]
        own = self.transform(select_samples(self.base.data, idx), idx)
        # a stochastic decoder draws each sample's evaluation noise as eval does
        return self.base.with_noise_keys(gather_batch(own, np.arange(len(idx)), idx, None), idx)


def _point_sets(ds: Dataset, dataset: str) -> PointSetDataset:
    if not isinstance(ds, PointSetDataset):
        raise ValueError(f"{dataset}: robustness needs point-set shards (this dataset's samples are cut per batch)")
    return ds


def run_robustness(
    dataset: str,
    *,
    checkpoint: Path | None = None,
    baseline: str | None = None,
    raw: list[Path] | Path | None = None,
    data: Path | None = None,
    split: str = "val",
    drops: Sequence[float] = DEFAULT_DROPS,
    jitters: Sequence[float] = DEFAULT_JITTERS,
    seed: int = 0,
    metrics: Sequence[str] | None = None,
    batch_size: int = 256,
    map_dir: Path | None = None,
    fold: str | None = None,
    gt: Path | None = None,
    considered: Path | None = None,
    record: bool = True,
    root: Path | None = None,
    on_level: Callable[[dict[str, Any]], None] | None = None,
    prepare: Callable[[Any], Any] | None = None,
    val_raw: list[Path] | None = None,
) -> list[dict[str, Any]]:
    """Score one model on the same samples at every drop rate and every jitter level.

    Args:
        dataset: registry name.
        checkpoint: a trained checkpoint (its recorded windowing is reused), or
        baseline: a parameter-free baseline's name (exactly one of the two).
        raw: raw files (prepared here, cached), or with ``gt`` the official test input.
        data: a prepared directory (instead of ``raw``).
        split: the split scored (``val``, ``test``, ...); ignored with ``gt`` (the record's split is ``test``).
        drops: drop rates in [0, 1].
        jitters: jitter amplitudes in [0, 0.5) of a step.
        seed: the perturbations' seed (the same seed scores the same perturbed samples).
        metrics: registry metric names (default: the dataset's).
        batch_size: samples per batch (predictions do not depend on it; metric sums, in their last bits).
        map_dir: lane maps, for datasets that take ``--map-dir``.
        fold: the fold, for datasets with folds.
        gt: the test input's ground truth: ``raw`` is then predicted and scored with the official file scorer at
            every level, its submissions kept under ``<results>/robustness/submissions/``.
        considered: with ``gt``, the considered-objects file (default: derived from the input, the official rule).
        record: append the records to ``<root>/<dataset>.jsonl``.
        root: the records' directory (default :func:`robustness_root`).
        on_level: called with each record as soon as it is made (progress display).
        prepare: called with the datamodule to prepare ``raw`` (the CLI's progress bar); default ``prepare_data``.
        val_raw: a separate validation source beside ``raw`` (the official protocol): ``split="heldout"`` scores it.

    Returns:
        One record per (perturbation, level): drops first, then jitters, each in the order given.

    Raises:
        ValueError: neither or both of checkpoint and baseline, or of raw and data; ``gt`` without ``raw``; a level
            out of range; a dataset whose samples are cut per batch (NGSIM); the errors of the runner's loading.
    """
    from ust_bench.bench.records import append_record, data_labels, make_record
    from ust_bench.bench.runner import evaluate, predictor_with_data, score_submission, split_label

    if (checkpoint is None) == (baseline is None):
        raise ValueError("give exactly one of checkpoint or baseline")
    if (raw is None) == (data is None):
        raise ValueError("give exactly one of raw or data")
    if gt is not None and raw is None:
        raise ValueError("gt scores the test input: give it as raw")
    if gt is not None and val_raw:
        raise ValueError("gt scores the test input in raw: it takes no val_raw")
    if split == HELDOUT and raw is not None and not val_raw:
        raise ValueError(f"split {HELDOUT!r} scores a separate validation source: give it with --val-raw")
    spec = get_dataset(dataset).spec
    levels = [("drop", float(x)) for x in drops] + [("jitter", float(x)) for x in jitters]
    transforms = [perturbation(kind, level, seed, spec.dt) for kind, level in levels]  # checks every level first
    model, name, info, dm = predictor_with_data(
        dataset, checkpoint, baseline, raw, data, map_dir, fold, val_raw=val_raw
    )
    names = list(metrics) if metrics else list(spec.metrics)
    if gt is not None:
        if hasattr(model, "fit"):
            raise ValueError(f"{name} needs a training split to fit; it cannot score a test input alone")
        raw_input = raw[0] if isinstance(raw, list) and len(raw) == 1 else raw
        base = _point_sets(dm.prediction_dataset(raw_input), dataset)
        label = "test"
        info = info | {"gt": str(gt)}
        out_root = (root or robustness_root()) / "submissions"
    else:
        if raw is not None and prepare is not None:
            prepare(dm)
        elif raw is not None:
            dm.prepare_data()
        dm.setup()
        base = _point_sets(dm.dataset(split), dataset)
        if hasattr(model, "fit"):  # nearest neighbour: fitted once, on the unperturbed training split
            model.fit(dm.loader("train", batch_size=batch_size))
        label = split_label(dm.fold, split)
    data_text, short = data_labels(raw, data, val_raw, split)  # as eval names the data
    records = []
    for (kind, level), transform in zip(levels, transforms, strict=True):
        ds = PerturbedDataset(base, transform)
        if gt is not None:
            out_dir = out_root / f"{dataset}-{name}-{kind}{level:g}-s{seed}".replace(" ", "_")
            values, count = score_submission(model, dm, raw, gt, out_dir, considered, ds, batch_size)
        else:
            loader = DataLoader(ds, batch_size=batch_size, collate_fn=identity_collate)
            values, count = evaluate(model, loader, names)
        rec = make_record(
            dataset,
            name,
            label,
            data_text,
            short,
            values,
            count,
            info,
            perturbation=kind,
            level=level,
            perturb_seed=seed,
        )
        if record:
            rec = append_record(rec, root or robustness_root())
        if on_level is not None:
            on_level(rec)
        records.append(rec)
    return records


def robustness_records(
    dataset: str,
    *,
    split: str | None = None,
    data: str | None = None,
    perturb_seed: int | None = None,
    root: Path | None = None,
) -> list[dict[str, Any]]:
    """The robustness records of a dataset (oldest first), optionally of one split, data and perturbation seed: the
    curves of several models scored on the same samples, for :func:`plot_robustness`.

    Args:
        dataset: registry name.
        split: a record's ``split`` (``val``, ``test``, ...), or None for any.
        data: a record's ``data`` (:func:`~ust_bench.bench.records.data_label`), or None for any.
        perturb_seed: a record's ``perturb_seed``, or None for any.
        root: the records' directory (default :func:`robustness_root`).
    """
    from ust_bench.bench.records import read_records

    wanted = {"split": split, "data": data, "perturb_seed": perturb_seed}
    return [
        r
        for r in read_records(dataset, root or robustness_root())
        if r.get("perturbation") in PERTURBATIONS and all(v is None or r.get(k) == v for k, v in wanted.items())
    ]


def plot_robustness(
    records: Sequence[dict[str, Any]], out: Path, *, metric: str | None = None, title: str = "", dpi: int = 150
) -> Path:
    """Draw a metric against the perturbation level, one line per model, one panel per perturbation; write a PNG.

    Args:
        records: robustness records of one dataset (from :func:`run_robustness` or the records file), one line per
            run (:func:`run_names`); where several share (run, perturbation, level), the last one is drawn.
        out: the PNG path (parent directories are created; the write is atomic).
        metric: a metric key of the records (default: the dataset's primary metric, e.g. ApolloScape's WSADE).
        title: figure title (default: dataset, split and metric).
        dpi: resolution.

    Returns:
        ``out``.

    Raises:
        ValueError: no robustness record, records of several datasets, or no record holding ``metric``.
    """
    records, dataset, metric, values = _run_values(records, metric)
    curves: dict[str, dict[str, dict[float, float]]] = {}  # perturbation -> run -> level -> value
    for name, row in values.items():
        for (kind, level), value in row.items():
            curves.setdefault(kind, {}).setdefault(name, {})[level] = value
    kinds = [k for k in PERTURBATIONS if k in curves]
    fig = Figure(figsize=(5.2 * len(kinds), 4.2), dpi=dpi)
    FigureCanvasAgg(fig)
    axes = fig.subplots(1, len(kinds), sharey=True, squeeze=False)[0]
    models = list(dict.fromkeys(m for k in kinds for m in curves[k]))  # first-seen order, one colour each
    colours = {m: f"C{i % 10}" for i, m in enumerate(models)}
    for ax, kind in zip(axes, kinds, strict=True):
        for model, by_level in curves[kind].items():
            xs = sorted(by_level)
            ax.plot(xs, [by_level[x] for x in xs], marker="o", color=colours[model], linewidth=1.8, label=model)
        ax.set_xlabel(_LEVEL_LABELS[kind])
        ax.grid(True, color="#e6e6e6", linewidth=0.6)
        ax.set_axisbelow(True)
        ax.legend(fontsize=8, framealpha=0.9, loc="best")
    axes[0].set_ylabel(metric)
    splits = sorted({str(r.get("split")) for r in records})
    fig.suptitle(title or f"{dataset} {'/'.join(splits)}: {metric} under perturbed histories", fontsize=10)
    fig.tight_layout()
    with atomic_open(out, "wb") as fh:
        fig.savefig(fh, format="png", dpi=dpi)
    return Path(out)


def robustness_table(records: Sequence[dict[str, Any]], *, metric: str | None = None, title: str = "") -> Table:
    """The curves as a table: one row per run (first-seen order, named by :func:`run_names`), one column per
    (perturbation, level) scored, drops first; where several records share (run, perturbation, level), the last one
    is shown.

    Raises:
        ValueError: no robustness record, records of several datasets, or no record holding ``metric``.
    """
    records, dataset, metric, cells = _run_values(records, metric)
    columns = sorted({c for row in cells.values() for c in row}, key=lambda c: (PERTURBATIONS.index(c[0]), c[1]))
    splits = "/".join(sorted({str(r.get("split")) for r in records}))
    table = Table(title=title or f"{dataset} {splits}: {metric} under perturbed histories")
    table.add_column("model")
    for kind, level in columns:
        table.add_column(f"{kind} {level:g}", justify="right")
    for model, row in cells.items():
        table.add_row(model, *(f"{row[c]:.3f}" if c in row else "-" for c in columns))
    return table


def _run_values(
    records: Sequence[dict[str, Any]], metric: str | None
) -> tuple[list[dict[str, Any]], str, str, dict[str, dict[tuple[str, float], float]]]:
    """(the robustness records, their dataset, the metric: ``metric`` or the dataset's primary, run name ->
    (perturbation, level) -> value; the last record of each wins).

    Raises:
        ValueError: no robustness record, records of several datasets, or no record holding ``metric``.
    """
    records = [r for r in records if r.get("perturbation") in PERTURBATIONS]
    datasets = sorted({r["dataset"] for r in records})
    if len(datasets) != 1:
        raise ValueError(f"give the robustness records of one dataset, got datasets {datasets}")
    metric = metric or get_dataset(datasets[0]).spec.primary_metric
    values: dict[str, dict[tuple[str, float], float]] = {}
    for r, name in zip(records, run_names(records), strict=True):
        value = r.get("metrics", {}).get(metric)
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            values.setdefault(name, {})[(r["perturbation"], float(r["level"]))] = float(value)
    if not values:
        raise ValueError(f"no robustness record holds metric {metric!r}")
    return records, datasets[0], metric, values


def run_names(records: Sequence[dict[str, Any]]) -> list[str]:
    """Each record's row name: its model, and where runs of one model differ, the settings that tell them apart
    (``UST-displacement (augment_drop=0.3)``), as the paper tables name rows; the perturbation is not a setting."""
    import json

    from ust_bench.bench.tables import run_label, run_settings

    settings = [{k: v for k, v in run_settings(r).items() if k not in ("perturbation", "level")} for r in records]
    by_model: dict[str, dict[str, dict[str, Any]]] = {}  # model -> canonical settings -> settings
    for r, s in zip(records, settings, strict=True):
        by_model.setdefault(r["model"], {})[json.dumps(s, sort_keys=True, default=str)] = s
    names = []
    for r, s in zip(records, settings, strict=True):
        label = run_label(s, list(by_model[r["model"]].values()))
        names.append(f"{r['model']} ({label})" if label else r["model"])
    return names
