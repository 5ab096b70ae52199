"""The one LightningModule: UST (or a trainable baseline) + loss + one MetricCollection per stage.

Hyper-parameters are flat primitives saved with ``save_hyperparameters()``, so ``Forecaster.load_from_checkpoint
(path)`` rebuilds the whole model with nothing else. The optimiser follows the paper's implementation details
(section IV-B): Adam, lr 3e-4, weight decay 1e-4 (applied, as in nanoGPT, only to weight matrices), batch 128, 50
epochs.

This is the only module of ``models/`` that imports Lightning; it imports no dataset reader.
"""

from __future__ import annotations

import math
import random
from typing import Any

import lightning as L
import numpy as np
import torch

from ust_bench import registry
from ust_bench.config import TrainConfig
from ust_bench.data.batch import Batch
from ust_bench.data.spec import NUM_AGENT_TYPES
from ust_bench.metrics import build_metrics, metric_kwargs
from ust_bench.models.baselines import BASELINES
from ust_bench.models.decoders import DECODERS
from ust_bench.models.decoders.base import Prediction
from ust_bench.models.ust import build_ust

#: Networks the module can train: UST itself, or a trainable baseline (one home: ``ust_bench.registry``).
NETWORKS: tuple[str, ...] = registry.NETWORKS
#: The defaults of every hyper-parameter: the fields of the one run configuration (``ust_bench.config``), so the
#: module and the CLI cannot disagree.
_D = TrainConfig


def parse_type_weights(spec: str) -> list[float]:
    """Per-AgentType loss weights from ``"w0,w1,...,w5"`` (empty: all 1)."""
    if not spec:
        return [1.0] * NUM_AGENT_TYPES
    values = [float(v) for v in spec.split(",")]
    if len(values) != NUM_AGENT_TYPES or any(v < 0 or not math.isfinite(v) for v in values):
        raise ValueError(f"type_weights needs {NUM_AGENT_TYPES} non-negative numbers, got {spec!r}")
    return values


class Forecaster(L.LightningModule):
    """Trains and evaluates one trajectory predictor.

    Args:
        hist_steps: Th of the dataset.
        fut_steps: Tf of the dataset.
        network: ``"ust"`` or a trainable baseline name (``"lstm"``).
        decoder: UST decoder, a key of ``DECODERS``.
        features: encoder input groups (``"xy,t,v,type,id"``; the ablation drops groups).
        width: encoder width D (paper: 128).
        n_layers: Linear-BN-ReLU blocks per stage (paper: 2).
        iterations: embed-and-pool stages (paper: 2).
        target_branch: pool the target's own points separately too (see ``models/encoder.py``).
        context_dropout: dropout on the pooled context.
        context_gate: scale the scene context by a learned gate initialised at 0 (beyond the paper).
        id_weight: scale of the is_target feature.
        hidden: decoder LSTM hidden size (paper: 128).
        dec_dropout: dropout on the decoder input.
        dec_output: decoder output parameterisation: ``"residual"`` (corrections to constant velocity),
            ``"displacement"`` (per-step displacements, the decoder's own default) or ``"position"``; see
            ``models/decoders/lstm.py``.
        num_modes: K of the stochastic decoders.
        noise_dim: noise width of the variety decoder.
        noise_scale: std of the injected noise.
        lr: Adam learning rate (paper: 3e-4).
        weight_decay: L2 on weight matrices (paper: 1e-4).
        max_epochs: length of the schedule (paper: 50).
        schedule: ``"constant"`` (the paper) or ``"cosine"``.
        type_weights: per-AgentType loss weights ``"w0,...,w5"``; see :func:`parse_type_weights`.
        metrics: comma-separated keys of ``metrics.METRICS`` logged per stage.
        primary_metric: the key whose validation value selects checkpoints.
        dataset: name of the dataset it was trained on (recorded for results).
        fold: the cross-validation fold it was trained on (``DatasetSpec.folds``, e.g. ETH/UCY's ``"eth"``), "" for
            none; recorded so that eval scores it only on that fold's held-out scene.
        context_range: windowing range of the training data in its CLI unit (m; ft for NGSIM), recorded so
            eval/predict window alike; None when not recorded (eval then takes the dataset's default). 0 is a
            real value: the target's own points only (the context control).
        align_heading: whether the training data was heading-aligned, recorded likewise.
        max_neighbours: the cap on context agents of the training data (None: all), recorded likewise.
        augment_drop: P of the missing-observation augmentation the training data had (``--augment-drop``), recorded
            so that the run gets its own table row; the augmentation itself runs in the dataset.
        train_full_tracks: whether the training split also targeted every fully observed track, recorded likewise.
        final_fit: whether it was trained on the training and validation files together (``--final-fit``: the
            last epoch is kept, nothing was selected on validation), recorded likewise.
        sources: the origins of the training data per split (``train=forecasting_3k+tnt_train;heldout=tnt_val``),
            recorded where the data pooled several archives or folders, or held a separate validation source
            (``--val-raw``); empty for one origin.
        run_config: the whole resolved :class:`~ust_bench.config.TrainConfig` of the run (a dict), kept in the
            checkpoint for ``info``, ``eval`` and ``export``; the model reads nothing from it.

    Defaults are the fields of :class:`~ust_bench.config.TrainConfig` (``num_modes``: a stochastic decoder's K
    when the run resolved none; ``type_weights``: the resolved numbers, empty for none).
    """

    def __init__(
        self,
        hist_steps: int,
        fut_steps: int,
        network: str = _D.network,
        decoder: str = _D.decoder,
        features: str = _D.features,
        width: int = _D.width,
        n_layers: int = _D.n_layers,
        iterations: int = _D.iterations,
        target_branch: bool = _D.target_branch,
        context_dropout: float = _D.context_dropout,
        context_gate: bool = _D.context_gate,
        id_weight: float = _D.id_weight,
        hidden: int = _D.hidden,
        dec_dropout: float = _D.dec_dropout,
        dec_output: str = _D.dec_output,
        dec_state: bool = _D.dec_state,
        num_modes: int = 6,
        noise_dim: int = _D.noise_dim,
        noise_scale: float = _D.noise_scale,
        lr: float = _D.lr,
        weight_decay: float = _D.weight_decay,
        max_epochs: int = _D.epochs,
        schedule: str = _D.schedule,
        type_weights: str = "",
        metrics: str = "ade,fde",
        primary_metric: str = "ade",
        dataset: str = "",
        fold: str = "",
        context_range: float | None = None,
        align_heading: bool = _D.align_heading,
        max_neighbours: int | None = _D.max_neighbours,
        augment_drop: float = _D.augment_drop,
        train_full_tracks: bool = _D.train_full_tracks,
        final_fit: bool = _D.final_fit,
        sources: str = "",
        run_config: dict[str, Any] | None = None,
    ) -> None:
        super().__init__()
        self.save_hyperparameters()
        if network == "ust":
            dec_kw: dict[str, Any] = {
                "hidden": hidden,
                "dropout": dec_dropout,
                "output": dec_output,
                "use_state": dec_state,
            }
            if decoder in DECODERS and DECODERS[decoder].stochastic:
                dec_kw |= {"num_modes": num_modes, "noise_dim": noise_dim, "noise_scale": noise_scale}
            self.net = build_ust(
                hist_steps,
                fut_steps,
                decoder=decoder,
                encoder_kw={
                    "features": features,
                    "width": width,
                    "n_layers": n_layers,
                    "iterations": iterations,
                    "target_branch": target_branch,
                    "context_dropout": context_dropout,
                    "id_weight": id_weight,
                    **({"context_gate": True} if context_gate else {}),
                },
                decoder_kw=dec_kw,
            )
        elif network in NETWORKS:
            self.net = BASELINES[network](hist_steps, fut_steps, hidden=hidden, dropout=dec_dropout)
        else:
            raise ValueError(f"unknown network {network!r}; valid: {list(NETWORKS)}")
        if schedule not in registry.SCHEDULES:
            raise ValueError(f"schedule must be one of {registry.SCHEDULES}, got {schedule!r}")
        self.register_buffer("type_weight", torch.tensor(parse_type_weights(type_weights)), persistent=False)
        names = [m for m in metrics.split(",") if m]
        base = build_metrics(names, **metric_kwargs(names, fut_steps))
        self.train_metrics = base.clone(prefix="train/")
        self.val_metrics = base.clone(prefix="val/")
        self.test_metrics = base.clone(prefix="test/")

    def forward(self, batch: Batch) -> Prediction:
        return self.net(batch)

    def _shared_step(self, batch: Batch, stage: str) -> torch.Tensor:
        pred = self.net(batch)
        weight = self.type_weight[batch.agent_type]  # [B]
        loss = self.net.loss(pred, batch, weight)
        metrics = {"train": self.train_metrics, "val": self.val_metrics, "test": self.test_metrics}[stage]
        traj = pred.traj.detach()  # [B, K, Tf, 2]
        metrics.update(traj, batch.fut, batch.fut_mask, agent_type=batch.agent_type, prob=pred.prob, group=batch.group)
        bs = batch.batch_size
        self.log(f"{stage}/loss", loss, batch_size=bs, on_step=stage == "train", on_epoch=True, sync_dist=True)
        return loss

    def training_step(self, batch: Batch, batch_idx: int) -> torch.Tensor:
        return self._shared_step(batch, "train")

    def validation_step(self, batch: Batch, batch_idx: int) -> None:
        self._shared_step(batch, "val")

    def test_step(self, batch: Batch, batch_idx: int) -> None:
        self._shared_step(batch, "test")

    def _log_metrics(self, stage: str) -> None:
        metrics = {"train": self.train_metrics, "val": self.val_metrics, "test": self.test_metrics}[stage]
        values = metrics.compute()  # torchmetrics syncs sum states across ranks here
        flat: dict[str, torch.Tensor] = {}
        for k, v in values.items():
            if v.dim() == 0:
                flat[k] = v.float()
            else:  # a per-step vector (NGSIM RMSE): one entry per step, 1-based
                flat |= {f"{k}_{i + 1}": x.float() for i, x in enumerate(v)}
        self.log_dict(flat, sync_dist=False)
        metrics.reset()

    def on_train_epoch_end(self) -> None:
        self._log_metrics("train")

    # --- resumable randomness: the variety decoder's noise and dropout draw from the global RNGs, which
    # Lightning's checkpoints do not hold; a resumed run restores them so that it equals an uninterrupted one.
    def on_save_checkpoint(self, checkpoint: dict[str, Any]) -> None:
        _, key, pos, has_gauss, gauss = np.random.get_state()  # as tensors and numbers: torch.load(weights_only)
        checkpoint["rng_states"] = {
            "torch": torch.get_rng_state(),
            "cuda": torch.cuda.get_rng_state_all() if torch.cuda.is_available() else [],
            "numpy": (torch.from_numpy(key.astype(np.int64)), int(pos), int(has_gauss), float(gauss)),
            "python": random.getstate(),
        }

    def on_load_checkpoint(self, checkpoint: dict[str, Any]) -> None:
        # Only when a Trainer resumes (``fit(ckpt_path=...)``; a plain ``load_from_checkpoint`` has none): it
        # restores before it creates the training iterator, which draws from the torch RNG, exactly as the
        # uninterrupted run drew after saving.
        states = checkpoint.get("rng_states")
        if states is None or getattr(self, "_trainer", None) is None:
            return
        torch.set_rng_state(states["torch"])
        if states["cuda"] and torch.cuda.is_available():
            torch.cuda.set_rng_state_all(states["cuda"])
        key, pos, has_gauss, gauss = states["numpy"]
        np.random.set_state(("MT19937", key.numpy().astype(np.uint32), pos, has_gauss, gauss))
        random.setstate(states["python"])

    def on_validation_epoch_end(self) -> None:
        self._log_metrics("val")

    def on_test_epoch_end(self) -> None:
        self._log_metrics("test")

    def configure_optimizers(self) -> Any:
        hp = self.hparams
        decay = [p for p in self.parameters() if p.requires_grad and p.dim() >= 2]
        no_decay = [p for p in self.parameters() if p.requires_grad and p.dim() < 2]
        opt = torch.optim.Adam(
            [{"params": decay, "weight_decay": hp.weight_decay}, {"params": no_decay, "weight_decay": 0.0}],
            lr=hp.lr,
            foreach=True,  # multi-tensor ops: the same numbers, ~0.25 ms less per step here
        )
        if hp.schedule == "constant":
            return opt
        sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=max(hp.max_epochs, 1), eta_min=hp.lr * 0.05)
        return {"optimizer": opt, "lr_scheduler": {"scheduler": sched, "interval": "epoch"}}
