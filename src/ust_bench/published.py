"""The paper's published numbers (seed: Tables I-III; also listed in docs/results.md), quoted verbatim.

These are leaderboard/test-set figures from the paper. They are shown beside our measured rows, always marked
"published", and never mixed into our own records.
"""

from __future__ import annotations

from typing import Final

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

#: Table II, Argoverse test set, K = 6: minADE / minFDE (m).
ARGOVERSE_TABLE: Final[dict[str, dict[str, float]]] = {
    "NN+map": {"min_ade": 2.28, "min_fde": 4.80},
    "LSTM+map": {"min_ade": 2.25, "min_fde": 4.67},
    "LSTM+social+map": {"min_ade": 2.46, "min_fde": 4.67},
    "UST": {"min_ade": 1.47, "min_fde": 2.94},
}

#: Table III, NGSIM RMSE (m) at 1..5 s.
NGSIM_TABLE: Final[dict[str, list[float]]] = {
    "CV": [0.73, 1.78, 3.13, 4.78, 6.68],
    "CV-GMM": [0.66, 1.56, 2.75, 4.24, 5.99],
    "GAIL-GRU": [0.69, 1.56, 2.75, 4.24, 5.99],
    "LSTM": [0.68, 1.65, 2.91, 4.46, 6.27],
    "MATF": [0.67, 1.51, 2.51, 3.71, 5.12],
    "CS-LSTM": [0.61, 1.27, 2.09, 3.10, 4.37],
    "S-LSTM": [0.65, 1.31, 2.16, 3.25, 4.55],
    "UST": [0.58, 1.20, 1.96, 2.92, 4.12],
    "UST-180": [0.56, 1.15, 1.82, 2.58, 3.45],
}
