"""The one LightningDataModule, driven by a dataset entry (:class:`~ust_bench.data.entry.DatasetEntry`).

``prepare_data`` converts raw files with the entry's reader and store (rank 0 only, keeps no state); ``setup``
recomputes the same deterministic cache directory and opens it. Evaluation loaders never repeat a sample across
ranks (:class:`~ust_bench.data.dataset.ContiguousShardSampler`), so torchmetrics sum states stay exact under DDP.
"""

from __future__ import annotations

import json
from dataclasses import asdict
from pathlib import Path
from typing import Any

import lightning as L
from torch.utils.data import DataLoader, Dataset

from ust_bench import paths
from ust_bench.data.archives import ArchiveMember, Source, archive_suffix, as_source, sort_sources
from ust_bench.data.centerlines import LaneParams
from ust_bench.data.dataset import ContiguousShardSampler, EpochSampler, PointSetDataset, identity_collate
from ust_bench.data.entry import DatasetEntry, Prepared, Progress, WindowingParams
from ust_bench.data.shards import MANIFEST, source_identity
from ust_bench.data.spec import HELDOUT
from ust_bench.errors import InputError


def _origin(root: Source) -> Path:
    """Where a ``--raw`` item comes from: its archive (a member's, or itself), a folder, or a plain file's folder."""
    if isinstance(root, ArchiveMember):
        return Path(root.archive)
    root = Path(root)
    return root if root.is_dir() or archive_suffix(root) else root.parent


def _origin_labels(roots: list[Source]) -> dict[Path, str]:
    """Origin -> its label: the name without an archive suffix, made unique with ``~2``, ``~3`` in order."""
    out: dict[Path, str] = {}
    for root in roots:
        origin = _origin(root)
        if origin in out:
            continue
        suffix = archive_suffix(origin)
        base = origin.name[: -len(suffix)] if suffix else origin.name
        label, n = base, 1
        while label in out.values():
            n += 1
            label = f"{base}~{n}"
        out[origin] = label
    return out


def _one(root: Source) -> Any:
    """A ``--raw`` item as a reader's ``discover`` takes it alone (a member inside a list)."""
    return [root] if isinstance(root, ArchiveMember) else root


class PointSetDataModule(L.LightningDataModule):
    """Raw files -> the entry's prepared store -> packed batches.

    Args:
        entry: the dataset (``ust_bench.datasets.DATASETS[name]``).
        raw: a raw directory, an archive, a file, or a list of them or of archive members (converted on
            ``prepare_data``).
        data_dir: an already prepared cache directory (``raw`` is then not needed).
        cache_root: where prepared datasets live (default ``paths.cache_root()``).
        params: windowing parameters; default: ``entry.store.params(spec, None, False)``.
        batch_size: samples per batch (the paper: 128).
        num_workers: DataLoader workers; batches are gathered vectorised, so 0 is usually fastest.
        augment_rotation: random rotation of training samples.
        augment_drop: P of the missing-observation augmentation of training samples (each drops its history
            points at a rate uniform in [0, P], redrawn every epoch; ``ust_bench.data.perturb``); 0: off. Needs
            point-set shards in the generic windowing's form (not NGSIM's lane-box samples).
        train_full_tracks: the training split also targets every other track observed at every step of a window
            (Argoverse: the AGENT is scored, training may use the rest, as HiVT and QCNet do); val/test unchanged.
        seed: seed of shuffling and augmentation.
        map_dir: (datasets whose maps come from ``--map-dir``) the directory of map files. Without it no lane
            table is built and map-based decoders cannot run (the CLI says so and falls back).
        lane_params: candidate-centerline parameters (datasets with maps).
        fold: the cross-validation fold of a dataset with folds (``spec.folds``, e.g. ETH/UCY's ``"eth"``):
            the reader's split rule takes it, and it is part of the cache key. Required by such a dataset.
        final_fit: train on the ``train`` and ``val`` splits together (the final fit, once the recipe and the number
            of epochs were chosen on validation); there is then nothing to validate on, and ``val_dataloader`` is
            empty. The prepared data is the same.
        workers: processes that convert raw sources on ``prepare_data`` (None: every core, ``os.cpu_count()``;
            1: this process only). The prepared data does not depend on it.
        val_raw: a separate validation source (a directory, an archive, files, or a list of them), prepared whole
            as the ``heldout`` split: the official validation split of a dataset whose test futures are withheld
            (Argoverse's ``val`` archive), scored for the reported rows only. ``train`` and ``val`` are still
            the dataset's split of ``raw``, so epochs and checkpoints are chosen without it.

    Sources from more than one origin (two archives or folders in ``raw``, or any ``val_raw``) keep their ids apart:
    each recording is named ``<origin>/<name>``, the origin being the archive's name without its suffix or the
    folder's name, so Argoverse's ``1006.csv`` of the train split and of the validation split are two recordings
    (and two noise keys, two submission entries). The origins are part of the cache key.
    """

    def __init__(
        self,
        entry: DatasetEntry,
        raw: Path | str | list[Path] | None = None,
        data_dir: Path | str | None = None,
        *,
        cache_root: Path | str | None = None,
        params: WindowingParams | None = None,
        batch_size: int = 128,
        num_workers: int = 0,
        augment_rotation: bool = False,
        augment_drop: float = 0.0,
        train_full_tracks: bool = False,
        seed: int = 0,
        map_dir: Path | str | None = None,
        lane_params: LaneParams | None = None,
        fold: str | None = None,
        final_fit: bool = False,
        workers: int | None = None,
        val_raw: Path | str | list[Path] | None = None,
    ) -> None:
        super().__init__()
        if entry.spec.folds and fold not in entry.spec.folds:
            raise ValueError(
                f"{entry.name} is split into folds: give a fold (--fold), one of {list(entry.spec.folds)}; got {fold!r}"
            )
        if fold is not None and not entry.spec.folds:
            raise ValueError(f"{entry.name} has no folds; got fold {fold!r}")
        if raw is None and data_dir is None:
            raise ValueError("give raw files (raw=...) or a prepared directory (data_dir=...)")
        if val_raw is not None and raw is None:
            raise ValueError("--val-raw is prepared beside the training sources: give them with --raw")
        if val_raw and (entry.spec.folds or entry.reader.split_aware):
            raise ValueError(f"{entry.name} holds its scenes out by fold (--fold): it takes no --val-raw")
        if not 0.0 <= augment_drop <= 1.0:
            raise ValueError(f"augment_drop must lie in [0, 1], got {augment_drop}")
        if map_dir is not None and (entry.maps is None or not entry.maps.needs_dir):
            raise ValueError(f"{entry.name} takes no --map-dir (it has no lane maps, or ships them beside the data)")
        self.entry = entry
        self.spec = entry.spec
        self.raw = [as_source(p) for p in raw] if isinstance(raw, list) else (Path(raw) if raw is not None else None)
        self.data_dir = Path(data_dir) if data_dir is not None else None
        self.cache_root = Path(cache_root) if cache_root is not None else paths.cache_root()
        self.params = params if params is not None else entry.store.params(entry.spec, None, False)
        self.batch_size = batch_size
        self.num_workers = num_workers
        self.augment_rotation = augment_rotation
        self.augment_drop = augment_drop
        self.train_full_tracks = train_full_tracks
        self.seed = seed
        self.map_dir = Path(map_dir) if map_dir is not None else None
        self.lane_params = lane_params or LaneParams()
        self.fold = fold
        self.final_fit = final_fit
        self.workers = workers
        self.val_raw = [as_source(p) for p in (val_raw if isinstance(val_raw, list) else [val_raw])] if val_raw else []
        self._origins: dict[Source, str] | None = None
        self._datasets: dict[str, Dataset] = {}
        self._splits: dict[str, list[Path]] | None = None
        self._prepared: Path | None = None
        self._dir: Path | None = None
        self.manifest: dict[str, Any] | None = None

    # --- conversion -------------------------------------------------------------------------------------
    def splits(self) -> dict[str, list[Path]]:
        """Split name -> raw sources; discovered (and stat-ed) once per datamodule: the reader's split of ``raw``,
        and ``heldout`` (the whole of ``val_raw``) when given.

        Raises:
            ValueError: a source in both ``raw`` and ``val_raw``.
        """
        if self._splits is None:
            if self.raw is None:
                raise ValueError("no raw files: this datamodule was built from a prepared directory")
            roots = self.raw if isinstance(self.raw, list) else [self.raw]
            if len({_origin(r) for r in roots}) == 1 and not self.val_raw:
                self._splits = self.entry.reader.splits(self.entry.reader.discover(self.raw), self.fold)
                return self._splits
            labels = _origin_labels([*roots, *self.val_raw])
            found = [(r, self.entry.reader.discover(_one(r))) for r in [*roots, *self.val_raw]]
            origins: dict[Source, str] = {}
            for root, sources in found:
                for src in sources:
                    origins.setdefault(src, labels[_origin(root)])
            train = sort_sources({s for _, sources in found[: len(roots)] for s in sources})
            self._splits = self.entry.reader.splits(train, self.fold)
            if self.val_raw:
                held = sort_sources({s for _, sources in found[len(roots) :] for s in sources})
                both = set(held) & set(train)
                if both:
                    raise ValueError(
                        f"{sort_sources(both)[0]} is in --raw and in --val-raw: keep the validation source apart"
                    )
                self._splits[HELDOUT] = held
            self._origins = origins
        return self._splits

    def origins(self) -> dict[Source, str] | None:
        """Source -> its origin label, when sources come from several origins (their recordings are qualified)."""
        self.splits()
        return self._origins

    def has_maps(self) -> bool:
        """Whether lane tables are built: the dataset has maps and, where they come from ``--map-dir``, one is given."""
        maps = self.entry.maps
        return maps is not None and (not maps.needs_dir or self.map_dir is not None)

    def extra(self) -> dict[str, Any]:
        """Further conversion parameters (part of the cache key): the fold, the origins of sources of several,
        the map files and lane parameters, and whether the training split targets every fully observed track."""
        fold = {} if self.fold is None else {"fold": self.fold}
        if self.raw is not None and self.origins():
            fold["origins"] = sorted(set(self.origins().values()))
        if self.train_full_tracks:
            fold["train_full_tracks"] = True
        if self.entry.maps is None:
            return fold
        if not self.has_maps():
            return fold | {"maps": None}
        maps: Any = "beside-scenarios"
        if self.map_dir is not None:  # the map files themselves (path, size, digest): an edited map is a new cache
            maps = (
                source_identity(sorted(p for p in self.map_dir.iterdir() if p.is_file()))
                if self.map_dir.is_dir()
                else str(self.map_dir)
            )
        return fold | {"maps": maps, "lanes": asdict(self.lane_params)}

    def lanes_hook(self) -> Any:
        """The map hook of the store's ``prepare`` (None without maps)."""
        if not self.has_maps():
            return None
        maps, map_dir = self.entry.maps, self.map_dir
        return maps.hook(self.spec, self.lane_params, lambda rec: maps.map_path(rec, map_dir))

    def resolve_dir(self) -> Path:
        """The prepared directory: given, prepared by this datamodule, or the deterministic cache directory of
        ``raw`` and ``params`` (computed from the sources' identity, so only when not already known)."""
        if self.data_dir is not None:
            return self.data_dir
        if self._prepared is not None:
            return self._prepared
        return self.entry.store.directory(self.cache_root, self.spec, self.params, self.splits(), self.extra())

    def context_option(self) -> float:
        """The context range as the store's ``params`` takes it back (recorded in checkpoints so eval windows alike)."""
        return self.entry.store.context_option(self.params)

    def run_prepare(
        self,
        splits: dict[str, list[Path]] | None = None,
        params: WindowingParams | None = None,
        progress: Progress | None = None,
    ) -> Prepared:
        """Convert (or find cached) the sources; returns (directory, manifest, reused)."""
        return self.entry.store.prepare(
            self.spec,
            self.entry.reader,
            self.splits() if splits is None else splits,
            self.cache_root,
            params if params is not None else self.params,
            progress=progress,
            extra=self.extra(),
            lanes=self.lanes_hook(),
            workers=self.workers,
            **({"origins": self.origins()} if splits is None and self.origins() else {}),
            **({"train_full_tracks": True} if self.train_full_tracks else {}),
        )

    def prepare(self, progress: Progress | None = None) -> Prepared:
        """Prepare ``raw`` with this datamodule's parameters, once: the directory is remembered, so a later
        ``prepare_data``/``setup``/``resolve_dir`` (Lightning calls them again in ``fit``) neither re-stats nor
        re-hashes the raw files."""
        directory, manifest, reused = self.run_prepare(progress=progress)
        self._prepared, self.manifest = directory, manifest
        return directory, manifest, reused

    def prepare_data(self, progress: Progress | None = None) -> None:
        if self.data_dir is not None or self._prepared is not None:
            return
        self.prepare(progress)

    def setup(self, stage: str | None = None) -> None:
        if getattr(self, "_dir", None) is not None and self.manifest is not None:
            return  # already open: Lightning calls setup again for each stage
        directory = self.resolve_dir()
        if not (directory / MANIFEST).is_file():
            raise FileNotFoundError(f"{directory}: not a prepared dataset (no {MANIFEST}); run prepare first")
        manifest = json.loads((directory / MANIFEST).read_text())
        if self.data_dir is not None:  # prepared elsewhere: its windowing must be this datamodule's
            self.entry.store.check_prepared(directory, manifest, self.params)
        self.manifest = manifest
        self._dir = directory

    # --- datasets ---------------------------------------------------------------------------------------
    def has_lanes(self) -> bool:
        """Whether the prepared data carries candidate centerlines (a lane table)."""
        return bool(self.manifest and self.manifest.get("extra", {}).get("lanes"))

    def available_splits(self) -> list[str]:
        assert self.manifest is not None, "call setup() first"
        return [s for s, st in self.manifest["splits"].items() if st["samples"] > 0]

    def train_splits(self) -> list[str]:
        """The prepared splits the ``train`` dataset is made of: ``train``, and ``val`` too for a final fit."""
        assert self.manifest is not None, "call setup() first"
        return [s for s in (("train", "val") if self.final_fit else ("train",)) if s in self.manifest["splits"]]

    def dataset(self, split: str) -> Dataset:
        """The dataset of one split, or of every split for ``"all"`` (batches come from ``__getitems__``)."""
        if split not in self._datasets:
            if split != "all" and split not in self.manifest["splits"]:
                raise KeyError(f"split {split!r} not in {self._dir}; available: {list(self.manifest['splits'])}")
            names = list(self.manifest["splits"]) if split == "all" else [split]
            if split == "train":
                names = self.train_splits()
            ds = self.open_splits(names, augment=self.augment_rotation and split == "train")
            if self.augment_drop > 0 and split == "train":
                if not isinstance(ds, PointSetDataset):
                    raise ValueError(
                        f"{self.entry.name}: augment_drop needs point-set shards; its samples are cut per batch"
                    )
                ds.set_augment_drop(self.augment_drop, self.spec.dt)
            self._datasets[split] = ds
        return self._datasets[split]

    def open_splits(self, names: list[str], augment: bool) -> Dataset:
        """Load prepared splits as one dataset (several for ``"all"``)."""
        return self.entry.store.open(self._dir, names, self.params, self.spec, augment=augment, seed=self.seed)

    def prediction_dataset(self, raw: Path | list[Path]) -> Dataset:
        """Window raw input files into a cached ``test`` split, keeping targets without a future (test input).

        Raises:
            InputError: the input holds no prediction target.
        """
        files = self.entry.reader.discover(raw)
        store = self.entry.store
        directory, manifest, _ = self.run_prepare({"test": files}, store.prediction_params(self.params))
        if manifest["splits"]["test"]["samples"] == 0:
            raise InputError(
                raw if not isinstance(raw, list) else raw[0], None, None, "no prediction target in the input"
            )
        return store.open(directory, ["test"], self.params, self.spec, augment=False, seed=self.seed)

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

    def val_dataloader(self) -> DataLoader | list[Any]:
        return [] if self.final_fit else self.loader("val")  # a final fit trains on val: nothing left to validate

    def test_dataloader(self) -> DataLoader:
        return self.loader("test" if "test" in self.manifest["splits"] else "val")
