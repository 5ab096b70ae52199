"""Table exports (``table --markdown`` / ``--csv``, issue 10): the exported cells are the rendered table's cells."""

from __future__ import annotations

import csv
import io

from typer.testing import CliRunner

from ust_bench.bench.records import append_record, make_record
from ust_bench.bench.tables import table_rows, to_csv, to_markdown
from ust_bench.cli import app
from ust_bench.datasets import DATASETS
from ust_bench.datasets.apolloscape.leaderboard import APOLLOSCAPE_TABLE

METRICS = {"wsade": 1.5, "wsfde": 2.75, "ade_vehicle": 2.6, "ade_pedestrian": 0.85, "ade_bicycle": 2.05}


def record(model: str, split: str) -> dict:
    return make_record("apolloscape", model, split, "/data/x", "x", dict(METRICS), 10, {"baseline": "cv"})


def test_markdown_and_csv_hold_every_cell() -> None:
    table = DATASETS["apolloscape"].leaderboard.table([record("CV", "test"), record("UST | v2", "val")])
    header, rows = table_rows(table)
    assert len(rows) == len(APOLLOSCAPE_TABLE) + 2 and header[:2] == ["method", "source"]
    parsed = list(csv.reader(io.StringIO(to_csv(table).split("\n", 1)[1])))
    assert parsed[0] == header and parsed[1:] == rows
    md = to_markdown(table).splitlines()
    assert md[0].startswith("**Table I") and md[2].count("|") == len(header) + 1
    assert md[3] == "| " + " | ".join(["---"] * len(header)) + " |"
    assert "UST \\| v2" in md[-1] and "1.500" in md[-1]  # a pipe in a cell is escaped; numbers as rendered


def test_cli_table_exports() -> None:
    append_record(record("CV", "test"))
    runner = CliRunner()
    md = runner.invoke(app, ["table", "apolloscape", "--markdown"])
    assert md.exit_code == 0 and "| CV | ours: test of x" in md.stdout
    out = runner.invoke(app, ["table", "apolloscape", "--csv"])
    rows = list(csv.reader(io.StringIO(out.stdout.split("\n", 1)[1])))
    assert out.exit_code == 0 and rows[-2][0] == "CV" and rows[-2][5] == "1.500"
    both = runner.invoke(app, ["table", "--markdown", "--csv"])
    assert both.exit_code == 2
