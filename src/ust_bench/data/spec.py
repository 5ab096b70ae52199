"""The ``DatasetSpec`` type and the canonical agent types (paper section IV-A; official protocols in docs/).

Each dataset package defines its own frozen spec (``ust_bench.datasets.<name>.spec``); generic code (windowing,
collation, metrics) reads its lengths and rates from the spec it is given, so no dataset literal lives in it.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from enum import IntEnum
from types import MappingProxyType
from typing import ClassVar, Final

#: The split of a separate validation source (the datamodule's ``val_raw``, the CLI's ``--val-raw``).
HELDOUT: Final[str] = "heldout"


class AgentType(IntEnum):
    """Canonical agent types. The codes equal ApolloScape's, which is the richest typed dataset here."""

    UNKNOWN = 0  # Argoverse 1 gives no class label
    CAR = 1  # ApolloScape "small vehicle", AV2 vehicle, NGSIM auto
    TRUCK = 2  # ApolloScape "big vehicle", AV2 bus, NGSIM truck
    PEDESTRIAN = 3
    CYCLIST = 4  # ApolloScape "motorcyclist/bicyclist", AV2 cyclist/motorcyclist, NGSIM motorcycle
    OTHER = 5  # ApolloScape "others", AV2 static/background/...; context only


NUM_AGENT_TYPES: Final[int] = len(AgentType)

#: A dataset's metric classes, for its per-class and weighted metrics (``ade_<class>``, ``wsade``): class name -> the
#: canonical types the class pools and its weight in the weighted sums. ApolloScape's are the only ones
#: (``datasets/apolloscape/spec.py``).
MetricClasses = Mapping[str, tuple[tuple[int, ...], float]]


@dataclass(frozen=True)
class DatasetSpec:
    """Facts about one dataset's prediction task.

    Attributes:
        name: registry key.
        dt: seconds between steps after any downsampling.
        hist_steps: Th, observed steps including the current one.
        fut_steps: Tf, predicted steps.
        frame_stride: raw frames per step (NGSIM is recorded at 10 Hz and used at 5 Hz, so 2).
        type_map: raw type code -> canonical AgentType.
        target_types: canonical types that may be prediction targets.
        has_types: whether the dataset labels agent types at all (Argoverse 1 does not).
        has_maps: whether lane maps exist for this dataset.
        splits: names of the splits a prepare produces.
        window: "sliding" (every frame of a recording can end a history) or "fixed" (one window per sequence,
            ending at step ``hist_steps - 1``).
        min_future: valid future steps a training target needs.
        context_range: metres; default neighbour range around the target's last position.
        metrics: keys of ``metrics.METRICS`` logged and reported for this dataset.
        primary_metric: selects the best checkpoint (on the validation split).
        folds: names of the dataset's cross-validation folds (ETH/UCY's leave-one-scene-out); a dataset with folds
            is always prepared for one of them (the reader's ``split_files(files, fold)``). Empty: one split.
        num_modes: K of the dataset's best-of-K protocol, the default K of a stochastic decoder (Argoverse 6,
            ETH/UCY's Social-GAN protocol 20).
        metric_classes: the classes of the per-class and weighted metrics (:data:`MetricClasses`); none by default.
            A class attribute, not a field: the prepared data's cache key hashes every field
            (``shards.cache_key``) and the classes do not change the prepared data, so a dataset with classes
            declares them on a subclass of its own (ApolloScape's spec), and every cache key stays what it was.
    """

    name: str
    dt: float
    hist_steps: int
    fut_steps: int
    type_map: dict[int, AgentType]
    target_types: frozenset[int]
    splits: tuple[str, ...]
    window: str = "sliding"
    frame_stride: int = 1
    has_types: bool = True
    has_maps: bool = False
    min_future: int = 1
    context_range: float = 50.0
    metrics: tuple[str, ...] = ("ade", "fde")  # keys of metrics.METRICS logged and reported for this dataset
    primary_metric: str = "ade"  # selects the best checkpoint (on the validation split)
    folds: tuple[str, ...] = ()
    num_modes: int = 6  # argoverse-api's leaderboard K, the Forecaster's default
    metric_classes: ClassVar[MetricClasses] = MappingProxyType({})
