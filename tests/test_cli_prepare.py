"""``ust-bench prepare`` through ``typer.testing.CliRunner``: bad input fails cleanly, the real set prepares once.

Rich may wrap long lines at the console width, so output is compared with all whitespace removed.
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest
from typer.testing import CliRunner

from conftest import pack, prepared_files
from ust_bench.cli import app

GOOD = "10 1 1 1.0 2.0 0.5 4.0 2.0 1.5 0.1"

#: (name, raw file lines, line, field) of each bad-input case.
BAD: list[tuple[str, list[str], int | None, str | None]] = [
    ("columns", [GOOD, "11 1 1 1.5 2.5 0.5 4.0 2.0 1.5"], 2, None),
    ("non_numeric", [GOOD, "10 2 3 abc 4.0 0.5 0.5 0.5 1.7 0.0"], 2, "position_x"),
    ("nan", [GOOD, "10 2 3 3.0 nan 0.5 0.5 0.5 1.7 0.0"], 2, "position_y"),
    ("inf", [GOOD, "10 2 3 inf 4.0 0.5 0.5 0.5 1.7 0.0"], 2, "position_x"),
    ("unknown_type", [GOOD, "10 2 7 3.0 4.0 0.5 0.5 0.5 1.7 0.0"], 2, "object_type"),
    ("empty", [], None, None),
    ("duplicate", [GOOD, "10 1 1 9.0 9.0 0.5 4.0 2.0 1.5 0.1"], 2, "object_id"),
]


def squash(text: str) -> str:
    return re.sub(r"\s+", "", text)


def files_under(root: Path) -> list[Path]:
    return [p for p in root.rglob("*") if p.is_file()] if root.exists() else []


def bad_raw_dir(tmp_path: Path, lines: list[str]) -> tuple[Path, Path]:
    """A raw directory of two good files and, sorted last, one bad file; returns (directory, bad file)."""
    raw = tmp_path / "raw"
    raw.mkdir(parents=True)
    for i in range(2):
        (raw / f"result_000{i}_1_frame.txt").write_text(f"{GOOD}\n")
    bad = raw / "result_0009_1_frame.txt"
    bad.write_text("\n".join(lines) + ("\n" if lines else ""))
    return raw, bad


@pytest.mark.parametrize("lines,line,field", [b[1:] for b in BAD], ids=[b[0] for b in BAD])
def test_bad_input_exits_non_zero_with_no_output(
    tmp_path: Path, lines: list[str], line: int | None, field: str | None
) -> None:
    raw, bad = bad_raw_dir(tmp_path, lines)
    out = tmp_path / "out"
    result = CliRunner().invoke(app, ["prepare", "apolloscape", "--raw", str(raw), "--out", str(out)])
    assert result.exit_code == 2
    text = squash(result.output)
    assert "error:" in text
    assert squash(f"{bad}:{line}" if line else str(bad)) in text
    assert files_under(out) == []  # no shard, no manifest, no temporary directory left behind
    assert list(out.glob("*/v*")) == [] and list(out.glob("*/.v*")) == []  # no prepared or temporary directory


def test_missing_directory_exits_non_zero(tmp_path: Path) -> None:
    out = tmp_path / "out"
    result = CliRunner().invoke(app, ["prepare", "apolloscape", "--raw", str(tmp_path / "nope"), "--out", str(out)])
    assert result.exit_code == 2
    assert squash(f"{tmp_path / 'nope'}: no such directory") in squash(result.output)
    assert not out.exists()


def test_error_message_names_the_field(tmp_path: Path) -> None:
    """The CLI message is the InputError text, field included, for every case that has a field.

    Fails on the lead's ``cli.fail``: it prints the message through rich markup, so ``[object_type]`` is taken
    for a style tag and vanishes. Fix: ``console.print(f"[bold red]error:[/] {rich.markup.escape(message)}")``.
    """
    missing = []
    for name, lines, line, field in BAD:
        if field is None:
            continue
        raw, bad = bad_raw_dir(tmp_path / name, lines)
        result = CliRunner().invoke(app, ["prepare", "apolloscape", "--raw", str(raw), "--out", str(tmp_path / "o")])
        assert result.exit_code == 2
        if squash(f"{bad}:{line} [{field}]") not in squash(result.output):
            missing.append(f"{name}: {result.output.strip()}")
    assert missing == [], "field name missing from the CLI message:\n" + "\n".join(missing)


def test_prepare_real_train_set_then_no_op(apollo_train: Path, tmp_path: Path) -> None:
    out = tmp_path / "out"
    args = ["prepare", "apolloscape", "--raw", str(apollo_train), "--out", str(out)]
    first = CliRunner().invoke(app, args)
    assert first.exit_code == 0, first.output
    text = squash(first.output)
    assert "no-op" not in text
    for needle in ("train", "val", "27,284", "5,712", "files53,rows71,197,frames5,593,agents5,156"):
        assert needle in text, needle
    dirs = list((out / "apolloscape").iterdir())
    assert len(dirs) == 1 and (dirs[0] / "manifest.json").is_file()
    second = CliRunner().invoke(app, args)
    assert second.exit_code == 0, second.output
    assert "(alreadyprepared:no-op)" in squash(second.output)
    assert "27,284" in squash(second.output)
    assert list((out / "apolloscape").iterdir()) == dirs


def test_prepare_list_of_files_and_default_cache(apollo_train: Path, isolated_home: Path) -> None:
    files = sorted(apollo_train.glob("*.txt"))[:3]
    args = ["prepare", "apolloscape"] + [a for f in files for a in ("--raw", str(f))]
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 0, result.output
    prepared = list((isolated_home / ".ust_bench_cache" / "apolloscape").iterdir())
    assert len(prepared) == 1 and (prepared[0] / "manifest.json").is_file()
    assert "files3," in squash(result.output)


def test_prepare_ngsim_then_no_op_and_bad_file(tmp_path: Path) -> None:
    """``prepare ngsim``: counts by split from the vehicle-id rule, rows counted once, point sets cut per batch;
    a malformed file exits 2 naming file, line and column, with nothing written."""
    import json

    from ust_bench.datasets.ngsim.synthetic import write_ngsim

    raw = tmp_path / "raw"
    write_ngsim(raw, n_vehicles=60, duration_s=40, seed=0)
    out = tmp_path / "out"
    args = ["prepare", "ngsim", "--raw", str(raw), "--out", str(out)]
    first = CliRunner().invoke(app, args)
    assert first.exit_code == 0, first.output
    (directory,) = (out / "ngsim").iterdir()
    manifest = json.loads((directory / "manifest.json").read_text())
    text = re.sub("[│┃]", "", squash(first.output))  # table cells run together
    for split in ("train", "val", "test"):
        assert f"{split}1{manifest['splits'][split]['samples']:,}perbatch" in text, split
    rows = sum(len(line.split()) == 18 for line in (raw / "us101-0750-0805.txt").read_text().splitlines())
    assert manifest["totals"]["rows"] == rows and f"rows{rows:,}" in text
    assert "oneprepareddirectoryservesUSTandUST-180" in text
    second = CliRunner().invoke(app, [*args, "--context-range", "180"])
    assert second.exit_code == 0 and "(alreadyprepared:no-op)" in squash(second.output)
    bad = raw / "i80-1600-1615.txt"
    bad.write_text("1 2 3 4 5 6 7 8 9 10 2 12 13 2 15 16 17 18\n1 3 3 4 5 6 7 8 9 10 2 12 13 2 x 16 17 18\n")
    out2 = tmp_path / "out2"
    result = CliRunner().invoke(app, ["prepare", "ngsim", "--raw", str(raw), "--out", str(out2)])
    assert result.exit_code == 2
    assert squash(f"{bad}:2 [Preceding]") in squash(result.output)
    assert files_under(out2) == []


def test_prepare_from_an_archive_with_workers_equals_the_directory(tmp_path: Path) -> None:
    """``--raw x.zip --workers N``: the archive's members are prepared like the extracted directory, whatever N; a
    bad member's error names ``archive!member:line [field]`` and leaves nothing behind."""
    raw, bad = bad_raw_dir(tmp_path, [GOOD, "10 2 3 abc 4.0 0.5 0.5 0.5 1.7 0.0"])
    bad.unlink()
    for i in range(2, 6):
        (raw / f"result_000{i}_1_frame.txt").write_text(f"{GOOD}\n10 {i} 1 {i}.0 2.0 0.5 4.0 2.0 1.5 0.1\n")
    archive = pack(raw, tmp_path / "raw.zip")
    dirs = {}
    for name, args in {
        "dir": ["--raw", str(raw), "--workers", "1"],
        "zip1": ["--raw", str(archive), "--workers", "1"],
        "zip2": ["--raw", str(archive), "--workers", "2"],
    }.items():
        result = CliRunner().invoke(app, ["prepare", "apolloscape", *args, "--out", str(tmp_path / name)])
        assert result.exit_code == 0, result.output
        assert "files6," in squash(result.output)
        (dirs[name],) = (tmp_path / name / "apolloscape").iterdir()
    assert prepared_files(dirs["zip1"]) == prepared_files(dirs["zip2"]) == prepared_files(dirs["dir"])
    (raw / "result_0003_1_frame.txt").write_text(f"{GOOD}\n10 2 3 abc 4.0 0.5 0.5 0.5 1.7 0.0\n")
    broken = pack(raw, tmp_path / "broken.tar.gz")
    out = tmp_path / "broken-out"
    result = CliRunner().invoke(app, ["prepare", "apolloscape", "--raw", str(broken), "--out", str(out)])
    assert result.exit_code == 2
    assert squash(f"{broken}!raw/result_0003_1_frame.txt:2 [position_x]: not a number") in squash(result.output)
    assert files_under(out) == []
    result = CliRunner().invoke(app, ["prepare", "apolloscape", "--raw", str(raw), "--workers", "0"])
    assert result.exit_code != 0  # --workers is at least 1
