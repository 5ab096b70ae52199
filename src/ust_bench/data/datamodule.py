"""One LightningDataModule base for every dataset; subclasses only set the spec and the reader.

``prepare_data`` converts raw files to shards (rank 0 only, keeps no state); ``setup`` recomputes the same
deterministic cache directory and opens it. Evaluation loaders never repeat a sample across ranks
(:class:`~ust_bench.data.dataset.ContiguousShardSampler`), so torchmetrics sum states stay exact under DDP.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

import lightning as L
import numpy as np
import pyarrow as pa
from torch.utils.data import DataLoader, DistributedSampler

from ust_bench import paths
from ust_bench.data import apolloscape
from ust_bench.data.dataset import ContiguousShardSampler, PointSetDataset, identity_collate
from ust_bench.data.shards import MANIFEST, SplitArrays, cache_dir, cache_key, prepare, read_split
from ust_bench.data.spec import APOLLOSCAPE, DatasetSpec
from ust_bench.data.windows import Recording, WindowParams


@dataclass(frozen=True)
class Reader:
    """What a raw-format module offers the generic pipeline."""

    discover: Callable[[Any], list[Path]]
    split_files: Callable[[list[Path]], dict[str, list[Path]]]
    read: Callable[[Path], list[Recording]]


def concat_splits(parts: list[SplitArrays]) -> SplitArrays:
    """Concatenate decoded splits (for ``--split all``)."""
    if len(parts) == 1:
        return parts[0]
    offsets = [parts[0].offsets]
    base = parts[0].offsets[-1]
    for p in parts[1:]:
        offsets.append(p.offsets[1:] + base)
        base += p.offsets[-1]
    return SplitArrays(
        points=np.concatenate([p.points for p in parts]),
        offsets=np.concatenate(offsets),
        hist=np.concatenate([p.hist for p in parts]),
        hist_mask=np.concatenate([p.hist_mask for p in parts]),
        fut=np.concatenate([p.fut for p in parts]),
        fut_mask=np.concatenate([p.fut_mask for p in parts]),
        agent_type=np.concatenate([p.agent_type for p in parts]),
        origin=np.concatenate([p.origin for p in parts]),
        heading=np.concatenate([p.heading for p in parts]),
        meta=pa.concat_tables([p.meta for p in parts]),
    )


class PointSetDataModule(L.LightningDataModule):
    """Raw files -> parquet point-set shards -> packed batches.

    Args:
        raw: a raw directory, a file, or a list of files (converted on ``prepare_data``).
        data_dir: an already prepared cache directory (``raw`` is then not needed).
        cache_root: where prepared datasets live (default ``paths.cache_root()``).
        params: windowing parameters; defaults take the spec's context range.
        batch_size: samples per batch (the paper: 128).
        num_workers: DataLoader workers; batches are gathered vectorised, so 0 is usually fastest.
        augment_rotation: random rotation of training samples.
        seed: seed of shuffling and augmentation.
    """

    spec: ClassVar[DatasetSpec]
    reader: ClassVar[Reader]

    def __init__(
        self,
        raw: Path | str | list[Path] | None = None,
        data_dir: Path | str | None = None,
        *,
        cache_root: Path | str | None = None,
        params: WindowParams | None = None,
        batch_size: int = 128,
        num_workers: int = 0,
        augment_rotation: bool = False,
        seed: int = 0,
    ) -> None:
        super().__init__()
        if raw is None and data_dir is None:
            raise ValueError("give raw files (raw=...) or a prepared directory (data_dir=...)")
        self.raw = [Path(p) for p in raw] if isinstance(raw, list) else (Path(raw) if raw is not None else None)
        self.data_dir = Path(data_dir) if data_dir is not None else None
        self.cache_root = Path(cache_root) if cache_root is not None else paths.cache_root()
        self.params = params or WindowParams(context_range=self.spec.context_range)
        self.batch_size = batch_size
        self.num_workers = num_workers
        self.augment_rotation = augment_rotation
        self.seed = seed
        self._datasets: dict[str, PointSetDataset] = {}
        self.manifest: dict[str, Any] | None = None

    # --- conversion -------------------------------------------------------------------------------------
    def splits(self) -> dict[str, list[Path]]:
        assert self.raw is not None
        return self.reader.split_files(self.reader.discover(self.raw))

    def resolve_dir(self) -> Path:
        """The prepared directory: given, or the deterministic cache directory of ``raw`` and ``params``."""
        if self.data_dir is not None:
            return self.data_dir
        splits = self.splits()
        files = sorted({p for ps in splits.values() for p in ps})
        return cache_dir(self.cache_root, self.spec, cache_key(self.spec, self.params, files))

    def prepare_data(self, progress: Callable[[Path], None] | None = None) -> None:
        if self.data_dir is not None:
            return
        _, self.manifest, _ = prepare(
            self.spec, self.reader.read, self.splits(), self.cache_root, self.params, progress=progress
        )

    def setup(self, stage: str | None = None) -> None:
        directory = self.resolve_dir()
        if not (directory / MANIFEST).is_file():
            raise FileNotFoundError(f"{directory}: not a prepared dataset (no {MANIFEST}); run prepare first")
        self.manifest = json.loads((directory / MANIFEST).read_text())
        self._dir = directory

    # --- datasets ---------------------------------------------------------------------------------------
    def available_splits(self) -> list[str]:
        assert self.manifest is not None, "call setup() first"
        return [s for s, st in self.manifest["splits"].items() if st["samples"] > 0]

    def dataset(self, split: str) -> PointSetDataset:
        """The dataset of one split, or of every split for ``"all"``."""
        if split not in self._datasets:
            if split == "all":
                parts = [read_split(self._dir / s) for s in self.manifest["splits"]]
                self._datasets[split] = PointSetDataset(concat_splits(parts))
            else:
                if split not in self.manifest["splits"]:
                    raise KeyError(f"split {split!r} not in {self._dir}; available: {list(self.manifest['splits'])}")
                augment = self.augment_rotation and split == "train"
                self._datasets[split] = PointSetDataset(self._dir / split, augment_rotation=augment, seed=self.seed)
        return self._datasets[split]

    def _world(self) -> tuple[int, int]:
        trainer = getattr(self, "trainer", None)
        if trainer is None:
            return 1, 0
        return trainer.world_size, trainer.global_rank

    def loader(self, split: str, *, shuffle: bool = False, batch_size: int | None = None) -> DataLoader:
        ds = self.dataset(split)
        world, rank = self._world()
        if shuffle:
            sampler = DistributedSampler(ds, num_replicas=world, rank=rank, shuffle=True, seed=self.seed)
            if world == 1:
                sampler = None
        else:
            sampler = ContiguousShardSampler(len(ds), world, rank) if world > 1 else None
        return DataLoader(
            ds,
            batch_size=batch_size or self.batch_size,
            shuffle=shuffle and sampler is None,
            sampler=sampler,
            collate_fn=identity_collate,
            num_workers=self.num_workers,
            drop_last=False,
        )

    def train_dataloader(self) -> DataLoader:
        return self.loader("train", shuffle=True)

    def val_dataloader(self) -> DataLoader:
        return self.loader("val")

    def test_dataloader(self) -> DataLoader:
        return self.loader("test" if "test" in self.manifest["splits"] else "val")


class ApolloScapeDataModule(PointSetDataModule):
    """ApolloScape trajectory: 2 Hz, 6 observed + 6 future frames, file-level split."""

    spec = APOLLOSCAPE
    reader = Reader(apolloscape.discover, apolloscape.split_files, apolloscape.read)


#: Registry of datasets; the CLI's dataset Enum is built from its keys.
DATAMODULES: dict[str, type[PointSetDataModule]] = {"apolloscape": ApolloScapeDataModule}
