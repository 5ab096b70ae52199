"""Dataset facts, one frozen ``DatasetSpec`` per dataset (paper section IV-A; official protocols in docs/).

Generic code (windowing, collation, metrics) reads its lengths and rates from here; no dataset literals live
elsewhere.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum
from typing import Final


class AgentType(IntEnum):
    """Canonical agent types. The codes equal ApolloScape's, which is the richest typed dataset here."""

    UNKNOWN = 0  # Argoverse 1 gives no class label
    CAR = 1  # ApolloScape "small vehicle", AV2 vehicle, NGSIM auto
    TRUCK = 2  # ApolloScape "big vehicle", AV2 bus, NGSIM truck
    PEDESTRIAN = 3
    CYCLIST = 4  # ApolloScape "motorcyclist/bicyclist", AV2 cyclist/motorcyclist, NGSIM motorcycle
    OTHER = 5  # ApolloScape "others", AV2 static/background/...; context only


NUM_AGENT_TYPES: Final[int] = len(AgentType)

#: Metric classes of the ApolloScape leaderboard: class name -> canonical types it pools, and its weight.
METRIC_CLASSES: Final[dict[str, tuple[tuple[int, ...], float]]] = {
    "vehicle": ((AgentType.CAR, AgentType.TRUCK), 0.20),
    "pedestrian": ((AgentType.PEDESTRIAN,), 0.58),
    "bicycle": ((AgentType.CYCLIST,), 0.22),
}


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


#: AV1 raw type code: the CSV has no class label (OBJECT_TYPE is a role: AGENT/AV/OTHERS), so one code for all.
AV1_RAW_TYPE: Final[int] = 0

ARGOVERSE1: Final = DatasetSpec(
    name="argoverse",
    dt=0.1,  # 10 Hz (argoverse-api README)
    hist_steps=20,  # 2 s observed
    fut_steps=30,  # 3 s predicted
    type_map={AV1_RAW_TYPE: AgentType.UNKNOWN},
    target_types=frozenset({AV1_RAW_TYPE}),  # unused: the reader names the AGENT track in Recording.targets
    splits=("train", "val"),
    window="fixed",  # one window per sequence, ending at step 19
    has_types=False,  # the type feature is absent, as in the paper
    has_maps=True,  # city vector maps (hd_maps.tar.gz); not stored in this repository's data
    min_future=30,  # train/val need the full 3 s: the leaderboard scores all 30 steps
    # m; covers ~2 s of travel at highway speed both ways, and the map features of the official baseline use a
    # similar bubble (50 m max search radius for centerlines).
    context_range=50.0,
    metrics=("min_ade", "min_fde", "miss_rate", "ade", "fde"),  # K = 6 and K = 1 (most likely mode)
    primary_metric="min_fde",
)

#: AV2 raw code -> canonical type. Buses pool with ApolloScape's "big vehicle"; riders with cyclists.
AV2_TYPE_MAP: Final[dict[int, AgentType]] = {
    0: AgentType.CAR,
    1: AgentType.PEDESTRIAN,
    2: AgentType.CYCLIST,
    3: AgentType.CYCLIST,
    4: AgentType.TRUCK,
    5: AgentType.OTHER,
    6: AgentType.OTHER,
    7: AgentType.OTHER,
    8: AgentType.OTHER,
    9: AgentType.OTHER,
}

ARGOVERSE2: Final = DatasetSpec(
    name="argoverse2",
    dt=0.1,  # 10 Hz (av2-api constants.py)
    hist_steps=50,  # 5 s observed
    fut_steps=60,  # 6 s predicted
    type_map=dict(AV2_TYPE_MAP),
    target_types=frozenset({0, 1, 2, 3, 4}),  # dynamic types; the reader names the focal track explicitly
    splits=("train", "val"),
    window="fixed",  # one window per scenario, ending at timestep 49
    has_types=True,
    has_maps=True,  # log_map_archive_*.json beside every scenario
    min_future=60,  # the focal track is scored over the full 6 s
    context_range=50.0,  # m, as for Argoverse 1
    metrics=("min_ade", "min_fde", "miss_rate", "ade", "fde"),
    primary_metric="min_fde",
)


#: NGSIM US-101 / I-80 under the conv-social-pooling protocol (data/ngsim.py states every choice).
NGSIM: Final = DatasetSpec(
    name="ngsim",
    dt=0.2,  # 0.2 s: 10 Hz downsampled by 2, as conv-social-pooling's d_s=2
    hist_steps=16,  # 16: t-30..t every 2nd frame, t included
    fut_steps=25,  # 25: t+2..t+50 every 2nd frame
    # v_Class -> canonical type. NGSIM's "auto" includes vans and pick-ups; "truck" includes buses.
    type_map={1: AgentType.CYCLIST, 2: AgentType.CAR, 3: AgentType.TRUCK},
    target_types=frozenset({1, 2, 3}),  # the reference predicts every vehicle, whatever its class
    splits=("train", "val", "test"),
    window="sliding",  # every frame that passes the sample rule ends a history
    frame_stride=2,
    has_types=True,
    has_maps=False,
    min_future=1,  # the reference keeps a sample with one future frame (last frame > t + 1); the rest is masked
    context_range=27.432,  # 27.432 m: CS-LSTM's +-90 ft longitudinal window (UST); UST-180 doubles it
    metrics=("rmse",),  # per-step RMSE pooled over the set (metrics.RMSEPerStep), reported at 1-5 s
    primary_metric="rmse_25",  # RMSE at 5 s (step 25) selects checkpoints; the forecaster logs rmse_1..rmse_25
)


SPECS: Final[dict[str, DatasetSpec]] = {s.name: s for s in (APOLLOSCAPE, ARGOVERSE1, ARGOVERSE2, NGSIM)}
