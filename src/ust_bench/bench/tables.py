"""Helpers of the paper tables (each dataset's ``leaderboard.py`` defines its own table): number format, the
source column, and which records to show. No computation beyond picking records."""

from __future__ import annotations

import math
from typing import Any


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
