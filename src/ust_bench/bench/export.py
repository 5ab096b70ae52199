"""``ust-bench export``: a trained checkpoint as one TorchScript or ONNX file (``models/export.py`` has the module).

The file holds the encoder and the decoder as one function of the packed point set and the target's history,
``(points, point_sample, hist, hist_mask[, noise]) -> (traj, prob)``, and a JSON description under the key
:data:`METADATA_KEY` (the checkpoint's hyper-parameters, the inputs' and outputs' shapes, K, the noise width):
in a TorchScript file as the extra file ``ust_bench.json`` (``torch.jit.load(path, _extra_files=...)``), in an ONNX
file as a ``metadata_props`` entry. TorchScript runs with torch alone; ONNX needs the optional extra
(``pip install 'ust-bench[onnx]'``: ``onnx`` and ``onnxscript`` to write, ``onnxruntime`` to run). Both are
written atomically (:mod:`ust_bench.atomic`).
"""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path
from typing import Any, Final

import torch

from ust_bench.atomic import atomic_open
from ust_bench.models.export import (
    FORMATS,
    INPUT_NAMES,
    OUTPUT_NAMES,
    PackedPredictor,
    onnx_program,
    quiet_jit,
    script,
)
from ust_bench.models.forecaster import Forecaster
from ust_bench.models.ust import UST

#: Where the JSON description lives (TorchScript extra file ``ust_bench.json``, ONNX ``metadata_props`` key).
METADATA_KEY: Final[str] = "ust_bench"
#: What the ONNX format needs to *write* a file (onnxruntime, to run one, is in the same extra).
ONNX_WRITE_MODULES: Final[tuple[str, ...]] = ("onnx", "onnxscript")
ONNX_EXTRA_HINT: Final[str] = "pip install 'ust-bench[onnx]'"


class MissingExtraError(ImportError):
    """An optional dependency of the requested format is not installed."""


def require_onnx(modules: tuple[str, ...] = ONNX_WRITE_MODULES) -> None:
    """Fail with the install hint when one of ``modules`` is missing.

    Raises:
        MissingExtraError: naming the missing modules and the extra to install.
    """
    missing = [m for m in modules if importlib.util.find_spec(m) is None]
    if missing:
        raise MissingExtraError(f"the onnx format needs {', '.join(missing)}: {ONNX_EXTRA_HINT}")


def load_network(checkpoint: Path) -> tuple[UST, dict[str, Any]]:
    """The network of a checkpoint (eval mode) and its hyper-parameters.

    Raises:
        FileNotFoundError: no such file.
    """
    if not Path(checkpoint).is_file():
        raise FileNotFoundError(f"no checkpoint {checkpoint}")
    model = Forecaster.load_from_checkpoint(str(checkpoint), map_location="cpu")
    model.eval()
    return model.net, dict(model.hparams)


def describe(module: PackedPredictor, fmt: str, hparams: dict[str, Any]) -> dict[str, Any]:
    """The JSON description stored in an exported file.

    Args:
        module: the exported module.
        fmt: ``torchscript`` or ``onnx``.
        hparams: the checkpoint's hyper-parameters.
    """
    th, tf, k, z, f = module.hist_steps, module.fut_steps, module.num_modes, module.noise_dim, module.point_fields
    inputs = {
        "points": ["P", f, "float32"],
        "point_sample": ["P", "int64, sorted ascending"],
        "hist": ["B", th, 2, "float32"],
        "hist_mask": ["B", th, "bool"],
    }
    if z > 0:
        inputs["noise"] = ["B", k, z, "float32 standard normal" + (", optional" if fmt == "torchscript" else "")]
    return {
        "format": fmt,
        "inputs": inputs,
        "outputs": {"traj": ["B", k, tf, 2, "float32 m, target frame"], "prob": ["B", k, "float32"]},
        "input_names": list(INPUT_NAMES[: len(inputs)]),
        "output_names": list(OUTPUT_NAMES),
        "num_modes": k,
        "noise_dim": z,
        "hist_steps": th,
        "fut_steps": tf,
        "torch": torch.__version__,
        "hparams": hparams,
    }


def export_network(net: UST, fmt: str, out: Path, hparams: dict[str, Any] | None = None) -> Path:
    """Write ``net`` as one ``fmt`` file at ``out`` (atomically); returns ``out``.

    Raises:
        ValueError: an unknown format or a network that cannot be exported (``models.export.export_problem``).
        MissingExtraError: ``onnx`` without the onnx extra.
    """
    if fmt not in FORMATS:
        raise ValueError(f"unknown export format {fmt!r}; valid: {list(FORMATS)}")
    if fmt == "onnx":
        require_onnx()
    module = PackedPredictor(net)  # validates; the ONNX program builds its own copy with the scatter pool
    meta = json.dumps(describe(module, fmt, hparams or {}), default=str)
    out = Path(out)
    if fmt == "torchscript":
        scripted = script(net)
        with atomic_open(out, "wb") as fh, quiet_jit():
            torch.jit.save(scripted, fh, _extra_files={f"{METADATA_KEY}.json": meta})
        return out
    program = onnx_program(net)
    program.model.metadata_props[METADATA_KEY] = meta
    proto = program.model_proto.SerializeToString()
    with atomic_open(out, "wb") as fh:
        fh.write(proto)
    return out


def export_checkpoint(checkpoint: Path, fmt: str, out: Path) -> Path:
    """``ust-bench export``: a checkpoint's network as one ``fmt`` file; returns its path.

    Raises:
        FileNotFoundError: no such checkpoint.
        ValueError: an unknown format, or a network or decoder that cannot be exported (the message says why).
        MissingExtraError: ``onnx`` without the onnx extra.
    """
    if fmt == "onnx":
        require_onnx()  # before loading anything
    net, hparams = load_network(checkpoint)
    return export_network(net, fmt, out, {"checkpoint": str(checkpoint)} | hparams)


def read_metadata(path: Path) -> dict[str, Any]:
    """The JSON description of an exported file (TorchScript or ONNX, by suffix ``.onnx``)."""
    path = Path(path)
    if path.suffix == ".onnx":
        require_onnx(("onnx",))
        import onnx

        props = {p.key: p.value for p in onnx.load(str(path), load_external_data=False).metadata_props}
        return json.loads(props[METADATA_KEY])
    extra = {f"{METADATA_KEY}.json": ""}
    with quiet_jit():
        torch.jit.load(str(path), map_location="cpu", _extra_files=extra)
    return json.loads(extra[f"{METADATA_KEY}.json"])
