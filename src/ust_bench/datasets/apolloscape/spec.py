"""ApolloScape trajectory: the dataset's facts (dataset-api ``trajectory_prediction/readme.md``)."""

from __future__ import annotations

from typing import Final

from ust_bench.data.spec import AgentType, DatasetSpec

APOLLOSCAPE: Final = DatasetSpec(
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
    metrics=("wsade", "wsfde", *(f"{m}_{c}" for m in ("ade", "fde") for c in ("vehicle", "pedestrian", "bicycle"))),
    primary_metric="wsade",  # the leaderboard's ranking metric
)
