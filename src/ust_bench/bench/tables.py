"""Helpers of the paper tables (each dataset's ``leaderboard.py`` defines its own table): number format, the
source column, and which records to show. No computation beyond picking records."""

from __future__ import annotations

import math
from typing import Any

from rich.table import Table


def fmt(v: Any) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "-"
    return f"{v:.3f}" if isinstance(v, float) and abs(v) < 100 else f"{v}"


def source(record: dict[str, Any]) -> str:
    """Where one of our rows comes from: split, data and date."""
    data = record.get("data_label", record.get("data", "?"))
    return f"ours: {record.get('split')} of {data} ({record.get('date', '')})"


def latest_by_model(records: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The newest record per (model, split, data), in first-seen order."""
    latest: dict[tuple[str, str, str], dict[str, Any]] = {}
    for r in records:
        latest[(r.get("model", "?"), r.get("split", "?"), r.get("data", "?"))] = r
    return list(latest.values())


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
