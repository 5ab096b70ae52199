"""Decoder registry (paper section III-C): name -> class, all following :mod:`ust_bench.models.decoders.base`.

A new decoder is one file plus one line in :data:`ust_bench.registry.DECODERS`; the
parametrised tests in ``tests/test_decoders.py`` then cover it with no new test code.
"""

from __future__ import annotations

from typing import Any, Final

from ust_bench import registry
from ust_bench.models.decoders.base import Decoder, Prediction
from ust_bench.models.decoders.centerline import CenterlineDecoder
from ust_bench.models.decoders.lstm import LSTMDecoder
from ust_bench.models.decoders.variety import VarietyDecoder

#: Name -> class, resolved from :data:`ust_bench.registry.DECODERS` (the names' one home).
DECODERS: Final[dict[str, type[Decoder]]] = {name: registry.resolve(path) for name, path in registry.DECODERS.items()}


def build_decoder(name: str, context_dim: int, hist_steps: int, fut_steps: int, **kw: Any) -> Decoder:
    """Instantiate a registered decoder.

    Args:
        name: a key of :data:`DECODERS`.
        context_dim: D, encoder context width.
        hist_steps: Th.
        fut_steps: Tf.
        **kw: the decoder's own hyper-parameters.

    Returns:
        The decoder.

    Raises:
        ValueError: for an unknown name, listing the valid ones.
    """
    if name not in DECODERS:
        raise ValueError(f"unknown decoder {name!r}; valid decoders: {sorted(DECODERS)}")
    return DECODERS[name](context_dim, hist_steps, fut_steps, **kw)


__all__ = ["DECODERS", "CenterlineDecoder", "Decoder", "LSTMDecoder", "Prediction", "VarietyDecoder", "build_decoder"]
