"""``eval --gt``: the official test set scored through the leaderboard path (issue 10, "ApolloScape Table I on the
test set"), and the context control's recorded range of 0 honoured at eval (issue 10, "The context control").

The real test-set check compares with what the official ``evaluation.py`` gives for constant velocity on
``prediction_test.txt`` against the real ground truth (WSADE 1.472 / WSFDE 2.754, shared/data/apolloscape/SOURCE.md)
and with ``ust-bench score`` on the very submission files ``eval`` wrote.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from conftest import require_data
from ust_bench.bench import runner
from ust_bench.bench.records import read_records
from ust_bench.cli import app
from ust_bench.config import TrainConfig
from ust_bench.data.schema import F_IS_TARGET
from ust_bench.datasets.apolloscape.synthetic import write_apolloscape


def invoke(*args: object) -> str:
    result = CliRunner().invoke(app, [str(a) for a in args])
    assert result.exit_code == 0, f"{result.output}\n{result.exception!r}"
    return result.stdout


def test_cv_on_the_real_test_set_matches_the_official_script(isolated_home: Path) -> None:
    test_input = require_data("apolloscape", "prediction_test", "prediction_test.txt")
    official = require_data("apolloscape", "official_test_eval_data")
    out = json.loads(
        invoke(
            "eval", "apolloscape", "--baseline", "cv", "--raw", test_input,
            "--gt", official / "prediction_gt.txt", "--json",
        ).splitlines()[-1]
    )  # fmt: skip
    assert round(out["wsade"], 3) == 1.472 and round(out["wsfde"], 3) == 2.754
    (record,) = read_records("apolloscape")
    assert record["split"] == "test" and record["gt"] == str(official / "prediction_gt.txt")
    (sub,) = (isolated_home / "results" / "submissions").iterdir()
    # The considered objects the writer derives are the official file's, sequence by sequence.
    ours = [sorted(map(int, line.split())) for line in (sub / "considered_objects.txt").read_text().splitlines()]
    theirs = [sorted(map(int, line.split())) for line in (official / "considered_objects.txt").read_text().splitlines()]
    assert ours == theirs and len(ours) == 415
    scored = json.loads(
        invoke(
            "score", "apolloscape", "--result", sub / "prediction_result.txt", "--gt", official / "prediction_gt.txt",
            "--considered", official / "considered_objects.txt", "--json",
        )
    )  # fmt: skip
    assert scored["wsade"] == pytest.approx(out["wsade"], abs=1e-12)
    assert scored["ade"] == pytest.approx(out["ade"], abs=1e-12)
    assert record["metrics"]["ade_pedestrian"] == pytest.approx(scored["ade"]["pedestrian"], abs=1e-12)


def test_gt_needs_the_test_input(tmp_path: Path) -> None:
    result = CliRunner().invoke(app, ["eval", "apolloscape", "--baseline", "cv", "--data", str(tmp_path), "--gt", "x"])
    assert result.exit_code == 2 and "--raw" in result.output


def test_a_recorded_context_range_of_zero_is_honoured(tmp_path: Path) -> None:
    """The context control trains with ``--context-range 0``; eval and predict must window with 0, not the default."""
    raw = tmp_path / "raw"
    write_apolloscape(raw, n_files=3, frames_per_file=30, seed=5)
    dm = runner.make_datamodule("apolloscape", [raw], None, context_range=0.0)
    dm.prepare_data()
    dm.setup()
    cfg = TrainConfig(dataset="apolloscape", epochs=1, limit_train_batches=1, width=16, hidden=16, context_range=0.0)
    result = runner.train(dm, tmp_path / "run", cfg, progress=False)
    model, name, info, eval_dm = runner.predictor_with_data("apolloscape", result.best, None, [raw], None)
    assert info["hparams"]["context_range"] == 0.0
    assert eval_dm.params.context_range == 0.0 and name == "UST without context"
    eval_dm.prepare_data()
    eval_dm.setup()
    batch = eval_dm.dataset("val").__getitems__(list(range(16)))
    assert bool((batch.points[:, F_IS_TARGET] == 1).all())  # only the target's own points
    default_dm = runner.make_datamodule("apolloscape", [raw], None)
    default_dm.prepare_data()
    default_dm.setup()
    other = default_dm.dataset("val").__getitems__(list(range(16)))
    assert bool((other.points[:, F_IS_TARGET] == 0).any())  # the default range does window neighbours
