"""The canonical point-set representation and its parquet schema (paper section III-A, "Input Representation").

The paper represents a scene as a set of points ``p = {x, y, vx, vy, type, t, id}``, one per observed
(agent, time step). Every dataset reader emits canonical observation rows (metres, seconds); generic windowing
code (``windows.py``) turns them into one *sample* per (target agent, window), and each sample is stored as one
parquet row holding its points as a flat list column. A batch of packed points can then be gathered with one
``np.repeat``/``arange`` over the list offsets, with no per-row Python.

All coordinates in a sample are in the **target frame**: translated so that the target's last observed position
is the origin and, when ``align_heading`` is on, rotated so that +x is the target's heading (see
docs/datasets.md). Times are relative to the last observed time, so ``t <= 0`` for points and ``t > 0`` for the
future.
"""

from __future__ import annotations

from typing import Final

import pyarrow as pa

#: Bump on any change of the columns below or of their meaning; cache directories are keyed by it.
SCHEMA_VERSION: Final[int] = 1

#: Per-point features, in the order they are stored in the flat ``points`` list column.
POINT_FIELDS: Final[tuple[str, ...]] = (
    "x",  # m, target frame
    "y",  # m, target frame
    "vx",  # m/s, finite difference of observed positions; 0 where has_vel == 0
    "vy",  # m/s
    "t",  # s, relative to the target's last observed time (<= 0)
    "type",  # canonical AgentType code (float-encoded int)
    "is_target",  # 1.0 for the target agent's own points, 0.0 for neighbours (the paper's binary ``id``)
    "has_vel",  # 1.0 where the velocity could be computed, 0.0 where the neighbouring frame was missing
)
NUM_POINT_FIELDS: Final[int] = len(POINT_FIELDS)
F_X, F_Y, F_VX, F_VY, F_T, F_TYPE, F_IS_TARGET, F_HAS_VEL = range(NUM_POINT_FIELDS)


def sample_schema(hist_steps: int, fut_steps: int) -> pa.Schema:
    """The parquet schema of one shard: one row per sample.

    Args:
        hist_steps: Th, number of observed steps (including the current one).
        fut_steps: Tf, number of predicted steps.

    Returns:
        The schema; fixed-size columns carry their length so readers can reshape without per-row work.
    """
    f32, f64 = pa.float32(), pa.float64()
    fields = [
        pa.field("sample_id", pa.int64(), nullable=False, metadata={"doc": "row number within the split"}),
        pa.field("recording", pa.string(), nullable=False, metadata={"doc": "source recording (file stem)"}),
        pa.field("track_id", pa.int64(), nullable=False, metadata={"doc": "target's id in the raw file"}),
        pa.field("frame", pa.int64(), nullable=False, metadata={"doc": "raw frame id of the last observed step"}),
        pa.field("agent_type", pa.int8(), nullable=False, metadata={"doc": "target's canonical AgentType"}),
        pa.field("raw_type", pa.int16(), nullable=False, metadata={"doc": "target's type code in the raw file"}),
        pa.field("origin_x", f64, nullable=False, metadata={"doc": "m, world x of the target frame origin"}),
        pa.field("origin_y", f64, nullable=False, metadata={"doc": "m, world y of the target frame origin"}),
        pa.field("heading", f32, nullable=False, metadata={"doc": "rad, world rotation of the target frame"}),
        pa.field("t0", f64, nullable=False, metadata={"doc": "s, absolute time of the last observed step"}),
        pa.field("num_points", pa.int32(), nullable=False, metadata={"doc": "P_i, points in this sample"}),
        pa.field(
            "points",
            pa.list_(f32),
            nullable=False,
            metadata={"doc": f"P_i x {NUM_POINT_FIELDS} row-major, fields {','.join(POINT_FIELDS)}"},
        ),
        pa.field("hist", pa.list_(f32, 2 * hist_steps), nullable=False, metadata={"doc": "m, [Th, 2] target"}),
        pa.field("hist_mask", pa.list_(pa.bool_(), hist_steps), nullable=False, metadata={"doc": "[Th] observed"}),
        pa.field("fut", pa.list_(f32, 2 * fut_steps), nullable=False, metadata={"doc": "m, [Tf, 2]; 0 if masked"}),
        pa.field("fut_mask", pa.list_(pa.bool_(), fut_steps), nullable=False, metadata={"doc": "[Tf] valid"}),
    ]
    return pa.schema(fields, metadata={"schema_version": str(SCHEMA_VERSION)})
