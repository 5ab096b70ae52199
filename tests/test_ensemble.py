"""Prediction-time combinations (``models/ensemble.py``): rotation averaging, seed ensembles and per-class models."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
import torch

from ust_bench.data.batch import Batch
from ust_bench.data.datamodule import PointSetDataModule
from ust_bench.datasets import DATASETS
from ust_bench.datasets.apolloscape.synthetic import write_apolloscape
from ust_bench.models.baselines import build_baseline
from ust_bench.models.ensemble import ByClass, RotationAveraged, SeedEnsemble, rotate_batch
from ust_bench.models.ust import build_ust


@pytest.fixture(scope="module")
def batch(tmp_path_factory: pytest.TempPathFactory) -> Batch:
    root = tmp_path_factory.mktemp("ens")
    write_apolloscape(root / "raw", n_files=3, frames_per_file=30, seed=2)
    dm = PointSetDataModule(DATASETS["apolloscape"], raw=root / "raw", cache_root=root / "cache")
    dm.prepare_data()
    dm.setup()
    return dm.dataset("val").__getitems__(list(range(32)))


def test_a_full_turn_and_back_is_the_identity(batch: Batch) -> None:
    back = rotate_batch(rotate_batch(batch, 0.7), -0.7)
    for name in ("points", "hist", "fut"):
        assert torch.allclose(getattr(back, name), getattr(batch, name), atol=1e-5), name
    assert torch.allclose(rotate_batch(batch, 2 * math.pi).hist, batch.hist, atol=1e-5)
    moved = rotate_batch(batch, math.pi / 2)
    assert torch.allclose(moved.hist[..., 0], -batch.hist[..., 1], atol=1e-5)  # (x, y) -> (-y, x)
    # world positions do not move: the frame turns by -theta as the scene turns by theta
    assert torch.allclose(moved.to_world(moved.fut), batch.to_world(batch.fut), atol=1e-4)


def test_rotation_averaging_leaves_an_equivariant_model_unchanged(batch: Batch) -> None:
    cv = build_baseline("cv", 6, 6).eval()
    plain = cv(batch).traj  # [B, 1, Tf, 2]
    averaged = RotationAveraged(cv, 8)(batch).traj
    assert torch.allclose(averaged, plain, atol=1e-4)


def test_rotation_averaging_changes_a_learned_model_and_one_rotation_is_the_model(batch: Batch) -> None:
    torch.manual_seed(0)
    net = build_ust(6, 6).eval()
    with torch.no_grad():
        plain = net(batch).traj
        assert torch.equal(RotationAveraged(net, 1)(batch).traj, plain)
        assert not torch.allclose(RotationAveraged(net, 4)(batch).traj, plain, atol=1e-4)


def test_a_seed_ensemble_is_the_mean_and_refuses_modes(batch: Batch) -> None:
    torch.manual_seed(0)
    a, b = build_ust(6, 6).eval(), build_ust(6, 6).eval()
    with torch.no_grad():
        mean = SeedEnsemble([a, b])(batch).traj
        assert torch.allclose(mean, (a(batch).traj + b(batch).traj) / 2, atol=1e-6)
        assert torch.equal(SeedEnsemble([a])(batch).traj, a(batch).traj)
        variety = build_ust(6, 6, decoder="variety", decoder_kw={"num_modes": 3}).eval()
        with pytest.raises(ValueError, match="K = 3"):
            SeedEnsemble([variety])(batch)


def test_cli_eval_names_the_combination(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import json

    from typer.testing import CliRunner

    from ust_bench.cli import app

    monkeypatch.setenv("UST_BENCH_HOME", str(tmp_path / "home"))
    raw = tmp_path / "raw"
    write_apolloscape(raw, n_files=3, frames_per_file=30, seed=2)
    run = CliRunner().invoke(app, ["train", "apolloscape", "--raw", str(raw), "--epochs", "1",
                                   "--limit-train-batches", "1", "--out", str(tmp_path / "run")])  # fmt: skip
    assert run.exit_code == 0, run.stderr
    ckpt = run.stdout.strip()
    base = ["eval", "apolloscape", "--checkpoint", ckpt, "--raw", str(raw), "--json"]
    one = json.loads(CliRunner().invoke(app, base).stdout)
    two = CliRunner().invoke(app, [*base, "--ensemble", ckpt, "--rotations", "1"])
    assert two.exit_code == 0, two.stderr
    pair = json.loads(two.stdout)  # the same model twice: the same scores
    assert pair["count"] == one["count"] and pair["ade"]["vehicle"] == pytest.approx(one["ade"]["vehicle"], rel=1e-6)
    from ust_bench.bench.records import read_records

    names = [r["model"] for r in read_records("apolloscape")]
    assert names[-1] == "UST-30 (ensemble of 2)" and names[-2] == "UST-30"  # the recipe: 30 m


def test_by_class_takes_each_class_from_its_model(batch: Batch) -> None:
    cv, linear = build_baseline("cv", 6, 6).eval(), build_baseline("linear", 6, 6).eval()
    classes = DATASETS["apolloscape"].spec.metric_classes
    pedestrian = torch.tensor(sorted(int(t) for t in classes["pedestrian"][0]))
    sel = torch.isin(batch.agent_type, pedestrian)  # [B]
    assert 0 < int(sel.sum()) < len(sel)  # both kinds in the batch
    got = ByClass(cv, [(classes["pedestrian"][0], linear)])(batch).traj  # [B, 1, Tf, 2]
    assert torch.equal(got[sel], linear(batch).traj[sel]) and torch.equal(got[~sel], cv(batch).traj[~sel])
    assert not torch.allclose(linear(batch).traj[sel], cv(batch).traj[sel])


def test_cli_class_model_scores_each_class_with_its_model(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """``--class-model pedestrian=CKPT``: the pedestrians score as CKPT alone scores them, the other classes as the
    general model; ``predict`` writes the combined submission in one command; a bad class is one line, exit 2."""
    import json

    from typer.testing import CliRunner

    from ust_bench.cli import app

    monkeypatch.setenv("UST_BENCH_HOME", str(tmp_path / "home"))
    raw = tmp_path / "raw"
    write_apolloscape(raw, n_files=3, frames_per_file=30, seed=2)
    ckpts = []
    for seed, weights in ((0, "none"), (1, "wsade")):
        run = CliRunner().invoke(app, ["train", "apolloscape", "--raw", str(raw), "--epochs", "1", "--seed", str(seed),
                                       "--type-weights", weights, "--limit-train-batches", "2",
                                       "--out", str(tmp_path / f"run{seed}")])  # fmt: skip
        assert run.exit_code == 0, run.stderr
        ckpts.append(run.stdout.strip())
    base = ["eval", "apolloscape", "--raw", str(raw), "--json"]
    general, ped = (json.loads(CliRunner().invoke(app, [*base, "--checkpoint", c]).stdout) for c in ckpts)
    both = CliRunner().invoke(app, [*base, "--checkpoint", ckpts[0], "--class-model", f"pedestrian={ckpts[1]}"])
    assert both.exit_code == 0, both.stderr
    got = json.loads(both.stdout)
    assert got["ade"]["pedestrian"] == pytest.approx(ped["ade"]["pedestrian"], rel=1e-6)
    assert got["ade"]["vehicle"] == pytest.approx(general["ade"]["vehicle"], rel=1e-6)
    assert got["ade"]["pedestrian"] != pytest.approx(general["ade"]["pedestrian"], rel=1e-6)
    from ust_bench.bench.records import read_records

    assert read_records("apolloscape")[-1]["model"] == "UST-30 +pedestrian model"
    twice = CliRunner().invoke(
        app, [*base, "--checkpoint", ckpts[0], "--class-model", f"pedestrian={ckpts[1]},{ckpts[1]}"]
    )
    assert json.loads(twice.stdout)["ade"]["pedestrian"] == pytest.approx(ped["ade"]["pedestrian"], rel=1e-6)
    assert read_records("apolloscape")[-1]["model"] == "UST-30 +pedestrian model (ensemble of 2)"
    test_input = next(raw.glob("*.txt"))
    predict = ["predict", "apolloscape", "--checkpoint", ckpts[0], "--raw", str(test_input)]
    out = CliRunner().invoke(app, [*predict, "--class-model", f"pedestrian={ckpts[1]}", "--out", str(tmp_path / "sub")])
    assert out.exit_code == 0, out.stderr
    assert (tmp_path / "sub" / "prediction_result.txt").stat().st_size > 0
    bad = CliRunner().invoke(app, [*base, "--checkpoint", ckpts[0], "--class-model", f"walker={ckpts[1]}"])
    assert bad.exit_code == 2 and "CLASS one of vehicle, pedestrian, bicycle" in bad.output
    assert len(bad.output.strip().splitlines()) == 1


def test_a_capped_run_is_windowed_alike_at_eval_and_refused_in_an_ensemble(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """``train --max-neighbours 3``: the checkpoint records the cap, ``eval`` windows with it (its own cache, its
    own row), and an ensemble with an uncapped run is refused (the members share one data)."""
    import json

    from typer.testing import CliRunner

    from ust_bench.bench.records import read_records
    from ust_bench.cli import app

    monkeypatch.setenv("UST_BENCH_HOME", str(tmp_path / "home"))
    raw = tmp_path / "raw"
    write_apolloscape(raw, n_files=3, frames_per_file=30, seed=2)
    ckpts = {}
    for name, extra in (("capped", ["--max-neighbours", "3"]), ("all", [])):
        run = CliRunner().invoke(app, ["train", "apolloscape", "--raw", str(raw), "--epochs", "1", *extra,
                                       "--limit-train-batches", "1", "--out", str(tmp_path / name)])  # fmt: skip
        assert run.exit_code == 0, run.stderr
        ckpts[name] = run.stdout.strip()
    info = json.loads(CliRunner().invoke(app, ["info", ckpts["capped"], "--json"]).stdout)
    assert info["hparams"]["max_neighbours"] == 3 and info["config"]["max_neighbours"] == 3
    base = ["eval", "apolloscape", "--raw", str(raw), "--json"]
    assert CliRunner().invoke(app, [*base, "--checkpoint", ckpts["capped"]]).exit_code == 0
    record = read_records("apolloscape")[-1]
    assert record["model"] == "UST-30 (nearest 3)"
    caches = sorted(p.name for p in (tmp_path / "home" / ".ust_bench_cache" / "apolloscape").iterdir())
    assert len(caches) == 2  # the capped windowing is its own prepared data
    bad = CliRunner().invoke(app, [*base, "--checkpoint", ckpts["capped"], "--ensemble", ckpts["all"]])
    assert bad.exit_code == 2 and "windowed differently" in bad.output


def test_train_combination_trains_each_member_once_and_eval_and_predict_take_it(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """``train --combination``: the dataset's members (general seeds, weighted class-model seeds) each trained once
    with its own settings, a second call keeps them all; ``eval --combination`` scores exactly what the explicit
    options score, under the same row name; ``predict --combination`` writes the submission; misuse is one line."""
    import json

    from typer.testing import CliRunner

    from ust_bench.bench.records import read_records
    from ust_bench.cli import app

    monkeypatch.setenv("UST_BENCH_HOME", str(tmp_path / "home"))
    raw = tmp_path / "raw"
    write_apolloscape(raw, n_files=3, frames_per_file=30, seed=2)
    comb = DATASETS["apolloscape"].combination
    assert comb is not None
    out = tmp_path / "comb"
    train = ["train", "apolloscape", "--combination", "--raw", str(raw), "--epochs", "1", "--limit-train-batches", "1",
             "--out", str(out), "--no-progress"]  # fmt: skip
    run = CliRunner().invoke(app, train)
    assert run.exit_code == 0, run.output
    written = json.loads(Path(run.stdout.strip()).read_text())
    members = comb.members()
    assert sorted(p.name for p in out.iterdir() if p.is_dir()) == sorted(name for name, _, _ in members)
    assert len(written["ensemble"]) == len(comb.seeds) - 1 and written["rotations"] == comb.rotations
    assert set(written["class_models"]) == set(comb.class_models)
    for name, seed, settings in members:
        info = json.loads(CliRunner().invoke(app, ["info", str(out / name), "--json"]).stdout)
        assert info["config"]["seed"] == seed
        assert info["config"]["type_weights"] == settings.get("type_weights", "none"), name
        assert info["config"]["n_layers"] == settings.get("n_layers", DATASETS["apolloscape"].recipe["n_layers"]), name
    stamps = {p: p.stat().st_mtime_ns for p in out.glob("*/run.json")}
    again = CliRunner().invoke(app, train)
    assert again.exit_code == 0 and again.output.count("kept (finished before)") == len(members)
    assert {p: p.stat().st_mtime_ns for p in out.glob("*/run.json")} == stamps  # nothing trained again

    base = ["eval", "apolloscape", "--raw", str(raw), "--json"]
    by_file = CliRunner().invoke(app, [*base, "--combination", str(out)])
    assert by_file.exit_code == 0, by_file.output
    name = read_records("apolloscape")[-1]["model"]
    explicit = [*base, "--checkpoint", str(out / written["checkpoint"]), "--rotations", str(written["rotations"])]
    for rel in written["ensemble"]:
        explicit += ["--ensemble", str(out / rel)]
    for cls, rels in written["class_models"].items():
        explicit += ["--class-model", f"{cls}=" + ",".join(str(out / r) for r in rels)]
    by_hand = CliRunner().invoke(app, explicit)
    assert json.loads(by_hand.stdout) == json.loads(by_file.stdout)
    assert read_records("apolloscape")[-1]["model"] == name
    assert name == "UST-30 +pedestrian model (ensemble of 2) +bicycle model (ensemble of 2) +rot-avg 8"
    levers = CliRunner().invoke(app, ["table", "apolloscape", "--markdown"]).stdout
    assert read_records("apolloscape")[-1]["class_sizes"] == {"pedestrian": {"n_layers": 2}, "bicycle": {"n_layers": 2}}
    paper = "pedestrian model (2 layers), ensemble of 2"  # the class models' own depth, not the general model's
    row = next(line for line in levers.splitlines() if line.startswith(f"| {name} | {paper} |"))
    beyond = "bicycle model (2 layers), ensemble of 2; rotation averaging, 8 angles; neighbours within 30 m; 3 layers"
    assert f"| {beyond}; 1 epochs | 3 |" in row  # the recipe's range; the test's 1 epoch is not the recipe's 50
    runs = [json.loads(p.read_text())["seconds"] for p in out.glob("*/run.json")]
    assert sorted(read_records("apolloscape")[-1]["member_seconds"].values()) == sorted(runs)
    assert row.endswith(f"| {sum(runs):,.0f} |")  # the three members' training seconds, summed

    test_input = next(raw.glob("*.txt"))
    sub = CliRunner().invoke(app, ["predict", "apolloscape", "--combination", str(out / "combination.json"),
                                   "--raw", str(test_input), "--out", str(tmp_path / "sub")])  # fmt: skip
    assert sub.exit_code == 0, sub.output
    assert (tmp_path / "sub" / "prediction_result.txt").stat().st_size > 0

    for argv, says in (
        ([*train, "--lr", "0.001"], "trained with lr=0.0003, not this combination's 0.001"),
        ([*base, "--combination", str(out), "--rotations", "2"], "give no --rotations"),
        ([*base, "--combination", str(tmp_path)], "no combination here"),
        ([*train, "--seed", "3"], "give no --seed"),
        (["train", "ngsim", "--combination", "--raw", str(raw)], "ngsim has no combination"),
    ):
        bad = CliRunner().invoke(app, argv)
        assert bad.exit_code == 2 and says in bad.output, (argv, bad.output)
        assert len(bad.output.strip().splitlines()) == 1


def test_a_class_models_sizes_name_only_what_differs_from_the_general_model() -> None:
    """``class_sizes`` of a combination's record: a size the class models share with the general model is left
    out, one they agree on is its value, one they disagree on their sorted values (a missing size is the
    default); the levers table writes the last as ``2/3 layers``."""
    from ust_bench.bench.levers import _size
    from ust_bench.bench.workflow import _other_sizes

    own = {"width": 128, "n_layers": 3, "hidden": 128}
    assert _other_sizes(own, [own, dict(own)]) == {}
    assert _other_sizes(own, [{"n_layers": 2}]) == {"n_layers": 2}  # width and hidden: the defaults, as own's
    mixed = _other_sizes(own, [{"width": 128, "n_layers": 3}, {"width": 64, "n_layers": 2}])
    assert mixed == {"width": [64, 128], "n_layers": [2, 3]}
    assert [_size(k, v) for k, v in mixed.items()] == ["width 64/128", "2/3 layers"]
