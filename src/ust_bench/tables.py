"""Rich rendering of the paper's tables beside our measured rows (no computation beyond picking records)."""

from __future__ import annotations

import math
from typing import Any

from rich.table import Table

from ust_bench.published import APOLLOSCAPE_TABLE

APOLLO_COLUMNS: tuple[tuple[str, str], ...] = (
    ("ade_vehicle", "ADE veh"),
    ("ade_pedestrian", "ADE ped"),
    ("ade_bicycle", "ADE bic"),
    ("wsade", "WSADE"),
    ("fde_vehicle", "FDE veh"),
    ("fde_pedestrian", "FDE ped"),
    ("fde_bicycle", "FDE bic"),
    ("wsfde", "WSFDE"),
)


def _fmt(v: Any) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "-"
    return f"{v:.3f}" if isinstance(v, float) and abs(v) < 100 else f"{v}"


def _source(record: dict[str, Any]) -> str:
    """Where one of our rows comes from: split, data and date."""
    data = record.get("data_label", record.get("data", "?"))
    return f"ours: {record.get('split')} of {data} ({record.get('date', '')})"


def latest_by_model(records: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The newest record per (model, split, data), in first-seen order."""
    latest: dict[tuple[str, str, str], dict[str, Any]] = {}
    for r in records:
        latest[(r.get("model", "?"), r.get("split", "?"), r.get("data", "?"))] = r
    return list(latest.values())


def apolloscape_table(records: list[dict[str, Any]]) -> Table:
    """Paper Table I (published, ApolloScape test leaderboard) with our measured rows below."""
    t = Table(title="Table I - ApolloScape trajectory (m); published rows are the paper's test leaderboard")
    t.add_column("method")
    t.add_column("source")
    for _, label in APOLLO_COLUMNS:
        t.add_column(label, justify="right")
    for name, row in APOLLOSCAPE_TABLE.items():
        t.add_row(name, "published: test leaderboard", *(_fmt(row[k]) for k, _ in APOLLO_COLUMNS), style="dim")
    for r in latest_by_model(records):
        m = r.get("metrics", {})
        t.add_row(r.get("model", "?"), _source(r), *(_fmt(m.get(k)) for k, _ in APOLLO_COLUMNS))
    return t


TABLES = {"apolloscape": apolloscape_table}


def argoverse_table(records: list[dict[str, Any]]) -> Table:
    """Paper Table II (published, Argoverse test, K = 6) with our measured rows below."""
    from ust_bench.published import ARGOVERSE_TABLE

    t = Table(title="Table II - Argoverse, minimum over K = 6 (m); published rows are the paper's test set")
    for col in ("method", "source", "minADE", "minFDE", "miss rate", "ADE (K=1)", "FDE (K=1)"):
        t.add_column(col, justify="left" if col in ("method", "source") else "right")
    for name, row in ARGOVERSE_TABLE.items():
        t.add_row(name, "published: test", _fmt(row["min_ade"]), _fmt(row["min_fde"]), "-", "-", "-", style="dim")
    for r in latest_by_model(records):
        m = r.get("metrics", {})
        t.add_row(
            r.get("model", "?"),
            _source(r),
            *(_fmt(m.get(k)) for k in ("min_ade", "min_fde", "miss_rate", "ade", "fde")),
        )
    return t


def ngsim_table(records: list[dict[str, Any]]) -> Table:
    """Paper Table III (published NGSIM RMSE at 1-5 s) with our measured rows below."""
    from ust_bench.published import NGSIM_TABLE

    t = Table(title="Table III - NGSIM RMSE (m); published rows are the paper's; ours state their data")
    for col in ("method", "source", "1 s", "2 s", "3 s", "4 s", "5 s"):
        t.add_column(col, justify="left" if col in ("method", "source") else "right")
    for name, row in NGSIM_TABLE.items():
        t.add_row(name, "published", *(_fmt(v) for v in row), style="dim")
    for r in latest_by_model(records):
        rmse = r.get("metrics", {}).get("rmse") or []
        at = [rmse[s - 1] if len(rmse) >= s else None for s in (5, 10, 15, 20, 25)]
        t.add_row(r.get("model", "?"), _source(r), *(_fmt(v) for v in at))
    return t


TABLES["argoverse"] = argoverse_table
TABLES["argoverse2"] = argoverse_table
TABLES["ngsim"] = ngsim_table
