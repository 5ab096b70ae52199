"""Loading (``data/dataset.py``, ``data/datamodule.py``): batch gathering, augmentation, samplers, the DataModule.

``PointSetDataset.__getitems__`` is checked against a slow per-sample reference built from the decoded arrays; the
DataModule runs prepare_data + setup + its loaders on a tiny raw directory (no Trainer needed).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from conftest import write_scene
from ust_bench.data.batch import Batch
from ust_bench.data.datamodule import PointSetDataModule
from ust_bench.data.dataset import ContiguousShardSampler, EpochSampler, PointSetDataset, rotation_angles
from ust_bench.data.schema import F_HAS_VEL, F_IS_TARGET, F_T, F_TYPE, F_VX, F_VY, F_X, F_Y, NUM_POINT_FIELDS
from ust_bench.data.shards import MANIFEST, SplitArrays, read_split
from ust_bench.data.windows import WindowParams
from ust_bench.datasets import DATASETS
from ust_bench.datasets.apolloscape.spec import APOLLOSCAPE


@pytest.fixture
def raw_dir(tmp_path: Path) -> Path:
    d = tmp_path / "raw"
    d.mkdir()
    for i in range(3):  # sorted index 2 is validation
        write_scene(d / f"result_{i:04d}_1_frame.txt", seed=10 + i)
    return d


@pytest.fixture
def prepared(raw_dir: Path, tmp_path: Path) -> PointSetDataModule:
    dm = PointSetDataModule(
        DATASETS["apolloscape"], raw=raw_dir, cache_root=tmp_path / "cache", params=WindowParams(min_future=0)
    )
    dm.prepare_data()
    dm.setup("fit")
    return dm


@pytest.fixture
def split(prepared: PointSetDataModule) -> SplitArrays:
    return read_split(prepared.resolve_dir() / "train")


def reference(d: SplitArrays, i: int) -> dict[str, np.ndarray]:
    """One sample, sliced by hand from the decoded arrays."""
    return {
        "points": d.points[d.offsets[i] : d.offsets[i + 1]],
        "hist": d.hist[i],
        "hist_mask": d.hist_mask[i],
        "fut": d.fut[i],
        "fut_mask": d.fut_mask[i],
        "agent_type": d.agent_type[i],
        "origin": d.origin[i],
        "heading": d.heading[i],
    }


@pytest.mark.parametrize(
    "indices", [[0], [5, 1, 5, 0], "all", "reversed", "random"], ids=["one", "repeats", "all", "reversed", "random"]
)
def test_getitems_matches_per_sample_reference(split: SplitArrays, indices: list[int] | str) -> None:
    n = len(split)
    rng = np.random.default_rng(0)
    named = {"all": list(range(n)), "reversed": list(range(n))[::-1], "random": rng.integers(0, n, 40).tolist()}
    idx = named[indices] if isinstance(indices, str) else indices
    assert isinstance(idx, list)
    batch = PointSetDataset(split).__getitems__(idx)
    assert isinstance(batch, Batch) and batch.batch_size == len(idx)
    ps = batch.point_sample.numpy()  # [P]
    assert np.all(np.diff(ps) >= 0) and batch.points.shape == (len(ps), NUM_POINT_FIELDS)
    assert batch.points.dtype == torch.float32 and batch.point_sample.dtype == torch.int64
    np.testing.assert_array_equal(batch.sample_id.numpy(), idx)
    for b, i in enumerate(idx):
        ref = reference(split, i)
        np.testing.assert_array_equal(batch.points[ps == b].numpy(), ref["points"])
        for name in ("hist", "hist_mask", "fut", "fut_mask", "agent_type", "origin", "heading"):
            np.testing.assert_array_equal(getattr(batch, name)[b].numpy(), ref[name], err_msg=name)
    th, tf = APOLLOSCAPE.hist_steps, APOLLOSCAPE.fut_steps
    assert batch.hist.shape == (len(idx), th, 2) and batch.fut.shape == (len(idx), tf, 2)
    assert batch.hist_mask.dtype == torch.bool and batch.fut_mask.shape == (len(idx), tf)


def test_getitem_is_a_batch_of_one(split: SplitArrays) -> None:
    one = PointSetDataset(split)[3]
    np.testing.assert_array_equal(one.points.numpy(), reference(split, 3)["points"])
    assert one.batch_size == 1 and set(one.point_sample.tolist()) == {0}


def test_rotation_angles_are_a_function_of_seed_epoch_and_sample(split: SplitArrays) -> None:
    """Angles do not depend on batch composition or on how many batches came before (what makes resume exact)."""
    ids = np.arange(20_000)
    a = rotation_angles(0, 3, ids)
    assert a.min() >= -np.pi and a.max() < np.pi
    hist, _ = np.histogram(a, bins=8, range=(-np.pi, np.pi))
    assert hist.min() > 0.9 * len(ids) / 8  # uniform
    np.testing.assert_array_equal(rotation_angles(0, 3, ids[::-7]), a[::-7])  # any subset, any order
    assert not np.allclose(rotation_angles(0, 4, ids), a) and not np.allclose(rotation_angles(1, 3, ids), a)
    ds = PointSetDataset(split, augment_rotation=True, seed=1)
    sampler = EpochSampler(ds, num_replicas=1, rank=0, shuffle=True, seed=1)
    sampler.set_epoch(2)
    assert ds.epoch == 2
    idx = [5, 1, 9]
    first = ds.__getitems__(idx)
    ds.__getitems__([0, 2, 3])  # another batch in between changes nothing
    torch.testing.assert_close(ds.__getitems__(idx).heading, first.heading, rtol=0, atol=0)
    sampler.set_epoch(3)
    assert not torch.allclose(ds.__getitems__(idx).heading, first.heading)


def test_rotation_augmentation_preserves_geometry_and_to_world(split: SplitArrays) -> None:
    idx = list(range(min(len(split), 64)))
    plain = PointSetDataset(split).__getitems__(idx)
    rot = PointSetDataset(split, augment_rotation=True, seed=1).__getitems__(idx)
    ps = plain.point_sample
    assert not torch.allclose(rot.points[:, F_X], plain.points[:, F_X])  # it did rotate
    keep = [F_T, F_TYPE, F_IS_TARGET, F_HAS_VEL]  # fields a rotation must not touch
    torch.testing.assert_close(rot.points[:, keep], plain.points[:, keep], rtol=0, atol=0)
    speed = torch.hypot(plain.points[:, F_VX], plain.points[:, F_VY])  # [P]
    torch.testing.assert_close(torch.hypot(rot.points[:, F_VX], rot.points[:, F_VY]), speed, rtol=1e-5, atol=1e-4)
    for b in range(len(idx)):  # pairwise distances within each sample are unchanged
        p0, p1 = plain.points[ps == b][:, F_X : F_Y + 1], rot.points[ps == b][:, F_X : F_Y + 1]  # [P_b, 2]
        dist0, dist1 = (p0[:, None] - p0[None]).norm(dim=-1), (p1[:, None] - p1[None]).norm(dim=-1)  # [P_b, P_b]
        torch.testing.assert_close(dist1, dist0, rtol=1e-5, atol=1e-4)
    # the same world positions come back through to_world with the rotated heading
    torch.testing.assert_close(rot.to_world(rot.hist), plain.to_world(plain.hist), rtol=0, atol=1e-3)
    torch.testing.assert_close(rot.to_world(rot.fut), plain.to_world(plain.fut), rtol=0, atol=1e-3)
    torch.testing.assert_close(rot.hist[~rot.hist_mask], torch.zeros_like(rot.hist[~rot.hist_mask]))  # 0 stays 0
    # the origin of every sample stays at (0, 0): the target's last point
    last = (rot.points[:, F_IS_TARGET] == 1) & (rot.points[:, F_T] == 0)
    torch.testing.assert_close(rot.points[last][:, F_X : F_Y + 1], torch.zeros(int(last.sum()), 2), atol=1e-5, rtol=0)


@pytest.mark.parametrize("n", [0, 1, 7, 10, 13])
@pytest.mark.parametrize("replicas", [1, 2, 3, 4])
def test_contiguous_shard_sampler_covers_every_index_once(n: int, replicas: int) -> None:
    ranks = [ContiguousShardSampler(n, replicas, r) for r in range(replicas)]
    seen = [i for s in ranks for i in s]
    assert seen == list(range(n))  # each index exactly once, in order across ranks
    lengths = [len(s) for s in ranks]
    assert lengths == [len(list(s)) for s in ranks]
    assert max(lengths) - min(lengths) <= 1


def test_datamodule_prepare_setup_and_loaders(prepared: PointSetDataModule) -> None:
    dm = prepared
    m = dm.manifest
    assert m is not None and (dm.resolve_dir() / MANIFEST).is_file()
    assert dm.available_splits() == ["train", "val"]
    assert m["splits"]["val"]["files"] == 1
    dm.batch_size = 16
    n_train = 0
    for batch in dm.train_dataloader():
        assert isinstance(batch, Batch)
        assert batch.points.shape[1] == NUM_POINT_FIELDS and batch.batch_size <= 16
        assert int(batch.point_sample.max()) == batch.batch_size - 1
        n_train += batch.batch_size
    assert n_train == m["splits"]["train"]["samples"]
    ids = torch.cat([b.sample_id for b in dm.val_dataloader()])
    assert ids.tolist() == list(range(m["splits"]["val"]["samples"]))  # unshuffled, every sample once
    shuffled = torch.cat([b.sample_id for b in dm.train_dataloader()])
    assert sorted(shuffled.tolist()) == list(range(n_train)) and shuffled.tolist() != list(range(n_train))
    assert next(iter(dm.test_dataloader())).batch_size > 0  # no test split: falls back to val


def test_datamodule_all_split_and_prepared_dir(prepared: PointSetDataModule, tmp_path: Path) -> None:
    train, val = prepared.dataset("train"), prepared.dataset("val")
    both = prepared.dataset("all")
    assert len(both) == len(train) + len(val)
    j = len(val) - 1
    got = both.__getitems__([len(train) + j])
    np.testing.assert_array_equal(got.points.numpy(), val.__getitems__([j]).points.numpy())
    with pytest.raises(KeyError, match="test"):
        prepared.dataset("test")
    again = PointSetDataModule(DATASETS["apolloscape"], data_dir=prepared.resolve_dir())
    again.prepare_data()  # a prepared directory needs no conversion
    again.setup()
    assert len(again.dataset("val")) == len(val)


def test_datamodule_setup_before_prepare_fails(raw_dir: Path, tmp_path: Path) -> None:
    dm = PointSetDataModule(DATASETS["apolloscape"], raw=raw_dir, cache_root=tmp_path / "empty")
    with pytest.raises(FileNotFoundError, match="prepare"):
        dm.setup()
    with pytest.raises(ValueError):
        PointSetDataModule(DATASETS["apolloscape"])


def test_datamodule_uses_the_isolated_cache_by_default(raw_dir: Path, isolated_home: Path) -> None:
    dm = PointSetDataModule(DATASETS["apolloscape"], raw=raw_dir, augment_rotation=True)
    dm.prepare_data()
    dm.setup()
    assert dm.resolve_dir().is_relative_to(isolated_home)
    assert dm.dataset("train").augment_rotation and not dm.dataset("val").augment_rotation
    assert dm.params == WindowParams(context_range=APOLLOSCAPE.context_range)
    assert dm.entry is DATASETS["apolloscape"] and dm.spec is APOLLOSCAPE


def test_raw_files_are_discovered_and_identified_once(raw_dir: Path, tmp_path: Path, monkeypatch) -> None:
    """A command's datamodule discovers and stats (for the cache key) the raw files once, however often Lightning
    calls prepare_data/setup and the runner asks for the directory."""
    from ust_bench.data import shards

    cache = tmp_path / "cache"
    PointSetDataModule(DATASETS["apolloscape"], raw=raw_dir, cache_root=cache).prepare_data()  # a cache exists
    identified: list[Path] = []
    real_identity = shards.source_identity

    def counting(files):  # a spy around the real function: the cache key still comes from it
        files = list(files)
        identified.extend(files)
        return real_identity(files)

    monkeypatch.setattr(shards, "source_identity", counting)
    from ust_bench.datasets.apolloscape import reader

    discovered: list[Path] = []
    real_discover = reader.discover
    monkeypatch.setattr(reader, "discover", lambda raw: discovered.append(raw) or real_discover(raw))
    dm = PointSetDataModule(DATASETS["apolloscape"], raw=raw_dir, cache_root=cache)
    directory, _, reused = dm.prepare()
    assert reused
    dm.prepare_data()  # what Trainer.fit calls
    dm.setup("fit")
    dm.setup("validate")
    assert dm.resolve_dir() == directory
    assert discovered == [raw_dir]  # discovered once
    assert sorted(identified) == sorted(raw_dir.glob("*.txt"))  # each raw file stat-ed exactly once
