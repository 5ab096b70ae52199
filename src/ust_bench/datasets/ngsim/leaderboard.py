"""NGSIM's paper table (Table III): RMSE at 1-5 s, published rows beside ours. NGSIM has no submission format
or leaderboard file scorer: its protocol is conv-social-pooling's evaluation on the test split."""

from __future__ import annotations

from typing import Any, Final

from rich.table import Table

from ust_bench.bench.tables import fmt, latest_by_model, source
from ust_bench.datasets.ngsim.spec import REPORT_STEPS

#: Table III, NGSIM RMSE (m) at 1..5 s.
NGSIM_TABLE: Final[dict[str, list[float]]] = {
    "CV": [0.73, 1.78, 3.13, 4.78, 6.68],
    "CV-GMM": [0.66, 1.56, 2.75, 4.24, 5.99],
    "GAIL-GRU": [0.69, 1.56, 2.75, 4.24, 5.99],
    "LSTM": [0.68, 1.65, 2.91, 4.46, 6.27],
    "MATF": [0.67, 1.51, 2.51, 3.71, 5.12],
    "CS-LSTM": [0.61, 1.27, 2.09, 3.10, 4.37],
    "S-LSTM": [0.65, 1.31, 2.16, 3.25, 4.55],
    "UST": [0.58, 1.20, 1.96, 2.92, 4.12],
    "UST-180": [0.56, 1.15, 1.82, 2.58, 3.45],
}


def ngsim_table(records: list[dict[str, Any]]) -> Table:
    """Paper Table III (published NGSIM RMSE at 1-5 s) with our measured rows below."""
    t = Table(title="Table III - NGSIM RMSE (m); published rows are the paper's; ours state their data")
    for col in ("method", "source", "1 s", "2 s", "3 s", "4 s", "5 s"):
        t.add_column(col, justify="left" if col in ("method", "source") else "right")
    for name, row in NGSIM_TABLE.items():
        t.add_row(name, "published", *(fmt(v) for v in row), style="dim")
    for r in latest_by_model(records):
        rmse = r.get("metrics", {}).get("rmse") or []
        at = [rmse[s - 1] if len(rmse) >= s else None for s in REPORT_STEPS]
        t.add_row(r.get("model", "?"), source(r), *(fmt(v) for v in at))
    return t
