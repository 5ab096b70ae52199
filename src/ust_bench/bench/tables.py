"""The paper tables: each dataset's published rows (data in its folder, ``Leaderboard.table``) beside our measured
rows, which records form a row, and the exports (markdown, CSV, JSON). No computation beyond picking records.

A row of ours is one *run*: records of one model on one data set, split and settings. The data is identified by the
record's ``data_key`` (the prepared cache directory's key) where it has one, else by the resolved absolute path of
its ``data``, so one folder spelled several ways (``/abs/x``, ``../x``, ``x``) gives one row. The settings are the
run's hyper-parameters (:func:`run_settings`); runs of one model that differ in them are separate rows, named after
what differs (``UST (50 epochs)``, ``UST (20 epochs)``). Within a row the newest record of each seed counts, and
several seeds are pooled into their mean (shown ``mean ± std``).
"""

from __future__ import annotations

import json
import math
import statistics
from pathlib import Path
from typing import Any, Final

from rich.table import Table

from ust_bench.config import HARDWARE_FIELDS
from ust_bench.data.entry import Column, FoldTable, PaperTable


class SeedMean(float):
    """A metric's mean over seeds that remembers its sample standard deviation and how many seeds it pools; a
    table cell shows it as ``mean ± std``."""

    std: float
    n: int

    def __new__(cls, values: list[float]) -> SeedMean:
        obj = super().__new__(cls, statistics.fmean(values))
        obj.std = statistics.stdev(values) if len(values) > 1 else 0.0
        obj.n = len(values)
        return obj


def fmt(v: Any) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "-"
    if isinstance(v, SeedMean) and v.n > 1:
        return f"{float(v):.3f} ± {v.std:.3f}"
    return f"{v:.3f}" if isinstance(v, float) and abs(v) < 100 else f"{v}"


def source(record: dict[str, Any]) -> str:
    """Where one of our rows comes from: split, data, date, and the seeds it pools."""
    data = record.get("data_label", record.get("data", "?"))
    seeds = record.get("seeds")
    pooled = f", seeds {','.join(str(s) for s in seeds)}" if seeds else ""
    return f"ours: {record.get('split')} of {data} ({record.get('date', '')}{pooled})"


#: Ablation records that the paper tables leave out (``ablate`` renders them in their own tables).
ABLATION_ONLY: tuple[str, ...] = ("features", "iterations")

#: Hyper-parameters that do not make another run: the seed (seeds are pooled within a row), the dataset (one
#: table each), the fold (the split names it: one run per fold is one row of a fold table), the hardware it ran
#: on, the metrics it logged, the nested copy of the settings, and the loss weights (the model's name says them).
_NOT_SETTINGS: Final[frozenset[str]] = frozenset(
    {"seed", "dataset", "fold", *HARDWARE_FIELDS, "metrics", "run_config", "type_weights"}
)
#: Record fields beside ``hparams`` that are settings of the scored run: the training length ``ablate`` records,
#: the training data where a record names it, and a robustness record's perturbation.
_SETTING_FIELDS: Final[tuple[str, ...]] = (
    "epochs",
    "train_data",
    "perturbation",
    "level",
    "class_sizes",  # a combination's class models, otherwise named alike
    "class_weights",
)
#: A ``Forecaster`` hyper-parameter -> the name of the same setting in ``TrainConfig`` (the one a label shows).
_ALIASES: Final[dict[str, str]] = {"max_epochs": "epochs"}
#: Settings a label names first, when they differ; the others follow alphabetically.
_LABEL_ORDER: Final[tuple[str, ...]] = ("epochs", "final_fit", "dec_output", "train_data", "schedule", "context_range")


def data_identity(record: dict[str, Any]) -> str:
    """What a record's data is: its ``data_key`` (the prepared directory's key) when it has one, else the resolved
    absolute path of each source of its ``data`` (relative paths taken from the current directory)."""
    key = record.get("data_key")
    if key:
        return str(key)
    data = record.get("data")
    if not data:
        return "?"
    return ", ".join(str(Path(p).resolve()) for p in str(data).split(", "))


def run_settings(record: dict[str, Any]) -> dict[str, Any]:
    """The settings of the run a record scores: its checkpoint's hyper-parameters (``hparams``, and the resolved
    ``TrainConfig`` in ``hparams["run_config"]`` for what is not a hyper-parameter: epochs, batch size, ...), and
    the record's own setting fields (``epochs``, ``train_data``, ``perturbation``, ``level``). A baseline has none
    but the perturbation. The seed is not a setting."""
    hp = record.get("hparams")
    hp = hp if isinstance(hp, dict) else {}
    config = hp.get("run_config")
    out: dict[str, Any] = {}
    for layer in (config if isinstance(config, dict) else {}, hp):  # the hyper-parameters hold resolved values
        out |= {_ALIASES.get(k, k): v for k, v in layer.items() if k not in _NOT_SETTINGS}
    out |= {k: record[k] for k in _SETTING_FIELDS if k in record}
    return out


def _canonical(value: Any) -> str:
    return json.dumps(value, sort_keys=True, default=str)


def latest_by_model(records: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """One row per run: (model, split, data identity, settings), in first-seen order.

    Each row is the newest record of each seed, or where several seeds were scored their mean (each metric a
    :class:`SeedMean`, shown ``mean ± std``, and ``seeds`` listing them), with ``name`` (the model, plus the settings
    that tell it from the model's other rows: :func:`run_label`) and ``data_id`` (:func:`data_identity`) added.
    Records of the feature and iteration ablations are left out.
    """
    latest: dict[tuple[str, str, str, int], dict[Any, dict[str, Any]]] = {}
    settings: dict[tuple[str, str, str, int], dict[str, Any]] = {}
    for r in records:
        if r.get("ablation") in ABLATION_ONLY:
            continue
        s = run_settings(r)
        base = (r.get("model", "?"), r.get("split", "?"), data_identity(r))
        # the same run when every setting both record agrees: a record that predates a setting does not split it
        n = next((k[3] for k in settings if k[:3] == base and compatible(settings[k], s)), None)
        key = (*base, len(settings) if n is None else n)
        latest.setdefault(key, {})[r.get("seed")] = r  # oldest first: the newest of each seed stays
        settings[key] = settings.get(key, {}) | s
    by_model: dict[str, list[dict[str, Any]]] = {}
    for key in latest:
        by_model.setdefault(key[0], []).append(settings[key])
    rows = []
    for key, by_seed in latest.items():
        row = dict(_pool_seeds(list(by_seed.values())))
        label = run_label(settings[key], by_model[key[0]])
        row["name"] = f"{key[0]} ({label})" if label else key[0]
        row["data_id"] = key[2]
        rows.append(row)
    return rows


def compatible(a: dict[str, Any], b: dict[str, Any]) -> bool:
    """Whether two runs' settings agree on every setting both record."""
    return all(_canonical(a[k]) == _canonical(b[k]) for k in a.keys() & b.keys())


def run_label(settings: dict[str, Any], others: list[dict[str, Any]]) -> str:
    """The settings that tell a run from the other runs of its model (``others``, its own included): each setting
    whose value is not the same in all of them, ``""`` when none differs. E.g. ``"50 epochs"``, ``"final fit"``,
    ``"20 epochs, schedule=constant"``. A setting only some runs record tells nothing apart; where the recorded
    values differ, a run that does not record it shows ``?``."""
    missing = object()
    keys = sorted({k for s in others for k in s}, key=lambda k: (_LABEL_ORDER.index(k) if k in _LABEL_ORDER else 99, k))
    differ = [k for k in keys if len({_canonical(s[k]) for s in others if k in s}) > 1]  # recorded values only
    return ", ".join(_describe(k, settings[k] if k in settings else missing, missing) for k in differ)


def _describe(key: str, value: Any, missing: object) -> str:
    if value is missing:
        return "? epochs" if key == "epochs" else f"{key}=?"
    if key == "epochs":
        return f"{value} epochs"
    if isinstance(value, bool):
        words = key.replace("_", " ")
        return words if value else f"no {words}"
    if isinstance(value, float):
        return f"{key}={value:g}"
    if isinstance(value, dict):  # per class: a combination's class models
        what = key.removeprefix("class_")
        return ", ".join(f"{cls} {what} " + _per_class(v) for cls, v in sorted(value.items())) or f"no {what}"
    return f"{key}={value}"


def _per_class(value: Any) -> str:
    return " ".join(f"{k}={v}" for k, v in value.items()) if isinstance(value, dict) else str(value)


def _pool_seeds(runs: list[dict[str, Any]]) -> dict[str, Any]:
    if len(runs) == 1:
        return runs[0]
    newest = max(runs, key=lambda r: r.get("date", ""))
    metrics: dict[str, Any] = {}
    for k in newest.get("metrics", {}):
        values = [r.get("metrics", {}).get(k) for r in runs]
        if all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values):
            metrics[k] = SeedMean([float(v) for v in values])
    seeds = sorted((r.get("seed") for r in runs), key=str)
    return newest | {"metrics": metrics, "seeds": seeds, "date": newest.get("date", "")}


# ------------------------------------------------------------------------------------------------------ rendering


def _value(metrics: dict[str, Any], column: Column) -> Any:
    """A record's value of one column: the metric, or its ``step``-th (1-based) element for a per-step metric."""
    if column.step is None:
        return metrics.get(column.metric)
    per_step = metrics.get(column.metric) or []
    return per_step[column.step - 1] if len(per_step) >= column.step else None


def paper_table(table: PaperTable | FoldTable, records: list[dict[str, Any]]) -> Table:
    """A dataset's paper table (``Leaderboard.table``): the published rows, then ours from ``records``."""
    if isinstance(table, FoldTable):
        return _fold_table(table, records)
    t = Table(title=table.title)
    t.add_column("method")
    t.add_column("source")
    for c in table.columns:
        t.add_column(c.label, justify="right")
    for name, row in table.published.items():
        t.add_row(name, table.published_source, *(fmt(row.get(c.key)) for c in table.columns), style="dim")
    for r in latest_by_model(records):
        m = r.get("metrics", {})
        t.add_row(r["name"], source(r), *(fmt(_value(m, c)) for c in table.columns))
    return t


def _pair(v: tuple[float | None, float | None] | None) -> str:
    if v is None or v[0] is None or v[1] is None:
        return "-"
    return f"{v[0]:.2f} / {v[1]:.2f}"


def _sampled(table: FoldTable, by_fold: dict[str, dict[str, Any]]) -> bool:
    """A model with several samples: its best of N is below its first sample's error on some fold."""
    best, first = table.sampled_when
    return any(
        m.get(best) is not None and m.get(first) is not None and m[best] < m[first] - 1e-9 for m in by_fold.values()
    )


def _fold_runs(table: FoldTable, records: list[dict[str, Any]]) -> tuple[dict[str, dict[str, Any]], dict[str, str]]:
    """Our runs of a fold table: name -> fold -> metrics, and name -> its source cell."""
    runs: dict[str, dict[str, dict[str, Any]]] = {}
    sources: dict[str, str] = {}
    for r in latest_by_model(records):
        if r.get("split") in table.folds:
            runs.setdefault(r["name"], {})[r["split"]] = r.get("metrics", {})
            sources[r["name"]] = f"ours: {r.get('data_label', r.get('data', '?'))} ({r.get('date', '')})"
    return runs, sources


def _fold_cells(table: FoldTable, by_fold: dict[str, Any], protocol: str) -> tuple[list[Any], Any]:
    """One protocol's (ADE, FDE) per fold (None where the fold is missing) and their mean (None unless complete)."""
    ka, kf = table.protocols[protocol]
    cells = [(by_fold[f].get(ka), by_fold[f].get(kf)) if f in by_fold else None for f in table.folds]
    avg = None
    if all(c is not None and c[0] is not None and c[1] is not None for c in cells):
        avg = (sum(c[0] for c in cells) / len(cells), sum(c[1] for c in cells) / len(cells))
    return cells, avg


def _fold_table(table: FoldTable, records: list[dict[str, Any]]) -> Table:
    """A :class:`FoldTable`: ADE / FDE (m) per fold and their mean, one row per (method, protocol)."""
    t = Table(title=table.title)
    for col in ("method", "source", "protocol", *table.folds, "avg"):
        t.add_column(col, justify="left" if col in ("method", "source", "protocol") else "right")
    for name, (protocol, cells) in table.published.items():
        t.add_row(name, table.published_source, protocol, *(_pair(c) for c in cells), style="dim")
    runs, sources = _fold_runs(table, records)
    for name, by_fold in runs.items():
        for protocol in table.sampled if _sampled(table, by_fold) else table.deterministic:
            cells, avg = _fold_cells(table, by_fold, protocol)
            t.add_row(name, sources[name], protocol, *(_pair(c) for c in cells), _pair(avg))
    return t


# -------------------------------------------------------------------------------------------------------- exports


def _plain(v: Any) -> Any:
    """A metric value as JSON: a pooled mean as its float, lists element-wise."""
    if isinstance(v, SeedMean):
        return float(v)
    if isinstance(v, (list, tuple)):
        return [_plain(x) for x in v]
    return v


def paper_table_json(table: PaperTable | FoldTable, records: list[dict[str, Any]]) -> dict[str, Any]:
    """A paper table as plain data (``table --json``): its title, the published rows and ours.

    Each of our rows: ``name`` (as the table shows it), ``model``, ``split``, ``data`` (:func:`data_identity`),
    ``data_label``, ``metrics`` (the seeds' means where several are pooled), ``std`` (their standard deviations,
    empty for one seed), ``seeds`` and ``date``. Published rows: ``name``, ``source`` and ``metrics`` (a
    :class:`PaperTable`'s by column key), or ``protocol`` and ``folds`` (fold or ``avg`` -> [ADE, FDE]) for a
    :class:`FoldTable`.
    """
    if isinstance(table, FoldTable):
        folds = [*table.folds, "avg"]
        published = [
            {
                "name": n,
                "source": table.published_source,
                "protocol": p,
                "folds": dict(zip(folds, map(list, c), strict=True)),
            }
            for n, (p, c) in table.published.items()
        ]
    else:
        published = [
            {"name": n, "source": table.published_source, "metrics": dict(row)} for n, row in table.published.items()
        ]
    rows = []
    for r in latest_by_model(records):
        metrics = r.get("metrics", {})
        seeds = r.get("seeds") or ([r["seed"]] if r.get("seed") is not None else [])
        rows.append(
            {
                "name": r["name"],
                "model": r.get("model"),
                "split": r.get("split"),
                "data": r["data_id"],
                "data_label": r.get("data_label", r.get("data")),
                "metrics": {k: _plain(v) for k, v in metrics.items()},
                "std": {k: v.std for k, v in metrics.items() if isinstance(v, SeedMean) and v.n > 1},
                "seeds": list(seeds),
                "date": r.get("date", ""),
            }
        )
    return {"title": table.title, "published": published, "rows": rows}


def _cell(v: Any) -> str:
    return str(v.plain if hasattr(v, "plain") else v)  # rich Text or str


def table_rows(table: Table) -> tuple[list[str], list[list[str]]]:
    """A rendered table's header and rows as plain strings (the cells ``table`` shows)."""
    header = [_cell(c.header) for c in table.columns]
    cols = [[_cell(v) for v in c.cells] for c in table.columns]
    return header, [list(r) for r in zip(*cols, strict=True)] if cols else []


def to_markdown(table: Table) -> str:
    """The table as GitHub markdown, its title as a bold caption line above it."""
    header, rows = table_rows(table)

    def line(cells: list[str]) -> str:
        return "| " + " | ".join(c.replace("|", "\\|") for c in cells) + " |"

    out = [f"**{_cell(table.title)}**", ""] if table.title else []
    out += [line(header), line(["---"] * len(header)), *(line(r) for r in rows)]
    return "\n".join(out) + "\n"


def to_csv(table: Table) -> str:
    """The table as CSV (RFC 4180 quoting), header first, with the title as a leading ``# title`` comment line."""
    import csv
    import io

    buf = io.StringIO()
    if table.title:
        buf.write(f"# {_cell(table.title)}\n")
    writer = csv.writer(buf, lineterminator="\n")
    header, rows = table_rows(table)
    writer.writerow(header)
    writer.writerows(rows)
    return buf.getvalue()
