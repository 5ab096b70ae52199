"""Result records: one JSON object per line in ``results/<dataset>.jsonl``, written by ``eval``, read by ``table``.

A record is built in one place (:func:`make_record`) for every writer (``eval``, ``demo``), and metric values are
shaped for ``--json`` in one place (:func:`shape_metrics`).
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path
from typing import Any

from ust_bench import paths
from ust_bench.data.spec import HELDOUT, DatasetSpec


def results_file(dataset: str, root: Path | None = None) -> Path:
    return (root or paths.results_root()) / f"{dataset}.jsonl"


def append_record(record: dict[str, Any], root: Path | None = None) -> dict[str, Any]:
    """Append one record (with a timestamp) as a single ``write`` of one line, so concurrent appends stay whole.

    Returns:
        The record as written (with its ``date``).
    """
    record = {"date": time.strftime("%Y-%m-%d %H:%M"), **record}
    path = results_file(record["dataset"], root)
    path.parent.mkdir(parents=True, exist_ok=True)
    line = (json.dumps(record, sort_keys=True) + "\n").encode()
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
    try:
        os.write(fd, line)
    finally:
        os.close(fd)
    return record


def ensure_recorded(record: dict[str, Any], root: Path | None = None) -> None:
    """Append a record made earlier (a resumed ``ablate``/``reproduce`` step) unless the results file already holds
    it, so that a new results root gets every row of the runs it reuses; its own ``date`` is kept."""
    if record not in read_records(record["dataset"], root):
        append_record(record, root)


def read_records(dataset: str, root: Path | None = None) -> list[dict[str, Any]]:
    """All records of a dataset, oldest first; a corrupt line is reported with its number."""
    path = results_file(dataset, root)
    if not path.is_file():
        return []
    out = []
    for i, line in enumerate(path.read_text().splitlines(), start=1):
        if line.strip():
            try:
                out.append(json.loads(line))
            except json.JSONDecodeError as e:
                raise ValueError(f"{path}:{i}: not a JSON record ({e.msg})") from None
    return out


def data_label(raw: list[Path] | Path | None, data: Path | None) -> str:
    """A record's full data identity: the raw paths, or the prepared directory."""
    if isinstance(raw, Path):
        raw = [raw]
    if raw:
        return ", ".join(str(p) for p in raw)
    return str(data)


def short_label(raw: list[Path] | Path | None, data: Path | None) -> str:
    """The short form of :func:`data_label` that tables show."""
    if isinstance(raw, Path):
        raw = [raw]
    if raw:
        p = raw[0]
        if len(raw) == 1:
            return p.parent.name + "/" + p.name
        return " + ".join(Path(q).name for q in raw) if len(raw) <= 3 else f"{len(raw)} files"
    if data is None:
        return "?"
    root = _prepared_from(data)
    return short_label(root, None) if root is not None else data.name


def _prepared_from(data: Path) -> Path | None:
    """The folder that holds every raw source of a prepared directory (from its manifest), or None."""
    import os

    try:
        sources = [str(s["path"]) for s in json.loads((Path(data) / "manifest.json").read_text())["sources"]]
        return Path(os.path.commonpath(sources)) if len(sources) > 1 else None
    except (OSError, ValueError, KeyError, TypeError):
        return None


def data_labels(
    raw: list[Path] | Path | None, data: Path | None, val_raw: list[Path] | None, split: str
) -> tuple[str, str]:
    """A scored split's (:func:`data_label`, :func:`short_label`). With a separate validation source the full label
    names both, the training sources and ``--val-raw``'s, and the short one the source that ``split`` scores."""
    label, short = data_label(raw, data), short_label(raw, data)
    if val_raw:
        label = f"{label}; --val-raw {data_label(val_raw, None)}"
        short = short_label(val_raw, None) if split == HELDOUT else short
    return label, short


def cpu_model() -> str:
    """The CPU's model name (what ``lscpu | grep 'Model name'`` prints): every absolute figure names its machine."""
    import platform

    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def make_record(
    dataset: str,
    model: str,
    split: str,
    data: str,
    data_label: str,
    metrics: dict[str, Any],
    count: int,
    info: dict[str, Any],
    *,
    data_key: str | None = None,
    **extra: Any,
) -> dict[str, Any]:
    """One result record.

    Args:
        dataset: registry name (the records file).
        model: the table row's name (``load_predictor``'s display name).
        split: the split scored (``val``, ``test``, ...).
        data: the full data identity (raw paths or prepared directory).
        data_label: a short form of it for tables.
        metrics: metric name -> value (lists for per-step metrics).
        count: samples scored.
        info: the model's description (checkpoint and hyper-parameters, or the baseline's name).
        data_key: the data's identity, the prepared cache directory's key (e.g. ``v1-ee219a22d6f90dab``), which
            ``table`` groups rows by (however the data was spelled); stored only when given, so records without it
            stay as they were (``table`` then takes the resolved path of ``data``).
        **extra: further fields (e.g. seconds).
    """
    return {
        "dataset": dataset,
        "model": model,
        "split": split,
        "data": data,
        "data_label": data_label,
        "metrics": metrics,
        "count": count,
        **info,
        **({"data_key": data_key} if data_key is not None else {}),
        **extra,
    }


def shape_metrics(values: dict[str, Any], spec: DatasetSpec) -> dict[str, Any]:
    """Lower-case keys as ``score --json`` prints them: per-class ADE/FDE grouped (ApolloScape), ``k`` beside the
    best-of-K metrics (Argoverse), RMSE at whole seconds (NGSIM)."""
    from ust_bench.metrics import DEFAULT_K

    shaped: dict[str, Any] = {}
    values = dict(values)
    if "rmse" in values:
        per_step = values.pop("rmse")
        secs = {round((i + 1) * spec.dt, 6): v for i, v in enumerate(per_step)}
        shaped["rmse"] = {f"{int(s)}s": v for s, v in secs.items() if float(s).is_integer()}
    if any(k in ("min_ade", "min_fde", "miss_rate") for k in values):  # argoverse-api's K (Social-GAN's is in the name)
        shaped["k"] = DEFAULT_K
    for k, v in values.items():
        for prefix in ("ade_", "fde_"):
            if k.startswith(prefix):
                group = shaped.setdefault(prefix[:-1], {})
                if not isinstance(group, dict):  # plain "ade" was asked for too
                    group = shaped[prefix[:-1]] = {"all": group}
                group[k[len(prefix) :]] = v
                break
        else:
            if isinstance(shaped.get(k), dict):
                shaped[k]["all"] = v
            else:
                shaped[k] = v
    return shaped


def flatten_scores(scores: dict[str, Any]) -> dict[str, Any]:
    """A file scorer's nested result as record metric keys: ``{"ade": {"vehicle": x}}`` -> ``{"ade_vehicle": x}``
    (the inverse of :func:`shape_metrics`' grouping); ``count`` and ``k`` are not metrics and are dropped."""
    flat: dict[str, Any] = {}
    for k, v in scores.items():
        if k in ("count", "k"):
            continue
        if isinstance(v, dict):
            flat |= {f"{k}_{sub}": x for sub, x in v.items()}
        else:
            flat[k] = v
    return flat
