"""Argoverse 1 and 2 motion forecasting: the datasets' facts (argoverse-api, av2-api)."""

from __future__ import annotations

from typing import Final

from ust_bench.data.entry import Column, PaperTable
from ust_bench.data.spec import AgentType, DatasetSpec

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

#: Table II, Argoverse test set, K = 6: minADE / minFDE (m).
ARGOVERSE_TABLE: Final[dict[str, dict[str, float]]] = {
    "NN+map": {"min_ade": 2.28, "min_fde": 4.80},
    "LSTM+map": {"min_ade": 2.25, "min_fde": 4.67},
    "LSTM+social+map": {"min_ade": 2.46, "min_fde": 4.67},
    "UST": {"min_ade": 1.47, "min_fde": 2.94},
}

#: Table II as ``table`` shows it (Argoverse 1 and 2): the paper gives no miss rate and no top-1 errors ("-").
PAPER_TABLE: Final = PaperTable(
    title="Table II - Argoverse, minimum over K = 6 (m); published rows are the paper's test set",
    columns=(
        Column("minADE", "min_ade"),
        Column("minFDE", "min_fde"),
        Column("miss rate", "miss_rate"),
        Column("ADE (K=1)", "ade"),
        Column("FDE (K=1)", "fde"),
    ),
    published=ARGOVERSE_TABLE,
    published_source="published: test",
)
