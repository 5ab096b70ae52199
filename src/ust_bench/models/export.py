"""UST as one module on plain tensors, for TorchScript and ONNX (``ust-bench export``; docs/cli.md, docs/model.md).

:class:`PackedPredictor` wraps a trained :class:`~ust_bench.models.ust.UST` (encoder and decoder, eval mode) in a
``forward`` that takes the packed point set and the target's history as tensors and returns the trajectories and
mode probabilities; nothing in it knows a :class:`~ust_bench.data.batch.Batch`, a dataset or Lightning. It runs the
model's own code (``USTEncoder.encode`` and the decoder's ``decode_tensors``): TorchScript compiles it with
``torch.jit.script``, so no batch size, point count or per-sample length is baked in; ONNX traces it with
``torch.export`` under dynamic ``B`` and ``P``.

Inputs (``B`` samples, ``P`` points in all, ``Th``/``Tf`` the dataset's steps, ``K`` modes, ``Z`` noise width):

- ``points [P, NUM_POINT_FIELDS]`` float32, fields ``schema.POINT_FIELDS`` in each sample's target frame;
- ``point_sample [P]`` int64, the sample of each point, sorted ascending (points grouped by sample);
- ``hist [B, Th, 2]`` float32 target history (m, target frame), ``hist_mask [B, Th]`` bool observed steps;
- ``noise [B, K, Z]`` float32 standard-normal draws, stochastic decoders only (scaled by the model's
  ``noise_scale`` inside): the noise is an *input*, so an exported stochastic model is a deterministic function
  and its parity with the eager model is checked on the same draws. TorchScript may omit it (drawn inside from
  torch's global RNG); ONNX requires it.

Outputs: ``traj [B, K, Tf, 2]`` (m, target frame) and ``prob [B, K]``, uniform (``1 / K``) where the model ranks
no modes (its ``Prediction.prob`` is None).

Exportable decoders declare ``exportable`` (``models/decoders/base.py``): ``lstm`` and ``variety``. The
``centerline`` decoder is not: at inference the number of encoder copies is the number of *usable* candidate lanes
of each sample (a data-dependent ``nonzero`` and a Python loop up to ``int(n.max())`` in ``plan_frames``), which
``torch.export`` cannot capture in a static graph, and its Frenet geometry (``ust_bench.geometry``, written for
numpy and torch alike) and per-frame ``Batch`` copies are not TorchScript.
"""

from __future__ import annotations

import copy
import warnings
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Final

import torch
from torch import nn

from ust_bench import registry
from ust_bench.data.schema import NUM_POINT_FIELDS
from ust_bench.models.decoders import DECODERS
from ust_bench.models.ust import UST

#: The formats of :func:`ust_bench.bench.export.export_checkpoint` (one home: ``ust_bench.registry``).
FORMATS: Final[tuple[str, ...]] = registry.EXPORT_FORMATS
#: Input names, in ``forward``'s order; ``noise`` only for stochastic decoders.
INPUT_NAMES: Final[tuple[str, ...]] = ("points", "point_sample", "hist", "hist_mask", "noise")
OUTPUT_NAMES: Final[tuple[str, ...]] = ("traj", "prob")
#: torch 2.13 marks ``torch.jit.script``/``save``/``load`` deprecated in favour of ``torch.export``; TorchScript is
#: still the format that runs with torch alone, so the export silences exactly that notice for its own calls.
JIT_DEPRECATION: Final[str] = r"`torch\.jit\.\w+` is deprecated"


@contextmanager
def quiet_jit() -> Iterator[None]:
    """Silence torch's ``torch.jit`` deprecation notice (:data:`JIT_DEPRECATION`) inside the block."""
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=JIT_DEPRECATION, category=DeprecationWarning)
        yield


def export_problem(net: nn.Module) -> str | None:
    """Why ``net`` cannot be exported, or None when it can.

    Args:
        net: a model mapping Batch -> Prediction (``UST`` or a baseline).

    Returns:
        A one-line reason naming what is exportable, or None.
    """
    if not isinstance(net, UST):
        return f"only UST networks are exported, not {type(net).__name__}"
    if not getattr(net.decoder, "exportable", False):
        dec = net.decoder
        ok = ", ".join(k for k, v in DECODERS.items() if v.exportable)
        return f"the {type(dec).__name__} cannot be exported: {dec.not_exportable_because}; exportable decoders: {ok}"
    if net.encoder.naive:
        return "a naive (padded reference) encoder is not exported; export the packed model (naive=False)"
    return None


class PackedPredictor(nn.Module):
    """Encoder + decoder on plain tensors (module docstring): ``forward(points, point_sample, hist, hist_mask,
    noise) -> (traj, prob)``.

    The wrapped model is deep-copied and put in eval mode (BatchNorm on running statistics, no dropout), so the
    caller's model is left as it was.

    Args:
        net: an exportable UST (:func:`export_problem` is None).
        pool: the encoder's max-pool, ``"segment"`` (the model's; TorchScript) or ``"scatter"`` (the identical
            ``scatter_reduce`` form; ONNX has no ``segment_reduce``).

    Raises:
        ValueError: a model that cannot be exported, or an unknown pool.
    """

    def __init__(self, net: UST, pool: str = "segment") -> None:
        super().__init__()
        problem = export_problem(net)
        if problem is not None:
            raise ValueError(problem)
        if pool not in ("segment", "scatter"):
            raise ValueError(f"pool must be 'segment' or 'scatter', got {pool!r}")
        net = copy.deepcopy(net).eval()
        net.encoder.pool = pool
        self.encoder = net.encoder
        self.decoder = net.decoder
        self.num_modes: int = int(net.decoder.num_modes)
        self.noise_dim: int = int(getattr(net.decoder, "noise_dim", 0)) if net.decoder.stochastic else 0
        self.hist_steps: int = int(net.decoder.hist_steps)
        self.fut_steps: int = int(net.decoder.fut_steps)
        self.point_fields: int = NUM_POINT_FIELDS

    def forward(
        self,
        points: torch.Tensor,
        point_sample: torch.Tensor,
        hist: torch.Tensor,
        hist_mask: torch.Tensor,
        noise: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Predict.

        Args:
            points: [P, NUM_POINT_FIELDS] packed points (target frame).
            point_sample: [P] int64 sample index, sorted ascending.
            hist: [B, Th, 2] target history (m, target frame).
            hist_mask: [B, Th] bool, observed steps.
            noise: [B, K, Z] standard-normal draws for a stochastic decoder; None draws them from torch's RNG.
                Ignored by a deterministic decoder.

        Returns:
            traj: [B, K, Tf, 2] (m, target frame); prob: [B, K] mode probabilities (uniform when unranked).
        """
        b = hist.shape[0]
        if self.noise_dim > 0 and noise is None:
            noise = torch.randn(b, self.num_modes, self.noise_dim, dtype=hist.dtype, device=hist.device)
        ctx = self.encoder.encode(points, point_sample, b)  # [B, D]
        traj = self.decoder.decode_tensors(ctx, hist, hist_mask, noise)  # [B, K, Tf, 2]
        prob = torch.full((b, self.num_modes), 1.0 / self.num_modes, dtype=traj.dtype, device=traj.device)  # [B, K]
        return traj, prob


def script(net: UST) -> torch.jit.ScriptModule:
    """``torch.jit.script`` of :class:`PackedPredictor` (the model's own code, every shape dynamic).

    Raises:
        ValueError: a model that cannot be exported (:func:`export_problem`).
    """
    with quiet_jit():
        return torch.jit.script(PackedPredictor(net))


def example_inputs(module: PackedPredictor) -> tuple[torch.Tensor, ...]:
    """Inputs to trace ``module`` with: 3 samples of 3, 4 and 4 points (sizes no other dimension has, and above 1,
    so that ``torch.export`` keeps ``B`` and ``P`` symbolic instead of specialising them).

    Returns:
        ``(points [P, F], point_sample [P], hist [B, Th, 2], hist_mask [B, Th])``, plus ``noise [B, K, Z]`` for a
        stochastic decoder.
    """
    counts = torch.tensor([3, 4, 4])  # [B]
    b, p = counts.numel(), int(counts.sum())
    points = torch.zeros(p, module.point_fields)  # [P, F]
    point_sample = torch.repeat_interleave(torch.arange(b), counts)  # [P]
    hist = torch.zeros(b, module.hist_steps, 2)  # [B, Th, 2]
    hist_mask = torch.ones(b, module.hist_steps, dtype=torch.bool)  # [B, Th]
    args: tuple[torch.Tensor, ...] = (points, point_sample, hist, hist_mask)
    if module.noise_dim > 0:
        args += (torch.zeros(b, module.num_modes, module.noise_dim),)  # [B, K, Z]
    return args


def onnx_program(net: UST) -> torch.onnx.ONNXProgram:
    """The ONNX program of :class:`PackedPredictor` (``torch.onnx.export``, dynamo exporter, dynamic ``B`` and
    ``P``), with the encoder's pool switched to the identical ``scatter_max``. Needs ``onnx`` and ``onnxscript``.

    Raises:
        ValueError: a model that cannot be exported (:func:`export_problem`).
    """
    import logging

    module = PackedPredictor(net, pool="scatter")
    args = example_inputs(module)
    b, p = torch.export.Dim("B", min=1), torch.export.Dim("P", min=1)
    shapes = ({0: p}, {0: p}, {0: b}, {0: b}, {0: b})[: len(args)]
    quiet = logging.getLogger("torch.onnx")  # "torchvision is not installed" notices of its op registry
    level = quiet.level
    quiet.setLevel(logging.ERROR)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # axis-renaming notices and torch-internal deprecations
            program = torch.onnx.export(
                module,
                args,
                dynamo=True,
                dynamic_shapes=shapes,
                input_names=list(INPUT_NAMES[: len(args)]),
                output_names=list(OUTPUT_NAMES),
                verbose=False,
            )
    finally:
        quiet.setLevel(level)
    assert program is not None  # the dynamo exporter always returns its program
    return program
