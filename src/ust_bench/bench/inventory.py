"""What the home holds: checkpoints checked before use, the runs under ``runs/``, and one checkpoint's settings,
data identity and recorded scores (``ust-bench runs``, ``ust-bench info``)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from ust_bench import paths
from ust_bench.errors import InputError

#: A run directory's checkpoints, in the order ``--checkpoint DIR`` prefers them.
CHECKPOINT_FILES = ("checkpoints/best.ckpt", "checkpoints/last.ckpt")


def resolve_checkpoint(path: Path) -> Path:
    """``path``, or for a run directory its best checkpoint (else its last).

    Raises:
        InputError: a missing path, or a directory with no checkpoint.
    """
    path = Path(path)
    if path.is_dir():
        for rel in CHECKPOINT_FILES:
            if (path / rel).is_file():
                return path / rel
        raise InputError(path, None, None, f"a directory with no checkpoint (looked for {', '.join(CHECKPOINT_FILES)})")
    if not path.exists():
        raise InputError(path, None, None, "no checkpoint there (no such file)")
    return path


def load_checkpoint(path: Path) -> dict[str, Any]:
    """A checkpoint's contents on the CPU.

    Raises:
        InputError: an empty file, or one that is not a PyTorch Lightning checkpoint of this package.
    """
    import torch

    path = resolve_checkpoint(path)
    if path.stat().st_size == 0:
        raise InputError(path, None, None, "an empty file, not a checkpoint")
    try:
        ckpt = torch.load(path, map_location="cpu", weights_only=False)
    except Exception as e:  # noqa: BLE001 - pickle, zip and torch raise many types for a file that is not one
        raise InputError(path, None, None, f"not a checkpoint ({type(e).__name__})") from None
    if not isinstance(ckpt, dict) or "state_dict" not in ckpt or "hyper_parameters" not in ckpt:
        raise InputError(path, None, None, "not a ust-bench checkpoint (no state_dict and hyper_parameters)")
    return ckpt


def check_checkpoint(path: Path, dataset: str) -> dict[str, Any]:
    """The checkpoint's hyper-parameters, after checking it is one of ``dataset``'s.

    Raises:
        InputError: not a checkpoint (:func:`load_checkpoint`), or one trained on another dataset (named).
    """
    hp = dict(load_checkpoint(path)["hyper_parameters"])
    trained = hp.get("dataset") or ""
    if trained and trained != dataset:
        raise InputError(path, None, None, f"a checkpoint of {trained}, not of {dataset}: evaluate it on {trained}")
    return hp


def _metric(run: dict[str, Any]) -> str:
    monitor = run.get("monitor") or ""
    return monitor.split("/", 1)[-1]


def list_runs(root: Path | None = None) -> list[dict[str, Any]]:
    """Every run under ``root`` (default: the home's ``runs/``): each directory with a ``run.json`` (finished) or a
    ``checkpoints/last.ckpt`` (unfinished), sorted by path.

    Returns:
        One dict per run: path, dataset, network, decoder, epochs, seed, final_fit, best validation metric and
        value, checkpoint, finished.
    """
    root = Path(root) if root is not None else paths.runs_root()
    if not root.is_dir():
        return []
    dirs = {p.parent for p in root.rglob("run.json")}
    dirs |= {p.parent.parent for p in root.rglob("checkpoints/last.ckpt")}
    out = []
    for d in sorted(dirs):
        row: dict[str, Any] = {"path": str(d), "finished": (d / "run.json").is_file()}
        if row["finished"]:
            try:
                run = json.loads((d / "run.json").read_text())
            except (OSError, json.JSONDecodeError):
                raise InputError(d / "run.json", None, None, "not a JSON run record") from None
            cfg = run.get("config") or {}
            hp = run.get("hparams") or {}
            row |= {
                "dataset": run.get("dataset"),
                "network": cfg.get("network", hp.get("network")),
                "decoder": cfg.get("decoder", hp.get("decoder")),
                "epochs": run.get("epochs"),
                "seed": run.get("seed"),
                "final_fit": bool(cfg.get("final_fit", hp.get("final_fit", False))),
                "metric": _metric(run),
                "best_score": run.get("best_score"),
                "checkpoint": run.get("best"),
                "seconds": run.get("seconds"),
            }
        else:
            row |= {"checkpoint": str(d / "checkpoints" / "last.ckpt")}
        out.append(row)
    return out


def checkpoint_info(path: Path, results_root: Path | None = None) -> dict[str, Any]:
    """A checkpoint's settings (the resolved run config, or the hyper-parameters of a checkpoint that predates
    it), its data identity (the run's prepared directory), its training progress and the scores recorded for it.

    Raises:
        InputError: not a checkpoint.
    """
    from ust_bench.bench.records import read_records

    path = resolve_checkpoint(Path(path))
    ckpt = load_checkpoint(path)
    hp = dict(ckpt["hyper_parameters"])
    config = hp.pop("run_config", None)
    info: dict[str, Any] = {
        "checkpoint": str(path),
        "dataset": hp.get("dataset"),
        "epoch": ckpt.get("epoch"),
        "global_step": ckpt.get("global_step"),
        "config": config,
        "hparams": hp,
    }
    run_file = path.parent.parent / "run.json"
    if run_file.is_file():
        run = json.loads(run_file.read_text())
        info |= {"data": run.get("data"), "seed": run.get("seed"), "train_seconds": run.get("seconds"),
                 "best_val": {_metric(run): run.get("best_score")}}  # fmt: skip
    scores = []
    if hp.get("dataset"):
        for r in read_records(hp["dataset"], results_root):
            if Path(str(r.get("checkpoint", ""))).resolve() == path.resolve():
                scores.append({k: r.get(k) for k in ("date", "split", "data_label", "count", "metrics")})
    info["scores"] = scores
    return info
