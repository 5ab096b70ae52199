"""``ust-bench export`` (``models/export.py``, ``bench/export.py``): TorchScript and ONNX files of the encoder and
decoder, checked against the eager model on real ApolloScape batches of 1, 8 and 64 samples (different point
counts), for every decoder of the registry that declares ``exportable``; the others must be refused with a reason.

The stochastic decoders take their noise as an input, so parity is checked on the same draws: the eager model
draws ``randn(B, K, Z)`` from a seeded generator and the exported one is fed those very numbers. The models are
freshly initialised (a few training-mode passes give BatchNorm non-trivial running statistics) and exported in
eval mode: parity does not depend on trained weights. The ONNX tests need the onnx extra (skipped without it; CI
installs ``.[dev]`` only) and are ``slow`` (an export takes 10-25 s on the 2-core machine).
"""

from __future__ import annotations

import copy
import importlib.util
import subprocess
import sys
from pathlib import Path

import lightning as L
import pytest
import torch
from typer.testing import CliRunner, Result

from conftest import random_batch, require_data
from ust_bench.bench.export import MissingExtraError, export_network, read_metadata, require_onnx
from ust_bench.bench.runner import make_datamodule
from ust_bench.cli import app
from ust_bench.data.batch import Batch
from ust_bench.models.decoders import DECODERS
from ust_bench.models.export import PackedPredictor, export_problem, script
from ust_bench.models.forecaster import Forecaster

TH, TF = 6, 6  # ApolloScape
EXPORTABLE = sorted(k for k, v in DECODERS.items() if v.exportable)
NOT_EXPORTABLE = sorted(k for k, v in DECODERS.items() if not v.exportable)
HAS_ORT = importlib.util.find_spec("onnxruntime") is not None
HAS_ONNX_WRITE = all(importlib.util.find_spec(m) is not None for m in ("onnx", "onnxscript"))
needs_ort = pytest.mark.skipif(not (HAS_ORT and HAS_ONNX_WRITE), reason="the onnx extra is not installed")
ATOL = 1e-5  # m: parity of exported and eager trajectories
#: torch 2.13 deprecates torch.jit; these tests load TorchScript files on purpose (``models.export.JIT_DEPRECATION``).
pytestmark = pytest.mark.filterwarnings(r"ignore:`torch\.jit\.\w+` is deprecated:DeprecationWarning")


@pytest.fixture(scope="module")
def real_batches(tmp_path_factory: pytest.TempPathFactory) -> list[Batch]:
    """Real ApolloScape windows (5 training files, every split) in batches of 1, 8 and 64 samples."""
    raw = require_data("apolloscape", "prediction_train")
    files = sorted(raw.glob("*.txt"))[:5]
    dm = make_datamodule("apolloscape", files, None, cache=tmp_path_factory.mktemp("cache"))
    dm.prepare_data()
    dm.setup()
    ds = dm.dataset("all")
    assert len(ds) > 200
    return [ds.__getitems__(list(range(start, start + n))) for start, n in [(0, 1), (37, 8), (120, 64)]]


@pytest.fixture(scope="module")
def nets(real_batches: list[Batch]) -> dict[str, torch.nn.Module]:
    """Per exportable decoder, a fresh UST as ``ust-bench train`` builds it (target branch, residual output),
    BatchNorm statistics taken from a few training-mode passes, in eval mode. Tests must not modify them (the
    export deep-copies)."""
    out = {}
    for decoder in EXPORTABLE:
        torch.manual_seed(0)
        net = Forecaster(TH, TF, decoder=decoder, target_branch=True).net
        with torch.no_grad():
            for b in real_batches:
                net.train()(b, generator=torch.Generator().manual_seed(1))
        out[decoder] = net.eval()
    return out


def inputs(batch: Batch, net: torch.nn.Module, seed: int) -> tuple[tuple[torch.Tensor, ...], torch.Generator]:
    """The exported module's inputs for ``batch`` (with the noise the eager model draws from a generator seeded
    ``seed``), and a fresh generator of that seed for the eager model."""
    args: tuple[torch.Tensor, ...] = (batch.points, batch.point_sample, batch.hist, batch.hist_mask)
    dec = net.decoder
    if dec.stochastic:
        g = torch.Generator().manual_seed(seed)
        args += (torch.randn(batch.batch_size, dec.num_modes, dec.noise_dim, generator=g),)
    return args, torch.Generator().manual_seed(seed)


def eager(net: torch.nn.Module, batch: Batch, generator: torch.Generator) -> tuple[torch.Tensor, torch.Tensor]:
    """The eager model's trajectories, and its probabilities with None as uniform."""
    with torch.no_grad():
        pred = net(batch, generator=generator)
    k = pred.traj.shape[1]
    prob = pred.prob if pred.prob is not None else torch.full(pred.traj.shape[:2], 1.0 / k)
    return pred.traj, prob


def invoke(*args: object) -> Result:
    """The CLI in-process, arguments stringified."""
    return CliRunner().invoke(app, [str(a) for a in args])


def save_checkpoint(net_kw: dict[str, object], path: Path) -> Path:
    """A checkpoint as ``load_from_checkpoint`` reads it (weights and hyper-parameters; a trained one differs only
    in its numbers and the optimiser and loop state, which loading does not read)."""
    torch.manual_seed(0)
    model = Forecaster(TH, TF, **net_kw)
    ckpt = {"state_dict": model.state_dict(), "hyper_parameters": dict(model.hparams)}
    torch.save(ckpt | {"pytorch-lightning_version": L.__version__}, path)
    return path


# ---------------------------------------------------------------------------------------------------------------
# which decoders export
# ---------------------------------------------------------------------------------------------------------------
def test_the_registry_has_exportable_decoders() -> None:
    assert "lstm" in EXPORTABLE and "variety" in EXPORTABLE
    assert "centerline" in NOT_EXPORTABLE


@pytest.mark.parametrize("decoder", NOT_EXPORTABLE)
def test_unexportable_decoder_is_refused_with_the_reason(decoder: str, tmp_path: Path) -> None:
    net = Forecaster(TH, TF, decoder=decoder).net
    problem = export_problem(net)
    assert problem is not None and "data-dependent" in problem and "lstm" in problem
    with pytest.raises(ValueError, match="cannot be exported"):
        PackedPredictor(net)
    with pytest.raises(ValueError, match="cannot be exported"):
        export_network(net, "torchscript", tmp_path / "m.pt")
    assert not (tmp_path / "m.pt").exists()


def test_baselines_and_naive_encoders_are_refused() -> None:
    assert "only UST" in (export_problem(Forecaster(TH, TF, network="lstm").net) or "")
    net = Forecaster(TH, TF).net
    net.encoder.naive = True
    assert "naive" in (export_problem(net) or "")


# ---------------------------------------------------------------------------------------------------------------
# TorchScript
# ---------------------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("decoder", EXPORTABLE)
def test_torchscript_file_matches_eager_on_real_batches(
    decoder: str, real_batches: list[Batch], nets: dict[str, torch.nn.Module], tmp_path: Path
) -> None:
    net = nets[decoder]
    path = export_network(net, "torchscript", tmp_path / f"{decoder}.pt", {"decoder": decoder})
    loaded = torch.jit.load(str(path))
    assert len({b.points.shape[0] for b in real_batches}) == len(real_batches)  # three point counts, too
    for i, batch in enumerate(real_batches):
        args, g = inputs(batch, net, seed=i)
        with torch.no_grad():  # as the eager reference (autograd mode picks other LSTM kernels: ~1e-7 apart)
            traj, prob = loaded(*args)
        want_traj, want_prob = eager(net, batch, g)
        assert traj.shape == (batch.batch_size, net.decoder.num_modes, TF, 2)
        torch.testing.assert_close(traj, want_traj, rtol=0, atol=ATOL)
        torch.testing.assert_close(prob, want_prob, rtol=0, atol=0)
    meta = read_metadata(path)
    assert meta["format"] == "torchscript" and meta["num_modes"] == net.decoder.num_modes
    assert meta["hparams"] == {"decoder": decoder}
    names = ["points", "point_sample", "hist", "hist_mask"] + (["noise"] if net.decoder.stochastic else [])
    assert meta["input_names"] == list(meta["inputs"]) == names


@pytest.mark.parametrize("decoder", EXPORTABLE)
def test_torchscript_is_exact_on_empty_samples_and_any_size(decoder: str) -> None:
    """Scripted, not traced: batch sizes and point counts (an empty sample, a single point) are not baked in."""
    torch.manual_seed(0)
    net = Forecaster(TH, TF, decoder=decoder, target_branch=True).net.eval()
    scripted = script(net)
    for counts in ([0, 5, 0], [1], [3] * 11, [40, 2, 90, 17]):
        batch = random_batch(counts, seed=len(counts), th=TH, tf=TF)
        args, g = inputs(batch, net, seed=3)
        with torch.no_grad():
            traj, _ = scripted(*args)
        assert torch.equal(traj, eager(net, batch, g)[0])


def test_stochastic_torchscript_draws_its_own_noise_when_none_is_given(
    real_batches: list[Batch], nets: dict[str, torch.nn.Module]
) -> None:
    net = nets["variety"]
    scripted = script(net)
    b = real_batches[1]
    with torch.no_grad():
        torch.manual_seed(5)
        t1, _ = scripted(b.points, b.point_sample, b.hist, b.hist_mask)
        torch.manual_seed(5)
        t2, _ = scripted(b.points, b.point_sample, b.hist, b.hist_mask)
        t3, _ = scripted(b.points, b.point_sample, b.hist, b.hist_mask)
    assert torch.equal(t1, t2) and not torch.equal(t2, t3)  # the global RNG, like the eager model without generator


def test_torchscript_file_runs_in_a_process_that_imports_only_torch(
    real_batches: list[Batch], nets: dict[str, torch.nn.Module], tmp_path: Path
) -> None:
    net = nets["variety"]
    path = export_network(net, "torchscript", tmp_path / "m.pt")
    batch = real_batches[2]
    args, g = inputs(batch, net, seed=9)
    torch.save(args, tmp_path / "in.pt")
    code = (
        "import sys, torch\n"
        "m = torch.jit.load(sys.argv[1])\n"
        "with torch.no_grad():\n"
        "    torch.save(m(*torch.load(sys.argv[2])), sys.argv[3])\n"
        "assert not [k for k in sys.modules if k.startswith(('ust_bench', 'lightning'))], 'imported more than torch'\n"
    )
    out = tmp_path / "out.pt"
    run = subprocess.run(
        [sys.executable, "-I", "-c", code, str(path), str(tmp_path / "in.pt"), str(out)],
        capture_output=True,
        text=True,
        cwd=tmp_path,
    )
    assert run.returncode == 0, run.stderr
    traj, prob = torch.load(out)
    want_traj, want_prob = eager(net, batch, g)
    torch.testing.assert_close(traj, want_traj, rtol=0, atol=ATOL)
    torch.testing.assert_close(prob, want_prob, rtol=0, atol=0)


def test_scatter_pool_equals_the_segment_pool(real_batches: list[Batch], nets: dict[str, torch.nn.Module]) -> None:
    """The ONNX export's pool: identical to the model's in the scene stages, and to float rounding in the target
    branch (computed without row selection)."""
    enc = copy.deepcopy(nets["lstm"].encoder)
    for batch in real_batches:
        with torch.no_grad():
            enc.pool = "segment"
            want = enc(batch)
            enc.pool = "scatter"
            got = enc(batch)
        d = enc.width
        assert torch.equal(got[:, :d], want[:, :d])
        torch.testing.assert_close(got[:, d:], want[:, d:], rtol=0, atol=1e-5)


# ---------------------------------------------------------------------------------------------------------------
# ONNX
# ---------------------------------------------------------------------------------------------------------------
def test_require_onnx_names_the_extra() -> None:
    with pytest.raises(MissingExtraError, match=r"no_such_module_here.*ust-bench\[onnx\]"):
        require_onnx(("no_such_module_here",))


@pytest.mark.slow
@needs_ort
@pytest.mark.parametrize("decoder", EXPORTABLE)
def test_onnx_file_matches_eager_on_real_batches(
    decoder: str, real_batches: list[Batch], nets: dict[str, torch.nn.Module], tmp_path: Path
) -> None:
    import onnxruntime as ort

    net = nets[decoder]
    path = export_network(net, "onnx", tmp_path / f"{decoder}.onnx")
    session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    names = [i.name for i in session.get_inputs()]
    assert names == read_metadata(path)["input_names"]
    for i, batch in enumerate(real_batches):
        args, g = inputs(batch, net, seed=i)
        traj, prob = session.run(None, {n: a.numpy() for n, a in zip(names, args, strict=True)})
        want_traj, want_prob = eager(net, batch, g)
        torch.testing.assert_close(torch.from_numpy(traj), want_traj, rtol=0, atol=ATOL)
        torch.testing.assert_close(torch.from_numpy(prob), want_prob, rtol=0, atol=1e-7)


# ---------------------------------------------------------------------------------------------------------------
# command line
# ---------------------------------------------------------------------------------------------------------------
def test_cli_export_torchscript_prints_the_path(tmp_path: Path) -> None:
    ckpt = save_checkpoint({"decoder": "lstm", "width": 32, "hidden": 32}, tmp_path / "m.ckpt")
    out = tmp_path / "sub" / "m.pt"
    result = invoke("export", "--checkpoint", ckpt, "--format", "torchscript", "--out", out)
    assert result.exit_code == 0, result.output
    assert result.stdout.strip() == str(out)
    meta = read_metadata(out)
    assert meta["hparams"]["width"] == 32 and meta["hparams"]["checkpoint"] == str(ckpt)
    assert [p.name for p in out.parent.iterdir()] == ["m.pt"]  # no temporary file left behind


@pytest.mark.parametrize("decoder", NOT_EXPORTABLE)
def test_cli_export_of_an_unexportable_decoder_exits_2(decoder: str, tmp_path: Path) -> None:
    ckpt = save_checkpoint({"decoder": decoder, "width": 32, "hidden": 32}, tmp_path / "m.ckpt")
    out = tmp_path / "m.pt"
    result = invoke("export", "--checkpoint", ckpt, "--format", "torchscript", "--out", out)
    assert result.exit_code == 2
    assert "cannot be exported" in " ".join(result.output.split()) and not out.exists()


def test_cli_export_of_a_missing_checkpoint_exits_2(tmp_path: Path) -> None:
    result = invoke("export", "--checkpoint", tmp_path / "none.ckpt", "--format", "torchscript", "--out", "x.pt")
    assert result.exit_code == 2 and "no checkpoint" in result.output


@pytest.mark.skipif(HAS_ONNX_WRITE, reason="the onnx extra is installed here")
def test_cli_onnx_without_the_extra_exits_2_with_the_install_hint(tmp_path: Path) -> None:
    ckpt = save_checkpoint({"decoder": "lstm", "width": 32, "hidden": 32}, tmp_path / "m.ckpt")
    result = invoke("export", "--checkpoint", ckpt, "--format", "onnx", "--out", tmp_path / "m.onnx")
    assert result.exit_code == 2 and "ust-bench[onnx]" in " ".join(result.output.split())


@pytest.mark.slow
@needs_ort
def test_cli_export_onnx(tmp_path: Path) -> None:
    ckpt = save_checkpoint({"decoder": "variety", "width": 32, "hidden": 32}, tmp_path / "m.ckpt")
    out = tmp_path / "m.onnx"
    result = invoke("export", "--checkpoint", ckpt, "--format", "onnx", "--out", out)
    assert result.exit_code == 0, result.output
    assert result.stdout.strip() == str(out)
    meta = read_metadata(out)
    assert meta["format"] == "onnx" and meta["noise_dim"] == 16 and meta["input_names"][-1] == "noise"
