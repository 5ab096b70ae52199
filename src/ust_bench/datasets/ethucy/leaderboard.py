"""ETH/UCY's comparison table: Social-GAN's Table 1 (12-step ADE / FDE per test scene) beside our measured rows.

Each row names its source and its protocol: *deterministic* (one prediction per pedestrian), *best of 20 per window*
(Social-GAN's ``evaluate_model.py``: per window the sample with the lowest error summed over its pedestrians) or
*best of 20 per pedestrian* (the later papers' reading). Our rows come from ``eval ethucy --split <fold>`` records
(one per test scene); AVG is the mean of the five scenes, shown only when all five are there. ETH/UCY has no
submission format and no file scorer: the protocol is the evaluation itself.
"""

from __future__ import annotations

from typing import Any, Final

from rich.table import Table

from ust_bench.bench.tables import latest_by_model
from ust_bench.datasets.ethucy.spec import ETHUCY

#: Social-GAN (Gupta et al., CVPR 2018) Table 1, 12-step (4.8 s) ADE / FDE in metres, as quoted in issue 11:
#: eth, hotel, univ, zara1, zara2, avg.
PUBLISHED: Final[dict[str, tuple[str, tuple[tuple[float, float], ...]]]] = {
    "Linear": ("deterministic", ((1.33, 2.94), (0.39, 0.72), (0.82, 1.59), (0.62, 1.21), (0.77, 1.48), (0.79, 1.59))),
    "LSTM": ("deterministic", ((1.09, 2.41), (0.86, 1.91), (0.61, 1.31), (0.41, 0.88), (0.52, 1.11), (0.70, 1.52))),
    "S-LSTM": ("deterministic", ((1.09, 2.35), (0.79, 1.76), (0.67, 1.40), (0.47, 1.00), (0.56, 1.17), (0.72, 1.54))),
    "SGAN-20V-20": (
        "best of 20, per window",
        ((0.81, 1.52), (0.72, 1.61), (0.60, 1.26), (0.34, 0.69), (0.42, 0.84), (0.58, 1.18)),
    ),
}
#: Our protocols: row label -> the (ADE, FDE) metric keys of a record.
PROTOCOLS: Final[dict[str, tuple[str, str]]] = {
    "deterministic": ("ade", "fde"),
    "1 sample": ("ade", "fde"),
    "best of 20, per window": ("min_ade_20", "min_fde_20"),
    "best of 20, per pedestrian": ("min_ade_20_ped", "min_fde_20_ped"),
}


def _pair(v: tuple[float | None, float | None] | None) -> str:
    if v is None or v[0] is None or v[1] is None:
        return "-"
    return f"{v[0]:.2f} / {v[1]:.2f}"


def _stochastic(by_fold: dict[str, dict[str, Any]]) -> bool:
    """A model with several samples: its best of 20 is below its first sample's error on some scene."""
    return any(
        m.get("min_ade_20") is not None and m.get("ade") is not None and m["min_ade_20"] < m["ade"] - 1e-9
        for m in by_fold.values()
    )


def ethucy_table(records: list[dict[str, Any]]) -> Table:
    """Social-GAN's Table 1 (published) with our rows: ADE / FDE (m) per test scene and their mean."""
    folds = ETHUCY.folds
    t = Table(title="ETH/UCY (Social-GAN protocol), ADE / FDE in m over 12 steps (4.8 s); AVG = mean of the 5 scenes")
    for col in ("method", "source", "protocol", *folds, "avg"):
        t.add_column(col, justify="left" if col in ("method", "source", "protocol") else "right")
    for name, (protocol, cells) in PUBLISHED.items():
        t.add_row(name, "published: Social-GAN Table 1", protocol, *(_pair(c) for c in cells), style="dim")
    models: dict[str, dict[str, dict[str, Any]]] = {}
    sources: dict[str, str] = {}
    for r in latest_by_model(records):
        if r.get("split") in folds:
            models.setdefault(r.get("model", "?"), {})[r["split"]] = r.get("metrics", {})
            sources[r.get("model", "?")] = f"ours: {r.get('data_label', r.get('data', '?'))} ({r.get('date', '')})"
    for name, by_fold in models.items():
        protocols = ["1 sample", *list(PROTOCOLS)[2:]] if _stochastic(by_fold) else ["deterministic"]
        for protocol in protocols:
            ka, kf = PROTOCOLS[protocol]
            cells = [(by_fold[f].get(ka), by_fold[f].get(kf)) if f in by_fold else None for f in folds]
            avg = None
            if all(c is not None and c[0] is not None and c[1] is not None for c in cells):
                avg = (sum(c[0] for c in cells) / len(cells), sum(c[1] for c in cells) / len(cells))
            t.add_row(name, sources[name], protocol, *(_pair(c) for c in cells), _pair(avg))
    return t
