"""Ablations (Table IV, Fig. 6, the context control) and ``reproduce``: the variants' inputs, resumable runs, the
seed-pooled tables."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import pytest
import torch

from conftest import pack, random_batch
from ust_bench.bench.ablate import ABLATIONS, CLEAN_DECODER, ablation_table, parse_seeds, refinement_curve, run_ablation
from ust_bench.bench.tables import SeedMean, fmt, latest_by_model, paper_table, table_rows, to_csv, to_markdown
from ust_bench.data.batch import Batch
from ust_bench.data.schema import F_HAS_VEL, F_T, F_VX, F_VY
from ust_bench.datasets import DATASETS
from ust_bench.models.forecaster import Forecaster
from ust_bench.models.ust import check_clean_inputs

TH, TF = 6, 6


def _model(**kw: object) -> Forecaster:
    torch.manual_seed(0)
    return Forecaster(TH, TF, network="ust", decoder="lstm", target_branch=True, **kw).eval()


def _scrambled(batch: Batch, *, time: bool, velocity: bool) -> Batch:
    """The batch with the points' time and/or velocity columns (and the history's spacing) replaced by noise."""
    g = torch.Generator().manual_seed(7)
    pts = batch.points.clone()
    if time:
        pts[:, F_T] = -torch.rand(len(pts), generator=g) * 5.0
    if velocity:
        pts[:, [F_VX, F_VY]] = torch.randn(len(pts), 2, generator=g) * 10.0
        pts[:, F_HAS_VEL] = (torch.rand(len(pts), generator=g) > 0.5).float()
    hist = batch.hist.clone()
    hist[:, :-1] += torch.randn(hist[:, :-1].shape, generator=g)  # the state's velocity comes from the history
    return dataclasses.replace(batch, points=pts, hist=hist)


@pytest.mark.parametrize(
    ("variant", "time", "velocity"),
    [("position", True, True), ("position+time", False, True)],
)
def test_feature_variants_see_no_time_or_velocity_they_drop(variant: str, time: bool, velocity: bool) -> None:
    """The clean ablation: scrambling what a variant drops (in the points and in the history the decoder's state
    would read) leaves its prediction unchanged, while the full model's prediction moves."""
    batch = random_batch([7, 4, 9], seed=1, th=TH, tf=TF)
    scrambled = _scrambled(batch, time=time, velocity=velocity)
    kw = dict(ABLATIONS["features"][variant].model)
    assert kw["dec_state"] is False and kw["dec_output"] == "displacement"
    model = _model(**kw)
    with torch.no_grad():
        torch.testing.assert_close(model(scrambled).traj, model(batch).traj, rtol=0, atol=0)
        full = _model(dec_state=True, dec_output="residual")
        assert not torch.allclose(full(scrambled).traj, full(batch).traj)


def test_full_feature_variant_uses_time_and_velocity() -> None:
    batch = random_batch([7, 4, 9], seed=1, th=TH, tf=TF)
    model = _model(**ABLATIONS["features"]["position+time+velocity"].model)
    with torch.no_grad():
        assert not torch.allclose(model(_scrambled(batch, time=True, velocity=True)).traj, model(batch).traj)


def test_dropping_velocity_with_a_state_or_residual_decoder_is_refused() -> None:
    for decoder_kw in ({"use_state": True, "output": "displacement"}, {"use_state": False, "output": "residual"}):
        with pytest.raises(ValueError, match="bring velocity back"):
            check_clean_inputs(("xy", "type", "id"), decoder_kw)
    check_clean_inputs(("xy", "t", "type", "id"), dict(CLEAN_DECODER, use_state=False))
    check_clean_inputs(("xy", "t", "v", "type", "id"), {"use_state": True, "output": "residual"})
    with pytest.raises(ValueError, match="bring velocity back"):
        Forecaster(TH, TF, features="xy,t,type,id")  # the defaults (state, residual) would leak velocity


def test_parse_seeds() -> None:
    assert parse_seeds("0, 1,2") == [0, 1, 2]
    for bad in ("", "a,1"):
        with pytest.raises(ValueError):
            parse_seeds(bad)


def _records(what: str, values: dict[str, list[float]]) -> list[dict]:
    return [
        {"dataset": "argoverse", "model": f"UST {v}", "split": "val", "data": "d", "ablation": what, "variant": v,
         "seed": s, "metrics": {"ade": ade, "fde": 2 * ade}, "date": f"2026-12-16 10:0{s}"}
        for v, ades in values.items() for s, ade in enumerate(ades)
    ]  # fmt: skip


def test_ablation_table_pools_seeds_beside_the_paper() -> None:
    recs = _records("features", {"position": [3.0, 3.2, 3.4], "position+time+velocity": [2.0, 2.2, 2.4]})
    header, rows = table_rows(ablation_table("argoverse", "features", recs))
    assert header[:4] == ["variant", "seeds", "ADE", "paper ADE"]
    assert rows[0][:4] == ["position", "3", "3.200 ± 0.200", "3.460"]
    assert rows[1][0] == "position + time + velocity" and rows[1][3] == "2.680"
    assert "± 0.400" in to_markdown(ablation_table("argoverse", "features", recs))
    assert ablation_table("argoverse", "iterations", recs) is None
    curve = refinement_curve(_records("iterations", {"1": [3.0, 3.2], "2": [2.5, 2.7]}))
    assert [(n, round(m, 3), round(s, 3), k) for n, m, s, k in curve] == [(1, 3.1, 0.141, 2), (2, 2.6, 0.141, 2)]


def test_paper_tables_pool_seeds_and_leave_ablations_out() -> None:
    recs = _records("context", {"ust": [1.0, 1.2]}) + _records("features", {"position": [9.0]})
    rows = latest_by_model(recs)
    assert len(rows) == 1 and rows[0]["seeds"] == [0, 1]
    ade = rows[0]["metrics"]["ade"]
    assert isinstance(ade, SeedMean) and fmt(ade) == "1.100 ± 0.141"
    table = paper_table(DATASETS["argoverse"].leaderboard.table, recs)
    assert "1.100 ± 0.141" in to_csv(table) and "9.000" not in to_csv(table)


@pytest.fixture
def av1_release(tmp_path: Path) -> Path:
    """A data root holding a synthetic Argoverse 1 release where ``reproduce`` looks for the real one."""
    from ust_bench.datasets.argoverse.synthetic import write_argoverse

    csv_dir, _ = write_argoverse(tmp_path / "src" / "forecasting_3k", n_sequences=20, seed=2)
    root = tmp_path / "data"
    (root / "argoverse1").mkdir(parents=True)
    pack(csv_dir, root / "argoverse1" / "forecasting_3k.tar.gz")
    return root


def test_run_ablation_is_resumable(av1_release: Path, tmp_path: Path) -> None:
    raw = av1_release / "argoverse1" / "forecasting_3k.tar.gz"
    out, results = tmp_path / "abl", tmp_path / "results"
    kw = dict(raw=raw, data=None, out=out, seeds=[0, 1], epochs=1, limit_train_batches=2, results_root=results)
    lines: list[str] = []
    first = run_ablation("argoverse", "iterations", variants=["1", "2"], report=lines.append, **kw)
    assert [(r["variant"], r["seed"]) for r in first] == [("1", 0), ("1", 1), ("2", 0), ("2", 1)]
    assert {r["model"] for r in first} == {"UST-displacement (1 iteration)", "UST-displacement"}
    assert all(r["hparams"]["iterations"] == int(r["variant"]) and r["split"] == "val" for r in first)
    run_json = out / "iterations" / "1" / "s0" / "run.json"
    stamp = run_json.stat().st_mtime_ns
    (out / "iterations" / "2" / "s1" / "record.json").unlink()  # scored again from its finished run, not retrained
    again = run_ablation("argoverse", "iterations", variants=["1", "2"], report=lines.append, **kw)
    assert run_json.stat().st_mtime_ns == stamp
    assert [r["metrics"] for r in again] == [r["metrics"] for r in first]
    assert sum("done before, kept" in line for line in lines) == 3
    with pytest.raises(ValueError, match="unknown iterations variant"):
        run_ablation("argoverse", "iterations", variants=["9"], **kw)


def test_reproduce_writes_results_and_resumes(av1_release: Path, tmp_path: Path) -> None:
    from ust_bench.bench.reproduce import Budget, reproduce

    budget = Budget(seeds=(0,), epochs=1, limit_train_batches=2, groups=("context",))
    out = tmp_path / "repro"
    lines: list[str] = []
    path = reproduce(out, budget=budget, data_root=av1_release, report=lines.append)
    text = path.read_text()
    assert "## argoverse" in text and "Context control" in text and "UST-displacement without context" in text
    assert "CV (mean velocity)" in text and "ust-bench ablate argoverse --what context" in text
    records = [json.loads(x) for x in (out / "results" / "argoverse.jsonl").read_text().splitlines()]
    assert {r["model"] for r in records} >= {"CV (mean velocity)", "CV", "UST-displacement"}
    lines.clear()
    reproduce(out, budget=budget, data_root=av1_release, report=lines.append)
    assert sum("done before, kept" in line for line in lines) == 2  # nothing trained twice
    assert len((out / "results" / "argoverse.jsonl").read_text().splitlines()) == len(records)
    with pytest.raises(ValueError, match="no release"):
        reproduce(out, budget=budget, data_root=tmp_path / "empty")


def test_reproduce_follows_the_official_protocol_where_the_release_has_its_parts(
    av1_release: Path, tmp_path: Path
) -> None:
    """With a validation archive where the official one lies (``tnt_val.tar.xz``), every run and baseline is also
    scored on it (split ``heldout``); results.md tables both splits and names the data options."""
    from ust_bench.bench.reproduce import Budget, reproduce
    from ust_bench.datasets.argoverse.synthetic import write_argoverse

    val_dir, _ = write_argoverse(tmp_path / "src" / "tnt_val", n_sequences=6, seed=5)
    pack(val_dir, av1_release / "argoverse1" / "tnt_val.tar.xz")
    budget = Budget(
        seeds=(0,), epochs=1, limit_train_batches=2, groups=("iterations",), variants={"iterations": ("1",)}
    )
    out = tmp_path / "repro"
    text = reproduce(out, budget=budget, data_root=av1_release, report=lambda _: None).read_text()
    records = [json.loads(x) for x in (out / "results" / "argoverse.jsonl").read_text().splitlines()]
    assert sorted((r["model"], r["split"]) for r in records if r.get("ablation") is None) == [
        ("CV", "heldout"), ("CV", "val"), ("CV (mean velocity)", "heldout"), ("CV (mean velocity)", "val")
    ]  # fmt: skip
    heldout = [r for r in records if r.get("ablation") == "iterations" and r["split"] == "heldout"]
    assert len(heldout) == 1 and heldout[0]["count"] == 6
    assert "--val-raw <data>/argoverse1/tnt_val.tar.xz" in text and "separate validation source" in text
    assert (
        text.count("Fig. 6 - refinement iterations") == 2 and (out / "figures" / "argoverse-refinement.png").is_file()
    )


def test_ablation_table_uses_the_weighted_pair_and_validation_rows_only() -> None:
    recs = [
        {"dataset": "apolloscape", "model": "UST", "split": split, "data": "d", "ablation": "context",
         "variant": "ust", "seed": s, "metrics": {"wsade": v, "wsfde": 2 * v, "ade_vehicle": 9.0}}
        for s, (split, v) in enumerate([("val", 1.3), ("val", 1.5), ("test", 7.0)])
    ]  # fmt: skip
    header, rows = table_rows(ablation_table("apolloscape", "context", recs))
    assert header == ["variant", "seeds", "WSADE", "WSFDE", "train s per run"]
    assert rows == [["UST", "2", "1.400 ± 0.141", "2.800 ± 0.283", "-"]]
    header, rows = table_rows(ablation_table("apolloscape", "context", recs, "test"))
    assert rows == [["UST", "1", "7.000", "14.000", "-"]]


def test_ablation_table_keeps_the_newest_data_and_names_the_training_time() -> None:
    """An ablation on other data is another table: only the newest records' data is pooled."""
    old = _records("iterations", {"1": [9.0, 9.0]})
    new = [r | {"data": "e", "train_seconds": 100.0 + r["seed"]} for r in _records("iterations", {"1": [3.0, 3.2]})]
    header, rows = table_rows(ablation_table("argoverse", "iterations", old + new))
    assert rows == [["1 iteration", "2", "3.100 ± 0.141", "6.200 ± 0.283", "100-101"]]
    assert ablation_table("argoverse", "iterations", old + new, "heldout") is None


def test_reproduce_into_a_new_results_root_reuses_runs_and_their_records(av1_release: Path, tmp_path: Path) -> None:
    """Runs made before (another results root) are reused, not retrained, and their records reach the new root."""
    from ust_bench.bench.reproduce import Budget, reproduce

    budget = Budget(seeds=(0,), epochs=1, limit_train_batches=2, groups=("context",))
    raw = av1_release / "argoverse1" / "forecasting_3k.tar.gz"
    run_ablation("argoverse", "context", raw=raw, data=None, out=tmp_path / "runs" / "argoverse", seeds=[0],
                 epochs=1, limit_train_batches=2, results_root=tmp_path / "elsewhere")  # fmt: skip
    lines: list[str] = []
    reproduce(tmp_path / "runs", budget=budget, data_root=av1_release, report=lines.append)
    assert sum("done before, kept" in line for line in lines) == 2
    lines = (tmp_path / "runs" / "results" / "argoverse.jsonl").read_text().splitlines()
    models = {json.loads(x)["model"] for x in lines}
    assert {"UST-displacement", "UST-displacement without context"} <= models


def test_run_ablation_without_training_keeps_only_what_exists(av1_release: Path, tmp_path: Path) -> None:
    raw = av1_release / "argoverse1" / "forecasting_3k.tar.gz"
    kw = dict(raw=raw, data=None, out=tmp_path / "abl", epochs=1, limit_train_batches=2, results_root=tmp_path / "r")
    run_ablation("argoverse", "iterations", variants=["1"], seeds=[0], **kw)
    lines: list[str] = []
    got = run_ablation("argoverse", "iterations", variants=["1", "2"], seeds=[0, 1], train=False,
                       report=lines.append, **kw)  # fmt: skip
    assert [(r["variant"], r["seed"]) for r in got] == [("1", 0)]
    assert sum("not run" in line for line in lines) == 3 and not (tmp_path / "abl" / "iterations" / "2").exists()
