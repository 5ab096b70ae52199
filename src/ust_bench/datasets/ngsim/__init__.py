"""NGSIM US-101 / I-80 under the conv-social-pooling protocol (paper Table III): 16 history and 25 future steps
at 5 Hz, split by vehicle id within each file, UST's Lane_ID-box context (``--context-range`` in feet: 90 for UST,
180 for UST-180).

Everything that knows NGSIM's format lives in this folder: ``reader.py`` (the raw trajectory text, feet to
metres once), ``highway.py`` (windowing in Lane_ID boxes), ``store.py`` (the lazily cut prepared form),
``synthetic.py`` (the embedded default's writer) and ``spec.py`` (the protocol's facts and Table III as data).
This module builds the registry entry and imports nothing heavy.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from ust_bench.data.entry import DatasetEntry, Lazy, Leaderboard, PreparedStore, Reader, WindowingParams
from ust_bench.data.spec import HELDOUT, DatasetSpec
from ust_bench.datasets.ngsim.spec import CONTEXT_FT, NGSIM, PAPER_TABLE

_READER = "ust_bench.datasets.ngsim.reader"
_STORE = "ust_bench.datasets.ngsim.store"


class HighwayStore(PreparedStore):
    """NGSIM's prepared form (:mod:`ust_bench.datasets.ngsim.store`): recordings and a sample index, windowed per
    batch with the params' Lane_ID box, so UST and UST-180 share one prepared directory.

    ``--context-range`` is in feet, the protocol's unit. The split is by vehicle id within each file, so the reader's
    split rule puts every file under one key, and this store parses the files itself (with each file's protocol
    dataset id), with Arrow's threads, or its text blocks on ``workers`` processes; the reader's ``read`` is None.
    """

    layout = "highway-recordings"
    stores_points = False
    context_unit = "ft"

    def params(
        self, spec: DatasetSpec, context_range: float | None, align_heading: bool, max_neighbours: int | None = None
    ) -> WindowingParams:
        from ust_bench.datasets.ngsim.highway import HighwayWindowParams

        if max_neighbours is not None:
            raise ValueError("ngsim: --max-neighbours is not part of the protocol (its context is a lane box)")
        if align_heading:
            raise ValueError("ngsim: --align-heading is not part of the protocol (x is lateral, y longitudinal)")
        return HighwayWindowParams(context_range_ft=CONTEXT_FT if context_range is None else context_range)

    def context_option(self, params: WindowingParams) -> float:
        return float(params.context_range_ft)

    def default_context(self, spec: DatasetSpec) -> float:
        return CONTEXT_FT

    @staticmethod
    def _files(splits: dict[str, list[Any]]) -> list[Any]:
        return Lazy("ust_bench.data.archives", "sort_sources")({p for paths in splits.values() for p in paths})

    def directory(
        self,
        cache_root: Path,
        spec: DatasetSpec,
        params: WindowingParams,
        splits: dict[str, list[Path]],
        extra: dict[str, Any],
    ) -> Path:
        return Lazy(_STORE, "highway_cache_dir")(cache_root, self._files(splits), params, spec)

    def prepare(
        self,
        spec: DatasetSpec,
        reader: Reader,
        splits: dict[str, list[Path]],
        cache_root: Path,
        params: WindowingParams,
        *,
        progress: Any = None,
        extra: dict[str, Any] | None = None,
        lanes: Any = None,
        workers: int | None = None,
        origins: Any = None,
    ) -> tuple[Path, dict[str, Any], bool]:
        from ust_bench.datasets.ngsim.store import prepare_highway

        if origins or HELDOUT in splits:
            raise ValueError("ngsim splits its recordings by time, not by file: give one --raw origin, no --val-raw")

        return prepare_highway(self._files(splits), cache_root, params, spec=spec, progress=progress, workers=workers)

    def open(
        self, directory: Path, names: list[str], params: WindowingParams, spec: DatasetSpec, *, augment: bool, seed: int
    ):
        from ust_bench.datasets.ngsim.store import HighwaySampleDataset, read_highway_split

        splits = [read_highway_split(directory, s) for s in names]
        return HighwaySampleDataset(splits, params, spec=spec, augment_rotation=augment, seed=seed)


ENTRY = DatasetEntry(
    spec=NGSIM,
    reader=Reader(Lazy(_READER, "discover"), Lazy(_READER, "split_files"), None),
    store=HighwayStore(),
    leaderboard=Leaderboard(table=PAPER_TABLE),
    display="NGSIM US-101 / I-80: 5 Hz, 3 s observed, 5 s predicted, RMSE at 1-5 s (Table III)",
)
