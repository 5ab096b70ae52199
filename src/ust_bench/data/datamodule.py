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
from torch.utils.data import DataLoader, Dataset

from ust_bench import paths
from ust_bench.data import apolloscape
from ust_bench.data.dataset import ContiguousShardSampler, EpochSampler, PointSetDataset, identity_collate
from ust_bench.data.shards import MANIFEST, SplitArrays, cache_dir, cache_key, prepare, read_split
from ust_bench.data.spec import APOLLOSCAPE, ARGOVERSE1, ARGOVERSE2, NGSIM, DatasetSpec
from ust_bench.data.windows import Recording, WindowParams


@dataclass(frozen=True)
class Reader:
    """What a raw-format module offers the generic pipeline.

    Attributes:
        discover: ``--raw`` -> the raw files.
        split_files: raw files -> split name -> files.
        read: one raw file -> its recordings, for point-set shards; None for a datamodule that overrides
            ``run_prepare`` (NGSIM's lazy form).
    """

    discover: Callable[[Any], list[Path]]
    split_files: Callable[[list[Path]], dict[str, list[Path]]]
    read: Callable[[Path], list[Recording]] | None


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
        self.params = params or self.make_params()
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
        return cache_dir(self.cache_root, self.spec, cache_key(self.spec, self.params, self.splits(), self.extra()))

    def extra(self) -> dict[str, Any]:
        """Further conversion parameters (part of the cache key); datasets with maps add theirs."""
        return {}

    def lanes_hook(self) -> Callable[[Recording, Any, int], pa.Table] | None:
        """The map hook of ``shards.prepare`` (None for datasets without maps)."""
        return None

    @classmethod
    def make_params(cls, context_range: float | None = None, align_heading: bool = False) -> Any:
        """Windowing parameters from the CLI's options (``context_range`` in metres; None: the spec's)."""
        return WindowParams(
            context_range=cls.spec.context_range if context_range is None else context_range,
            align_heading=align_heading,
        )

    def context_option(self) -> float:
        """The context range as ``make_params`` takes it back (recorded in checkpoints so eval windows alike)."""
        return float(self.params.context_range)

    @classmethod
    def default_context(cls) -> float:
        """The default context range, in the unit of ``context_option``."""
        return float(cls.spec.context_range)

    def run_prepare(
        self,
        splits: dict[str, list[Path]] | None = None,
        params: WindowParams | None = None,
        progress: Callable[[Path], None] | None = None,
    ) -> tuple[Path, dict[str, Any], bool]:
        """Convert (or find cached) shards; returns (directory, manifest, reused)."""
        assert self.reader.read is not None, f"{type(self).__name__} must override run_prepare"
        return prepare(
            self.spec,
            self.reader.read,
            self.splits() if splits is None else splits,
            self.cache_root,
            params or self.params,
            progress=progress,
            extra=self.extra(),
            lanes=self.lanes_hook(),
        )

    def prepare_data(self, progress: Callable[[Path], None] | None = None) -> None:
        if self.data_dir is not None:
            return
        _, self.manifest, _ = self.run_prepare(progress=progress)

    def setup(self, stage: str | None = None) -> None:
        directory = self.resolve_dir()
        if not (directory / MANIFEST).is_file():
            raise FileNotFoundError(f"{directory}: not a prepared dataset (no {MANIFEST}); run prepare first")
        self.manifest = json.loads((directory / MANIFEST).read_text())
        self._dir = directory

    # --- datasets ---------------------------------------------------------------------------------------
    def has_lanes(self) -> bool:
        """Whether the prepared data carries candidate centerlines (a lane table)."""
        return bool(self.manifest and self.manifest.get("extra", {}).get("lanes"))

    def available_splits(self) -> list[str]:
        assert self.manifest is not None, "call setup() first"
        return [s for s, st in self.manifest["splits"].items() if st["samples"] > 0]

    def dataset(self, split: str) -> Dataset:
        """The dataset of one split, or of every split for ``"all"`` (batches come from ``__getitems__``)."""
        if split not in self._datasets:
            if split != "all" and split not in self.manifest["splits"]:
                raise KeyError(f"split {split!r} not in {self._dir}; available: {list(self.manifest['splits'])}")
            names = list(self.manifest["splits"]) if split == "all" else [split]
            self._datasets[split] = self.open_splits(names, augment=self.augment_rotation and split == "train")
        return self._datasets[split]

    def open_splits(self, names: list[str], augment: bool) -> Dataset:
        """Load prepared splits as one dataset (several for ``"all"``)."""
        if len(names) == 1:
            return PointSetDataset(self._dir / names[0], augment_rotation=augment, seed=self.seed)
        return PointSetDataset(concat_splits([read_split(self._dir / s) for s in names]))

    def prediction_dataset(self, raw: Path | list[Path]) -> Dataset:
        """Window raw input files into a cached ``test`` split, keeping targets without a future (test input).

        Raises:
            ValueError: the input holds no prediction target.
        """
        from dataclasses import replace

        files = self.reader.discover(raw)
        params = replace(self.params, min_future=0, full_history_span=False)
        directory, manifest, _ = self.run_prepare({"test": files}, params)
        if manifest["splits"]["test"]["samples"] == 0:
            raise ValueError(f"{raw}: no prediction target in the input")
        return PointSetDataset(directory / "test")

    def _world(self) -> tuple[int, int]:
        trainer = getattr(self, "trainer", None)
        if trainer is None:
            return 1, 0
        return trainer.world_size, trainer.global_rank

    def loader(self, split: str, *, shuffle: bool = False, batch_size: int | None = None) -> DataLoader:
        ds = self.dataset(split)
        world, rank = self._world()
        if shuffle:  # seeded and epoch-indexed (Lightning calls set_epoch), so a resumed run sees the same order
            sampler = EpochSampler(ds, num_replicas=world, rank=rank, shuffle=True, seed=self.seed)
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


def _av_split_files(files: list[Path]) -> dict[str, list[Path]]:
    """Argoverse: sequences sorted by numeric id (else name); sorted index % 5 == 2 is validation.

    The official train/val/test archives are already separate; this split is for a directory of one archive (such
    as the 200 sample CSVs here), so a user can train and validate without another download.
    """

    def key(p: Path) -> tuple[int, str]:
        return (int(p.stem), p.name) if p.stem.isdigit() else (1 << 62, p.name)

    ordered = sorted(files, key=key)
    out: dict[str, list[Path]] = {"train": [], "val": []}
    for i, p in enumerate(ordered):
        out["val" if len(ordered) > 1 and i % 5 == 2 else "train"].append(p)
    return out


class _ArgoverseBase(PointSetDataModule):
    """Argoverse datasets: fixed windows, one target per sequence, candidate centerlines from the lane map.

    Args:
        map_dir: (Argoverse 1) directory of ``pruned_argoverse_<CITY>_<id>_vector_map.xml`` files. Without it no
            lane table is built and map-based decoders cannot run (the CLI says so and falls back).
        lane_params: candidate-centerline parameters.
    """

    def __init__(self, *args: Any, map_dir: Path | str | None = None, lane_params: Any = None, **kw: Any) -> None:
        from ust_bench.data.lanes import LaneParams

        super().__init__(*args, **kw)
        self.map_dir = Path(map_dir) if map_dir is not None else None
        self.lane_params = lane_params or LaneParams()

    def map_path(self, rec: Recording) -> Path | None:
        raise NotImplementedError

    def has_maps(self) -> bool:
        raise NotImplementedError

    def extra(self) -> dict[str, Any]:
        from dataclasses import asdict

        if not self.has_maps():
            return {"maps": None}
        return {"maps": str(self.map_dir) if self.map_dir else "beside-scenarios", "lanes": asdict(self.lane_params)}

    def lanes_hook(self) -> Callable[[Recording, Any, int], pa.Table] | None:
        from ust_bench.data.lanes import lane_provider

        return lane_provider(self.spec, self.lane_params, self.map_path) if self.has_maps() else None


def _read_av1(path: Path) -> list[Recording]:
    from ust_bench.data.argoverse import SkipSequence, read_av1_csv
    from ust_bench.data.shards import SkipRecording

    try:
        rec, info = read_av1_csv(path)
    except SkipSequence as skip:
        raise SkipRecording(skip.reason) from None
    rec.map_key = info.city
    return [rec]


def _read_av2(path: Path) -> list[Recording]:
    from ust_bench.data.argoverse import SkipSequence, av2_map_path, read_av2_scenario
    from ust_bench.data.shards import SkipRecording

    try:
        rec, _ = read_av2_scenario(path)
    except SkipSequence as skip:
        raise SkipRecording(skip.reason) from None
    map_file = av2_map_path(path)
    rec.map_key = str(map_file) if map_file.is_file() else None
    return [rec]


def _discover(pattern: str, what: str) -> Callable[[Any], list[Path]]:
    from ust_bench.data.files import discover_files

    return lambda raw: discover_files(raw, pattern, what)


class ArgoverseDataModule(_ArgoverseBase):
    """Argoverse 1 forecasting: 10 Hz, 20 observed + 30 future steps, the AGENT track as target."""

    spec = ARGOVERSE1
    reader = Reader(_discover("*.csv", "Argoverse 1 CSV"), _av_split_files, _read_av1)

    def has_maps(self) -> bool:
        return self.map_dir is not None

    def map_path(self, rec: Recording) -> Path | None:
        from ust_bench.data.maps import av1_vector_map_name

        if self.map_dir is None or rec.map_key is None:
            return None
        path = self.map_dir / av1_vector_map_name(rec.map_key)
        return path if path.is_file() else None


class Argoverse2DataModule(_ArgoverseBase):
    """Argoverse 2 motion forecasting: 50 observed + 60 future steps, the focal track as target."""

    spec = ARGOVERSE2
    reader = Reader(_discover("scenario_*.parquet", "Argoverse 2 scenario"), _av_split_files, _read_av2)

    def has_maps(self) -> bool:
        return True  # every scenario ships its log map beside it

    def map_path(self, rec: Recording) -> Path | None:
        return Path(rec.map_key) if rec.map_key else None


DATAMODULES["argoverse"] = ArgoverseDataModule
DATAMODULES["argoverse2"] = Argoverse2DataModule


def _ngsim_splits(files: list[Path]) -> dict[str, list[Path]]:
    from ust_bench.data.lane_shards import READER_SPLITS

    return {READER_SPLITS: sorted(files)}  # the split is by vehicle id within each file (conv-social-pooling)


def _ngsim_discover(raw: Any) -> list[Path]:
    from ust_bench.data import ngsim

    if isinstance(raw, (list, tuple)):
        return sorted(p for r in raw for p in ngsim.list_files(Path(r)))
    return ngsim.list_files(Path(raw))


class NgsimDataModule(PointSetDataModule):
    """NGSIM US-101/I-80 under the conv-social-pooling protocol: 16 history and 25 future steps at 5 Hz, split by
    vehicle id within each file, UST's lane-box context (``--context-range`` in feet: 90 UST, 180 UST-180).

    Prepared data is the recordings and a sample index (:mod:`ust_bench.data.lane_shards`); point sets are cut per
    batch with ``params``' box, so UST and UST-180 share one prepared directory.
    """

    spec = NGSIM
    reader = Reader(_ngsim_discover, _ngsim_splits, None)  # prepared by run_prepare below

    @classmethod
    def make_params(cls, context_range: float | None = None, align_heading: bool = False) -> Any:
        from ust_bench.data.windows_lane import LaneWindowParams

        if align_heading:
            raise ValueError("ngsim: --align-heading is not part of the protocol (x is lateral, y longitudinal)")
        return LaneWindowParams(context_range_ft=90.0 if context_range is None else context_range)

    def context_option(self) -> float:
        return float(self.params.context_range_ft)  # the protocol's unit: feet (90 UST, 180 UST-180)

    @classmethod
    def default_context(cls) -> float:
        return 90.0

    def files(self, splits: dict[str, list[Path]] | None = None) -> list[Path]:
        assert self.raw is not None or splits is not None
        chosen = self.splits() if splits is None else splits
        return sorted({p for paths in chosen.values() for p in paths})

    def resolve_dir(self) -> Path:
        from ust_bench.data.lane_shards import lane_cache_dir

        if self.data_dir is not None:
            return self.data_dir
        return lane_cache_dir(self.cache_root, self.files(), self.params, self.spec)

    def run_prepare(
        self,
        splits: dict[str, list[Path]] | None = None,
        params: Any = None,
        progress: Callable[[Path], None] | None = None,
    ) -> tuple[Path, dict[str, Any], bool]:
        """Parse the raw files into recordings and a sample index (or find them prepared)."""
        from ust_bench.data import ngsim
        from ust_bench.data.lane_shards import prepare_lane_shards

        files = self.files(splits)
        ids = ngsim.dataset_ids(files)
        return prepare_lane_shards(
            files,
            lambda path: ngsim.read_table(path, dataset_id=ids[path]),
            self.cache_root,
            params or self.params,
            spec=self.spec,
            progress=progress,
        )

    def prediction_dataset(self, raw: Path | list[Path]) -> Dataset:
        """The protocol's test-split samples of raw files (NGSIM has no separate test input: the split is by
        vehicle id within each file), windowed with this module's box."""
        directory, manifest, _ = self.run_prepare({"test": self.reader.discover(raw)})
        if manifest["splits"]["test"]["samples"] == 0:
            raise ValueError(f"{raw}: no test-split sample in the input")
        return self._lane_dataset(directory, ["test"], augment=False)

    def open_splits(self, names: list[str], augment: bool) -> Dataset:
        return self._lane_dataset(self._dir, names, augment)

    def _lane_dataset(self, directory: Path, names: list[str], augment: bool) -> Dataset:
        """Prepared splits of ``directory``, windowed per batch with this module's box."""
        from ust_bench.data.lane_shards import LaneSampleDataset, read_lane_split

        splits = [read_lane_split(directory, s) for s in names]
        return LaneSampleDataset(splits, self.params, spec=self.spec, augment_rotation=augment, seed=self.seed)


DATAMODULES["ngsim"] = NgsimDataModule
