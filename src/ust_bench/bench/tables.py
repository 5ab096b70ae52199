"""Helpers of the paper tables (each dataset's ``leaderboard.py`` defines its own table): number format, the
source column, and which records to show. No computation beyond picking records."""

from __future__ import annotations

import math
import statistics
from typing import Any

from rich.table import Table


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


def latest_by_model(records: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """One row per (model, split, data), in first-seen order: the newest record of each seed, and where several
    seeds were scored, their mean (each metric a :class:`SeedMean`, shown ``mean ± std``), ``seeds`` listing them.
    Records of the feature and iteration ablations are left out."""
    latest: dict[tuple[str, str, str], dict[Any, dict[str, Any]]] = {}
    for r in records:
        if r.get("ablation") in ABLATION_ONLY:
            continue
        key = (r.get("model", "?"), r.get("split", "?"), r.get("data", "?"))
        latest.setdefault(key, {})[r.get("seed")] = r
    return [_pool_seeds(list(by_seed.values())) for by_seed in latest.values()]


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
