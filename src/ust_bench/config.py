"""Run settings: one frozen dataclass per kind of run, the single home of every default.

A run's settings are built in one place from three layers (:func:`resolve_train`, :func:`resolve_eval`):

1. the code's defaults, the field defaults below (each with why it is what it is);
2. the dataset's recipe (``DatasetEntry.recipe``: what was chosen on that dataset's validation split, see
   docs/results.md), which overrides (1);
3. the user's options (the CLI's flags, or a caller's keywords), which override (2); ``None`` means "not given".

Every other module reads the resolved object and repeats no default: the CLI maps its options onto it (its options
default to ``None``), ``Forecaster``'s keyword defaults are these fields, and the checkpoint stores the resolved
:class:`TrainConfig` whole (hyper-parameter ``run_config``), so ``eval``, ``predict``, ``export`` and ``info`` read
what the run really used.

This module imports nothing heavy (no torch, numpy or Lightning): the CLI builds its help texts from it at start-up.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass, fields
from typing import Any, Final, Literal

#: The encoder's input feature groups (paper section III-A: position, time, velocity, type, is-target flag).
DEFAULT_FEATURES: Final[str] = "xy,t,v,type,id"
#: Where a resolved value came from.
Source = Literal["default", "recipe", "option"]


@dataclass(frozen=True)
class TrainConfig:
    """Every setting of one training run (``ust-bench train``, ``ablate``, ``reproduce``, ``demo``).

    The data fields window and augment the training data; the model fields are ``Forecaster``'s hyper-parameters;
    the optimisation fields drive the Trainer.
    """

    dataset: str = ""
    # --- data ---
    #: Neighbour range in the store's unit (m; NGSIM: ft). None: the dataset's own default (its store's).
    context_range: float | None = None
    #: Rotate each sample to the target's heading. The paper uses a translation-only target frame.
    align_heading: bool = False
    #: Only the N other agents nearest the target are context (beyond the paper); None: every agent in range.
    max_neighbours: int | None = None
    #: Paper section IV-B: batch 128.
    batch_size: int = 128
    #: Random rotations of each training sample: the point set has no preferred orientation (8 % WSADE at 50 epochs
    #: on ApolloScape, docs/results.md).
    augment_rotation: bool = True
    #: Drop each sample's history points at a rate in [0, P] (missing-observation augmentation); 0 in the paper.
    augment_drop: float = 0.0
    #: Argoverse: also train on every other track observed through the whole window (not only the AGENT).
    train_full_tracks: bool = False
    #: Train on train + val and keep the last epoch (the selection protocol's last step; nothing is validated).
    final_fit: bool = False
    #: Cross-validation fold (ETH/UCY: its test scene is held out); None for datasets without folds.
    fold: str | None = None
    # --- model ---
    #: ``ust`` or a trainable baseline (``lstm``, ``lstm_map``).
    network: str = "ust"
    #: UST's decoder, a key of ``DECODERS``: the paper's deterministic LSTM decoder.
    decoder: str = "lstm"
    features: str = DEFAULT_FEATURES
    #: Encoder width D (paper: 128).
    width: int = 128
    #: Linear-BN-ReLU blocks per stage (paper: 2).
    n_layers: int = 2
    #: Embed-and-pool stages (paper: 2, one refinement; Fig. 6 saturates there).
    iterations: int = 2
    #: Pool the target's own points separately too (docs/model.md: the paper's target feature).
    target_branch: bool = True
    context_dropout: float = 0.0
    #: Scale the scene context by a learned gate initialised at 0, so training starts as the context control
    #: (beyond the paper; models/encoder.py). Needs ``target_branch``.
    context_gate: bool = False
    #: Scale of the is-target input feature.
    id_weight: float = 1.0
    #: Decoder LSTM hidden size (paper: 128).
    hidden: int = 128
    dec_dropout: float = 0.0
    #: ``residual`` (corrections to constant velocity), ``displacement`` or ``position`` (models/decoders/lstm.py).
    dec_output: str = "residual"
    #: Feed the target's last state (position, velocity) to the decoder.
    dec_state: bool = True
    #: K of a stochastic decoder; None: the dataset's (``DatasetSpec.num_modes``).
    num_modes: int | None = None
    noise_dim: int = 16
    noise_scale: float = 1.0
    # --- optimisation ---
    #: Paper section IV-B: 50 epochs.
    epochs: int = 50
    #: Paper section IV-B: Adam, learning rate 3e-4.
    lr: float = 3e-4
    #: Paper section IV-B: weight decay 1e-4 (on weight matrices only).
    weight_decay: float = 1e-4
    #: ``constant`` (the paper states none) or ``cosine``.
    schedule: str = "constant"
    #: Per-type loss weights: ``none``, ``wsade`` (leaderboard weight / class frequency) or six numbers.
    type_weights: str = "none"
    seed: int = 0
    #: Batches per epoch (quick runs); None: the whole split.
    limit_train_batches: int | None = None
    # --- hardware (Lightning) ---
    devices: str = "1"
    num_nodes: int = 1
    strategy: str = "auto"

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, values: Mapping[str, Any]) -> TrainConfig:
        """A config from :meth:`to_dict`'s output; keys this version does not know are ignored."""
        known = {f.name for f in fields(cls)}
        return cls(**{k: v for k, v in values.items() if k in known})


#: The TrainConfig fields that say where a run trains (Lightning's hardware), not what it learns.
HARDWARE_FIELDS: Final[tuple[str, ...]] = ("devices", "num_nodes", "strategy")

#: The TrainConfig fields that size the network (the paper gives them for Argoverse only).
SIZE_FIELDS: Final[tuple[str, ...]] = ("width", "n_layers", "hidden")

#: The TrainConfig fields that are ``Forecaster`` hyper-parameters as they stand (the others are resolved against
#: the data first: type weights, context range, modes, fold; or drive the Trainer).
MODEL_FIELDS: Final[tuple[str, ...]] = (
    "network",
    "decoder",
    "features",
    "width",
    "n_layers",
    "iterations",
    "target_branch",
    "context_dropout",
    "context_gate",
    "id_weight",
    "hidden",
    "dec_dropout",
    "dec_output",
    "dec_state",
    "noise_dim",
    "noise_scale",
    "lr",
    "weight_decay",
    "schedule",
    "augment_drop",
    "train_full_tracks",
    "final_fit",
)


@dataclass(frozen=True)
class EvalConfig:
    """Every setting of one evaluation (``ust-bench eval``; ``ablate`` and ``reproduce`` score with it too)."""

    dataset: str = ""
    #: The split scored: the validation split (test splits are for the reported rows only).
    split: str = "val"
    #: Metric keys; empty: the dataset's own (``DatasetSpec.metrics``).
    metrics: tuple[str, ...] = ()
    #: Evaluation needs no gradients: a larger batch than training's.
    batch_size: int = 256
    #: Append a result record under ``results/``.
    record: bool = True
    fold: str | None = None
    #: Test-time rotation averaging over this many evenly spaced angles (1: off; beyond the paper, issue 20).
    rotations: int = 1
    #: Further checkpoints whose predictions are averaged with the main one's (a seed ensemble; beyond the paper).
    ensemble: tuple[str, ...] = ()
    #: ``CLASS=CKPT[,CKPT...]`` pairs: that metric class's objects (ApolloScape: vehicle, pedestrian, bicycle) take
    #: their prediction from CKPT instead, or from the seed ensemble of several (the paper's separate pedestrian
    #: model: ``pedestrian=<pedestrian-weighted run>``).
    class_models: tuple[str, ...] = ()

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


@dataclass(frozen=True)
class DemoConfig:
    """The settings of ``ust-bench demo`` (the main job on the synthetic default); each training part is a
    :class:`TrainConfig` of its dataset resolved with these as options. The defaults are the runs behind the demo
    figures documented in docs/results.md."""

    #: UST epochs on the ApolloScape-format traffic (~12k samples): where the context beats CV clearly.
    epochs: int = 20
    #: Epochs of the lane-map part (the centerline decoder on Argoverse-format sequences); 0 skips it.
    lane_epochs: int = 10
    #: The LSTM+map baseline is cheap: it gets this many times the lane part's epochs.
    lstm_map_epoch_factor: int = 5
    #: Seeds the synthetic data and the training.
    seed: int = 0
    #: A constant learning rate: the short demo runs are far from a schedule's tail.
    schedule: str = "constant"
    #: The lane part's decoder output (the recipe's displacement output is Argoverse's real-data choice).
    lane_dec_output: str = "residual"
    #: The lane part trains on unrotated synthetic scenes (the lanes share one frame).
    lane_augment_rotation: bool = False


def _layered(cls: type, dataset: str, recipe: Mapping[str, Any], options: Mapping[str, Any]) -> tuple[Any, dict]:
    known = {f.name for f in fields(cls)} - {"dataset"}
    for layer, values in (("recipe", recipe), ("option", options)):
        unknown = sorted(set(values) - known)
        if unknown:
            raise ValueError(f"unknown {cls.__name__} {layer} key(s) {unknown}; valid: {sorted(known)}")
    sources: dict[str, Source] = {name: "default" for name in sorted(known)}
    values: dict[str, Any] = {}
    for layer, given in (("recipe", recipe), ("option", options)):
        for k, v in given.items():
            if v is not None:
                values[k] = tuple(v) if isinstance(v, list) else v
                sources[k] = layer  # type: ignore[assignment]
    return cls(dataset=dataset, **values), sources


def resolve_train(dataset: str, **options: Any) -> TrainConfig:
    """The settings of a training run on ``dataset``: code defaults, then its recipe, then ``options``
    (``None`` values are "not given").

    Raises:
        ValueError: an unknown dataset, or an option or recipe key that is not a :class:`TrainConfig` field.
    """
    return resolve_train_sources(dataset, **options)[0]


def resolve_train_sources(dataset: str, **options: Any) -> tuple[TrainConfig, dict[str, Source]]:
    """:func:`resolve_train` and where each value came from (``default``, ``recipe`` or ``option``)."""
    from ust_bench.datasets import get_dataset

    return _layered(TrainConfig, dataset, get_dataset(dataset).recipe, options)


def resolve_eval(dataset: str, **options: Any) -> EvalConfig:
    """The settings of an evaluation on ``dataset`` (code defaults, then ``options``; no recipe)."""
    from ust_bench.datasets import get_dataset

    get_dataset(dataset)
    return _layered(EvalConfig, dataset, {}, options)[0]
