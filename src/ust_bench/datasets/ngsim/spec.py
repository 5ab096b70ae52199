"""NGSIM US-101 / I-80 under the conv-social-pooling protocol: the dataset's facts."""

from __future__ import annotations

from typing import Final

from ust_bench.data.entry import Column, PaperTable
from ust_bench.data.spec import AgentType, DatasetSpec

#: NGSIM records positions in feet; the reader converts them to metres, once.
FEET_TO_M: Final[float] = 0.3048
#: UST's context box: CS-LSTM's +-90 ft longitudinal grid (paper Table III "UST"); UST-180 doubles it. The protocol
#: states it in feet, so ``--context-range`` takes feet for NGSIM.
CONTEXT_FT: Final[float] = 90.0
#: conv-social-pooling reports RMSE at 1..5 s; at 5 Hz those are the 1-based output steps 5, 10, 15, 20, 25.
REPORT_STEPS: Final[tuple[int, ...]] = (5, 10, 15, 20, 25)

#: NGSIM US-101 / I-80 under the conv-social-pooling protocol (datasets/ngsim/reader.py states every choice).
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
    context_range=CONTEXT_FT * FEET_TO_M,  # 27.432 m; the Lane_ID box of datasets/ngsim/highway.py uses the feet
    metrics=("rmse",),  # per-step RMSE pooled over the set (metrics.RMSEPerStep), reported at 1-5 s
    primary_metric="rmse_25",  # RMSE at 5 s (step 25) selects checkpoints; the forecaster logs rmse_1..rmse_25
)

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

#: Table III as ``table`` shows it: RMSE at the whole seconds (the steps of ``REPORT_STEPS``) of the per-step metric.
PAPER_TABLE: Final = PaperTable(
    title="Table III - NGSIM RMSE (m); published rows are the paper's; ours state their data",
    columns=tuple(Column(f"{i} s", "rmse", step) for i, step in enumerate(REPORT_STEPS, start=1)),
    published={
        name: {f"rmse_{s}": v for s, v in zip(REPORT_STEPS, row, strict=True)} for name, row in NGSIM_TABLE.items()
    },
    published_source="published",
)
