"""Trajectory metrics as torchmetrics classes, their functional twins, and the ``METRICS`` registry.

Each metric follows the torchmetrics pattern (``MeanSquaredError``): the maths lives once in a private
``_*_update`` / ``_*_compute`` pair, the class only holds sum/count states with ``dist_reduce_fx="sum"`` (so
DDP sync and ``merge_state`` are exact), and a public function computes the same value in one call.

One file per family, each stating the conventions of the official code it matches (see docs/metrics.md and
PROTOCOLS.md):

- :mod:`~ust_bench.metrics.base`: the shared ``update(pred, target, mask, agent_type, prob=None)`` contract, the
  scored mode of the deterministic metrics (the most likely one), the sum/count states, the metric-class table;
- :mod:`~ust_bench.metrics.displacement`: ADE / FDE, pooled over valid (sample, step) pairs (paper section IV-A);
- :mod:`~ust_bench.metrics.weighted`: per-class ADE / FDE and their weighted sums, ApolloScape's WSADE / WSFDE,
  over a dataset's metric classes (``DatasetSpec.metric_classes``);
- :mod:`~ust_bench.metrics.best_of_k`: minADE / minFDE / miss rate (argoverse-api);
- :mod:`~ust_bench.metrics.best_of_n`: Social-GAN's best of N, per window and per pedestrian (ETH/UCY);
- :mod:`~ust_bench.metrics.rmse`: RMSE per future step (NGSIM, conv-social-pooling).

Every class shares one ``update`` signature so that any of them can live in one ``MetricCollection`` (see
:func:`build_metrics`).
"""

from __future__ import annotations

import inspect
from collections.abc import Callable, Iterable
from functools import partial
from typing import Any, Final

from torchmetrics import Metric, MetricCollection

from ust_bench import registry
from ust_bench.datasets.apolloscape.spec import APOLLOSCAPE
from ust_bench.metrics.best_of_k import (
    DEFAULT_K,
    DEFAULT_MISS_THRESHOLD,
    MinADE,
    MinFDE,
    MissRate,
    min_ade,
    min_fde,
    miss_rate,
)
from ust_bench.metrics.best_of_n import (
    SGAN_SAMPLES,
    MinADEPerAgent,
    MinADEPerWindow,
    MinFDEPerAgent,
    MinFDEPerWindow,
    WindowCount,
    min_ade_per_agent,
    min_ade_per_window,
    min_fde_per_agent,
    min_fde_per_window,
)
from ust_bench.metrics.displacement import ADE, FDE, ade, fde
from ust_bench.metrics.rmse import RMSEPerStep, rmse_per_step
from ust_bench.metrics.weighted import (
    WeightedADE,
    WeightedFDE,
    per_class_ade,
    per_class_fde,
    weighted_ade,
    weighted_fde,
)

__all__ = [
    "ADE",
    "CLASS_NAMES",
    "DEFAULT_K",
    "DEFAULT_MISS_THRESHOLD",
    "FDE",
    "METRICS",
    "SGAN_SAMPLES",
    "MinADE",
    "MinADEPerAgent",
    "MinADEPerWindow",
    "MinFDE",
    "MinFDEPerAgent",
    "MinFDEPerWindow",
    "MissRate",
    "RMSEPerStep",
    "WeightedADE",
    "WeightedFDE",
    "WindowCount",
    "ade",
    "build_metrics",
    "fde",
    "metric_kwargs",
    "min_ade",
    "min_ade_per_agent",
    "min_ade_per_window",
    "min_fde",
    "min_fde_per_agent",
    "min_fde_per_window",
    "miss_rate",
    "per_class_ade",
    "per_class_fde",
    "rmse_per_step",
    "weighted_ade",
    "weighted_fde",
]

#: The metric classes behind the registry's per-class and weighted names (``ade_<class>``, ``wsade``): the
#: leaderboard's that defines them, ApolloScape's, read from its spec (the registry names are global, so they are
#: bound here once; a model scores them from the names alone).
_CLASSES: Final = APOLLOSCAPE.metric_classes
#: Class names in the order of the per-class states.
CLASS_NAMES: Final[tuple[str, ...]] = tuple(_CLASSES)

#: CLI name -> metric factory. Every metric takes the same ``update(pred, target, mask, agent_type, prob)``.
_FACTORIES: Final[dict[str, Callable[..., Metric]]] = {
    "ade": ADE,
    "fde": FDE,
    **{f"ade_{c}": partial(ADE, agent_class=c, classes=_CLASSES) for c in CLASS_NAMES},
    **{f"fde_{c}": partial(FDE, agent_class=c, classes=_CLASSES) for c in CLASS_NAMES},
    "wsade": partial(WeightedADE, classes=_CLASSES),
    "wsfde": partial(WeightedFDE, classes=_CLASSES),
    "min_ade": MinADE,
    "min_fde": MinFDE,
    "miss_rate": MissRate,
    "rmse": RMSEPerStep,
    "min_ade_20": MinADEPerWindow,
    "min_fde_20": MinFDEPerWindow,
    "min_ade_20_ped": MinADEPerAgent,
    "min_fde_20_ped": MinFDEPerAgent,
    "windows": WindowCount,
}
#: Name -> factory, in the order (and with exactly the names) of :data:`ust_bench.registry.METRICS`, the names' one
#: home; a name without a factory fails at import.
METRICS: Final[dict[str, Callable[..., Metric]]] = {name: _FACTORIES[name] for name in registry.METRICS}


def _named_params(factory: Callable[..., Metric]) -> set[str]:
    """Explicit keyword parameters of a factory (``**kwargs`` of ``Metric`` excluded)."""
    params = inspect.signature(factory).parameters.values()
    return {p.name for p in params if p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY)}


def metric_kwargs(names: Iterable[str], fut_steps: int) -> dict[str, Any]:
    """The constructor keywords a set of registry names needs from the dataset (``fut_steps`` for ``rmse``)."""
    return {"fut_steps": fut_steps} if "rmse" in set(names) else {}


def build_metrics(names: Iterable[str], **kw: Any) -> MetricCollection:
    """Build a ``MetricCollection`` keyed by registry name.

    Each factory receives only the keyword arguments it names (e.g. ``k`` goes to the best-of-K metrics,
    ``fut_steps`` to ``rmse``). Compute groups are disabled: metrics of one class with identical states after
    the first batch (``ade`` and ``ade_vehicle`` on an all-vehicle batch) must not be merged.

    Args:
        names: keys of ``METRICS``.
        kw: constructor arguments, e.g. ``k=6``, ``miss_threshold=2.0``, ``fut_steps=25``.

    Returns:
        The collection; use ``.clone(prefix="val/")`` for one object per stage.

    Raises:
        KeyError: an unknown name (the message lists the valid ones).
        TypeError: a keyword that none of the chosen metrics takes, or a missing required one.
    """
    names = list(names)
    unknown = [n for n in names if n not in METRICS]
    if unknown:
        raise KeyError(f"unknown metric(s) {unknown}; valid names: {', '.join(sorted(METRICS))}")
    if not names:
        raise ValueError(f"no metric named; valid names: {', '.join(sorted(METRICS))}")
    used: set[str] = set()
    built: dict[str, Metric] = {}
    for name in names:
        factory = METRICS[name]
        params = _named_params(factory)
        args = {key: value for key, value in kw.items() if key in params}
        used |= args.keys()
        try:
            built[name] = factory(**args)
        except TypeError as exc:
            raise TypeError(f"metric {name!r}: {exc} (pass it to build_metrics as a keyword)") from exc
    unused = sorted(set(kw) - used)
    if unused:
        raise TypeError(f"keyword(s) {unused} are taken by none of the metrics {names}")
    return MetricCollection(built, compute_groups=False)
