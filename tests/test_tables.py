"""Paper tables (issue 10 exports; one row per run): the exported cells are the rendered table's cells, a row is one
model on one data set (however it was spelled), split and settings, and ``table --json`` gives the rows as data."""

from __future__ import annotations

import ast
import csv
import io
import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from ust_bench.bench.records import append_record, make_record
from ust_bench.bench.tables import latest_by_model, paper_table, table_rows, to_csv, to_markdown
from ust_bench.cli import app
from ust_bench.datasets import DATASETS
from ust_bench.datasets.apolloscape.spec import APOLLOSCAPE_TABLE

METRICS = {"wsade": 1.5, "wsfde": 2.75, "ade_vehicle": 2.6, "ade_pedestrian": 0.85, "ade_bicycle": 2.05}
BOARD = DATASETS["apolloscape"].leaderboard
assert BOARD is not None
TABLE = BOARD.table


def record(model: str, split: str, data: str = "/data/x", **extra) -> dict:
    return make_record("apolloscape", model, split, data, "x", dict(METRICS), 10, {"baseline": "cv"}, **extra)


def trained(epochs: int, seed: int, wsade: float) -> dict:
    """A record of a trained UST checkpoint as ``eval`` writes it: the run's hyper-parameters and its resolved
    config (``hparams["run_config"]``), and the seed from its ``run.json``."""
    config = {"dataset": "apolloscape", "epochs": epochs, "seed": seed, "schedule": "cosine", "batch_size": 128}
    hparams = {
        "network": "ust",
        "max_epochs": epochs,
        "schedule": "cosine",
        "dec_output": "residual",
        "final_fit": False,
    }
    info = {"checkpoint": f"runs/e{epochs}/s{seed}/best.ckpt", "hparams": hparams | {"run_config": config}}
    return make_record("apolloscape", "UST", "val", "/data/x", "x", {**METRICS, "wsade": wsade}, 10, info, seed=seed)


def names(records: list[dict]) -> list[str]:
    return [r["name"] for r in latest_by_model(records)]


def test_markdown_and_csv_hold_every_cell() -> None:
    table = paper_table(TABLE, [record("CV", "test"), record("UST | v2", "val")])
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


def test_one_folder_spelled_three_ways_is_one_row(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    folder = tmp_path / "w" / "x"
    folder.mkdir(parents=True)
    monkeypatch.chdir(folder.parent)
    spelled = [record("CV", "val", data) for data in (str(folder), "../w/x", "x")]
    rows = latest_by_model(spelled)
    assert len(rows) == 1 and rows[0]["data_id"] == str(folder.resolve())
    assert rows[0]["data"] == "x"  # the newest of the three (records are read oldest first)
    # the prepared directory's key identifies the data, whatever the paths say
    keyed = [record("CV", "val", data, data_key="v1-ee219a22d6f90dab") for data in ("/a/x", "x", "/b/.cache/x")]
    assert len(latest_by_model(keyed)) == 1
    assert len(latest_by_model([*keyed, record("CV", "val", "x", data_key="v1-0000000000000000")])) == 2
    assert make_record("apolloscape", "CV", "val", "x", "x", {}, 0, {}).keys().isdisjoint({"data_key"})


def test_runs_differing_in_epochs_are_two_named_rows() -> None:
    records = [trained(50, 0, 1.2), trained(20, 0, 1.4), trained(50, 1, 1.4)]
    rows = latest_by_model(records)
    assert [r["name"] for r in rows] == ["UST (50 epochs)", "UST (20 epochs)"]
    assert rows[0]["seeds"] == [0, 1] and f"{rows[0]['metrics']['wsade']:.3f}" == "1.300"  # seeds still pool
    header, cells = table_rows(paper_table(TABLE, records))
    assert [c[0] for c in cells[-2:]] == ["UST (50 epochs)", "UST (20 epochs)"]
    assert cells[-2][header.index("WSADE")] == "1.300 ± 0.141"
    # only what differs is named; one setting alone names nothing; a re-evaluation of one seed replaces it
    assert names([trained(50, 0, 1.2), trained(50, 0, 1.1)]) == ["UST"]
    assert latest_by_model([trained(50, 0, 1.2), trained(50, 0, 1.1)])[0]["metrics"]["wsade"] == 1.1
    final = trained(50, 0, 1.0)
    final["hparams"] = final["hparams"] | {"final_fit": True, "schedule": "constant"}
    assert names([trained(50, 0, 1.2), final]) == [
        "UST (no final fit, schedule=cosine)",
        "UST (final fit, schedule=constant)",
    ]


def test_cli_table_json() -> None:
    for r in (record("CV", "val"), trained(50, 0, 1.2), trained(50, 1, 1.4), trained(20, 0, 1.3)):
        append_record(r)
    runner = CliRunner()
    out = runner.invoke(app, ["table", "apolloscape", "--json"])
    assert out.exit_code == 0, out.output
    doc = json.loads(out.stdout)
    assert list(doc) == ["apolloscape"]
    table = doc["apolloscape"]
    assert [p["name"] for p in table["published"]] == list(APOLLOSCAPE_TABLE)
    assert table["published"][0]["metrics"] == APOLLOSCAPE_TABLE["StarNet"]
    rows = {r["name"]: r for r in table["rows"]}
    assert list(rows) == ["CV", "UST (50 epochs)", "UST (20 epochs)"]
    ust = rows["UST (50 epochs)"]
    assert ust["split"] == "val" and ust["data"] == "/data/x" and ust["seeds"] == [0, 1]
    assert ust["metrics"]["wsade"] == pytest.approx(1.3) and ust["std"]["wsade"] == pytest.approx(0.1414, abs=1e-4)
    assert rows["CV"]["seeds"] == [] and rows["CV"]["std"] == {}
    everything = json.loads(runner.invoke(app, ["table", "--json"]).stdout)
    assert list(everything) == ["apolloscape"]  # only the tables with results
    assert runner.invoke(app, ["table", "--json", "--csv"]).exit_code == 2


def test_every_dataset_table_renders_without_results() -> None:
    for name, entry in DATASETS.items():
        assert entry.leaderboard is not None
        header, rows = table_rows(paper_table(entry.leaderboard.table, []))
        assert header[:2] == ["method", "source"] and rows, name


def test_no_dataset_module_imports_bench() -> None:
    """Published rows are data beside their dataset and bench/ renders them: no arrow from datasets/ up to bench/."""
    root = Path(__file__).resolve().parents[1] / "src" / "ust_bench" / "datasets"
    offenders = []
    for path in sorted(root.rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            modules = [a.name for a in node.names] if isinstance(node, ast.Import) else []
            if isinstance(node, ast.ImportFrom) and node.module:
                modules = [node.module]
            offenders += [f"{path.relative_to(root)}: {m}" for m in modules if m.startswith("ust_bench.bench")]
    assert not offenders


def test_a_record_that_predates_a_setting_does_not_split_its_row() -> None:
    """Seeds of one run whose checkpoints differ only in what they record (an older checkpoint has no run_config)
    pool into one row; a setting both record and that differs still splits it."""
    from ust_bench.bench.tables import latest_by_model

    def rec(seed: int, hp: dict) -> dict:
        return {"model": "UST", "split": "test", "data_key": "k", "seed": seed, "date": f"d{seed}",
                "metrics": {"wsade": 1.2 + seed / 100}, "hparams": hp}  # fmt: skip

    old = {"max_epochs": 50, "schedule": "cosine"}
    new = old | {"run_config": {"epochs": 50, "batch_size": 128, "augment_rotation": True}}
    rows = latest_by_model([rec(1, old), rec(2, old), rec(0, new)])
    assert [(r["name"], sorted(r["seeds"])) for r in rows] == [("UST", [0, 1, 2])]
    other = {"max_epochs": 20, "schedule": "cosine"}
    rows = latest_by_model([rec(1, old), rec(0, new), rec(2, other)])
    assert sorted(r["name"] for r in rows) == ["UST (20 epochs)", "UST (50 epochs)"]


def test_the_levers_table_reads_each_lever_from_the_record_and_compares_with_the_plain_model() -> None:
    """``bench/levers.py``: the plain recipe model first, every other UST row with what it adds (the pedestrian
    model the paper's, the rest beyond it), its model count, its change against the plain row, and the training
    seconds of all its models, looked up by checkpoint or read from its record; the context control and other
    networks are no lever rows."""
    from ust_bench.bench.levers import levers_table

    entry = DATASETS["apolloscape"]
    plain = [trained(50, seed, 1.30 + seed / 100) | {"train_seconds": 100.0 + seed} for seed in (0, 1)]
    ped = trained(50, 0, 1.25) | {"checkpoint": "runs/ped/best.ckpt", "train_seconds": 50.0, "model": "UST (w)"}
    ped["hparams"] = ped["hparams"] | {"run_config": ped["hparams"]["run_config"] | {"type_weights": "wsade"}}
    combo = trained(50, 0, 1.155) | {
        "model": "UST (ensemble of 2) +pedestrian model +rot-avg 8",
        "ensemble": ["runs/e50/s0/best.ckpt", "runs/e50/s1/best.ckpt"],
        "class_models": {"pedestrian": ["runs/ped/best.ckpt"]},
        "rotations": 8,
    }
    near = trained(50, 0, 1.29) | {"model": "UST-30", "train_seconds": 60.0, "checkpoint": "runs/n/best.ckpt"}
    near["hparams"] = near["hparams"] | {"context_range": 30.0, "width": 192}
    control = trained(50, 0, 1.0) | {"model": "UST without context"}
    control["hparams"] = control["hparams"] | {"context_range": 0.0}
    fitted = {"ff/g0.ckpt": 200.0, "ff/g1.ckpt": 210.0, "ff/p0.ckpt": 90.0}  # members no other record scores
    final = trained(50, 0, 1.35) | {
        "model": "UST final fit (ensemble of 2) +pedestrian model",
        "checkpoint": "ff/g0.ckpt",
        "ensemble": ["ff/g0.ckpt", "ff/g1.ckpt"],
        "class_models": {"pedestrian": ["ff/p0.ckpt"]},
        "member_seconds": fitted,
        "class_sizes": {"pedestrian": {"width": 64}},  # its class model sized otherwise than its general model
    }
    table = levers_table(entry, [*plain, ped, combo, near, control, final], "val")
    assert table is not None
    header, rows = table_rows(table)
    assert header[:4] == ["row", "the paper's", "beyond the paper", "models"]
    by_name = {r[0]: r for r in rows}
    assert rows[0][0] == "UST (plain)" and rows[0][4] == "1.305 ± 0.007" and rows[0][6] == "100-101"
    assert "UST without context" not in by_name and len(rows) == 5
    c = by_name["UST (ensemble of 2) +pedestrian model +rot-avg 8"]
    assert c[1] == "pedestrian model" and c[2] == "seed ensemble of 2; rotation averaging, 8 angles"
    assert c[3] == "3" and c[5] == f"{100 * (1.155 / 1.305 - 1):+.1f} %" and c[6] == "251"  # 100 + 101 + 50
    assert by_name["UST (w)"][1] == "class-weighted loss (wsade)" and by_name["UST (w)"][6] == "50"
    assert by_name["UST-30"][2] == "neighbours within 30 m; width 192"
    assert by_name["UST final fit (ensemble of 2) +pedestrian model"][6] == "500"  # its record's member seconds
    assert by_name["UST final fit (ensemble of 2) +pedestrian model"][1] == "pedestrian model (width 64)"
    assert [r[0] for r in rows[1:4]] == ["UST (ensemble of 2) +pedestrian model +rot-avg 8", "UST (w)", "UST-30"]


def test_combinations_named_alike_with_other_class_models_are_rows_of_their_own() -> None:
    """A combination's row name says which classes have their own models, not how those were trained: records of
    the same name whose class models differ in loss weights or sizes are separate rows, each labelled by what
    differs; the same class models over two seeds pool into one row."""
    from ust_bench.bench.tables import latest_by_model

    def combo(seed: int, wsade: float, weights: str, sizes: dict) -> dict:
        return trained(50, seed, wsade) | {
            "model": "UST +pedestrian model",
            "class_models": {"pedestrian": [f"runs/p{seed}/best.ckpt"]},
            "class_sizes": sizes,
            "class_weights": {"pedestrian": weights},
        }

    two = {"pedestrian": {"n_layers": 2}}
    rows = latest_by_model(
        [
            combo(0, 1.25, "wsade", two),
            combo(1, 1.27, "wsade", two),
            combo(0, 1.30, "0,0,0,2,1,0", two),
            combo(0, 1.24, "wsade", {}),
        ]
    )
    assert len(rows) == 3
    by_name = {r["name"]: r for r in rows}
    pooled = by_name["UST +pedestrian model (pedestrian sizes n_layers=2, pedestrian weights wsade)"]
    assert pooled["seeds"] == [0, 1] and round(float(pooled["metrics"]["wsade"]), 3) == 1.26
    assert "UST +pedestrian model (pedestrian sizes n_layers=2, pedestrian weights 0,0,0,2,1,0)" in by_name
    assert float(by_name["UST +pedestrian model (no sizes, pedestrian weights wsade)"]["metrics"]["wsade"]) == 1.24
