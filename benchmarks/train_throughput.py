"""Training and inference speed of the UST model on real ApolloScape batches (issue 3, "Speed").

Measures, in one run and on the same batches:

- training samples/s (forward + backward + Adam step, paper optimiser settings) of the real model: the packed,
  factored :class:`~ust_bench.models.encoder.USTEncoder` + the ``lstm`` decoder;
- the same for the naive reference: the *same* encoder with ``naive=True`` (points padded to ``[B, Pmax, F]``,
  BatchNorm statistics and max over a mask, the refinement's concat layer applied to an explicit concatenation);
- inference latency of one scene (batch 1) and throughput at batch 64;
- opt-in: ``--compile`` (``torch.compile``) and ``--bf16`` (bfloat16 autocast) variants of the real model.

Batches are windowed from the real raw files (``--raw``, default ``$UST_BENCH_DATA/apolloscape/prediction_train``)
with the project's own reader and :func:`~ust_bench.data.windows.window_recording`, on the training side of the
file-level split: 6 history frames, neighbours within 50 m, about 90-100 points per sample. Rounds of the model
and of the naive reference are interleaved so that load from other processes hits both alike; the figures are
medians over rounds.

``lightning_overhead_pct`` is printed as null until the LightningModule exists: :func:`lightning_overhead_pct` is
the hook the lead fills (``Trainer.fit`` over the same batches against :func:`train_rate`).

Usage: ``python benchmarks/train_throughput.py [--json] [--compile] [--bf16] [--rounds N] [--steps N]``.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import statistics
import sys
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

# OpenMP's default spinning wait is fastest on an idle machine (2,039 vs 1,327 samples/s measured here) but
# collapses when other processes share the 2 cores (a 2-thread step went from ~0.1 s to ~1 s under a load of 4).
# `--omp-passive` sets OMP_WAIT_POLICY=PASSIVE for such machines; it must be set before torch loads OpenMP.
if "OMP_WAIT_POLICY" not in os.environ and "--omp-passive" in sys.argv:
    os.environ["OMP_WAIT_POLICY"] = "PASSIVE"

import numpy as np  # noqa: E402
import torch  # noqa: E402

from ust_bench.data.batch import Batch  # noqa: E402
from ust_bench.data.windows import WindowParams, window_recording  # noqa: E402
from ust_bench.datasets.apolloscape.reader import read_train_file, split_files  # noqa: E402
from ust_bench.datasets.apolloscape.spec import APOLLOSCAPE  # noqa: E402
from ust_bench.models import UST, USTEncoder, build_decoder  # noqa: E402
from ust_bench.paths import real_data_root  # noqa: E402


def default_raw_dir() -> Path:
    """``$UST_BENCH_DATA/apolloscape/prediction_train`` (default data root: ``<repo>/../shared/data``)."""
    return real_data_root() / "apolloscape" / "prediction_train"


@dataclass
class Samples:
    """Windowed samples as flat arrays (points concatenated, ``offsets`` into them)."""

    points: np.ndarray  # [P_all, F]
    offsets: np.ndarray  # [N + 1]
    hist: np.ndarray  # [N, Th, 2]
    hist_mask: np.ndarray  # [N, Th]
    fut: np.ndarray  # [N, Tf, 2]
    fut_mask: np.ndarray  # [N, Tf]
    agent_type: np.ndarray  # [N]

    def __len__(self) -> int:
        return len(self.hist)


def load_samples(raw_dir: Path) -> Samples:
    """Window the training files of ``raw_dir`` (file-level split, ``VAL`` files left out).

    Args:
        raw_dir: a directory of ApolloScape ``result_*_frame.txt`` files.

    Returns:
        All training samples.
    """
    files = split_files(sorted(raw_dir.glob("*.txt")))["train"]
    if not files:
        raise FileNotFoundError(f"{raw_dir}: no ApolloScape training files (set UST_BENCH_DATA or --raw)")
    parts = []
    for f in files:
        for rec in read_train_file(f):
            parts.append(window_recording(rec, APOLLOSCAPE, WindowParams()))
    counts = np.concatenate([c for s in parts for c in s.num_points]).astype(np.int64)
    return Samples(
        points=np.concatenate([p for s in parts for p in s.points]),
        offsets=np.concatenate([[0], np.cumsum(counts)]),
        hist=np.concatenate([h for s in parts for h in s.hist]),
        hist_mask=np.concatenate([m for s in parts for m in s.hist_mask]),
        fut=np.concatenate([h for s in parts for h in s.fut]),
        fut_mask=np.concatenate([m for s in parts for m in s.fut_mask]),
        agent_type=np.concatenate([a for s in parts for a in s.agent_type]).astype(np.int64),
    )


def make_batch(s: Samples, idx: np.ndarray) -> Batch:
    """Collate samples ``idx`` into a packed :class:`Batch`.

    Args:
        s: the samples.
        idx: [B] sample rows.

    Returns:
        The batch (points packed in sample order).
    """
    starts, ends = s.offsets[idx], s.offsets[idx + 1]
    counts = ends - starts
    rows = np.concatenate([np.arange(a, b) for a, b in zip(starts, ends, strict=True)])
    b = len(idx)
    return Batch(
        points=torch.from_numpy(s.points[rows]),
        point_sample=torch.repeat_interleave(torch.arange(b), torch.from_numpy(counts)),
        hist=torch.from_numpy(s.hist[idx]),
        hist_mask=torch.from_numpy(s.hist_mask[idx]),
        fut=torch.from_numpy(s.fut[idx]),
        fut_mask=torch.from_numpy(s.fut_mask[idx]),
        agent_type=torch.from_numpy(s.agent_type[idx]),
        sample_id=torch.from_numpy(idx.astype(np.int64)),
        origin=torch.zeros(b, 2, dtype=torch.float64),
        heading=torch.zeros(b),
    )


def random_batches(s: Samples, batch_size: int, n: int, seed: int) -> list[Batch]:
    """``n`` batches of random samples (no replacement within a batch)."""
    rng = np.random.default_rng(seed)
    return [make_batch(s, np.sort(rng.choice(len(s), batch_size, replace=False))) for _ in range(n)]


def build_model(naive: bool = False, decoder: str = "lstm") -> UST:
    """The paper-default UST (encoder width 128, 2 layers, 2 stages, LSTM hidden 128)."""
    enc = USTEncoder(naive=naive)
    return UST(enc, build_decoder(decoder, enc.out_dim, APOLLOSCAPE.hist_steps, APOLLOSCAPE.fut_steps))


def _autocast(bf16: bool) -> contextlib.AbstractContextManager[None]:
    return torch.autocast("cpu", dtype=torch.bfloat16) if bf16 else contextlib.nullcontext()


def make_step(model: UST, bf16: bool = False, compile_model: bool = False) -> Callable[[Batch], float]:
    """One training step closure: forward, loss, backward, Adam (lr 3e-4, weight decay 1e-4, paper IV-C)."""
    model.train()
    opt = torch.optim.Adam(model.parameters(), lr=3e-4, weight_decay=1e-4)
    fwd = torch.compile(model, dynamic=True) if compile_model else model

    def step(batch: Batch) -> float:
        opt.zero_grad(set_to_none=True)
        with _autocast(bf16):
            pred = fwd(batch)
            loss = model.loss(pred, batch)
        loss.backward()
        opt.step()
        return float(loss.detach())

    return step


def train_rate(step: Callable[[Batch], float], batches: list[Batch]) -> float:
    """Samples per second of ``step`` over ``batches`` (one pass)."""
    t0 = time.perf_counter()
    for b in batches:
        step(b)
    return sum(b.batch_size for b in batches) / (time.perf_counter() - t0)


def lightning_overhead_pct(batches: list[Batch], repeats: int = 3) -> float:
    """Lightning ``fit`` overhead (%) against a plain torch loop doing the same work on the same batches.

    Both run the real :class:`~ust_bench.models.forecaster.Forecaster` (UST, lstm decoder): forward, type-weighted
    loss, training-metric update, backward, Adam step. The Lightning time is measured inside ``fit`` (from the first
    to the last training batch, by a callback), so the one-off start-up of the Trainer is not counted; the
    figure is the per-step cost of Lightning's loop, logging and hooks. Median of ``repeats`` interleaved runs.
    """
    import lightning as L
    from torch.utils.data import DataLoader

    from ust_bench.data.dataset import identity_collate
    from ust_bench.models.forecaster import Forecaster

    class _Timer(L.Callback):
        def on_train_epoch_start(self, trainer: L.Trainer, module: L.LightningModule) -> None:
            self.t0 = time.perf_counter()

        def on_train_epoch_end(self, trainer: L.Trainer, module: L.LightningModule) -> None:
            self.seconds = time.perf_counter() - self.t0

    def plain() -> float:
        torch.manual_seed(0)
        fc = Forecaster(APOLLOSCAPE.hist_steps, APOLLOSCAPE.fut_steps, metrics=",".join(APOLLOSCAPE.metrics))
        opt = fc.configure_optimizers()
        fc.train()
        t0 = time.perf_counter()
        for b in batches:
            opt.zero_grad(set_to_none=True)
            pred = fc.net(b)
            loss = fc.net.loss(pred, b, fc.type_weight[b.agent_type])
            fc.train_metrics.update(pred.traj.detach(), b.fut, b.fut_mask, agent_type=b.agent_type, prob=pred.prob)
            loss.backward()
            opt.step()
        return time.perf_counter() - t0

    def lightning() -> float:
        torch.manual_seed(0)
        fc = Forecaster(APOLLOSCAPE.hist_steps, APOLLOSCAPE.fut_steps, metrics=",".join(APOLLOSCAPE.metrics))
        timer = _Timer()
        trainer = L.Trainer(
            max_epochs=1,
            accelerator="cpu",
            devices=1,
            logger=False,
            enable_checkpointing=False,
            enable_progress_bar=False,
            enable_model_summary=False,
            limit_val_batches=0,
            num_sanity_val_steps=0,
            callbacks=[timer],
        )
        loader = DataLoader(batches, batch_size=None, collate_fn=identity_collate)
        trainer.fit(fc, train_dataloaders=loader)
        return timer.seconds

    plain(), lightning()  # warm-up
    pairs = [(plain(), lightning()) for _ in range(repeats)]
    return 100.0 * (statistics.median(lt for _, lt in pairs) / statistics.median(pt for pt, _ in pairs) - 1.0)


def inference_figures(model: UST, s: Samples, seed: int, n_single: int = 200, n_64: int = 20) -> dict[str, float]:
    """Eval-mode latency of one scene (batch 1, median ms) and throughput at batch 64 (samples/s)."""
    model.eval()
    singles = random_batches(s, 1, n_single, seed + 1)
    b64 = random_batches(s, 64, n_64, seed + 2)
    with torch.inference_mode():
        for b in singles[:10]:
            model(b)
        lat = []
        for b in singles:
            t0 = time.perf_counter()
            model(b)
            lat.append(time.perf_counter() - t0)
        for b in b64[:2]:
            model(b)
        t0 = time.perf_counter()
        for b in b64:
            model(b)
        rate = 64 * len(b64) / (time.perf_counter() - t0)
    model.train()
    return {"latency_b1_ms": 1e3 * statistics.median(lat), "infer_b64_samples_per_s": rate}


def _rounds(fns: dict[str, Callable[[], float]], rounds: int) -> Iterator[dict[str, float]]:
    for _ in range(rounds):
        yield {k: f() for k, f in fns.items()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--raw", type=Path, default=None, help="ApolloScape training directory")
    ap.add_argument("--batch-size", type=int, default=128)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--steps", type=int, default=10, help="training steps per round and variant")
    ap.add_argument("--rounds", type=int, default=5, help="interleaved rounds; medians are reported")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--compile", action="store_true", help="also measure torch.compile(model)")
    ap.add_argument("--bf16", action="store_true", help="also measure bfloat16 autocast")
    ap.add_argument("--json", action="store_true", help="print one JSON object only")
    ap.add_argument("--omp-passive", action="store_true", help="OMP_WAIT_POLICY=PASSIVE: faster on a shared CPU")
    args = ap.parse_args()

    torch.set_num_threads(args.threads)
    torch.manual_seed(args.seed)
    s = load_samples(args.raw or default_raw_dir())
    batches = random_batches(s, args.batch_size, args.steps, args.seed)
    pts = float(np.mean([b.points.shape[0] / b.batch_size for b in batches]))
    pmax = float(np.mean([int(torch.bincount(b.point_sample).max()) for b in batches]))

    variants: dict[str, Callable[[Batch], float]] = {
        "model": make_step(build_model()),
        "naive": make_step(build_model(naive=True)),
    }
    if args.compile:
        variants["compile"] = make_step(build_model(), compile_model=True)
    if args.bf16:
        variants["bf16"] = make_step(build_model(), bf16=True)
    for step in variants.values():  # warm-up (and compilation) outside the timed rounds
        for b in batches[:3]:
            step(b)
    fns = {k: (lambda st=st: train_rate(st, batches)) for k, st in variants.items()}
    per_round = list(_rounds(fns, args.rounds))
    rate = {k: statistics.median(r[k] for r in per_round) for k in variants}
    best = {k: max(r[k] for r in per_round) for k in variants}

    model = build_model()
    overhead = lightning_overhead_pct(batches * 3, repeats=5)  # 30 steps a run: the fixed per-epoch hooks amortise
    inf = inference_figures(model, s, args.seed)

    out = {
        "model_samples_per_s": rate["model"],
        "naive_samples_per_s": rate["naive"],
        "lightning_overhead_pct": overhead,
    }
    if args.json:
        print(json.dumps(out))
        return
    print(f"ApolloScape train samples: {len(s)}, batch {args.batch_size}, {pts:.1f} points/sample (padded: {pmax:.0f})")
    policy = os.environ.get("OMP_WAIT_POLICY", "default")
    print(f"threads {torch.get_num_threads()}, OMP_WAIT_POLICY={policy}, load average {os.getloadavg()[0]:.1f}")
    print(f"{args.rounds} rounds x {args.steps} steps, median / best round:")
    for k in variants:
        print(f"  train {k:8s} {rate[k]:8.0f} / {best[k]:8.0f} samples/s   x{rate[k] / rate['naive']:.2f} vs naive")
    print(f"  lightning fit overhead vs a plain torch loop (same module, same steps): {overhead:.1f} %")
    print(f"  inference: batch 1 {inf['latency_b1_ms']:.2f} ms/scene, batch 64 {inf['infer_b64_samples_per_s']:.0f}/s")


if __name__ == "__main__":
    main()
