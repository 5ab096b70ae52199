"""Result records: one JSON object per line in ``results/<dataset>.jsonl``, written by ``eval``, read by ``table``."""

from __future__ import annotations

import json
import os
import time
from pathlib import Path
from typing import Any

from ust_bench import paths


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
