"""The CLI starts without torch, Lightning or numpy (issue 9, "a thin CLI that starts fast"): ``--help``, ``table``
and ``score`` run in a fresh interpreter, and the test reads which heavy modules that interpreter imported.

Timing belongs in ``benchmarks/cli_startup.py`` (against ``import torch`` in the same run); this test checks the
cause of slowness, the imports, which does not depend on the machine.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

HEAVY = ("torch", "lightning", "torchmetrics", "matplotlib")

SCRIPT = """
import json, sys
from typer.testing import CliRunner
from ust_bench.cli import app
result = CliRunner().invoke(app, sys.argv[1:])
print(json.dumps({"code": result.exit_code, "out": result.output,
                  "heavy": sorted(m for m in sys.modules if m.split(".")[0] in %r)}))
""" % (HEAVY,)  # noqa: UP031 - the script is Python source


def run_cli(*args: str) -> dict:
    out = subprocess.run([sys.executable, "-c", SCRIPT, *args], check=True, capture_output=True, text=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_import_and_help_load_no_heavy_module() -> None:
    got = run_cli("--help")
    assert got["code"] == 0 and "prepare" in got["out"] and "table" in got["out"]
    assert got["heavy"] == []


def test_table_loads_no_heavy_module() -> None:
    got = run_cli("table")
    assert got["code"] == 0 and "Table I " in got["out"]
    assert got["heavy"] == []


def test_score_loads_no_heavy_module(apollo_eval: Path) -> None:
    got = run_cli(
        "score",
        "apolloscape",
        "--result",
        str(apollo_eval / "prediction_result.txt"),
        "--gt",
        str(apollo_eval / "prediction_gt.txt"),
        "--considered",
        str(apollo_eval / "considered_objects.txt"),
        "--json",
    )
    assert got["code"] == 0, got["out"]
    assert set(json.loads(got["out"])) >= {"wsade", "wsfde", "ade", "fde"}
    assert got["heavy"] == []


@pytest.mark.parametrize(
    "command",
    [
        "train",
        "eval",
        "predict",
        "plot",
        "plot scene",
        "plot refinement",
        "plot partition",
        "ablate",
        "reproduce",
        "explain",
        "prepare",
        "demo",
    ],  # fmt: skip
)
def test_every_command_has_help_without_heavy_imports(command: str) -> None:
    got = run_cli(*command.split(), "--help")
    assert got["code"] == 0 and "Usage" in got["out"]
    assert got["heavy"] == []
