"""The official protocol (issue 17, point 1): training sources of several origins pooled, a separate validation
source prepared apart as the ``heldout`` split, and ids kept apart per origin, on real Argoverse 1 sequences with the
rebuilt lane maps.

``1006.csv`` is a different sequence in ``forecasting_3k`` (train split) and in ``tnt_val`` (validation split): the
tests check that the two stay two recordings, in the cache and in every score.
"""

from __future__ import annotations

import json
import shutil
import tarfile
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
import torch
from typer.testing import CliRunner

from conftest import require_data
from ust_bench.bench.runner import make_datamodule
from ust_bench.cli import app
from ust_bench.data.dataset import sample_keys

#: Real members of each archive: forecasting_3k's first CSVs (1006 among them) and three of tnt_train and tnt_val.
FORECASTING = ["10", "100", "1000", "1001", "1002", "1003", "1004", "1005", "1006", "1007"]


def _members(archive: Path, wanted: int | list[str]) -> dict[str, bytes]:
    """Member base name -> bytes: the named CSVs, or the first ``wanted`` of them, read in one forward pass."""
    out: dict[str, bytes] = {}
    with tarfile.open(archive) as tf:
        for m in tf:
            stem = Path(m.name).stem
            if m.isfile() and m.name.endswith(".csv") and (isinstance(wanted, int) or stem in wanted):
                out[Path(m.name).name] = tf.extractfile(m).read()
                if len(out) == (wanted if isinstance(wanted, int) else len(wanted)):
                    break
    return out


def _write(root: Path, files: dict[str, bytes]) -> Path:
    root.mkdir(parents=True)
    for name, data in files.items():
        (root / name).write_bytes(data)
    return root


@pytest.fixture(scope="module")
def sources(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """A folder of real forecasting_3k sequences, a .tar.xz of three tnt_train ones and a .tar.xz of tnt_val's
    ``1006.csv`` and two more: the pooled training sources and the separate validation source, in small."""
    from conftest import pack

    base = tmp_path_factory.mktemp("protocol")
    forecasting = _members(require_data("argoverse1", "forecasting_3k.tar.gz"), [s for s in FORECASTING])
    train = _members(require_data("argoverse1", "tnt_train.tar.xz"), 3)
    val = _members(require_data("argoverse1", "tnt_val.tar.xz"), ["1006", "6", "68"])
    assert "1006.csv" in forecasting and "1006.csv" in val and forecasting["1006.csv"] != val["1006.csv"]
    return {
        "forecasting": _write(base / "forecasting_3k", forecasting),
        "tnt_train": pack(_write(base / "src" / "tnt_train", train), base / "tnt_train.tar.xz"),
        "tnt_val": pack(_write(base / "src" / "tnt_val", val), base / "tnt_val.tar.xz"),
        "maps": require_data("argoverse1", "map_files_reconstructed"),
    }


def _recordings(directory: Path, split: str) -> list[str]:
    return (
        pq.read_table(sorted((directory / split).glob("part-*.parquet")), columns=["recording"])
        .column("recording")
        .to_pylist()
    )


def test_pooled_sources_and_a_heldout_source_keep_colliding_ids_apart(sources: dict[str, Path], tmp_path: Path) -> None:
    raw = [sources["forecasting"], sources["tnt_train"]]
    dm = make_datamodule("argoverse", raw, None, cache=tmp_path, map_dir=sources["maps"], val_raw=[sources["tnt_val"]])
    directory, manifest, _ = dm.prepare()
    assert manifest["extra"]["origins"] == ["forecasting_3k", "tnt_train", "tnt_val"]
    held = _recordings(directory, "heldout")
    assert sorted(held) == ["tnt_val/1006", "tnt_val/6", "tnt_val/68"]
    carved = _recordings(directory, "train") + _recordings(directory, "val")
    assert len(carved) == len(FORECASTING) + 3  # both training origins, pooled and split by the dataset's rule
    assert "forecasting_3k/1006" in carved and sum(r.startswith("tnt_train/") for r in carved) == 3
    assert not set(held) & set(carved)
    # the two 1006 sequences are two samples with two noise keys, in "all" as in their own splits
    dm.setup()
    meta = dm.dataset("all").data.meta
    names = meta.column("recording").to_pylist()
    keys = dict(zip(names, sample_keys(meta).tolist(), strict=True))
    assert keys["tnt_val/1006"] != keys["forecasting_3k/1006"]
    # every heldout sample has its lane candidates from the rebuilt maps
    lanes = dm.dataset("heldout").data.lanes
    assert lanes is not None and (lanes.num_lanes > 0).all()


def test_one_origin_keeps_the_files_own_names_and_cache_key(sources: dict[str, Path], tmp_path: Path) -> None:
    alone = make_datamodule("argoverse", [sources["forecasting"]], None, cache=tmp_path)
    directory, manifest, _ = alone.prepare()
    assert "origins" not in manifest["extra"]
    assert sorted(_recordings(directory, "train") + _recordings(directory, "val")) == sorted(FORECASTING)
    pooled = make_datamodule("argoverse", [sources["forecasting"]], None, cache=tmp_path, val_raw=[sources["tnt_val"]])
    assert pooled.resolve_dir() != directory  # the validation source and the origins are in the key


def test_a_source_in_both_raw_and_val_raw_is_refused(sources: dict[str, Path], tmp_path: Path) -> None:
    dm = make_datamodule(
        "argoverse", [sources["forecasting"], sources["tnt_val"]], None, cache=tmp_path, val_raw=[sources["tnt_val"]]
    )
    with pytest.raises(ValueError, match="is in --raw and in --val-raw"):
        dm.splits()
    assert not (tmp_path / "argoverse").exists()


def test_map_cache_is_keyed_on_the_map_files(sources: dict[str, Path], tmp_path: Path) -> None:
    maps = tmp_path / "maps"
    shutil.copytree(sources["maps"], maps)
    key = make_datamodule("argoverse", [sources["forecasting"]], None, cache=tmp_path, map_dir=maps).resolve_dir()
    again = make_datamodule("argoverse", [sources["forecasting"]], None, cache=tmp_path, map_dir=maps).resolve_dir()
    edited = next(maps.iterdir())
    edited.write_bytes(edited.read_bytes() + b"\n")
    changed = make_datamodule("argoverse", [sources["forecasting"]], None, cache=tmp_path, map_dir=maps).resolve_dir()
    assert key == again != changed


def test_train_eval_and_predict_under_the_protocol_with_the_centerline_decoder(
    sources: dict[str, Path], tmp_path: Path
) -> None:
    """One epoch of the centerline decoder on the pooled real sources with the rebuilt map; the checkpoint records
    the origins; ``eval --split heldout`` scores exactly the validation source; ``predict`` writes its K = 6 modes."""
    runner = CliRunner()
    data = [
        "--raw", str(sources["forecasting"]), "--raw", str(sources["tnt_train"]),
        "--val-raw", str(sources["tnt_val"]), "--map-dir", str(sources["maps"]),
    ]  # fmt: skip
    torch.set_num_threads(1)
    res = runner.invoke(
        app, ["train", "argoverse", *data, "--decoder", "centerline", "--epochs", "1", "--out", str(tmp_path / "run"),
              "--no-progress"],
    )  # fmt: skip
    assert res.exit_code == 0, res.output
    ckpt = Path(res.stdout.strip().splitlines()[-1])
    info = json.loads(runner.invoke(app, ["info", str(ckpt), "--json"]).stdout)
    assert info["hparams"]["sources"] == "train=forecasting_3k+tnt_train;val=forecasting_3k+tnt_train;heldout=tnt_val"
    res = runner.invoke(app, ["eval", "argoverse", "--checkpoint", str(ckpt), *data, "--split", "heldout", "--json"])
    assert res.exit_code == 0, res.output
    scores = json.loads(res.stdout)
    assert scores["count"] == 3 and np.isfinite(scores["min_fde"])
    # the robustness curves of the same source (its records name it), and heldout without its source: one line, exit 2
    res = runner.invoke(app, ["robustness", "argoverse", "--checkpoint", str(ckpt), *data, "--split", "heldout",
                              "--drops", "0,0.5", "--jitters", "", "--json", "--no-record"])  # fmt: skip
    assert res.exit_code == 0, res.output
    curves = json.loads(res.stdout)["drop"]
    assert curves["0"]["count"] == curves["0.5"]["count"] == 3
    assert curves["0"]["min_fde"] == pytest.approx(scores["min_fde"], rel=1e-6)
    for command in ("eval", "robustness"):
        res = runner.invoke(app, [command, "argoverse", "--checkpoint", str(ckpt), "--raw", str(sources["forecasting"]),
                                  "--split", "heldout"])  # fmt: skip
        assert res.exit_code == 2 and "with --val-raw" in res.output and len(res.output.strip().splitlines()) == 1
    out = tmp_path / "sub"
    res = runner.invoke(app, ["predict", "argoverse", "--checkpoint", str(ckpt), "--raw", str(sources["tnt_val"]),
                              "--map-dir", str(sources["maps"]), "--out", str(out)])  # fmt: skip
    assert res.exit_code == 0, res.output
    written = np.load(out / "predictions.npz")
    assert sorted(k for k in written.files if not k.startswith("prob_")) == ["1006", "6", "68"]
    assert written["1006"].shape == (6, 30, 2) and np.isclose(written["prob_1006"].sum(), 1.0, atol=1e-4)


def test_ablate_under_the_protocol_scores_the_carve_and_the_heldout_source(
    sources: dict[str, Path], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """``ablate --val-raw``: each run is scored on the carve (selection) and on the separate source (the reported
    row); the heldout table counts the source's three sequences; a second call trains and scores nothing again."""
    from ust_bench.bench.ablate import ablation_table
    from ust_bench.bench.records import read_records
    from ust_bench.bench.tables import table_rows

    monkeypatch.setenv("UST_BENCH_HOME", str(tmp_path / "home"))
    runner = CliRunner()
    args = [
        "ablate", "argoverse", "--what", "iterations", "--variants", "1", "--seeds", "0", "--epochs", "1",
        "--raw", str(sources["forecasting"]), "--raw", str(sources["tnt_train"]),
        "--val-raw", str(sources["tnt_val"]), "--map-dir", str(sources["maps"]), "--out", str(tmp_path / "abl"),
    ]  # fmt: skip
    torch.set_num_threads(1)
    res = runner.invoke(app, args)
    assert res.exit_code == 0, res.output
    records = read_records("argoverse")
    assert [r["split"] for r in records] == ["val", "heldout"]
    assert records[1]["count"] == 3 and records[1]["variant"] == "1" and records[1]["train_seconds"] > 0
    header, rows = table_rows(ablation_table("argoverse", "iterations", records, "heldout"))
    assert header[-1] == "train s per run" and rows[0][:2] == ["1 iteration", "1"]
    assert float(rows[0][2]) == pytest.approx(records[1]["metrics"]["ade"], abs=1e-3)
    assert res.stdout.count("Fig. 6 - refinement iterations") == 2  # the carve's table, then the heldout source's
    res = runner.invoke(app, args)
    assert res.exit_code == 0 and "done before, kept" in res.output
    assert len(read_records("argoverse")) == 2
