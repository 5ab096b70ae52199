"""Inference latency of UST on real ApolloScape test scenes: eager, TorchScript and ONNX, and the CLI's predict path
(issue "Export and latency").

Measures, in one run and on the same batches:

- milliseconds per call (p50, p99) of the model at batch 1, 8 and 64, for the eager model (``UST.forward`` on a
  :class:`~ust_bench.data.batch.Batch`), the TorchScript file and the ONNX file (onnxruntime, the onnx extra) that
  ``ust-bench export`` writes;
- the eager model in the CLI's predict path at batch 1: one prepared test sample gathered from the prepared store
  (``__getitems__``, what the DataLoader calls), the model, and the modes sorted and mapped to world coordinates
  (:func:`ust_bench.bench.runner.predict_world`, the body of ``predict_submission``);
- the eager model at 1 and at 2 threads (``--thread-sweep``), since intra-op threads cost more than they give on
  tensors this small;
- ``predict_submission`` over the whole test input (its own batch of 256), samples/s.

Batches are consecutive samples of the official test input (``prediction_test.txt``, windowed as the checkpoint's
training data was), at several offsets, cycled. The variants are interleaved in rounds so that load from other
processes hits all alike; percentiles pool every call of every round. Latency depends on the architecture, not the
weights: without ``--checkpoint`` a UST with ``ust-bench train``'s defaults (paper widths, target branch, residual
output) is trained for 5 batches in a temporary directory.

Usage: ``python benchmarks/latency.py [--json] [--checkpoint CKPT] [--decoder lstm|variety] [--threads 2]
[--rounds 5] [--calls 40] [--thread-sweep] [--profile] [--omp-passive]``.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

# See benchmarks/train_throughput.py: OpenMP's spinning wait collapses on a shared CPU; this must precede torch.
if "OMP_WAIT_POLICY" not in os.environ and "--omp-passive" in sys.argv:
    os.environ["OMP_WAIT_POLICY"] = "PASSIVE"

import numpy as np  # noqa: E402
import torch  # noqa: E402

from machine import cpu_model  # noqa: E402
from ust_bench.bench.export import ONNX_EXTRA_HINT, export_network  # noqa: E402
from ust_bench.bench.runner import (  # noqa: E402
    make_datamodule,
    predict_submission,
    predict_world,
    predictor_with_data,
    train,
)
from ust_bench.config import TrainConfig  # noqa: E402
from ust_bench.data.batch import Batch  # noqa: E402
from ust_bench.models.export import quiet_jit  # noqa: E402
from ust_bench.paths import real_data_root  # noqa: E402

SIZES = (1, 8, 64)


def tiny_checkpoint(decoder: str, workdir: Path) -> Path:
    """A UST with ``ust-bench train``'s architecture, trained for 5 batches of the real training files."""
    raw = real_data_root() / "apolloscape" / "prediction_train"
    dm = make_datamodule("apolloscape", raw, None, cache=workdir / "cache")
    dm.prepare_data()
    dm.setup()
    cfg = TrainConfig(dataset="apolloscape", decoder=decoder, epochs=1, limit_train_batches=5)
    return train(dm, workdir / "run", cfg, progress=False).best


def batches_of(ds: Any, size: int, count: int) -> list[Batch]:
    """``count`` batches of ``size`` consecutive samples at evenly spread offsets."""
    starts = np.linspace(0, len(ds) - size, count).astype(int)
    return [ds.__getitems__(list(range(s, s + size))) for s in starts]


def tensors_of(batch: Batch, noise_dim: int, num_modes: int) -> tuple[torch.Tensor, ...]:
    """The exported module's inputs (noise drawn once, outside the timed call)."""
    args: tuple[torch.Tensor, ...] = (batch.points, batch.point_sample, batch.hist, batch.hist_mask)
    if noise_dim > 0:
        args += (torch.randn(batch.batch_size, num_modes, noise_dim),)
    return args


def time_calls(fn: Callable[[int], Any], calls: int, offset: int) -> list[float]:
    """Seconds of ``calls`` calls ``fn(i)``, ``i`` counting from ``offset`` (which input the call takes)."""
    out = []
    for i in range(calls):
        t0 = time.perf_counter()
        fn(offset + i)
        out.append(time.perf_counter() - t0)
    return out


def percentiles(seconds: list[float]) -> dict[str, float]:
    ms = 1e3 * np.asarray(seconds)
    return {"p50": float(np.percentile(ms, 50)), "p99": float(np.percentile(ms, 99)), "calls": len(ms)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--checkpoint", type=Path, default=None, help="a trained UST checkpoint (default: train one)")
    ap.add_argument("--decoder", default="lstm", help="decoder of the checkpoint trained without --checkpoint")
    ap.add_argument("--test", type=Path, default=None, help="ApolloScape prediction_test.txt")
    ap.add_argument("--threads", type=int, default=2, help="torch and onnxruntime intra-op threads")
    ap.add_argument("--rounds", type=int, default=5, help="interleaved rounds")
    ap.add_argument("--calls", type=int, default=40, help="calls per round, variant and batch size")
    ap.add_argument("--thread-sweep", action="store_true", help="also the eager model at 1 thread")
    ap.add_argument("--profile", action="store_true", help="print torch.profiler's top ops of the eager batch 1")
    ap.add_argument("--json", action="store_true", help="print one JSON object only")
    ap.add_argument("--omp-passive", action="store_true", help="OMP_WAIT_POLICY=PASSIVE: faster on a shared CPU")
    args = ap.parse_args()
    test = args.test or real_data_root() / "apolloscape" / "prediction_test" / "prediction_test.txt"
    if not test.is_file():
        sys.exit(f"missing {test}: set UST_BENCH_DATA to the shared data")
    load_before = os.getloadavg()[0]
    torch.set_num_threads(args.threads)

    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        os.environ.setdefault("UST_BENCH_HOME", str(work / "home"))  # the prepared test input goes there
        ckpt = args.checkpoint or tiny_checkpoint(args.decoder, work)
        net, name, _, dm = predictor_with_data("apolloscape", ckpt, None, [test], None)
        net.eval()
        ds = dm.prediction_dataset(test)
        ts_path = export_network(net, "torchscript", work / "m.pt")
        with quiet_jit():
            scripted = torch.jit.load(str(ts_path))
        dec = net.decoder
        noise_dim = dec.noise_dim if dec.stochastic else 0
        session = None
        try:
            import onnxruntime as ort

            onnx_path = export_network(net, "onnx", work / "m.onnx")
            opts = ort.SessionOptions()
            opts.intra_op_num_threads = args.threads
            opts.inter_op_num_threads = 1
            session = ort.InferenceSession(str(onnx_path), opts, providers=["CPUExecutionProvider"])
        except ImportError:
            print(f"onnx variant skipped: {ONNX_EXTRA_HINT}", file=sys.stderr)

        counts = {1: 60, 8: 30, 64: 12}
        data = {b: batches_of(ds, b, counts[b]) for b in SIZES}
        feeds = {b: [tensors_of(x, noise_dim, dec.num_modes) for x in data[b]] for b in SIZES}
        names = ["points", "point_sample", "hist", "hist_mask", "noise"]
        onnx_feeds = {b: [dict(zip(names, (t.numpy() for t in f), strict=False)) for f in feeds[b]] for b in SIZES}

        def eager(b: int) -> Callable[[int], Any]:
            return lambda i: net(data[b][i % len(data[b])])

        def torchscript(b: int) -> Callable[[int], Any]:
            return lambda i: scripted(*feeds[b][i % len(feeds[b])])

        def onnx(b: int) -> Callable[[int], Any]:
            assert session is not None
            return lambda i: session.run(None, onnx_feeds[b][i % len(onnx_feeds[b])])

        singles = list(range(0, len(ds), max(1, len(ds) // 200)))

        def predict_path(i: int) -> Any:
            return predict_world(net, ds.__getitems__([singles[i % len(singles)]]))

        variants: dict[str, dict[int, Callable[[int], Any]]] = {
            "eager": {b: eager(b) for b in SIZES},
            "torchscript": {b: torchscript(b) for b in SIZES},
        }
        if session is not None:
            variants["onnx"] = {b: onnx(b) for b in SIZES}
        variants["predict_path"] = {1: predict_path}
        times: dict[str, dict[int, list[float]]] = {k: {b: [] for b in v} for k, v in variants.items()}
        sweep: dict[int, dict[int, list[float]]] = {t: {b: [] for b in SIZES} for t in (1, args.threads)}

        def grad_mode(variant: str) -> contextlib.AbstractContextManager[Any]:
            """The model calls run under inference_mode; the predict path as predict_submission runs it."""
            return torch.no_grad() if variant == "predict_path" else torch.inference_mode()

        for k, v in variants.items():  # warm-up: first calls allocate and pick kernels
            with grad_mode(k):
                for fn in v.values():
                    time_calls(fn, 5, 0)
        for r in range(args.rounds):
            for k, v in variants.items():
                with grad_mode(k):
                    for b, fn in v.items():
                        times[k][b] += time_calls(fn, args.calls, r * args.calls)
            if args.thread_sweep:
                with grad_mode("eager"):
                    for t in sweep:
                        torch.set_num_threads(t)
                        for b in SIZES:
                            sweep[t][b] += time_calls(variants["eager"][b], args.calls, r * args.calls)
                torch.set_num_threads(args.threads)
        if args.profile:
            with grad_mode("eager"), torch.profiler.profile() as prof:
                time_calls(variants["eager"][1], 200, 0)
            print(prof.key_averages().table(sort_by="self_cpu_time_total", row_limit=25), file=sys.stderr)
        t0 = time.perf_counter()
        predict_submission(net, dm, test, work / "submission")
        submission_s = time.perf_counter() - t0

    out = {
        "machine": cpu_model(),
        "cores": os.cpu_count(),
        "threads": args.threads,
        "omp_wait_policy": os.environ.get("OMP_WAIT_POLICY", "default"),
        "torch": torch.__version__,
        "model": name,
        "checkpoint": str(args.checkpoint) if args.checkpoint else f"trained for 5 batches ({args.decoder})",
        "test_samples": len(ds),
        "points_per_sample": float(np.mean([x.points.shape[0] / x.batch_size for b in SIZES for x in data[b]])),
        "load_avg": [load_before, os.getloadavg()[0]],
        "latency_ms": {k: {str(b): percentiles(s) for b, s in v.items()} for k, v in times.items()},
        "predict_submission_samples_per_s": len(ds) / submission_s,
    }
    if args.thread_sweep:
        out["eager_threads_ms"] = {str(t): {str(b): percentiles(s) for b, s in v.items()} for t, v in sweep.items()}
    if args.json:
        print(json.dumps(out))
        return
    print(
        f"{out['machine']}, {out['cores']} cores, {args.threads} threads, torch {out['torch']}, load {out['load_avg']}"
    )
    print(f"{name}: {len(ds)} test samples, {out['points_per_sample']:.1f} points/sample")
    print(f"{'variant':14s} " + " ".join(f"{'B=' + str(b):>18s}" for b in SIZES) + "   (p50 / p99 ms per call)")
    for k, v in out["latency_ms"].items():
        cells = [f"{v[str(b)]['p50']:8.2f} / {v[str(b)]['p99']:7.2f}" if str(b) in v else " " * 18 for b in SIZES]
        print(f"{k:14s} " + " ".join(cells))
    for t, v in out.get("eager_threads_ms", {}).items():
        print(f"eager {t} thr    " + " ".join(f"{v[str(b)]['p50']:8.2f} / {v[str(b)]['p99']:7.2f}" for b in SIZES))
    print(f"predict_submission: {out['predict_submission_samples_per_s']:.0f} samples/s")


if __name__ == "__main__":
    main()
