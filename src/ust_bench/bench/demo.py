"""``ust-bench demo``: the main job on the embedded synthetic default, step by step.

ApolloScape-format traffic from :mod:`ust_bench.datasets.traffic` is written, prepared into shards, UST is trained and
evaluated against constant velocity on the held-out files, and a synthetic test input makes the leaderboard round
trip (predict, then score as the official evaluator does). Then Argoverse-format sequences with a lane map train
the centerline multimodal decoder against the paper's Table II baselines, and one scene is drawn.
"""

from __future__ import annotations

import shutil
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

from rich.console import Console

from ust_bench.bench.records import append_record, make_record
from ust_bench.bench.runner import datamodule_for, evaluate, load_predictor, predict_submission, train
from ust_bench.bench.tables import paper_table
from ust_bench.config import DemoConfig, resolve_train
from ust_bench.data.datamodule import PointSetDataModule
from ust_bench.datasets import DATASETS

LABEL = "synthetic demo"


def _fresh(*dirs: Path) -> None:
    for d in dirs:
        shutil.rmtree(d, ignore_errors=True)


def _score_rows(
    dm: PointSetDataModule, runs: list[tuple[Path | None, str | None]], data: Path, batch_size: int
) -> list[dict[str, Any]]:
    """Evaluate checkpoints and baselines on the validation split and append their records."""
    records = []
    for ckpt, base in runs:
        model, name, info = load_predictor(ckpt, base, dm.spec.hist_steps, dm.spec.fut_steps)
        if hasattr(model, "fit"):  # nearest neighbour: the training split is its memory
            model.fit(dm.loader("train", batch_size=batch_size))
        values, count = evaluate(model, dm.loader("val", batch_size=batch_size), list(dm.spec.metrics))
        records.append(append_record(make_record(dm.spec.name, name, "val", str(data), LABEL, values, count, info)))
    return records


def run_demo(
    work: Path,
    demo: DemoConfig,
    *,
    console: Console,
    out: Console,
    prepare: Any,
) -> float:
    """Run every step; returns the seconds taken.

    Args:
        work: where the synthetic data, caches and runs go (its demo folders are replaced).
        demo: the demo's settings (epochs of both parts, the seed of the data and the training).
        console: progress and rules (stderr).
        out: tables and the summary line (stdout).
        prepare: ``prepare(dm) -> (dir, manifest, reused, seconds)`` with a progress bar (the CLI's).
    """
    from ust_bench.datasets.apolloscape.leaderboard import score_apolloscape
    from ust_bench.datasets.apolloscape.synthetic import write_apolloscape, write_apolloscape_test

    t0 = time.perf_counter()
    raw_dir, test_dir, run_dir = work / "raw" / "apolloscape", work / "raw" / "apolloscape_test", work / "run"
    _fresh(raw_dir, test_dir, run_dir)
    console.rule("1/6 synthesise ApolloScape-format traffic")
    files = write_apolloscape(raw_dir, n_files=6, frames_per_file=100, seed=demo.seed)  # ~12k samples
    test_input, test_gt, test_considered = write_apolloscape_test(test_dir, seed=demo.seed + 1)
    console.print(f"{len(files)} train-format files in {raw_dir}; test input {test_input.name}")
    console.rule("2/6 prepare point-set shards")
    cfg = resolve_train("apolloscape", epochs=demo.epochs, seed=demo.seed, schedule=demo.schedule)
    dm = datamodule_for(cfg, [raw_dir], None, cache=work / "cache")
    prepare(dm, show=True)
    dm.setup()
    console.rule(f"3/6 train UST ({cfg.epochs} epochs)")
    result = train(dm, run_dir, cfg)
    console.rule("4/6 evaluate UST and constant velocity on the held-out files")
    records = _score_rows(dm, [(result.best, None), (None, "cv")], raw_dir, 256)
    console.rule("5/6 leaderboard round trip: predict the synthetic test input, score it like the official evaluator")
    model, _, _ = load_predictor(result.best, None, dm.spec.hist_steps, dm.spec.fut_steps)
    res_file, _ = predict_submission(model, dm, test_input, work / "submission")
    scores = score_apolloscape(res_file, test_gt, test_considered)
    out.print(paper_table(DATASETS["apolloscape"].leaderboard.table, records))
    ust, cv = (r["metrics"] for r in records)
    out.print(
        f"ApolloScape-format: UST WSADE {ust['wsade']:.3f} vs CV {cv['wsade']:.3f} "
        f"(ratio {ust['wsade'] / cv['wsade']:.2f}); "
        f"vehicles, where the leader's braking is only visible in the context: ADE {ust['ade_vehicle']:.3f} vs "
        f"{cv['ade_vehicle']:.3f}. Test submission scored WSADE {scores['wsade']:.3f}, WSFDE {scores['wsfde']:.3f}."
    )
    if demo.lane_epochs > 0:
        _demo_argoverse(work, demo, console, out, prepare)
    return time.perf_counter() - t0


def _demo_argoverse(work: Path, demo: DemoConfig, console: Console, out: Console, prepare: Any) -> None:
    """Synthetic Argoverse with lane maps: the centerline decoder against CV, NN+map and LSTM+map (the paper's Table II
    baselines; the LSTM is cheap, so it gets 5x the epochs), and one scene figure."""
    import numpy as np

    from ust_bench.bench.plots import plot_sample
    from ust_bench.datasets.argoverse.synthetic import write_argoverse

    console.rule("6/6 Argoverse-format sequences with a lane map: the centerline multimodal decoder (K = 6)")
    av_dir, run_dir = work / "raw" / "argoverse", work / "run_argoverse"
    _fresh(av_dir, run_dir)
    csv_dir, map_dir = write_argoverse(av_dir, n_sequences=200, seed=demo.seed)
    cfg = resolve_train(
        "argoverse",
        decoder="centerline",
        epochs=demo.lane_epochs,
        seed=demo.seed,
        schedule=demo.schedule,
        dec_output=demo.lane_dec_output,
        augment_rotation=demo.lane_augment_rotation,
    )
    dm = datamodule_for(cfg, [csv_dir], None, cache=work / "cache", map_dir=map_dir)
    prepare(dm, show=False)
    dm.setup()
    result = train(dm, run_dir, cfg)
    lstm_cfg = replace(cfg, network="lstm_map", epochs=demo.lstm_map_epoch_factor * demo.lane_epochs)
    lstm_map = train(dm, work / "run_argoverse_lstm_map", lstm_cfg, progress=False)
    runs = [(result.best, None), (lstm_map.best, None), (None, "nn_map"), (None, "cv")]
    out.print(paper_table(DATASETS["argoverse"].leaderboard.table, _score_rows(dm, runs, csv_dir, 64)))
    model, _, _ = load_predictor(result.best, None, dm.spec.hist_steps, dm.spec.fut_steps)
    val = dm.dataset("val")
    n_lanes = val.data.lanes.num_lanes if val.data.lanes is not None else None
    pick = int(np.argmax(n_lanes >= 2)) if n_lanes is not None and (n_lanes >= 2).any() else 0  # a fork if any
    fig = plot_sample(
        model,
        val.__getitems__([pick]),
        work / "argoverse_scene.png",
        title="UST, centerline decoder: synthetic Argoverse validation scene",
    )
    console.print(f"scene figure: {fig}")
