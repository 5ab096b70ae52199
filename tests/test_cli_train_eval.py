"""``ust-bench train / eval / predict / score / table`` through ``typer.testing.CliRunner`` (issue 3, "Command line").

Everything runs on the synthetic ApolloScape generator (5 files of 40 frames, about 1.3k windows), its synthetic
leaderboard test set (input, ground truth, considered objects) and the synthetic NGSIM highway. Leaderboard
semantics are those of ApolloScapeAuto/dataset-api ``trajectory_prediction/evaluation.py`` (``PROTOCOLS.md``):
per-class ADE pooled over (object, frame) pairs of the considered objects, FDE over the 6th frame of each block,
WSADE = 0.20 ADEv + 0.58 ADEp + 0.22 ADEb. Results and caches go to the per-test ``UST_BENCH_HOME`` of
``conftest.isolated_home``.

Rich may wrap long lines at the console width, so messages are compared with all whitespace removed.
"""

from __future__ import annotations

import json
import math
import re
import struct
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch
from typer.testing import CliRunner, Result

from ust_bench import paths
from ust_bench.bench import runner
from ust_bench.bench.records import read_records
from ust_bench.bench.tables import run_label
from ust_bench.cli import app
from ust_bench.config import TrainConfig
from ust_bench.data.datamodule import PointSetDataModule
from ust_bench.datasets import DATASETS
from ust_bench.datasets.apolloscape.leaderboard import read_apolloscape_rows, score_apolloscape
from ust_bench.datasets.apolloscape.spec import APOLLOSCAPE_TABLE, METRIC_CLASSES
from ust_bench.datasets.apolloscape.synthetic import write_apolloscape, write_apolloscape_test
from ust_bench.datasets.ngsim.synthetic import write_ngsim
from ust_bench.models.decoders import DECODERS
from ust_bench.models.forecaster import Forecaster

CLASSES = ("vehicle", "pedestrian", "bicycle")
#: Decoders that need a lane table (the CLI falls back to a map-free decoder without one).
LANE_DECODERS = [k for k, v in DECODERS.items() if getattr(v, "needs_lanes", False)]


# ---------------------------------------------------------------------------------------------------------------
# fixtures and helpers
# ---------------------------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def data(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """Synthetic raw data, written once per module."""
    root = tmp_path_factory.mktemp("raw")
    write_apolloscape(root / "apollo", n_files=5, frames_per_file=40, seed=0)
    test_input, test_gt, test_considered = write_apolloscape_test(root / "apollo_test", n_sequences=6, seed=1)
    write_ngsim(root / "ngsim", n_vehicles=60, duration_s=40, seed=0)
    return {
        "apollo": root / "apollo",
        "test_input": test_input,
        "test_gt": test_gt,
        "test_considered": test_considered,
        "ngsim": root / "ngsim",
    }


@pytest.fixture(scope="module")
def checkpoint(data: dict[str, Path], tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A small UST trained for two steps by the library (so these tests do not depend on ``train``'s CLI)."""
    dm = apollo_dm(data, cache_root=tmp_path_factory.mktemp("cache"))
    result = runner.train(
        dm,
        tmp_path_factory.mktemp("run"),
        TrainConfig(dataset="apolloscape", epochs=1, limit_train_batches=2, width=32, hidden=32),
        progress=False,
    )
    return result.best


def apollo_dm(data: dict[str, Path], **kw: Any) -> PointSetDataModule:
    """The prepared synthetic ApolloScape datamodule (default cache: the test's isolated home)."""
    dm = PointSetDataModule(DATASETS["apolloscape"], raw=data["apollo"], **kw)
    dm.prepare_data()
    dm.setup()
    return dm


def invoke(*args: object) -> Result:
    """Run the CLI in-process with stringified arguments."""
    return CliRunner().invoke(app, [str(a) for a in args])


def ok(result: Result) -> Result:
    """Assert exit code 0, showing the output otherwise."""
    assert result.exit_code == 0, f"exit {result.exit_code}\n{result.output}\n{result.exception!r}"
    return result


def squash(text: str) -> str:
    """Text without whitespace (rich wraps long lines)."""
    return re.sub(r"\s+", "", text)


def _no_constant(name: str) -> None:
    raise ValueError(f"not strict JSON: {name}")


def strict_json(stdout: str) -> dict[str, Any]:
    """Stdout must be exactly one JSON object on one line, with no NaN/Infinity."""
    lines = [line for line in stdout.splitlines() if line.strip()]
    assert len(lines) == 1, f"expected one line of JSON, got {len(lines)}:\n{stdout}"
    obj = json.loads(lines[0], parse_constant=_no_constant)
    assert isinstance(obj, dict)
    return obj


def finite_numbers(obj: Any) -> list[float]:
    """Every number inside a JSON value, asserting it is a finite float or int."""
    if isinstance(obj, dict):
        return [x for v in obj.values() for x in finite_numbers(v)]
    assert isinstance(obj, (int, float)) and not isinstance(obj, bool) and math.isfinite(obj), obj
    return [float(obj)]


def eval_json(*args: object) -> dict[str, Any]:
    """``eval ... --json``: its one strict JSON object."""
    return strict_json(ok(invoke("eval", *args, "--json")).stdout)


def samples(dm: PointSetDataModule, split: str) -> int:
    """Windows of a prepared split, from its manifest."""
    return int(dm.manifest["splits"][split]["samples"])


# ---------------------------------------------------------------------------------------------------------------
# train
# ---------------------------------------------------------------------------------------------------------------
TRAIN_QUICK = ("--epochs", 1, "--batch-size", 64, "--limit-train-batches", 2, "--no-progress")


def test_train_prints_the_checkpoint_path(data: dict[str, Path], tmp_path: Path) -> None:
    run = tmp_path / "run"
    result = ok(invoke("train", "apolloscape", "--raw", data["apollo"], "--out", run, *TRAIN_QUICK))
    printed = Path(result.stdout.strip().splitlines()[-1])
    assert printed.is_file() and printed.parent == run / "checkpoints"
    assert (run / "checkpoints" / "last.ckpt").is_file() and (run / "run.json").is_file()
    model = Forecaster.load_from_checkpoint(printed)
    assert model.hparams["dataset"] == "apolloscape" and model.hparams["decoder"] == "lstm"
    assert model.hparams["max_epochs"] == 1


def test_train_sizes_the_network_from_width_depth_and_hidden(data: dict[str, Path], tmp_path: Path) -> None:
    """``--width``, ``--n-layers`` and ``--hidden`` reach the network and the checkpoint, and name the run's row."""
    run = tmp_path / "run"
    sizes = ("--width", 48, "--n-layers", 3, "--hidden", 40)
    result = ok(invoke("train", "apolloscape", "--raw", data["apollo"], "--out", run, *sizes, *TRAIN_QUICK))
    model = Forecaster.load_from_checkpoint(result.stdout.strip().splitlines()[-1])
    assert (model.hparams["width"], model.hparams["n_layers"], model.hparams["hidden"]) == (48, 3, 40)
    linears = [m for m in model.net.encoder.modules() if isinstance(m, torch.nn.Linear)]
    assert linears and all(m.out_features == 48 for m in linears)
    lstm = next(m for m in model.net.modules() if isinstance(m, torch.nn.LSTM | torch.nn.LSTMCell))
    assert lstm.hidden_size == 40
    assert run_label({"width": 48, "n_layers": 3}, [{"width": 48, "n_layers": 3}, {"width": 128, "n_layers": 2}]) == (
        "n_layers=3, width=48"
    )


def test_a_prepared_directory_windowed_otherwise_is_refused(data: dict[str, Path], tmp_path: Path) -> None:
    """``--data`` gives the windowing of its preparation: a checkpoint trained without context (``--context-range
    0``) is not scored on a directory prepared with the default 50 m (it would see neighbours it never saw)."""
    run = tmp_path / "ctrl"
    ckpt = ok(invoke("train", "apolloscape", "--raw", data["apollo"], "--out", run, "--context-range", 0, *TRAIN_QUICK))
    ckpt = ckpt.stdout.strip().splitlines()[-1]
    prepared = apollo_dm(data).resolve_dir()
    for command in (("eval",), ("robustness", "--drops", "0", "--jitters", "")):
        res = invoke(command[0], "apolloscape", "--checkpoint", ckpt, "--data", prepared, *command[1:])
        assert res.exit_code == 2 and len(res.output.strip().splitlines()) == 1, res.output
        assert "context_range=50.0" in squash(res.output) and "needscontext_range=0.0" in squash(res.output)
    entry = DATASETS["apolloscape"]
    controlled = apollo_dm(data, params=entry.store.params(entry.spec, 0.0, False)).resolve_dir()
    got = eval_json("apolloscape", "--checkpoint", ckpt, "--data", controlled)
    assert got["count"] == samples(apollo_dm(data), "val")


def test_final_fit_trains_on_train_and_val_and_keeps_the_last_epoch(data: dict[str, Path], tmp_path: Path) -> None:
    """``--final-fit``: one epoch is every train and val window (its optimiser steps count them), nothing is
    validated, the printed checkpoint is the last epoch, and the wsade class weights count both splits."""
    run = tmp_path / "run"
    args = ("--epochs", 1, "--batch-size", 64, "--no-progress", "--type-weights", "wsade")
    result = ok(invoke("train", "apolloscape", "--raw", data["apollo"], "--out", run, "--final-fit", *args))
    printed = Path(result.stdout.strip().splitlines()[-1])
    assert printed == run / "checkpoints" / "last.ckpt"
    dm = apollo_dm(data, final_fit=True)
    n_train, n_val = samples(dm, "train"), samples(dm, "val")
    assert n_val > 0 and len(dm.dataset("train")) == n_train + n_val
    state = torch.load(printed, map_location="cpu", weights_only=False)
    assert state["global_step"] == math.ceil((n_train + n_val) / 64)
    model = Forecaster.load_from_checkpoint(printed)
    assert model.hparams["final_fit"] is True
    classes = dm.spec.metric_classes
    both = runner.class_weights("wsade", dm.manifest, ["train", "val"], classes)
    assert model.hparams["type_weights"] == both != runner.class_weights("wsade", dm.manifest, classes=classes)
    rotated, plain = (apollo_dm(data, final_fit=True, augment_rotation=flag).dataset("train") for flag in (True, False))
    for i in (0, n_train + 1):  # a training and a validation window, both trained on and both rotated
        a, b = rotated.__getitems__([i]).points, plain.__getitems__([i]).points  # [P, F]
        assert a.shape == b.shape and not torch.allclose(a[:, :2], b[:, :2])
    logged = (run / "logs" / "metrics.csv").read_text().splitlines()[0].split(",")
    assert any(c.startswith("train/") for c in logged) and not any(c.startswith("val/") for c in logged)
    assert "finalfit" in squash(runner.checkpoint_name(dict(model.hparams)))


@pytest.mark.parametrize("decoder", LANE_DECODERS)
def test_train_lane_decoder_without_lanes_falls_back(data: dict[str, Path], tmp_path: Path, decoder: str) -> None:
    """ApolloScape has no lane maps: a lane decoder is replaced by the map-free ``variety`` with a warning."""
    run = tmp_path / "run"
    result = ok(
        invoke("train", "apolloscape", "--raw", data["apollo"], "--decoder", decoder, "--out", run, *TRAIN_QUICK)
    )
    assert "fallingback" in squash(result.stderr)
    model = Forecaster.load_from_checkpoint(result.stdout.strip().splitlines()[-1])
    assert model.hparams["decoder"] == "variety"


# ---------------------------------------------------------------------------------------------------------------
# eval
# ---------------------------------------------------------------------------------------------------------------
def test_eval_checkpoint_json(data: dict[str, Path], checkpoint: Path) -> None:
    got = eval_json("apolloscape", "--checkpoint", checkpoint, "--raw", data["apollo"])
    assert set(got) == {"wsade", "wsfde", "ade", "fde", "count"}
    assert set(got["ade"]) == set(got["fde"]) == set(CLASSES)
    finite_numbers(got)
    for avg in ("ade", "fde"):  # the weighted sum is the leaderboard's
        weighted = sum(METRIC_CLASSES[c][1] * got[avg][c] for c in CLASSES)
        assert got[f"ws{avg}"] == pytest.approx(weighted, rel=1e-9)
    dm = apollo_dm(data)
    assert got["count"] == samples(dm, "val")
    # The same numbers as the library computes on the same split.
    net, _, _ = runner.load_predictor(checkpoint, None, dm.spec.hist_steps, dm.spec.fut_steps)
    values, count = runner.evaluate(net, dm.loader("val", batch_size=256), list(dm.spec.metrics))
    assert count == got["count"]
    assert got["wsade"] == pytest.approx(values["wsade"], rel=1e-9)
    assert got["ade"]["pedestrian"] == pytest.approx(values["ade_pedestrian"], rel=1e-9)


def test_eval_baseline_splits_and_metrics(data: dict[str, Path]) -> None:
    val = eval_json("apolloscape", "--baseline", "cv", "--raw", data["apollo"])
    train = eval_json("apolloscape", "--baseline", "cv", "--raw", data["apollo"], "--split", "train")
    every = eval_json("apolloscape", "--baseline", "cv", "--raw", data["apollo"], "--split", "all")
    dm = apollo_dm(data)
    assert val["count"] == samples(dm, "val") and train["count"] == samples(dm, "train")
    assert every["count"] == train["count"] + val["count"] == sum(samples(dm, s) for s in dm.manifest["splits"])
    for got in (val, train, every):
        finite_numbers(got)
    assert val["wsade"] != every["wsade"]  # another set of windows, another number

    one = eval_json("apolloscape", "--baseline", "cv", "--raw", data["apollo"], "--metric", "wsade")
    assert set(one) == {"wsade", "count"} and one["wsade"] == pytest.approx(val["wsade"], rel=1e-12)
    two = eval_json(
        "apolloscape", "--baseline", "cv", "--raw", data["apollo"], "--metric", "wsade", "--metric", "wsfde"
    )
    assert set(two) == {"wsade", "wsfde", "count"} and two["wsfde"] == pytest.approx(val["wsfde"], rel=1e-12)


def test_eval_records_results_and_table_shows_them(data: dict[str, Path], checkpoint: Path) -> None:
    ust = ok(invoke("eval", "apolloscape", "--checkpoint", checkpoint, "--raw", data["apollo"]))
    assert "wsade" in ust.stdout  # the rich table
    cv = eval_json("apolloscape", "--baseline", "cv", "--raw", data["apollo"])
    records = read_records("apolloscape")
    assert [r["model"] for r in records] == ["UST", "CV"]
    assert all(r["split"] == "val" and r["dataset"] == "apolloscape" for r in records)
    assert records[1]["count"] == cv["count"] and records[1]["metrics"]["wsade"] == pytest.approx(cv["wsade"])
    assert records[0]["checkpoint"] == str(checkpoint)

    text = ok(invoke("table", "apolloscape")).stdout
    lines = text.splitlines()
    for name in APOLLOSCAPE_TABLE:
        assert any(name in line and "published" in line for line in lines), f"published row {name} missing"
    ours = [line for line in lines if "ours: val" in line]
    assert len(ours) == 2
    for line, rec in zip(ours, records, strict=True):
        assert rec["model"] in line and f"{rec['metrics']['wsade']:.3f}" in line


def test_table_without_argument_renders_tables_with_data(data: dict[str, Path]) -> None:
    empty = ok(invoke("table")).stdout
    assert "no results yet" in empty and "Table I " in empty and "Table III" in empty  # published tables only
    eval_json("apolloscape", "--baseline", "cv", "--raw", data["apollo"], "--metric", "wsade")
    eval_json("ngsim", "--baseline", "cv", "--raw", data["ngsim"], "--split", "test")
    text = ok(invoke("table")).stdout
    assert "no results yet" not in text
    assert "Table I " in text and "Table III" in text and "Table II " not in text


def test_eval_ngsim_json(data: dict[str, Path]) -> None:
    got = eval_json("ngsim", "--baseline", "cv", "--raw", data["ngsim"], "--split", "test")
    assert set(got) == {"rmse", "count"}
    assert list(got["rmse"]) == ["1s", "2s", "3s", "4s", "5s"]
    rmse = finite_numbers(got["rmse"])
    assert all(a < b for a, b in zip(rmse, rmse[1:], strict=False)), rmse  # constant velocity drifts with horizon
    dm = PointSetDataModule(DATASETS["ngsim"], raw=data["ngsim"])
    dm.prepare_data()
    dm.setup()
    assert got["count"] == samples(dm, "test") > 0


# ---------------------------------------------------------------------------------------------------------------
# predict / score
# ---------------------------------------------------------------------------------------------------------------
def reference_scores(net: torch.nn.Module, data: dict[str, Path]) -> dict[str, Any]:
    """The leaderboard metric computed directly from the model's predictions, without a result file.

    Predictions are matched to the ground truth by (frame id, object id); only the considered objects of each
    sequence score, type 5 never; ADE pools every (object, frame) error per class, FDE the last frame's.
    """
    dm = PointSetDataModule(DATASETS["apolloscape"], raw=data["test_input"])
    ds = dm.prediction_dataset(data["test_input"])
    batch = ds.__getitems__(list(range(len(ds))))
    with torch.no_grad():
        net.eval()
        world = batch.to_world(net(batch).traj[:, 0]).numpy()  # [B, Tf, 2] float64
    meta = ds.data.meta
    pred: dict[tuple[int, int], np.ndarray] = {}
    tracks, lasts = meta.column("track_id").to_pylist(), meta.column("frame").to_pylist()  # last observed frame
    for i, (track, last) in enumerate(zip(tracks, lasts, strict=True)):
        for k in range(dm.spec.fut_steps):
            pred[(int(last) + 1 + k, int(track))] = world[i, k]
    gt = read_apolloscape_rows(data["test_gt"])  # [N, 5]
    considered = [set(map(int, line.split())) for line in data["test_considered"].read_text().splitlines()]
    frames = sorted(set(gt[:, 0].astype(int).tolist()))
    block = {f: j // dm.spec.fut_steps for j, f in enumerate(frames)}  # frame -> its sequence
    final = {f for j, f in enumerate(frames) if j % dm.spec.fut_steps == dm.spec.fut_steps - 1}
    errors: dict[str, list[float]] = {c: [] for c in CLASSES}
    final_errors: dict[str, list[float]] = {c: [] for c in CLASSES}
    cls_of = {t: c for c, (types, _) in METRIC_CLASSES.items() for t in types}
    for frame, obj, typ, x, y in gt:
        frame, obj, typ = int(frame), int(obj), int(typ)
        if typ not in cls_of or obj not in considered[block[frame]]:
            continue
        e = float(np.hypot(*(pred[(frame, obj)] - (x, y))))
        errors[cls_of[typ]].append(e)
        if frame in final:
            final_errors[cls_of[typ]].append(e)
    ade = {c: float(np.mean(errors[c])) for c in CLASSES}
    fde = {c: float(np.mean(final_errors[c])) for c in CLASSES}
    return {
        "ade": ade,
        "fde": fde,
        "wsade": sum(METRIC_CLASSES[c][1] * ade[c] for c in CLASSES),
        "wsfde": sum(METRIC_CLASSES[c][1] * fde[c] for c in CLASSES),
    }


def test_predict_writes_a_submission_that_scores_as_the_python_reference(
    data: dict[str, Path], checkpoint: Path, tmp_path: Path
) -> None:
    sub = tmp_path / "sub"
    printed = ok(
        invoke("predict", "apolloscape", "--checkpoint", checkpoint, "--raw", data["test_input"], "--out", sub)
    )
    result, considered = sub / "prediction_result.txt", sub / "considered_objects.txt"
    assert [Path(p) for p in printed.stdout.split()] == [result, considered]

    rows, gt = read_apolloscape_rows(result), read_apolloscape_rows(data["test_gt"])
    runs = [int(f) for i, f in enumerate(rows[:, 0]) if i == 0 or f != rows[i - 1, 0]]
    n_seq = len(data["test_considered"].read_text().splitlines())
    assert len(runs) == 6 * n_seq, "6 future frames per test sequence"
    keys = {(int(f), int(o)) for f, o in rows[:, :2]}
    assert {(int(f), int(o)) for f, o in gt[:, :2]} <= keys, "every ground-truth object is predicted"
    ours = [set(map(int, line.split())) for line in considered.read_text().splitlines()]
    official = [set(map(int, line.split())) for line in data["test_considered"].read_text().splitlines()]
    assert len(ours) == len(official) and all(o <= w for o, w in zip(official, ours, strict=True))

    scored = strict_json(
        ok(
            invoke(
                "score", "apolloscape", "--result", result, "--gt", data["test_gt"],
                "--considered", data["test_considered"], "--json",
            )
        ).stdout
    )  # fmt: skip
    assert set(scored) == {"wsade", "wsfde", "ade", "fde"}
    finite_numbers(scored)
    net, _, _ = runner.load_predictor(checkpoint, None, 6, 6)
    want = reference_scores(net, data)
    for key in ("wsade", "wsfde"):
        assert scored[key] == pytest.approx(want[key], rel=1e-9)
    for avg in ("ade", "fde"):
        for c in CLASSES:
            assert scored[avg][c] == pytest.approx(want[avg][c], rel=1e-9), (avg, c)
    # The library's own submission path gives the same file and the same score.
    py_dir = tmp_path / "py"
    dm = PointSetDataModule(DATASETS["apolloscape"], raw=data["test_input"])
    written = runner.predict_submission(net, dm, data["test_input"], py_dir)
    assert written[0].read_text() == result.read_text()
    assert score_apolloscape(written[0], data["test_gt"], data["test_considered"]) == scored


def test_perfect_submission_scores_zero(data: dict[str, Path]) -> None:
    gt, cons = data["test_gt"], data["test_considered"]
    got = strict_json(
        ok(invoke("score", "apolloscape", "--result", gt, "--gt", gt, "--considered", cons, "--json")).stdout
    )
    assert finite_numbers(got) == [0.0] * 8


# ---------------------------------------------------------------------------------------------------------------
# errors
# ---------------------------------------------------------------------------------------------------------------
def test_eval_needs_exactly_one_model(data: dict[str, Path], checkpoint: Path) -> None:
    for extra in (["--checkpoint", checkpoint, "--baseline", "cv"], []):
        result = invoke("eval", "apolloscape", *extra, "--raw", data["apollo"], "--json")
        assert result.exit_code == 2 and result.stdout == ""
        assert "exactlyoneof--checkpointor--baseline" in squash(result.output)
    result = invoke("eval", "apolloscape", "--baseline", "cv", "--raw", data["apollo"], "--data", data["apollo"])
    assert result.exit_code == 2 and "exactlyoneof--rawor--data" in squash(result.output)


@pytest.mark.parametrize(
    "command",
    [
        ("eval", "apolloscape", "--baseline", "cv", "--json"),
        ("eval", "apolloscape", "--baseline", "cv"),
        ("train", "apolloscape", "--no-progress"),
        ("predict", "apolloscape", "--baseline", "cv", "--out", "SUB"),
    ],
    ids=["eval-json", "eval", "train", "predict"],
)
def test_missing_raw_exits_2_naming_it(command: tuple[str, ...], tmp_path: Path) -> None:
    missing = tmp_path / "nope"
    args = [str(tmp_path / "sub") if a == "SUB" else a for a in command]
    result = invoke(*args, "--raw", missing)
    assert result.exit_code == 2, result.output
    assert result.stdout == ""
    assert squash(f"error: {missing}") in squash(result.output)


def test_eval_unknown_split_names_the_available_ones(data: dict[str, Path]) -> None:
    """ApolloScape has no test split: the message names the split and the available ones, without the quotes
    that ``str(KeyError(...))`` adds around its message."""
    result = invoke("eval", "apolloscape", "--baseline", "cv", "--raw", data["apollo"], "--split", "test")
    assert result.exit_code == 2
    text = squash(result.output)
    assert "['train','val']" in text
    assert "error:split'test'" in text, result.output


@pytest.mark.parametrize("feet", [90.0, 180.0])
def test_ngsim_checkpoint_keeps_the_context_range_in_feet(
    data: dict[str, Path], tmp_path: Path, feet: float, monkeypatch: pytest.MonkeyPatch
) -> None:
    """UST / UST-180: train records the range in the protocol's unit, so eval re-windows with the same box."""
    from ust_bench.models.forecaster import Forecaster

    result = ok(
        invoke(
            "train", "ngsim", "--raw", data["ngsim"], "--epochs", "1", "--limit-train-batches", "2",
            "--context-range", feet, "--out", tmp_path / "run", "--no-progress",
        )
    )  # fmt: skip
    ckpt = Path(result.stdout.strip().splitlines()[-1])
    assert Forecaster.load_from_checkpoint(ckpt).hparams.context_range == feet
    fresh = tmp_path / "eval_cache"
    monkeypatch.setenv("UST_BENCH_CACHE", str(fresh))
    got = eval_json("ngsim", "--checkpoint", ckpt, "--raw", data["ngsim"], "--split", "val")
    assert len(list(fresh.glob("ngsim/v*"))) == 1  # one prepared directory: the box is applied per batch
    net, _, _ = runner.load_predictor(ckpt, None, 16, 25)
    by_box = {}
    for box in (90.0, 180.0):
        dm = runner.make_datamodule("ngsim", data["ngsim"], None, context_range=box, cache=fresh)
        dm.prepare_data()
        dm.setup()
        assert dm.resolve_dir() == next(fresh.glob("ngsim/v*"))  # both boxes read the same directory
        values, count = runner.evaluate(net, dm.loader("val"), ["rmse"])
        assert count == got["count"]
        by_box[box] = [round(v, 4) for v in values["rmse"]]
    assert [round(v, 4) for v in got["rmse"].values()] == [by_box[feet][i] for i in (4, 9, 14, 19, 24)]
    assert by_box[90.0] != by_box[180.0]  # the boxes give the model different context
    from ust_bench.bench.records import read_records

    assert read_records("ngsim")[-1]["model"] == ("UST" if feet == 90.0 else "UST-180")  # the paper's row names


def test_argoverse_centerline_train_predict_score_and_plot(tmp_path: Path) -> None:
    """Synthetic Argoverse with its lane map: the centerline decoder end to end through the CLI."""
    import numpy as np

    from ust_bench.datasets.argoverse.synthetic import write_argoverse

    csv_dir, map_dir = write_argoverse(tmp_path / "av", n_sequences=30, seed=3)
    run = tmp_path / "run"
    result = ok(
        invoke(
            "train", "argoverse", "--raw", csv_dir, "--map-dir", map_dir, "--decoder", "centerline",
            "--epochs", "1", "--out", run, "--no-progress",
        )
    )  # fmt: skip
    assert "falling back" not in squash(result.output)
    ckpt = Path(result.stdout.strip().splitlines()[-1])
    got = eval_json("argoverse", "--checkpoint", ckpt, "--raw", csv_dir, "--map-dir", map_dir)
    assert set(got) == {"min_ade", "min_fde", "miss_rate", "ade", "fde", "k", "count"} and got["k"] == 6
    assert got["min_fde"] <= got["fde"] + 1e-9  # best of 6 never loses to the most likely mode
    sub = tmp_path / "sub"
    ok(invoke("predict", "argoverse", "--checkpoint", ckpt, "--raw", csv_dir, "--map-dir", map_dir, "--out", sub))
    with np.load(sub / "predictions.npz") as npz:
        assert npz["1"].shape == (6, 30, 2) and npz["prob_1"].shape == (6,)
    scored = strict_json(
        ok(invoke("score", "argoverse", "--pred", sub / "predictions.npz", "--gt", csv_dir, "--json")).stdout
    )
    assert scored["count"] == 30 and np.isfinite(scored["min_ade"])
    png = tmp_path / "fig.png"
    ok(invoke("plot", "scene", "argoverse", "--checkpoint", ckpt, "--raw", csv_dir, "--map-dir", map_dir,
              "--sequence", "2", "--out", png))  # fmt: skip
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 20_000
    grid = tmp_path / "grid.png"  # two models side by side, a named sequence and the input's sharpest turn
    res = ok(invoke("plot", "scene", "argoverse", "--checkpoint", ckpt, "--checkpoint", ckpt, "--raw", csv_dir,
                    "--map-dir", map_dir, "--sequence", "2", "--turning", "1", "--out", grid))  # fmt: skip
    width, height = struct.unpack(">II", grid.read_bytes()[16:24])
    assert width > 1.8 * height / 2 and height > 1000  # 2 columns x 2 rows of square panels
    assert "sequences: 2, " in res.output


def test_ngsim_predict_refused_and_plot_picks_a_vehicle(data: dict[str, Path], tmp_path: Path) -> None:
    """NGSIM has no submission format (clear error, nothing written); ``plot`` draws a chosen test vehicle."""
    out = tmp_path / "sub"
    refused = invoke("predict", "ngsim", "--baseline", "cv", "--raw", data["ngsim"], "--out", out)
    assert refused.exit_code == 2 and "no submission format for 'ngsim'" in refused.output and not out.exists()
    result = ok(
        invoke(
            "train", "ngsim", "--raw", data["ngsim"], "--epochs", "1", "--limit-train-batches", "2",
            "--out", tmp_path / "run", "--no-progress",
        )
    )  # fmt: skip
    ckpt = Path(result.stdout.strip().splitlines()[-1])
    dm = PointSetDataModule(DATASETS["ngsim"], raw=data["ngsim"])
    meta = dm.prediction_dataset(data["ngsim"]).meta
    track, frame = meta["track_id"][7].as_py(), meta["frame"][7].as_py()
    png = tmp_path / "fig.png"
    args = ["plot", "scene", "ngsim", "--checkpoint", ckpt, "--raw", data["ngsim"], "--sequence", "us101-0750-0805"]
    ok(invoke(*args, "--track", track, "--frame", frame, "--out", png))
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    missing = invoke(*args, "--track", track, "--frame", -1, "--out", tmp_path / "no.png")
    assert missing.exit_code == 2 and "no sample of 'us101-0750-0805'" in missing.output


def test_explain_and_plot_partition(data: dict[str, Path], checkpoint: Path, tmp_path: Path) -> None:
    import pyarrow.parquet as pq

    out = tmp_path / "explain"
    result = ok(invoke("explain", "apolloscape", "--checkpoint", checkpoint, "--raw", data["apollo"], "--out", out,
                       "--dims", "0,5", "--limit", "60", "--top", "2"))  # fmt: skip
    assert pq.read_table(out / "winners.parquet").num_rows == 120
    summary = json.loads((out / "summary.json").read_text())
    assert summary["dims"] == [0, 5] and summary["samples"] == 60 and summary["dims_from"] == "given"
    assert sorted(p.name for p in (out / "figures").glob("*.png")) == ["dim_000.png", "dim_005.png", "summary.png"]
    assert "60samples" in squash(result.output)
    figs = tmp_path / "figs"
    ok(invoke("plot", "partition", "--from", out, "--out", figs, "--dims", "5"))
    assert sorted(p.name for p in figs.glob("*.png")) == ["dim_005.png", "summary.png"]
    bad = invoke("explain", "apolloscape", "--checkpoint", checkpoint, "--raw", data["apollo"], "--out", out,
                 "--dims", "0,100000")  # fmt: skip
    assert bad.exit_code == 2 and "dimsmustbedistinct" in squash(bad.output)
    missing = invoke("plot", "partition", "--from", tmp_path / "nothing")
    assert missing.exit_code == 2 and "notanexplanation" in squash(missing.output)


def test_robustness_records_levels_and_draws_them(data: dict[str, Path], checkpoint: Path, tmp_path: Path) -> None:
    """CV and a UST checkpoint on the same perturbed samples: level 0 is the plain eval, the records carry the
    levels in their own file, and --figure draws both models."""
    plain = eval_json("apolloscape", "--baseline", "cv", "--raw", data["apollo"], "--no-record")
    got = strict_json(
        ok(
            invoke(
                "robustness",
                "apolloscape",
                "--baseline",
                "cv",
                "--raw",
                data["apollo"],
                "--drops",
                "0,0.3",
                "--jitters",
                "",
                "--json",
            )
        ).stdout  # fmt: skip
    )
    assert got["drop"]["0"]["wsade"] == pytest.approx(plain["wsade"], abs=1e-9)
    assert got["drop"]["0.3"]["wsade"] != got["drop"]["0"]["wsade"]
    png = tmp_path / "rob.png"
    ok(invoke("robustness", "apolloscape", "--checkpoint", checkpoint, "--raw", data["apollo"], "--drops", "0,0.3",
              "--jitters", "0,0.2", "--figure", png))  # fmt: skip
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    lines = (paths.results_root() / "robustness" / "apolloscape.jsonl").read_text().splitlines()
    recs = [json.loads(x) for x in lines]
    assert {(r["model"], r["perturbation"], r["level"]) for r in recs} >= {
        ("CV", "drop", 0.3), ("UST", "jitter", 0.2), ("UST", "drop", 0.0)
    }  # fmt: skip
    main = paths.results_root() / "apolloscape.jsonl"
    assert all("perturbation" not in json.loads(x) for x in (main.read_text().splitlines() if main.is_file() else []))
    bad = invoke("robustness", "apolloscape", "--baseline", "cv", "--raw", data["apollo"], "--drops", "x")
    assert bad.exit_code == 2 and "comma-separatednumbers" in squash(bad.output)


def test_compare_a_checkpoint_with_itself_gives_ratio_one(data: dict[str, Path], checkpoint: Path) -> None:
    got = strict_json(
        ok(
            invoke(
                "compare",
                "apolloscape",
                "--checkpoint",
                checkpoint,
                "--checkpoint",
                checkpoint,
                "--raw",
                data["apollo"],
                "--json",
            )
        ).stdout  # fmt: skip
    )
    assert got["first"] == got["second"] == "UST"
    rows = got["density"] + got["class"] + got["horizon"]
    assert rows and all(r["ratio"] == pytest.approx(1.0) and r["n"] > 0 for r in rows)
    assert {r["group"] for r in got["class"]} <= {"car", "truck", "pedestrian", "cyclist", "other", "unknown"}
    once = invoke("compare", "apolloscape", "--checkpoint", checkpoint, "--raw", data["apollo"])
    assert once.exit_code == 2 and "exactlytwice" in squash(once.output)
