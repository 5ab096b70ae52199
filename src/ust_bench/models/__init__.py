"""Model code (paper section III): the UST encoder, the decoders, the baselines. No Lightning, no dataset readers.

`UST` (models/ust.py) is the plain ``nn.Module`` pair (encoder, decoder) that the LightningModule wraps and that
``benchmarks/train_throughput.py`` trains in a bare torch loop.
"""

from __future__ import annotations

from ust_bench.models.baselines import BASELINES, build_baseline
from ust_bench.models.decoders import DECODERS, Prediction, build_decoder
from ust_bench.models.encoder import USTEncoder
from ust_bench.models.ust import UST, build_ust

__all__ = ["BASELINES", "DECODERS", "UST", "Prediction", "USTEncoder", "build_baseline", "build_decoder", "build_ust"]
