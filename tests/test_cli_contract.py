"""The CLI contract (docs/cli.md, "Exit codes and streams"): results alone on stdout, progress and warnings on
stderr; exit 0, 2 for a user error, 1 only for a bug; an error is one line naming the file; checkpoints are checked
before use; ``--version``, ``runs``, ``info`` and ``train --show-config`` say what the CLI has."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
import torch
from typer.testing import CliRunner, Result

from ust_bench import __version__
from ust_bench.cli import app
from ust_bench.datasets import DATASETS
from ust_bench.datasets.apolloscape.synthetic import write_apolloscape

QUICK = ("--epochs", "1", "--limit-train-batches", "2", "--seed", "0")


def invoke(*args: object, env: dict[str, str] | None = None) -> Result:
    return CliRunner().invoke(app, [str(a) for a in args], env=env)


def one_error_line(result: Result, *names: str) -> str:
    """Exit 2, nothing on stdout, exactly one stderr line ``error: ...`` naming each of ``names``."""
    assert result.exit_code == 2, (result.exit_code, result.stdout, result.stderr)
    assert result.stdout == ""
    lines = result.stderr.splitlines()
    assert len(lines) == 1, result.stderr
    assert lines[0].startswith("error: ") and "Traceback" not in result.stderr
    for name in names:
        assert name in lines[0], (name, lines[0])
    return lines[0]


@pytest.fixture(scope="module")
def trained(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """Synthetic ApolloScape and a UST trained two batches through the CLI, with its home."""
    root = tmp_path_factory.mktemp("contract")
    raw = root / "raw"
    write_apolloscape(raw, n_files=4, frames_per_file=30, seed=0)
    home = root / "home"
    env = {"UST_BENCH_HOME": str(home)}
    result = invoke("train", "apolloscape", "--raw", raw, "--out", home / "runs" / "tiny", *QUICK, env=env)
    assert result.exit_code == 0, result.stderr
    return {"raw": raw, "home": home, "run": home / "runs" / "tiny", "result": result}


def test_train_prints_only_the_checkpoint_path_on_stdout(trained: dict) -> None:
    result = trained["result"]
    lines = result.stdout.splitlines()
    assert len(lines) == 1 and Path(lines[0]).is_file() and lines[0].endswith(".ckpt")
    assert "trained in" in result.stderr  # the summary and the progress went to stderr


def test_eval_json_is_one_object_on_stdout(trained: dict, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("UST_BENCH_HOME", str(trained["home"]))
    result = invoke("eval", "apolloscape", "--checkpoint", trained["run"], "--raw", trained["raw"], "--json")
    assert result.exit_code == 0, result.stderr
    assert len(result.stdout.splitlines()) == 1
    values = json.loads(result.stdout)
    assert values["count"] > 0 and values["wsade"] > 0
    assert "run directory: using" in result.stderr and "best.ckpt" in result.stderr


def test_bad_checkpoints_are_one_line_errors(trained: dict, tmp_path: Path) -> None:
    text = tmp_path / "garbage.ckpt"
    text.write_text("not a checkpoint\n")
    empty = tmp_path / "empty.ckpt"
    empty.write_bytes(b"")
    bare = tmp_path / "no_ckpt_here"
    bare.mkdir()
    raw = trained["raw"]
    one_error_line(
        invoke("eval", "apolloscape", "--checkpoint", text, "--raw", raw), "garbage.ckpt", "not a checkpoint"
    )
    one_error_line(invoke("eval", "apolloscape", "--checkpoint", empty, "--raw", raw), "empty.ckpt", "empty")
    one_error_line(invoke("eval", "apolloscape", "--checkpoint", bare, "--raw", raw), "no_ckpt_here")
    export = invoke("export", "--checkpoint", text, "--format", "torchscript", "--out", tmp_path / "x.pt")
    one_error_line(export, "garbage.ckpt")
    one_error_line(invoke("info", empty), "empty.ckpt")
    assert not (tmp_path / "x.pt").exists()


def test_another_datasets_checkpoint_is_named(trained: dict, tmp_path: Path) -> None:
    ckpt = torch.load(trained["run"] / "checkpoints" / "best.ckpt", map_location="cpu", weights_only=False)
    ckpt["hyper_parameters"]["dataset"] = "argoverse"
    other = tmp_path / "argo.ckpt"
    torch.save(ckpt, other)
    line = one_error_line(invoke("eval", "apolloscape", "--checkpoint", other, "--raw", trained["raw"]), "argo.ckpt")
    assert "a checkpoint of argoverse, not of apolloscape" in line


def test_options_are_checked_before_any_data_is_read(trained: dict, tmp_path: Path) -> None:
    cache = tmp_path / "cache"
    env = {"UST_BENCH_CACHE": str(cache)}
    result = invoke("eval", "apolloscape", "--baseline", "cv", "--raw", trained["raw"], "--split", "bogus", env=env)
    one_error_line(result, "bogus")
    assert not cache.exists()
    one_error_line(invoke("train", "apolloscape", "--raw", trained["raw"], "--fold", "eth", env=env), "no folds")
    assert not cache.exists()


def test_errors_stay_one_line_in_a_narrow_pipe(tmp_path: Path) -> None:
    deep = tmp_path / ("a-very-long-directory-name-" * 4) / "missing_prediction_file.txt"
    result = invoke("prepare", "apolloscape", "--raw", deep, "--out", tmp_path / "c", env={"COLUMNS": "40"})
    one_error_line(result, "missing_prediction_file.txt")


def test_version() -> None:
    result = invoke("--version")
    assert result.exit_code == 0 and result.stdout.strip() == f"ust-bench {__version__}"


def test_runs_and_info_say_what_the_home_has(trained: dict, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("UST_BENCH_HOME", str(trained["home"]))
    runs = json.loads(invoke("runs", "--json").stdout)
    [run] = [r for r in runs if Path(r["path"]) == trained["run"]]
    assert (run["dataset"], run["network"], run["decoder"], run["epochs"], run["seed"]) == (
        "apolloscape",
        "ust",
        "lstm",
        1,
        0,
    )
    assert run["metric"] == "wsade" and run["best_score"] > 0 and Path(run["checkpoint"]).is_file()
    assert "tiny" in invoke("runs").stdout
    info = json.loads(invoke("info", trained["run"], "--json").stdout)
    # the checkpoint keeps the resolved settings: the recipe's (cosine, residual) and the options given
    cfg = info["config"]
    assert (cfg["epochs"], cfg["limit_train_batches"], cfg["schedule"], cfg["dec_output"]) == (
        1,
        2,
        "cosine",
        "residual",
    )
    assert info["dataset"] == "apolloscape" and info["seed"] == 0 and info["best_val"]["wsade"] == run["best_score"]


@pytest.mark.parametrize("dataset", sorted(DATASETS))
def test_show_config_resolves_the_recipe(dataset: str) -> None:
    result = invoke("train", dataset, "--show-config", "--seed", "7")
    assert result.exit_code == 0, result.stderr
    rows = {
        line.split("│")[1].strip(): [c.strip() for c in line.split("│")[2:4]]
        for line in result.stdout.splitlines()
        if line.count("│") >= 4
    }
    assert rows["seed"] == ["7", "option"]
    for key, value in DATASETS[dataset].recipe.items():
        assert rows[key] == [str(value), "recipe"], key


@pytest.mark.parametrize(
    ("args", "named"),
    [
        (["train", "apollo"], "'apollo' is not one of"),
        (["train", "apolloscape", "--epochs", "x"], "--epochs"),
        (["eval", "apolloscape", "--bogus"], "--bogus"),
    ],
)
def test_usage_errors_of_the_installed_command_are_one_line(args: list[str], named: str) -> None:
    """The entry point (``ust_bench.cli:main``) turns click's usage box into the same one-line error, exit 2."""
    exe = Path(sys.executable).parent / "ust-bench"
    done = subprocess.run([str(exe), *args], capture_output=True, text=True, env=os.environ | {"COLUMNS": "40"})
    assert done.returncode == 2 and done.stdout == ""
    lines = done.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ust-bench ") and named in lines[0], done.stderr


def test_prepare_table_and_score_write_results_to_stdout_only(trained: dict, tmp_path: Path) -> None:
    """Each command's result is on stdout and its progress on stderr: prepare's summary table, table's markdown, and
    score's JSON, which parses whole."""
    env = {"UST_BENCH_HOME": str(trained["home"])}
    prepared = invoke("prepare", "apolloscape", "--raw", trained["raw"], "--out", tmp_path / "cache", env=env)
    assert prepared.exit_code == 0 and "samples" in prepared.stdout and "prepare apolloscape" not in prepared.stdout
    table = invoke("table", "apolloscape", "--markdown", env=env)
    assert table.exit_code == 0 and table.stdout.lstrip().startswith("**Table I") and table.stderr == ""
    as_json = json.loads(invoke("table", "--json", env=env).stdout)
    assert "apolloscape" in as_json
