"""The point-set store: every dataset whose point sets are fixed at prepare time (ApolloScape, Argoverse).

Raw sources -> :func:`ust_bench.data.shards.prepare` (parquet point-set shards, cached and atomic) ->
:class:`ust_bench.data.dataset.PointSetDataset`. The interface it implements is
:class:`ust_bench.data.entry.PreparedStore`; NGSIM's lazily cut store implements the same one.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import Any

from ust_bench.data.entry import Prepared, PreparedStore, Progress, Reader, WindowingParams
from ust_bench.data.spec import DatasetSpec

#: The windowing settings a checkpoint records (``bench.runner.recorded_windowing``), which a prepared directory
#: must share with the model scored on it.
WINDOWING_FIELDS: tuple[str, ...] = ("context_range", "align_heading", "max_neighbours")


class PointSetStore(PreparedStore):
    """Parquet point-set shards (``data/shards.py``), windowed with :class:`~ust_bench.data.windows.WindowParams`."""

    layout = "point-sets"

    def params(
        self, spec: DatasetSpec, context_range: float | None, align_heading: bool, max_neighbours: int | None = None
    ) -> WindowingParams:
        from ust_bench.data.windows import WindowParams

        if max_neighbours is not None and max_neighbours < 0:
            raise ValueError(f"max_neighbours must be >= 0, got {max_neighbours}")
        return WindowParams(
            context_range=spec.context_range if context_range is None else context_range,
            align_heading=align_heading,
            max_neighbours=max_neighbours,
        )

    def context_option(self, params: WindowingParams) -> float:
        return float(params.context_range)

    def default_context(self, spec: DatasetSpec) -> float:
        return float(spec.context_range)

    def check_prepared(self, directory: Path, manifest: dict[str, Any], params: WindowingParams) -> None:
        recorded = manifest.get("params")
        if recorded is None:
            return
        for name in WINDOWING_FIELDS:
            have, want = recorded.get(name), getattr(params, name)  # max_neighbours is left out when None
            if have != want:
                raise ValueError(
                    f"{directory}: prepared with {name}={have!r}, but the model needs {name}={want!r} (its training "
                    "windowing): give the raw files (--raw) so that they are windowed alike"
                )

    def directory(
        self,
        cache_root: Path,
        spec: DatasetSpec,
        params: WindowingParams,
        splits: dict[str, list[Path]],
        extra: dict[str, Any],
    ) -> Path:
        from ust_bench.data.shards import cache_dir, cache_key

        return cache_dir(cache_root, spec, cache_key(spec, params, splits, extra))

    def prepare(
        self,
        spec: DatasetSpec,
        reader: Reader,
        splits: dict[str, list[Path]],
        cache_root: Path,
        params: WindowingParams,
        *,
        progress: Progress | None = None,
        extra: dict[str, Any] | None = None,
        lanes: Any = None,
        workers: int | None = None,
        train_full_tracks: bool = False,
        origins: Any = None,
    ) -> Prepared:
        from ust_bench.data.shards import prepare

        if reader.read is None:
            raise TypeError(f"{spec.name}: a point-set store needs a reader with a read function")
        return prepare(
            spec,
            reader.read,
            splits,
            cache_root,
            params,
            progress=progress,
            extra=extra,
            lanes=lanes,
            split_aware=reader.split_aware,
            workers=workers,
            train_full_tracks=train_full_tracks,
            read_many=reader.read_many,
            origins=origins,
        )

    def open(
        self, directory: Path, names: list[str], params: WindowingParams, spec: DatasetSpec, *, augment: bool, seed: int
    ):
        from ust_bench.data.dataset import PointSetDataset
        from ust_bench.data.shards import concat_splits, read_split

        if len(names) == 1:
            return PointSetDataset(directory / names[0], augment_rotation=augment, seed=seed)
        data = concat_splits([read_split(directory / s) for s in names])
        return PointSetDataset(data, augment_rotation=augment, seed=seed)  # augmented too: a final fit's train+val

    def prediction_params(self, params: WindowingParams) -> WindowingParams:
        """Test input keeps targets without a future, and histories need not span the whole window."""
        return replace(params, min_future=0, full_history_span=False)


#: The one instance every point-set dataset shares.
POINT_SETS = PointSetStore()
