"""ApolloScape trajectory: the dataset's facts (dataset-api ``trajectory_prediction/readme.md``)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar, Final

from ust_bench.data.entry import Column, PaperTable
from ust_bench.data.spec import AgentType, DatasetSpec, MetricClasses

#: The leaderboard's metric classes (dataset-api ``trajectory_prediction/evaluation.py``, paper section IV-A): class
#: name -> the canonical types it pools and its weight in WSADE / WSFDE. "Vehicle" pools small (1) and big (2)
#: vehicles; "others" (5) belong to no class and are never scored.
METRIC_CLASSES: Final[MetricClasses] = {
    "vehicle": ((AgentType.CAR, AgentType.TRUCK), 0.20),
    "pedestrian": ((AgentType.PEDESTRIAN,), 0.58),
    "bicycle": ((AgentType.CYCLIST,), 0.22),
}


@dataclass(frozen=True)
class ApolloScapeSpec(DatasetSpec):
    """ApolloScape's :class:`DatasetSpec`: the generic facts plus the leaderboard's metric classes (a class attribute,
    so the cache key of the prepared data, which hashes the fields, is that of a plain spec)."""

    metric_classes: ClassVar[MetricClasses] = METRIC_CLASSES


APOLLOSCAPE: Final = ApolloScapeSpec(
    name="apolloscape",
    dt=0.5,  # 2 Hz (dataset-api readme)
    hist_steps=6,  # 3 s observed
    fut_steps=6,  # 3 s predicted
    type_map={1: AgentType.CAR, 2: AgentType.TRUCK, 3: AgentType.PEDESTRIAN, 4: AgentType.CYCLIST, 5: AgentType.OTHER},
    target_types=frozenset({1, 2, 3, 4}),  # type 5 is context only; the evaluator skips it
    splits=("train", "val"),
    window="sliding",
    min_future=6,  # train/val targets need the full 3 s future, as the leaderboard scores all 6 frames
    context_range=50.0,
    metrics=("wsade", "wsfde", *(f"{m}_{c}" for m in ("ade", "fde") for c in METRIC_CLASSES)),
    primary_metric="wsade",  # the leaderboard's ranking metric
)

#: Table I, ApolloScape test set (public leaderboard): ADE/FDE per class and weighted sums, metres.
APOLLOSCAPE_TABLE: Final[dict[str, dict[str, float]]] = {
    "StarNet": {
        "ade_vehicle": 2.38, "ade_pedestrian": 0.78, "ade_bicycle": 1.86, "wsade": 1.34,
        "fde_vehicle": 4.28, "fde_pedestrian": 1.51, "fde_bicycle": 3.46, "wsfde": 2.49,
    },
    "TrafficPredict": {
        "ade_vehicle": 7.94, "ade_pedestrian": 7.18, "ade_bicycle": 12.88, "wsade": 8.58,
        "fde_vehicle": 12.77, "fde_pedestrian": 11.12, "fde_bicycle": 22.79, "wsfde": 24.22,
    },
    "LSTM": {
        "ade_vehicle": 2.88, "ade_pedestrian": 0.94, "ade_bicycle": 2.09, "wsade": 1.58,
        "fde_vehicle": 5.25, "fde_pedestrian": 1.84, "fde_bicycle": 3.87, "wsfde": 2.97,
    },
    "CV": {
        "ade_vehicle": 2.59, "ade_pedestrian": 0.81, "ade_bicycle": 2.17, "wsade": 1.47,
        "fde_vehicle": 4.64, "fde_pedestrian": 1.58, "fde_bicycle": 4.02, "wsfde": 2.73,
    },
    "UST": {
        "ade_vehicle": 2.10, "ade_pedestrian": 0.75, "ade_bicycle": 1.77, "wsade": 1.24,
        "fde_vehicle": 3.65, "fde_pedestrian": 1.44, "fde_bicycle": 3.14, "wsfde": 2.25,
    },
}  # fmt: skip

#: Table I as ``table`` shows it: the published rows above, ours below, per-class ADE and WSADE, then FDE and WSFDE.
PAPER_TABLE: Final = PaperTable(
    title="Table I - ApolloScape trajectory (m); published rows are the paper's test leaderboard",
    columns=(
        Column("ADE veh", "ade_vehicle"),
        Column("ADE ped", "ade_pedestrian"),
        Column("ADE bic", "ade_bicycle"),
        Column("WSADE", "wsade"),
        Column("FDE veh", "fde_vehicle"),
        Column("FDE ped", "fde_pedestrian"),
        Column("FDE bic", "fde_bicycle"),
        Column("WSFDE", "wsfde"),
    ),
    published=APOLLOSCAPE_TABLE,
    published_source="published: test leaderboard",
)
