"""Map-derived sample data, format-free: candidate lane centerlines per sample, stored in their own parquet table.

A dataset with lane maps computes, for every sample, candidate centerlines (Argoverse: the official baseline's
approach, :mod:`ust_bench.datasets.argoverse.centerlines`) resampled to ``S`` points equally spaced in arc length
and expressed in the sample's target frame. The *oracle* centerline is the baseline's training-mode candidate, ranked
with the whole trajectory (history and future); it is the "most likely centerline" the paper trains in.

Table ``<split>/lanes-NNNNN.parquet`` (one row per sample, in the same order and part as the samples):

| column | meaning |
| --- | --- |
| ``sample_id`` | the sample it belongs to |
| ``num_lanes`` | L_i <= L candidates found (0 when no lane lies within the search radius) |
| ``lanes`` | [L, S, 2] float32, target frame, best candidate first; zeros beyond ``num_lanes`` |
| ``oracle`` | [S, 2] float32 oracle centerline in the target frame (zeros when ``has_oracle`` is false) |
| ``has_oracle`` | whether a future existed to rank with (train/val), or a lane at all |
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Final

import numpy as np
import pyarrow as pa

LANE_TABLE_PREFIX: Final[str] = "lanes"


@dataclass(frozen=True)
class LaneParams:
    """Candidate-centerline parameters (part of the cache key)."""

    max_candidates: int = 6  # L: K = 6 modes, one per candidate (the leaderboard's K)
    samples: int = 40  # S: points per resampled centerline


def lane_schema(params: LaneParams) -> pa.Schema:
    n = params.max_candidates * params.samples * 2
    return pa.schema(
        [
            pa.field("sample_id", pa.int64(), nullable=False),
            pa.field("num_lanes", pa.int8(), nullable=False),
            pa.field("lanes", pa.list_(pa.float32(), n), nullable=False),
            pa.field("oracle", pa.list_(pa.float32(), params.samples * 2), nullable=False),
            pa.field("has_oracle", pa.bool_(), nullable=False),
        ]
    )


@dataclass
class LaneArrays:
    """One split's lane table in memory."""

    lanes: np.ndarray  # [N, L, S, 2] float32
    num_lanes: np.ndarray  # [N] int64
    oracle: np.ndarray  # [N, S, 2] float32
    has_oracle: np.ndarray  # [N] bool


def read_lane_table(tables: list[pa.Table]) -> LaneArrays:
    table = pa.concat_tables(tables)
    n = table.num_rows
    lanes_t = table.schema.field("lanes").type
    oracle_t = table.schema.field("oracle").type
    s = oracle_t.list_size // 2
    L = lanes_t.list_size // (2 * s)  # noqa: N806
    flat = table.column("lanes").combine_chunks().flatten().to_numpy(zero_copy_only=False)
    ofl = table.column("oracle").combine_chunks().flatten().to_numpy(zero_copy_only=False)
    return LaneArrays(
        lanes=flat.reshape(n, L, s, 2),
        num_lanes=table.column("num_lanes").to_numpy().astype(np.int64),
        oracle=ofl.reshape(n, s, 2),
        has_oracle=table.column("has_oracle").to_numpy(zero_copy_only=False).astype(bool),
    )
