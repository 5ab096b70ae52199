"""ETH/UCY under the Social-GAN protocol (``datasets/ethucy/``; agrimgupta92/sgan ``sgan/data/trajectories.py`` and
``scripts/evaluate_model.py``, PROTOCOLS.md): the window rule on hand-written fixtures, bad input, the real files'
window and sample counts per test scene against a line-by-line re-implementation of Social-GAN's loader, CV and
Linear on the real test scenes against an independent numpy computation, the two best-of-20 variants against loop
references, the fold split, the CLI, and one training step.

Real-data counts (Social-GAN's loader on ``../shared/data/ethucy/all_data``): windows / samples are eth 70 / 181,
hotel 301 / 1,053, univ 947 / 24,334 (students001 425 / 14,295 + students003 522 / 10,039), zara1 602 / 2,253,
zara2 921 / 5,833.
"""

from __future__ import annotations

import functools
import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from conftest import random_batch, require_data
from ust_bench import metrics as M
from ust_bench.bench import runner
from ust_bench.cli import app
from ust_bench.data.batch import Batch
from ust_bench.data.datamodule import PointSetDataModule
from ust_bench.data.schema import F_IS_TARGET, F_T
from ust_bench.datasets import DATASETS
from ust_bench.datasets.ethucy import reader
from ust_bench.datasets.ethucy.sequences import grid, val_cut, window_starts
from ust_bench.datasets.ethucy.spec import ETHUCY, FILES, TEST_FILES
from ust_bench.datasets.ethucy.synthetic import write_ethucy
from ust_bench.errors import InputError
from ust_bench.models.baselines import ConstantVelocity, LeastSquaresLine

ENTRY = DATASETS["ethucy"]
SEQ = ETHUCY.hist_steps + ETHUCY.fut_steps
#: Social-GAN's loader on the real files: test scene -> (windows, samples).
REAL_COUNTS = {"eth": (70, 181), "hotel": (301, 1053), "univ": (947, 24334), "zara1": (602, 2253), "zara2": (921, 5833)}
cli = CliRunner()


# ---------------------------------------------------------------------------------------------------------------
# an independent re-implementation of Social-GAN's TrajectoryDataset (one file), line by line
# ---------------------------------------------------------------------------------------------------------------
@functools.cache
def sgan_loader(path: Path, obs_len: int = 8, pred_len: int = 12, skip: int = 1, min_ped: int = 1) -> list:
    """``TrajectoryDataset.__init__`` for one file: [(first frame index, [n, 20, 2] positions), ...] (cached: the
    loop takes a minute on the UNIV files)."""
    data = []
    with open(path) as f:
        for line in f:
            data.append([float(i) for i in line.strip().split("\t")])
    data = np.asarray(data)
    frames = np.unique(data[:, 0]).tolist()
    frame_data = [data[frame == data[:, 0], :] for frame in frames]
    seq_len = obs_len + pred_len
    num_sequences = int(math.ceil((len(frames) - seq_len + 1) / skip))
    out = []
    for idx in range(0, num_sequences * skip + 1, skip):
        curr_seq_data = np.concatenate(frame_data[idx : idx + seq_len], axis=0)
        peds_in_curr_seq = np.unique(curr_seq_data[:, 1])
        curr_seq = np.zeros((len(peds_in_curr_seq), 2, seq_len))
        num_peds_considered = 0
        for ped_id in peds_in_curr_seq:
            curr_ped_seq = curr_seq_data[curr_seq_data[:, 1] == ped_id, :]
            curr_ped_seq = np.around(curr_ped_seq, decimals=4)
            pad_front = frames.index(curr_ped_seq[0, 0]) - idx
            pad_end = frames.index(curr_ped_seq[-1, 0]) - idx + 1
            if pad_end - pad_front != seq_len:
                continue
            curr_seq[num_peds_considered, :, pad_front:pad_end] = np.transpose(curr_ped_seq[:, 2:])
            num_peds_considered += 1
        if num_peds_considered > min_ped:
            out.append((idx, np.transpose(curr_seq[:num_peds_considered], (0, 2, 1))))
    return out


def reference_errors(windows: list, predictor: str) -> tuple[float, float]:
    """ADE and FDE (m) of CV (last two points) or Linear (np.polyfit, degree 1) over the loader's windows, pooled as
    ``evaluate_model.py``: summed per-step errors / (samples x 12), summed final errors / samples."""
    ade_sum = fde_sum = 0.0
    n = 0
    t_obs, t_fut = np.arange(8), np.arange(8, 20)
    for _, seq in windows:
        for ped in seq:
            obs, gt = ped[:8], ped[8:]
            if predictor == "cv":
                pred = obs[7] + (obs[7] - obs[6]) * np.arange(1, 13)[:, None]
            else:
                pred = np.stack([np.polyval(np.polyfit(t_obs, obs[:, d], 1), t_fut) for d in (0, 1)], axis=1)
            err = np.sqrt(((pred - gt) ** 2).sum(axis=1))
            ade_sum += err.sum()
            fde_sum += err[-1]
            n += 1
    return ade_sum / (n * 12), fde_sum / n


# ---------------------------------------------------------------------------------------------------------------
# fixtures
# ---------------------------------------------------------------------------------------------------------------
def write_rows(path: Path, rows: list[tuple[float, float, float, float]]) -> Path:
    path.write_text("".join(f"{f}\t{p}\t{x}\t{y}\n" for f, p, x, y in rows))
    return path


def walkers(frames: list[int], peds: dict[int, list[int]], decimals: int = 2) -> list[tuple]:
    """Rows of pedestrians walking in straight lines; ``peds[id]`` lists the frame positions they are present at."""
    rows = []
    for i, f in enumerate(frames):
        for pid, present in peds.items():
            if i in present:
                rows.append((float(f), float(pid), round(0.5 * i + pid, decimals), round(0.1 * i * pid, decimals)))
    return rows


@pytest.fixture(scope="module")
def synthetic(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("ethucy_syn")
    write_ethucy(root, n_steps=120, n_peds=24, seed=0)
    return root


# ---------------------------------------------------------------------------------------------------------------
# the window rule, on hand-written files
# ---------------------------------------------------------------------------------------------------------------
def test_a_gap_in_frame_ids_is_not_a_gap(tmp_path: Path) -> None:
    """20 unique frame ids with a jump of 130 after the 8th: one window, both pedestrians kept, the 8th step 0.4 s
    after the 7th."""
    frames = [10 * i for i in range(8)] + [200 + 10 * i for i in range(12)]
    path = write_rows(tmp_path / "biwi_eth.txt", walkers(frames, {1: list(range(20)), 2: list(range(20))}))
    recs = reader.read(path, "test")
    assert len(recs) == 1 and sorted(recs[0].targets.tolist()) == [1, 2]
    assert np.allclose(np.diff(np.unique(recs[0].t)), ETHUCY.dt)


def test_a_pedestrian_missing_in_one_step_is_dropped(tmp_path: Path) -> None:
    frames = [10 * i for i in range(21)]
    peds = {1: list(range(21)), 2: list(range(21)), 3: [i for i in range(21) if i != 10]}
    recs = reader.read(write_rows(tmp_path / "x.txt", walkers(frames, peds)), None)
    assert len(recs) == 2  # windows start at every step: frame indices 0 and 1
    assert [sorted(r.targets.tolist()) for r in recs] == [[1, 2], [1, 2]]
    # pedestrian 3 is still context where it is observed in the history steps (steps 0..7 and 1..8)
    assert 3 in recs[0].track.tolist() and 3 not in recs[0].track[recs[0].step >= ETHUCY.hist_steps].tolist()


def test_a_window_with_one_pedestrian_does_not_count(tmp_path: Path) -> None:
    frames = [10 * i for i in range(20)]
    peds = {1: list(range(20)), 2: list(range(19))}
    assert reader.read(write_rows(tmp_path / "x.txt", walkers(frames, peds)), None) == []
    g = grid(reader.parse_file(tmp_path / "x.txt"))
    assert len(window_starts(g, None)[0]) == 0


def test_positions_are_rounded_to_four_decimals(tmp_path: Path) -> None:
    frames = [10 * i for i in range(20)]
    rows = [
        (f, p, x + 0.123456789, y - 0.987654321)
        for f, p, x, y in walkers(frames, {1: list(range(20)), 2: list(range(20))})
    ]
    path = write_rows(tmp_path / "x.txt", rows)
    rec = reader.read(path, None)[0]
    assert np.all(np.round(rec.x, 4) == rec.x) and np.all(np.round(rec.y, 4) == rec.y)
    raw = reader.parse_file(path)
    first = raw[(raw[:, 0] == 0) & (raw[:, 1] == 1)][0]
    got = rec.x[(rec.step == 0) & (rec.track == 1)][0]
    assert got == np.round(first[2], 4) and got != first[2]


def test_window_samples_in_the_target_frame(tmp_path: Path) -> None:
    """Every kept pedestrian is one sample: origin at its last observed (rounded) position, its 8 points marked
    target, the others' observed history points as context, and all 12 future steps valid."""
    frames = [10 * i for i in range(20)]
    peds = {1: list(range(20)), 2: list(range(20)), 5: [0, 1, 2, 3]}  # 5: context only, leaves after step 3
    path = write_rows(tmp_path / "biwi_eth.txt", walkers(frames, peds))
    dm = PointSetDataModule(ENTRY, raw=path, fold="eth", cache_root=tmp_path / "cache")
    dm.prepare_data()
    dm.setup()
    ds = dm.dataset("test")
    assert len(ds) == 2
    batch = ds.__getitems__([0, 1])
    assert batch.fut_mask.all() and batch.hist_mask.all()
    assert batch.group.tolist() == [0, 0]  # one window
    for b in range(2):
        pts = batch.points[batch.point_sample == b]
        assert int(pts[:, F_IS_TARGET].sum()) == ETHUCY.hist_steps
        assert len(pts) == 2 * ETHUCY.hist_steps + 4  # the other kept pedestrian's 8 points, pedestrian 5's 4
        assert torch.all(pts[:, F_T] <= 0)
    assert set(ds.meta.column("track_id").to_pylist()) == {1, 2}
    last = torch.tensor([[0.5 * 7 + p, 0.1 * 7 * p] for p in (1, 2)], dtype=torch.float64)
    torch.testing.assert_close(batch.origin, last)


def test_validation_cut_is_the_last_fifth_of_each_file(tmp_path: Path) -> None:
    frames = [10 * i for i in range(100)]
    path = write_rows(tmp_path / "x.txt", walkers(frames, {1: list(range(100)), 2: list(range(100))}))
    g = grid(reader.parse_file(path))
    assert val_cut(100) == 80
    train, _ = window_starts(g, "train")
    val, _ = window_starts(g, "val")
    full, _ = window_starts(g, None)
    assert train.tolist() == list(range(0, 80 - SEQ + 1)) and val.tolist() == [80]
    assert len(full) == 100 - SEQ + 1  # straddling windows belong to neither part, but to a test scene


# ---------------------------------------------------------------------------------------------------------------
# bad input
# ---------------------------------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("text", "line", "field", "what"),
    [
        ("", None, None, "empty"),
        ("0\t1\t2.0\n", 1, None, "expected 4 fields"),
        ("0\t1\t2.0\t3.0\n10\t1\tabc\t3.0\n", 2, "x", "not a number"),
        ("0\t1\t2.0\tnan\n", 1, "y", "not finite"),
        ("0.5\t1\t2.0\t3.0\n", 1, "frame", "integer"),
        ("0\t1.5\t2.0\t3.0\n", 1, "ped", "integer id from 0 to 2147483647, got 1.5"),
        ("0\t1\t2.0\t3.0\n-10\t1\t2.0\t3.0\n", 2, "frame", "integer id from 0"),
        ("0\t1e30\t2.0\t3.0\n", 1, "ped", r"got 1e\+30"),
        ("0\t1\t2.0\t3.0\n10\t1\t2.\xff0\t3.0\n", 2, None, "not UTF-8 text"),
        ("0\t1\t2.0\t3.0\n0\t2\t2.0\t3.0\n0\t1\t2.5\t3.0\n", 3, "ped", "appears twice"),
    ],
)
def test_bad_input_names_file_line_and_field(
    tmp_path: Path, text: str, line: int | None, field: str | None, what: str
) -> None:
    path = tmp_path / "bad.txt"
    path.write_bytes(text.encode("latin-1"))
    with pytest.raises(InputError, match=what) as exc:
        reader.parse_file(path)
    assert exc.value.path == path and exc.value.line == line and exc.value.field == field


def test_bad_input_exits_non_zero_and_leaves_no_prepared_data(tmp_path: Path, synthetic: Path) -> None:
    raw = tmp_path / "raw"
    raw.mkdir()
    for p in synthetic.glob("*.txt"):
        (raw / p.name).write_bytes(p.read_bytes())
    bad = raw / "crowds_zara03.txt"
    bad.write_text(bad.read_text() + "1\t2\t3\n")
    n_lines = len(bad.read_text().splitlines())
    cache = tmp_path / "cache"
    result = cli.invoke(app, ["prepare", "ethucy", "--raw", str(raw), "--fold", "eth", "--out", str(cache)])
    assert result.exit_code == 2
    squashed = "".join(result.output.split())
    assert f"crowds_zara03.txt:{n_lines}" in squashed and "expected4fields" in squashed
    assert not any(p.name == "manifest.json" for p in cache.rglob("*"))


def test_an_archive_gives_the_windows_of_its_files(tmp_path: Path, synthetic: Path) -> None:
    import zipfile

    archive = tmp_path / "all_data.zip"
    with zipfile.ZipFile(archive, "w") as z:
        for p in sorted(synthetic.glob("*.txt")):
            z.write(p, f"all_data/{p.name}")
    members = reader.discover(archive)
    assert [m.stem for m in members] == [p.stem for p in reader.discover(synthetic)]
    for m in members[:2]:
        got, want = reader.read(m, "train"), reader.read(synthetic / m.name, "train")
        assert [r.anchors.tolist() for r in got] == [r.anchors.tolist() for r in want]
        assert all(np.array_equal(a.x, b.x) for a, b in zip(got, want, strict=True))


def test_fold_is_required_and_checked(tmp_path: Path, synthetic: Path) -> None:
    with pytest.raises(ValueError, match="give a fold"):
        PointSetDataModule(ENTRY, raw=synthetic)
    with pytest.raises(ValueError, match="one of"):
        PointSetDataModule(ENTRY, raw=synthetic, fold="zara3")
    with pytest.raises(ValueError, match="has no folds"):
        PointSetDataModule(DATASETS["apolloscape"], raw=synthetic, fold="eth")
    with pytest.raises(InputError, match="given twice"):
        reader.discover([synthetic / "biwi_eth.txt", synthetic / "biwi_eth.txt"])


# ---------------------------------------------------------------------------------------------------------------
# the fold split
# ---------------------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("fold", ETHUCY.folds)
def test_split_leaves_one_scene_out(fold: str, synthetic: Path) -> None:
    files = reader.discover(synthetic)
    splits = reader.split_files(files, fold)
    assert sorted(p.stem for p in splits["test"]) == sorted(TEST_FILES[fold])
    assert splits["train"] == splits["val"] and not {p.stem for p in splits["train"]} & set(TEST_FILES[fold])
    assert {p.stem for p in files} == set(FILES)
    assert {"crowds_zara03", "uni_examples"} <= {p.stem for p in splits["train"]}


def test_folds_have_their_own_cache(tmp_path: Path, synthetic: Path) -> None:
    dms = [PointSetDataModule(ENTRY, raw=synthetic, fold=f, cache_root=tmp_path) for f in ("eth", "hotel")]
    assert dms[0].resolve_dir() != dms[1].resolve_dir()
    for dm in dms:
        dm.prepare_data()
        dm.setup()
        assert set(dm.available_splits()) == {"train", "val", "test"}
    test_recs = [set(dm.dataset("test").meta.column("recording").to_pylist()) for dm in dms]
    assert test_recs == [{"biwi_eth"}, {"biwi_hotel"}]
    train = set(dms[0].dataset("train").meta.column("recording").to_pylist())
    assert "biwi_eth" not in train and "biwi_hotel" in train


# ---------------------------------------------------------------------------------------------------------------
# the real files
# ---------------------------------------------------------------------------------------------------------------
def real_files() -> Path:
    return require_data("ethucy", "all_data")


@pytest.mark.parametrize("fold", ETHUCY.folds)
def test_real_window_and_sample_counts(fold: str) -> None:
    """Windows and samples of each test scene, our reader against the loader re-implementation (exact)."""
    root = real_files()
    windows = samples = 0
    for stem in TEST_FILES[fold]:
        ref = sgan_loader(root / f"{stem}.txt")
        recs = reader.read(root / f"{stem}.txt", "test")
        assert [r.anchors[0] - (ETHUCY.hist_steps - 1) for r in recs] == [idx for idx, _ in ref]
        assert [len(r.targets) for r in recs] == [len(seq) for _, seq in ref]
        windows += len(ref)
        samples += sum(len(seq) for _, seq in ref)
    assert (windows, samples) == REAL_COUNTS[fold]


def test_real_train_and_val_parts_are_the_loaders_windows_cut_at_80_percent() -> None:
    root = real_files()
    for stem in ("biwi_hotel", "crowds_zara03"):
        ref = sgan_loader(root / f"{stem}.txt")
        cut = val_cut(len(np.unique(reader.parse_file(root / f"{stem}.txt")[:, 0])))
        expected = {"train": [i for i, _ in ref if i + SEQ <= cut], "val": [i for i, _ in ref if i >= cut]}
        for part, starts in expected.items():
            recs = reader.read(root / f"{stem}.txt", part)
            assert [r.anchors[0] - (ETHUCY.hist_steps - 1) for r in recs] == starts


@pytest.fixture(scope="module")
def real_cache(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("ethucy_real")


#: Our CV and Linear rows on the released files (docs/results.md), ADE / FDE in m.
MEASURED = {
    "cv": {"eth": (0.9954, 2.2344), "hotel": (0.3227, 0.6169), "univ": (0.5242, 1.1651), "zara1": (0.4313, 0.9604),
           "zara2": (0.3257, 0.7285)},
    "linear": {"eth": (1.0209, 2.1838), "hotel": (0.2563, 0.4681), "univ": (0.7369, 1.4289), "zara1": (0.6089, 1.1919),
               "zara2": (0.4582, 0.8962)},
}  # fmt: skip


@pytest.mark.parametrize("fold", [pytest.param(f, marks=pytest.mark.slow) if f == "univ" else f for f in ETHUCY.folds])
def test_real_cv_and_linear_rows_against_an_independent_computation(fold: str, real_cache: Path) -> None:
    """Each fold's test scene, prepared alone and scored through the pipeline, against numpy on the loader's windows
    (univ, 24,334 samples of ~360 points, is slow)."""
    root = real_files()
    dm = PointSetDataModule(ENTRY, raw=[root / f"{s}.txt" for s in TEST_FILES[fold]], fold=fold, cache_root=real_cache)
    dm.prepare_data()
    dm.setup()
    windows = [w for s in TEST_FILES[fold] for w in sgan_loader(root / f"{s}.txt")]
    for baseline, cls in (("cv", ConstantVelocity), ("linear", LeastSquaresLine)):
        model = cls(ETHUCY.hist_steps, ETHUCY.fut_steps)
        values, count = runner.evaluate(model, dm.loader("test", batch_size=512), list(ETHUCY.metrics))
        ade, fde = reference_errors(windows, baseline)
        assert (values["windows"], count) == REAL_COUNTS[fold]
        assert values["ade"] == pytest.approx(ade, rel=1e-5) and values["fde"] == pytest.approx(fde, rel=1e-5)
        for key in ("min_ade_20", "min_ade_20_ped"):  # one prediction: best of 20 is the prediction itself
            assert values[key] == pytest.approx(values["ade"], rel=1e-9)
        assert (round(ade, 4), round(fde, 4)) == MEASURED[baseline][fold]


def test_cli_eval_eth_cv_json() -> None:
    """``eval ethucy --split eth --baseline cv --json``: the eth fold's test scene, the protocol's keys."""
    root = real_files()
    args = ["eval", "ethucy", "--split", "eth", "--baseline", "cv", "--raw", str(root / "biwi_eth.txt"), "--json"]
    result = cli.invoke(app, args)
    assert result.exit_code == 0, result.output
    out = json.loads(result.stdout)
    assert {"ade", "fde", "min_ade_20", "min_fde_20", "count", "windows"} <= set(out)
    assert (out["windows"], out["count"]) == REAL_COUNTS["eth"]
    ade, fde = reference_errors(sgan_loader(root / "biwi_eth.txt"), "cv")
    assert out["ade"] == pytest.approx(ade, rel=1e-5) and out["fde"] == pytest.approx(fde, rel=1e-5)


# ---------------------------------------------------------------------------------------------------------------
# best of 20: per window (Social-GAN) and per pedestrian
# ---------------------------------------------------------------------------------------------------------------
def ref_best_of(pred: np.ndarray, target: np.ndarray, group: np.ndarray) -> dict[str, float]:
    """``evaluate_model.py``'s ``evaluate_helper`` (per window: sum over its pedestrians, min over samples, for ADE
    and FDE separately) and the per-pedestrian minimum, by loops."""
    n, k = pred.shape[:2]
    ade = np.array([[np.linalg.norm(pred[i, s] - target[i], axis=1).sum() for s in range(k)] for i in range(n)])
    fde = np.array([[np.linalg.norm(pred[i, s, -1] - target[i, -1]) for s in range(k)] for i in range(n)])
    tf = target.shape[1]
    win_ade = win_fde = 0.0
    for g in np.unique(group):
        rows = group == g
        win_ade += ade[rows].sum(axis=0).min()
        win_fde += fde[rows].sum(axis=0).min()
    return {
        "min_ade_20": win_ade / (n * tf),
        "min_fde_20": win_fde / n,
        "min_ade_20_ped": ade.min(axis=1).sum() / (n * tf),
        "min_fde_20_ped": fde.min(axis=1).sum() / n,
    }


def random_windows(seed: int, n: int = 37, k: int = 20, tf: int = 12) -> tuple[torch.Tensor, ...]:
    g = torch.Generator().manual_seed(seed)
    target = torch.randn(n, tf, 2, generator=g, dtype=torch.float64)
    pred = target[:, None] + torch.randn(n, k, tf, 2, generator=g, dtype=torch.float64)
    group = torch.sort(torch.randint(0, 9, (n,), generator=g)).values  # windows of 0..~10 pedestrians
    return pred, target, torch.ones(n, tf, dtype=torch.bool), group


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_best_of_20_variants_against_loops(seed: int) -> None:
    pred, target, mask, group = random_windows(seed)
    ref = ref_best_of(pred.numpy(), target.numpy(), group.numpy())
    got = {
        "min_ade_20": M.min_ade_per_window(pred, target, mask, group),
        "min_fde_20": M.min_fde_per_window(pred, target, mask, group),
        "min_ade_20_ped": M.min_ade_per_agent(pred, target, mask),
        "min_fde_20_ped": M.min_fde_per_agent(pred, target, mask),
    }
    for key, value in got.items():
        assert float(value) == pytest.approx(ref[key], rel=1e-12), key
    assert ref["min_ade_20_ped"] < ref["min_ade_20"]  # choosing per pedestrian is never worse, here strictly better
    # the classes, fed in batches that cut windows in two and in shuffled order, give the same
    collection = M.build_metrics([*ref, "windows"])
    perm = torch.randperm(len(group), generator=torch.Generator().manual_seed(seed))
    for part in torch.tensor_split(perm, 4):
        collection.update(pred[part], target[part], mask[part], agent_type=torch.zeros(len(part), dtype=torch.long),
                          group=group[part])  # fmt: skip
    out = collection.compute()
    for key in ref:
        assert float(out[key]) == pytest.approx(ref[key], rel=1e-12), key
    assert int(out["windows"]) == len(torch.unique(group))


def test_best_of_keeps_the_first_20_samples_and_one_prediction_is_its_ade() -> None:
    pred, target, mask, group = random_windows(3, k=25)
    best20 = M.min_ade_per_agent(pred[:, :20], target, mask)
    assert float(M.min_ade_per_agent(pred, target, mask)) == pytest.approx(float(best20), rel=1e-12)
    one = pred[:, :1]
    for fn in (M.min_ade_per_window, M.min_ade_per_agent):
        args = (one, target, mask, group) if fn is M.min_ade_per_window else (one, target, mask)
        assert float(fn(*args)) == pytest.approx(float(M.ade(one, target, mask)), rel=1e-12)


def test_per_window_metric_needs_groups() -> None:
    pred, target, mask, _ = random_windows(0, n=4)
    with pytest.raises(ValueError, match="group"):
        M.MinADEPerWindow().update(pred, target, mask, torch.zeros(4, dtype=torch.long))
    with pytest.raises(ValueError, match="group"):
        M.min_fde_per_window(pred, target, mask, torch.zeros(3, dtype=torch.long))


def test_linear_baseline_is_the_least_squares_line() -> None:
    g = torch.Generator().manual_seed(0)
    hist = torch.cumsum(torch.randn(6, 8, 2, generator=g, dtype=torch.float64), dim=1)
    mask = torch.ones(6, 8, dtype=torch.bool)
    mask[1, [0, 4]] = False  # missing steps are left out of the fit
    mask[2] = False
    mask[2, 5] = True  # observed once: static
    batch = random_batch_like(hist, mask)
    got = LeastSquaresLine(8, 12)(batch).traj[:, 0].numpy()
    for b in (0, 1):
        t = np.flatnonzero(mask[b].numpy())
        ref = np.stack([np.polyval(np.polyfit(t, hist[b, t, d].numpy(), 1), np.arange(8, 20)) for d in (0, 1)], 1)
        np.testing.assert_allclose(got[b], ref, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(got[2], np.broadcast_to(hist[2, 5].numpy(), (12, 2)))


def random_batch_like(hist: torch.Tensor, mask: torch.Tensor) -> Batch:
    """A well-formed batch with the given history and history mask (Th = 8, Tf = 12)."""
    b = random_batch([3] * hist.shape[0], th=8, tf=12)
    b.hist, b.hist_mask = hist, mask
    return b


# ---------------------------------------------------------------------------------------------------------------
# the synthetic writer and the CLI on it
# ---------------------------------------------------------------------------------------------------------------
def test_synthetic_files_follow_the_format(synthetic: Path, tmp_path: Path) -> None:
    again = write_ethucy(tmp_path, n_steps=120, n_peds=24, seed=0)
    assert [p.read_bytes() for p in again] == [(synthetic / p.name).read_bytes() for p in again]
    for p in again:
        rows = reader.parse_file(p)
        assert rows.shape[1] == 4 and set(np.unique(np.diff(np.unique(rows[:, 0])) % 10)) == {0}
        assert reader.read(p, "test"), f"{p.name}: no window"
    steps = np.unique(np.diff(np.unique(reader.parse_file(again[0])[:, 0])))
    assert steps.min() == 10


def test_cli_all_folds_baseline_json_is_the_mean_of_the_folds(synthetic: Path) -> None:
    result = cli.invoke(app, ["eval", "ethucy", "--split", "all-folds", "--baseline", "linear", "--raw", str(synthetic),
                              "--json"])  # fmt: skip
    assert result.exit_code == 0, result.output
    out = json.loads(result.stdout)
    assert list(out) == [*ETHUCY.folds, "avg"]
    for key in ("ade", "fde", "min_ade_20", "min_fde_20"):
        assert out["avg"][key] == pytest.approx(np.mean([out[f][key] for f in ETHUCY.folds]))
    assert out["avg"]["count"] == sum(out[f]["count"] for f in ETHUCY.folds)


def test_cli_split_and_fold_must_agree(synthetic: Path) -> None:
    args = ["eval", "ethucy", "--baseline", "cv", "--raw", str(synthetic)]
    result = cli.invoke(app, [*args, "--split", "eth", "--fold", "hotel"])
    assert result.exit_code == 2 and "--foldsayshotel" in "".join(result.output.split())
    result = cli.invoke(app, [*args, "--split", "val"])
    assert result.exit_code == 2 and "giveafold" in "".join(result.output.split())
    result = cli.invoke(
        app, ["eval", "apolloscape", "--baseline", "cv", "--raw", str(synthetic), "--split", "all-folds"]
    )
    assert result.exit_code == 2 and "apolloscapehasnofolds" in "".join(result.output.split())


@pytest.mark.slow
def test_cli_train_all_folds_trains_resumes_and_scores_each_fold_once(synthetic: Path, tmp_path: Path) -> None:
    out = tmp_path / "runs"
    args = ["train", "ethucy", "--fold", "all-folds", "--raw", str(synthetic), "--epochs", "1",
            "--limit-train-batches", "1", "--out", str(out), "--no-progress"]  # fmt: skip
    result = cli.invoke(app, args)
    assert result.exit_code == 0, result.output
    for fold in ETHUCY.folds:
        hp = torch.load(out / fold / "checkpoints" / "best.ckpt", weights_only=False)["hyper_parameters"]
        assert hp["fold"] == fold and hp["num_modes"] == ETHUCY.num_modes
    from ust_bench.bench.records import read_records

    scored = [r["split"] for r in read_records("ethucy") if r["model"] == "UST"]
    assert scored == list(ETHUCY.folds)  # each test scene scored once
    again = cli.invoke(app, args)
    assert again.exit_code == 0 and "".join(again.output.split()).count("alreadytrained") == len(ETHUCY.folds)
    # a checkpoint is only scored on its own fold
    wrong = cli.invoke(app, ["eval", "ethucy", "--split", "hotel", "--checkpoint",
                             str(out / "eth" / "checkpoints" / "best.ckpt"), "--raw", str(synthetic)])  # fmt: skip
    assert wrong.exit_code == 2 and "trainedonfold'eth'" in "".join(wrong.output.split())
    table = cli.invoke(app, ["table", "ethucy"])
    assert table.exit_code == 0 and "SGAN-20V-20" in table.stdout and "UST" in table.stdout
