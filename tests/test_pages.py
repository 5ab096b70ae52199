"""Results from records (``bench/pages.py``): the committed pages are exactly what their records generate, and
``publish`` makes records portable (no machine paths) with their submission files beside them."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

from ust_bench.bench.pages import PAGES, RECORDS_DIR, BlockSpec, publish, render_page, update_pages

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("page", PAGES, ids=str)
def test_committed_pages_are_generated_from_the_committed_records(page: Path) -> None:
    text = (ROOT / page).read_text()
    assert "<!-- BEGIN ust-bench pages:" in text, f"{page} has no generated block"
    assert render_page(text, ROOT / RECORDS_DIR) == text, f"{page} differs from its records: run `ust-bench pages`"


def test_committed_records_name_no_machine_path() -> None:
    for path in sorted((ROOT / RECORDS_DIR).rglob("*.jsonl")):
        for i, line in enumerate(path.read_text().splitlines(), start=1):
            rec = json.loads(line)
            for key in ("data", "checkpoint", "gt"):
                value = str(rec.get(key, ""))  # a data label may list several sources: "A, B; --val-raw C"
                assert not re.search(r"(^|[\s,;])/", value), f"{path.name}:{i} [{key}] names a machine path: {value}"
            if rec.get("split") == "test" and rec.get("submission"):
                sub = ROOT / RECORDS_DIR / rec["submission"]
                assert (sub / "prediction_result.txt").is_file(), f"{path.name}:{i}: its submission is not committed"


def test_publish_is_portable_and_idempotent(tmp_path: Path) -> None:
    data_root, home = tmp_path / "data", tmp_path / "home"
    sub = home / "results" / "submissions" / "apolloscape-UST-1"
    sub.mkdir(parents=True)
    (sub / "prediction_result.txt").write_text("1 2 3\n")
    record = {
        "dataset": "apolloscape",
        "model": "UST",
        "split": "test",
        "date": "2026-12-20 10:00",
        "data": f"{data_root}/apolloscape/prediction_test/prediction_test.txt",
        "checkpoint": f"{home}/runs/ust/checkpoints/best.ckpt",
        "submission": str(sub),
        "metrics": {"wsade": 1.2},
        "member_seconds": {f"{home}/runs/ust/checkpoints/best.ckpt": 100.0},
    }
    out = tmp_path / "records"
    [added] = publish([record], out, data_root=data_root, home=home)
    assert added["data"] == "$UST_BENCH_DATA/apolloscape/prediction_test/prediction_test.txt"
    assert added["checkpoint"] == "$UST_BENCH_HOME/runs/ust/checkpoints/best.ckpt"
    assert added["member_seconds"] == {added["checkpoint"]: 100.0}  # keys that are paths too
    assert added["date"] == "2026-12-20 10:00"
    assert (out / added["submission"] / "prediction_result.txt").read_text() == "1 2 3\n"
    assert publish([record], out, data_root=data_root, home=home) == []  # already there
    assert len((out / "apolloscape.jsonl").read_text().splitlines()) == 1
    label = f"{data_root}/a.tar.gz, {data_root}/b.tar.xz; --val-raw {data_root}/c.tar.xz"
    pooled = record | {"split": "heldout", "submission": None, "date": "2026-12-21 10:00", "data": label}
    [added] = publish([pooled], out, data_root=data_root, home=home)
    assert added["data"] == "$UST_BENCH_DATA/a.tar.gz, $UST_BENCH_DATA/b.tar.xz; --val-raw $UST_BENCH_DATA/c.tar.xz"


def test_a_page_block_is_rebuilt_from_records(tmp_path: Path) -> None:
    records = tmp_path / "docs" / "records"
    records.mkdir(parents=True)
    row = {"dataset": "apolloscape", "model": "CV", "split": "test", "date": "d", "data_label": "t", "count": 1,
           "metrics": {"wsade": 1.4724, "wsfde": 2.7544}, "data_key": "k"}  # fmt: skip
    (records / "apolloscape.jsonl").write_text(json.dumps(row) + "\n")
    page = tmp_path / "README.md"
    page.write_text(
        "intro\n<!-- BEGIN ust-bench pages: apolloscape split=test -->\nstale 9.999\n<!-- END ust-bench pages -->\n"
    )
    assert update_pages(tmp_path, pages=(Path("README.md"),)) == [page]
    text = page.read_text()
    assert "9.999" not in text and "1.472" in text and "from 1 records" in text and text.startswith("intro\n")
    assert update_pages(tmp_path, pages=(Path("README.md"),)) == []  # nothing left to change


def test_block_spec() -> None:
    spec = BlockSpec.parse(" apolloscape split=test model~without_context ")
    assert spec == BlockSpec("apolloscape", "test", "without context")
    with pytest.raises(ValueError, match="unknown term"):
        BlockSpec.parse("apolloscape epochs=50")


def test_an_ablation_block_is_rebuilt_from_its_records(tmp_path: Path) -> None:
    records = tmp_path / "docs" / "records"
    records.mkdir(parents=True)
    rows = [
        {"dataset": "argoverse", "model": "UST", "split": split, "data": "d", "ablation": "iterations",
         "variant": "2", "seed": seed, "metrics": {"ade": ade, "fde": 2 * ade}, "train_seconds": 300.0}
        for split, seed, ade in [("val", 0, 2.0), ("heldout", 0, 1.5), ("heldout", 1, 1.7)]
    ]  # fmt: skip
    (records / "argoverse.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    page = tmp_path / "README.md"
    page.write_text("<!-- BEGIN ust-bench pages: argoverse ablation=iterations split=heldout -->\n"
                    "<!-- END ust-bench pages -->\n")  # fmt: skip
    assert update_pages(tmp_path, pages=(Path("README.md"),)) == [page]
    text = page.read_text()
    assert "| 2 iterations | 2 | 1.600 ± 0.141 | 3.200 ± 0.283 | 300-300 |" in text and "from 2 records" in text
    with pytest.raises(ValueError, match="unknown ablation"):
        render_page("<!-- BEGIN ust-bench pages: argoverse ablation=widths -->\n<!-- END ust-bench pages -->", records)


def test_a_robustness_block_is_rebuilt_from_the_published_robustness_records(tmp_path: Path) -> None:
    """``publish --robustness`` keeps every level (records of one minute differ by level), and a ``robustness``
    block tables them: one row per model, one column per level, drops first."""
    home, root = tmp_path / "home", tmp_path / "repo"
    levels = [("drop", 0.0, 1.0), ("drop", 0.5, 1.5), ("jitter", 0.2, 1.1)]
    records = [
        {"dataset": "apolloscape", "model": model, "split": "val", "date": "2026-12-21 06:00", "data": "d",
         "perturbation": kind, "level": level, "perturb_seed": 0, "metrics": {"wsade": value + bump}}
        for model, bump in (("CV", 0.5), ("UST", 0.0)) for kind, level, value in levels
    ]  # fmt: skip
    added = publish(records, root / RECORDS_DIR / "robustness", data_root=tmp_path, home=home)
    assert len(added) == 6
    page = root / "README.md"
    page.write_text(
        "<!-- BEGIN ust-bench pages: apolloscape robustness split=val metric=wsade -->\n<!-- END ust-bench pages -->\n"
    )
    update_pages(root, pages=(Path("README.md"),))
    text = page.read_text()
    assert "| model | drop 0 | drop 0.5 | jitter 0.2 |" in text
    assert "| CV | 1.500 | 2.000 | 1.600 |" in text and "| UST | 1.000 | 1.500 | 1.100 |" in text
    assert "6 records in `docs/records/robustness/apolloscape.jsonl`" in text
