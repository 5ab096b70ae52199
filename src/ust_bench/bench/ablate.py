"""Ablations with seeds: the paper's Table IV (input features) and Fig. 6 (refinement iterations), the context
control (UST against the same network fed only the target's own points), and the other trained rows of the paper
tables (``models``: the LSTM baseline and the variety decoder) under the same recipe and seeds.

Every variant is trained with the dataset's recipe (:attr:`~ust_bench.data.entry.DatasetEntry.recipe`), one run per
seed under ``<out>/<what>/<variant>/s<seed>/``, and its best-on-validation checkpoint is scored once on the
validation split (the paper reports its ablations on the Argoverse validation set), and under the official protocol
(``val_raw``: a separate validation source) once more on that source, the ``heldout`` split whose rows are reported.
The run's result records are written beside it (``record.json``, ``record.heldout.json``) and appended to
``results/<dataset>.jsonl``; a run with its records is skipped, an interrupted one resumes from its last checkpoint,
so the whole ablation is resumable.

Clean variants (docs/model.md): the feature variants all decode from the context alone, without the decoder's
last-state input and with the displacement output, so that no input but the points carries time or velocity, and
the three rows differ in the point features only. The iteration and context variants keep the recipe's decoder.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Final

from rich.table import Table

from ust_bench.atomic import atomic_write_text
from ust_bench.bench.tables import SeedMean, data_identity, fmt
from ust_bench.config import DEFAULT_FEATURES
from ust_bench.data.spec import HELDOUT
from ust_bench.datasets import get_dataset


@dataclass(frozen=True)
class Variant:
    """One ablation row.

    Attributes:
        label: the table's name for it.
        model: Forecaster hyper-parameters that differ from the recipe.
        context_range: the windowing's context range (None: the dataset's default; 0: the target's own points).
    """

    label: str
    model: Mapping[str, Any] = field(default_factory=dict)
    context_range: float | None = None


#: Decoder settings of the feature variants: nothing but the points may carry time or velocity.
CLEAN_DECODER: Final[dict[str, Any]] = {"dec_state": False, "dec_output": "displacement"}

#: what -> variant name -> Variant. ``type`` and ``id`` (the is-target flag) are in every feature variant: the
#: paper's Table IV varies position, time and velocity only.
ABLATIONS: Final[dict[str, dict[str, Variant]]] = {
    "features": {
        "position": Variant("position", {"features": "xy,type,id", **CLEAN_DECODER}),
        "position+time": Variant("position + time", {"features": "xy,t,type,id", **CLEAN_DECODER}),
        "position+time+velocity": Variant(
            "position + time + velocity", {"features": DEFAULT_FEATURES, **CLEAN_DECODER}
        ),
    },
    "iterations": {str(n): Variant(f"{n} iteration{'s' if n > 1 else ''}", {"iterations": n}) for n in (1, 2, 3, 4)},
    "context": {
        "ust": Variant("UST"),
        "no-context": Variant("UST without context", context_range=0.0),
    },
    # the other trained rows of the paper tables, with the same recipe and seeds: the history-only LSTM baseline
    # and UST's noise-injected decoder (its K samples; ``ade``/``fde`` score its first sample)
    "models": {
        "lstm": Variant("LSTM (no context)", {"network": "lstm"}),
        "variety": Variant("UST-variety", {"decoder": "variety"}),
    },
}

#: The splits an ablation run can be scored on: the validation split that chooses its checkpoint, and the separate
#: validation source of the official protocol (``val_raw``), whose rows are reported.
SCORED_SPLITS: Final[tuple[str, ...]] = ("val", HELDOUT)


def scored_splits(val_raw: object) -> tuple[str, ...]:
    """The splits a run is scored on: :data:`SCORED_SPLITS` with a separate validation source, else ``val``."""
    return SCORED_SPLITS if val_raw else SCORED_SPLITS[:1]


#: Seeds of an ablation by default (the issue asks for at least three).
DEFAULT_SEEDS: Final[tuple[int, ...]] = (0, 1, 2)


def parse_seeds(text: str) -> list[int]:
    """``"0,1,2"`` -> [0, 1, 2].

    Raises:
        ValueError: an empty list or a non-integer.
    """
    try:
        seeds = [int(s) for s in text.split(",") if s.strip()]
    except ValueError:
        raise ValueError(f"seeds must be comma-separated integers, got {text!r}") from None
    if not seeds:
        raise ValueError("give at least one seed")
    return seeds


def run_dir(out: Path, what: str, variant: str, seed: int) -> Path:
    return out / what / variant / f"s{seed}"


def run_ablation(
    dataset: str,
    what: str,
    *,
    raw: Path | list[Path] | None,
    data: Path | None,
    out: Path,
    seeds: Iterable[int] = DEFAULT_SEEDS,
    epochs: int | None = None,
    recipe: Mapping[str, Any] | None = None,
    limit_train_batches: int | None = None,
    results_root: Path | None = None,
    report: Callable[[str], None] | None = None,
    variants: Iterable[str] | None = None,
    train: bool = True,
    val_raw: list[Path] | None = None,
    map_dir: Path | None = None,
) -> list[dict[str, Any]]:
    """Train and score every variant of ``what`` with every seed; resumable (see the module docstring).

    Args:
        dataset: registry name.
        what: a key of :data:`ABLATIONS`.
        raw, data: the training data (raw files, or a prepared directory).
        out: the ablation's root folder.
        seeds: one run per seed and variant.
        epochs: overrides the recipe's epochs.
        recipe: overrides of the dataset's recipe (:class:`~ust_bench.config.TrainConfig` fields).
        limit_train_batches: batches per epoch (quick runs).
        results_root: where ``results/<dataset>.jsonl`` lives (default: the results root).
        report: called with a line after each run (progress).
        variants: only these variants (default: all of ``what``'s).
        train: False: only what exists (a finished run is scored, one that never finished is left out).
        val_raw: a separate validation source (the official protocol): each run is also scored on it (split
            ``heldout``), the reported rows; the validation split (a carve of the training sources) still selects.
        map_dir: lane maps (Argoverse 1), as ``train`` takes them.

    Returns:
        The records, one per (variant, seed, split), in variant, seed, then split order.

    Raises:
        ValueError: an unknown ``what`` or variant.
    """
    from ust_bench.bench.records import append_record, ensure_recorded
    from ust_bench.bench.workflow import train_and_score
    from ust_bench.config import resolve_train

    if what not in ABLATIONS:
        raise ValueError(f"unknown ablation {what!r}; valid: {sorted(ABLATIONS)}")
    unknown = sorted(set(variants or ()) - ABLATIONS[what].keys())
    if unknown:
        raise ValueError(f"unknown {what} variant(s) {unknown}; valid: {list(ABLATIONS[what])}")
    seeds = list(seeds)
    splits = scored_splits(val_raw)
    records = []
    chosen = ABLATIONS[what] if variants is None else {v: ABLATIONS[what][v] for v in variants}
    for name, variant in chosen.items():
        for seed in seeds:
            directory = run_dir(out, what, name, seed)
            saved = [record_path(directory, split) for split in splits]
            if all(p.is_file() for p in saved):
                for p in saved:
                    records.append(json.loads(p.read_text()))
                    ensure_recorded(records[-1], results_root)
                if report:
                    report(f"{what}/{name}/s{seed}: done before, kept")
                continue
            if not train and not (directory / "run.json").is_file():
                if report:
                    report(f"{what}/{name}/s{seed}: not run (no training asked for)")
                continue
            cfg = resolve_train(
                dataset,
                **(dict(recipe or {}) | dict(variant.model)),
                context_range=variant.context_range,
                seed=seed,
                epochs=epochs,
                limit_train_batches=limit_train_batches,
            )
            scored = train_and_score(cfg, raw, data, directory, splits=splits, map_dir=map_dir, val_raw=val_raw,
                                     extra={"ablation": what, "variant": name})  # fmt: skip
            for path, record in zip(saved, scored, strict=True):
                record = append_record(record, results_root)
                atomic_write_text(path, json.dumps(record, indent=1, sort_keys=True))
                records.append(record)
            if report:
                primary = get_dataset(dataset).spec.primary_metric
                got = [f"{r['split']} {primary} {r['metrics'].get(primary, float('nan')):.4f}" for r in scored]
                report(f"{what}/{name}/s{seed}: {', '.join(got)}")
    return records


def record_path(directory: Path, split: str) -> Path:
    """Where a run's record of ``split`` is kept: ``record.json`` for the validation split, else
    ``record.<split>.json``."""
    return directory / ("record.json" if split == "val" else f"record.{split}.json")


# ----------------------------------------------------------------------------------------------------------------
# Tables and figure data


def ablation_rows(records: list[dict[str, Any]], what: str, split: str = "val") -> dict[str, dict[str, list[float]]]:
    """variant -> metric -> values over seeds, in :data:`ABLATIONS`' order; variants without records are left out.

    The records are ``what``'s of ``split`` (``val`` by default: a run's test rows are the paper tables) on the data
    of the newest of them (an ablation on other data is another table), the newest per variant and seed.
    """
    mine = [r for r in records if r.get("ablation") == what and r.get("split") == split]
    if not mine:
        return {}
    data = data_identity(mine[-1])
    newest: dict[tuple[str, Any], dict[str, Any]] = {}
    for r in mine:
        if data_identity(r) == data:
            newest[(r.get("variant"), r.get("seed"))] = r
    rows: dict[str, dict[str, list[float]]] = {}
    for name in ABLATIONS.get(what, {}):
        for (variant, _), r in sorted(newest.items(), key=lambda kv: str(kv[0][1])):
            if variant != name:
                continue
            values = r.get("metrics", {}) | {TRAIN_SECONDS: r.get(TRAIN_SECONDS)}
            for metric, v in values.items():
                if isinstance(v, (int, float)) and not (isinstance(v, float) and math.isnan(v)):
                    rows.setdefault(name, {}).setdefault(metric, []).append(float(v))
    return rows


#: The record field with a run's training time (s); :func:`ablation_rows` gathers it beside the metrics.
TRAIN_SECONDS: Final[str] = "train_seconds"


#: Columns of the ablation tables, the first pair the records have: the leaderboard's weighted pair (ApolloScape),
#: else top-1 ADE/FDE (the paper's ablation metric on Argoverse).
METRIC_PAIRS: Final[tuple[tuple[str, str], ...]] = (("wsade", "wsfde"), ("ade", "fde"))
ABLATION_METRICS: Final[tuple[str, ...]] = METRIC_PAIRS[-1]


def _metric_pair(rows: dict[str, dict[str, list[float]]]) -> tuple[str, str]:
    have = {m for r in rows.values() for m in r}
    return next((p for p in METRIC_PAIRS if set(p) <= have), ABLATION_METRICS)  # type: ignore[return-value]


def ablation_table(dataset: str, what: str, records: list[dict[str, Any]], split: str = "val") -> Table | None:
    """The ablation's table on ``split`` (mean ± std over seeds, the paper's values beside where it has them, and
    each row's training seconds), or None without records."""
    rows = ablation_rows(records, what, split)
    if not rows:
        return None
    published = get_dataset(dataset).published_ablations.get(what, {})
    titles = {
        "features": "Table IV - input features",
        "iterations": "Fig. 6 - refinement iterations",
        "context": "Context control",
        "models": "Other trained rows",
    }
    pair = _metric_pair(rows)
    where = {"val": "validation split", HELDOUT: "the separate validation source"}.get(split, f"{split} split")
    t = Table(title=f"{titles.get(what, what)} ({dataset}, {where}, top-1, mean ± std over seeds)")
    t.add_column("variant")
    t.add_column("seeds", justify="right")
    for metric in pair:
        t.add_column(metric.upper(), justify="right")
        if published:
            t.add_column(f"paper {metric.upper()}", justify="right")
    t.add_column("train s per run", justify="right")
    for name, variant in ABLATIONS[what].items():
        if name not in rows:
            continue
        cells = [variant.label, str(len(rows[name].get(pair[0], [])))]
        for metric in pair:
            values = rows[name].get(metric, [])
            cells.append(fmt(SeedMean(values)) if values else "-")
            if published:
                cells.append(fmt(published.get(name, {}).get(metric)))
        seconds = rows[name].get(TRAIN_SECONDS)
        cells.append(f"{min(seconds):.0f}-{max(seconds):.0f}" if seconds else "-")
        t.add_row(*cells)
    return t


def refinement_curve(
    records: list[dict[str, Any]], metric: str = "ade", split: str = "val"
) -> list[tuple[int, float, float, int]]:
    """Fig. 6's data: (iterations, mean, std, seeds) of ``metric`` on ``split`` for each iteration count with
    records."""
    rows = ablation_rows(records, "iterations", split)
    pooled = {int(n): SeedMean(v[metric]) for n, v in rows.items() if v.get(metric)}
    return [(n, float(m), m.std, m.n) for n, m in pooled.items()]


def plot_refinement(records: list[dict[str, Any]], out: Path, dataset: str, split: str = "val") -> Path:
    """Fig. 6: top-1 ADE and FDE on ``split`` against the number of iterations, the mean over seeds with a ±1 std
    band.

    Raises:
        ValueError: no iteration records.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ust_bench.atomic import atomic_open

    curves = {m: refinement_curve(records, m, split) for m in ABLATION_METRICS}
    if not curves["ade"]:
        raise ValueError(f"no {split} refinement-iteration records for {dataset}: run `ust-bench ablate {dataset} "
                         "--what iterations` first")  # fmt: skip
    fig, axes = plt.subplots(1, len(ABLATION_METRICS), figsize=(7.0, 3.0), dpi=100)
    for ax, metric in zip(axes, ABLATION_METRICS, strict=True):
        pts = curves[metric]
        x = [p[0] for p in pts]
        mean = [p[1] for p in pts]
        std = [p[2] for p in pts]
        ax.plot(x, mean, "o-", color="tab:blue")
        ax.fill_between(x, [m - s for m, s in zip(mean, std, strict=True)],
                        [m + s for m, s in zip(mean, std, strict=True)], color="tab:blue", alpha=0.2)  # fmt: skip
        ax.set_xticks(x)
        ax.set_xlabel("embed-and-pool iterations")
        ax.set_ylabel(f"top-1 {metric.upper()} (m)")
        ax.grid(alpha=0.3)
    seeds = max(p[3] for p in curves["ade"])
    where = {"val": "validation", HELDOUT: "separate validation source"}.get(split, split)
    fig.suptitle(f"{dataset} {where}: refinement iterations (mean ± std over {seeds} seeds)", fontsize=9)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    with atomic_open(out, "wb") as fh:
        fig.savefig(fh, format="png")
    plt.close(fig)
    return out
