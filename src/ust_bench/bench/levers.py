"""The levers table: every UST row of a dataset beside the plain model, with what it adds, whose idea each addition
is (the paper's, or beyond the paper), how many trained models it needs, their training time and its change
against the plain model. Built from result records only, like the paper tables (``pages`` block
``DATASET levers [split=S]``, ``table DATASET --levers``).

A record's levers are read from what it records, never from its name: the class models, seed ensemble and rotations
of a combination (``eval --class-model/--ensemble/--rotations``), and the settings of its checkpoint that differ
from the plain model's (the loss weights, the neighbour range, the sizes, the epochs, a final fit). The plain
model is the dataset's recipe at the paper's sizes and the dataset's own neighbour range; its row is the one with
no lever.
"""

from __future__ import annotations

from typing import Any, Final

from rich.table import Table

from ust_bench.bench.tables import compatible, data_identity, fmt, latest_by_model, run_settings
from ust_bench.config import SIZE_FIELDS, TrainConfig
from ust_bench.data.entry import DatasetEntry

PAPER: Final[str] = "the paper's"
BEYOND: Final[str] = "beyond the paper"


def record_levers(record: dict[str, Any], entry: DatasetEntry) -> list[tuple[str, str]]:
    """What a record's model adds to the plain model: ``(lever, whose)`` pairs, in a fixed order (empty: the plain
    model itself; :func:`is_lever_row` says which records are rows at all)."""
    hp = record.get("hparams") or {}
    config = hp.get("run_config") or {}
    comb = entry.combination
    from_paper = comb.from_paper if comb is not None else ()
    out: list[tuple[str, str]] = []
    weights = config.get("type_weights", "none")
    if weights not in ("none", ""):  # the paper's where its own class model is a loss-weighted one
        out.append((f"class-weighted loss ({weights})", PAPER if from_paper else BEYOND))
    for cls, paths in sorted((record.get("class_models") or {}).items(), key=lambda kv: kv[0] not in from_paper):
        sizes = ", ".join(_size(k, v) for k, v in (record.get("class_sizes") or {}).get(cls, {}).items())
        seeds = f", ensemble of {len(paths)}" if len(paths) > 1 else ""
        out.append((f"{cls} model" + (f" ({sizes})" if sizes else "") + seeds, PAPER if cls in from_paper else BEYOND))
    if record.get("ensemble"):
        out.append((f"seed ensemble of {len(record['ensemble'])}", BEYOND))
    if record.get("rotations", 1) > 1:
        out.append((f"rotation averaging, {record['rotations']} angles", BEYOND))
    default_range = entry.store.default_context(entry.spec)
    if hp.get("context_range") not in (None, default_range):
        out.append((f"neighbours within {hp['context_range']:g} {entry.store.context_unit}", BEYOND))
    for key in SIZE_FIELDS:
        if key in hp and int(hp[key]) != getattr(TrainConfig, key):
            out.append((_size(key, hp[key]), BEYOND))
    epochs = hp.get("max_epochs")
    if epochs is not None and epochs != entry.recipe.get("epochs", TrainConfig.epochs):
        out.append((f"{epochs} epochs", BEYOND))
    if hp.get("final_fit"):
        out.append(("final fit on train + val", BEYOND))
    return out


def _size(key: str, value: Any) -> str:
    """A network size as a lever: ``width 192``, ``3 layers``, ``decoder hidden 64`` (a list: the members' values)."""
    value = "/".join(map(str, value)) if isinstance(value, list) else value
    return {"width": "width {}", "n_layers": "{} layers", "hidden": "decoder hidden {}"}[key].format(value)


def is_lever_row(record: dict[str, Any]) -> bool:
    """A UST model with its point-set context (the rows the levers table compares)."""
    hp = record.get("hparams") or {}
    return hp.get("network") == "ust" and hp.get("context_range") != 0 and not record.get("ablation")


def _models(record: dict[str, Any]) -> list[str]:
    """The trained models a record's prediction takes (their checkpoints, each once)."""
    paths = [record.get("checkpoint"), *(record.get("ensemble") or [])]
    for members in (record.get("class_models") or {}).values():
        paths += members
    return [p for p in dict.fromkeys(paths) if p]


def _seconds(row: dict[str, Any], chosen: list[dict[str, Any]], known: dict[str, float]) -> str:
    """A row's training time: the seconds of its model (a range over the seeds it pools), or for a combination
    the sum over its models; ``-`` where a model's time is not recorded (``known``: checkpoint -> seconds, from
    every record that gives both, and the members' seconds a combination's record carries)."""
    seeds = set(row.get("seeds") or [row.get("seed")])
    settings = run_settings(row)
    pooled = [
        r for r in chosen if r.get("model") == row.get("model") and data_identity(r) == row["data_id"]
        and r.get("seed") in seeds and compatible(run_settings(r), settings)
    ]  # fmt: skip
    totals = [sum(known[p] for p in _models(r)) if all(p in known for p in _models(r)) else None for r in pooled]
    if not totals or None in totals:
        return "-"
    lo, hi = min(totals), max(totals)
    return f"{lo:,.0f}" if round(lo) == round(hi) else f"{lo:,.0f}-{hi:,.0f}"


def levers_table(entry: DatasetEntry, records: list[dict[str, Any]], split: str) -> Table | None:
    """The levers table of ``split``'s records (None when none is a lever row): one row per run, as the paper
    table pools them, the plain model first, then by the primary metric."""
    chosen = [r for r in records if r.get("split") == split and is_lever_row(r)]
    rows = latest_by_model(chosen)
    if not rows:
        return None
    primary = entry.spec.primary_metric
    plain = next((r for r in rows if not record_levers(r, entry)), None)
    base = (plain or {}).get("metrics", {}).get(primary)
    rows.sort(key=lambda r: (r is not plain, float(r.get("metrics", {}).get(primary, float("inf")))))
    known = {r["checkpoint"]: r["train_seconds"] for r in records if r.get("checkpoint") and r.get("train_seconds")}
    for r in records:  # a combination's record carries its members' seconds
        known |= r.get("member_seconds") or {}
    t = Table(title=f"{entry.name} {split}: the levers beside the plain model ({primary})")
    for col in ("row", PAPER, BEYOND, "models", primary, "vs plain", "train s, all its models"):
        t.add_column(col, justify="right" if col in (primary, "vs plain", "models") else "left")
    for r in rows:
        levers = record_levers(r, entry)
        value = r.get("metrics", {}).get(primary)
        change = "-" if base is None or value is None or r is plain else f"{100 * (value / base - 1):+.1f} %"
        t.add_row(
            r["name"] if r is not plain else f"{r['name']} (plain)",
            "; ".join(lever for lever, whose in levers if whose == PAPER) or "-",
            "; ".join(lever for lever, whose in levers if whose == BEYOND) or "-",
            str(len(_models(r))),
            fmt(value),
            change,
            _seconds(r, chosen, known),
        )
    return t
