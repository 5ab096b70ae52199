"""The names of the model-side registries, importable without torch: the CLI builds its Enums from these at start-up.

Each registry keeps one home: the names (and where each class lives) are here, and the registries of classes
(``models.decoders.DECODERS``, ``models.baselines.BASELINES``, ``metrics.METRICS``) are resolved from them, so the CLI
cannot drift from the code. Dataset names come from ``ust_bench.datasets.DATASETS``, which is light too.
"""

from __future__ import annotations

import importlib
from typing import Any, Final

from ust_bench.datasets.apolloscape.spec import METRIC_CLASSES

#: Decoder name -> "module:Class" (paper section III-C; the contract is ``models/decoders/base.py``).
DECODERS: Final[dict[str, str]] = {
    "lstm": "ust_bench.models.decoders.lstm:LSTMDecoder",  # deterministic, K = 1, masked L2
    "variety": "ust_bench.models.decoders.variety:VarietyDecoder",  # noise-injected, K samples, best-of-K loss
    "centerline": "ust_bench.models.decoders.centerline:CenterlineDecoder",  # one mode per candidate centerline
}

#: Baseline name -> ("module:Class", trainable).
BASELINES: Final[dict[str, tuple[str, bool]]] = {
    "cv": ("ust_bench.models.baselines:ConstantVelocity", False),  # last two observed points; the default CV
    "cv_mean": ("ust_bench.models.baselines:MeanVelocity", False),  # Argoverse's official CV: mean displacement
    "linear": ("ust_bench.models.baselines:LeastSquaresLine", False),  # Social-GAN's Linear: least-squares line
    "cv_kf": ("ust_bench.models.baselines:KalmanCV", False),  # the paper's Kalman reading, untuned noise
    "lstm": ("ust_bench.models.baselines:HistoryLSTM", True),  # no social context
    "nn_map": ("ust_bench.models.map_baselines:NNMap", False),  # k-NN in the centerlines' frames (needs fit)
    "lstm_map": ("ust_bench.models.map_baselines:LSTMMap", True),  # history-only LSTM in the centerlines' frames
}

#: Formats of ``ust-bench export`` (``models/export.py``): TorchScript runs with torch alone, ONNX with onnxruntime.
EXPORT_FORMATS: Final[tuple[str, ...]] = ("torchscript", "onnx")

#: Networks the LightningModule trains: UST itself, or a trainable baseline.
NETWORKS: Final[tuple[str, ...]] = ("ust", *(k for k, (_, trainable) in BASELINES.items() if trainable))

#: Output parameterisations of the LSTM decoders (``models/decoders/lstm.py``).
DEC_OUTPUTS: Final[tuple[str, ...]] = ("displacement", "residual", "position")

#: Learning-rate schedules of ``Forecaster.configure_optimizers``.
SCHEDULES: Final[tuple[str, ...]] = ("constant", "cosine")

#: Metric names of ``metrics.METRICS`` (each maps to one torchmetrics factory there).
METRICS: Final[tuple[str, ...]] = (
    "ade",
    "fde",
    *(f"ade_{c}" for c in METRIC_CLASSES),
    *(f"fde_{c}" for c in METRIC_CLASSES),
    "wsade",
    "wsfde",
    "min_ade",
    "min_fde",
    "miss_rate",
    "rmse",
    "min_ade_20",  # Social-GAN best of 20, chosen per window (ETH/UCY)
    "min_fde_20",
    "min_ade_20_ped",  # best of 20 chosen per pedestrian (the papers after Social-GAN)
    "min_fde_20_ped",
    "windows",  # distinct windows scored (a count, reported beside them)
)


def resolve(path: str) -> Any:
    """Import ``"module:attr"`` and return the attribute."""
    module, _, attr = path.partition(":")
    return getattr(importlib.import_module(module), attr)
