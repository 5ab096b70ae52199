"""What a dataset offers the generic pipeline: one small :class:`DatasetEntry` per dataset, composed of parts.

Each dataset package (``ust_bench.datasets.<name>``) builds its entry from its own reader, prepared store and
leaderboard, and ``ust_bench.datasets.DATASETS`` maps names to entries. Generic code (the DataModule, the bench
library, the CLI) only ever talks to these parts, so it imports no dataset package and knows no raw format; adding
a dataset is one new folder and one registry line.

This module imports nothing heavy (no torch, numpy or pyarrow): the CLI builds its Enums from the registry at
start-up.
"""

from __future__ import annotations

import importlib
from abc import ABC, abstractmethod
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

from ust_bench.data.spec import DatasetSpec

if TYPE_CHECKING:  # annotations only: importing these pulls in numpy, pyarrow and torch
    from rich.table import Table
    from torch.utils.data import Dataset

    from ust_bench.data.windows import Recording


@dataclass(frozen=True)
class Lazy:
    """A function of ``module`` that is imported on its first call, so building an entry imports nothing heavy
    (a class rather than a closure, so entries pickle into ``ddp_spawn`` workers).

    Attributes:
        module: dotted module path, e.g. ``"ust_bench.datasets.apolloscape.reader"``.
        name: the function's name in it.
    """

    module: str
    name: str

    def __call__(self, *args: Any, **kwargs: Any) -> Any:
        return getattr(importlib.import_module(self.module), self.name)(*args, **kwargs)


#: A progress callback: called once per raw file (or archive member) done, in the calling process.
Progress = Callable[[Any], None]
#: A prepare result: (directory, manifest, reused).
Prepared = tuple[Path, dict[str, Any], bool]


@dataclass(frozen=True)
class Reader:
    """A raw format: how to find its files, split them, and read one.

    Attributes:
        discover: ``--raw`` (a directory, an archive, a file or a list of them) -> the raw sources, sorted.
        split_files: raw sources -> split name -> sources (the dataset's split rule, defined once); a dataset with
            folds (``DatasetSpec.folds``) takes ``(sources, fold)``.
        read: one raw source -> its recordings (for point-set shards); None when the dataset's store reads the
            files itself (NGSIM's lazily cut store).
        split_aware: ``read`` takes ``(source, split)``: one file gives different recordings to different splits
            (ETH/UCY cuts each training scene into a training and a validation part).
        read_many: optional batch form of ``read`` for formats of many small files: a list of sources -> for
            each, what ``read`` returns or the ``SkipRecording`` it raises (raising the first bad source's error,
            in order, as ``read`` would). ``prepare`` then reads each pool task's sources in one call.
    """

    discover: Callable[[Any], list[Path]]
    split_files: Callable[..., dict[str, list[Path]]]
    read: Callable[..., Sequence[Recording]] | None = None
    split_aware: bool = False
    read_many: Callable[[list[Any]], list[Any]] | None = None

    def splits(self, files: list[Path], fold: str | None = None) -> dict[str, list[Path]]:
        """The split rule applied to ``files``, for ``fold`` when the dataset has folds."""
        return self.split_files(files) if fold is None else self.split_files(files, fold)


class WindowingParams(Protocol):
    """What every store's windowing parameters offer (frozen dataclasses, hashed into the cache key):
    :class:`~ust_bench.data.windows.WindowParams` for point-set shards, NGSIM's ``HighwayWindowParams``."""

    @property
    def context_range(self) -> float:
        """The neighbour range in metres."""
        ...

    @property
    def min_future(self) -> int | None:
        """Valid future steps a target needs (None: the spec's; 0 keeps test input)."""
        ...


class PreparedStore(ABC):
    """A dataset's prepared form: how raw sources become a cached directory, and how a split of it is opened.

    Two implementations: :class:`ust_bench.data.store.PointSetStore` (parquet point-set shards, every dataset with
    fixed point sets) and NGSIM's lazily cut store (``ust_bench.datasets.ngsim.store``), whose point sets are cut
    per batch with the context box of train/eval.
    """

    #: ``manifest["layout"]``: "point-sets" or the lazily cut form's name.
    layout: str = "point-sets"
    #: What ``points/sample`` means in a prepare summary when point sets are not stored.
    stores_points: bool = True
    #: The unit of ``--context-range`` for this store ("m", or "ft" for NGSIM's protocol).
    context_unit: str = "m"

    @abstractmethod
    def params(
        self, spec: DatasetSpec, context_range: float | None, align_heading: bool, max_neighbours: int | None = None
    ) -> WindowingParams:
        """Windowing parameters from the CLI's options (``context_range`` in ``context_unit``; None: default;
        ``max_neighbours``: only that many nearest other agents as context, None: all)."""

    @abstractmethod
    def context_option(self, params: WindowingParams) -> float:
        """The context range of ``params`` as :meth:`params` takes it back (recorded in checkpoints)."""

    @abstractmethod
    def default_context(self, spec: DatasetSpec) -> float:
        """The default context range, in ``context_unit``."""

    def align_heading(self, params: WindowingParams) -> bool:
        """Whether ``params`` rotate samples to the target heading (recorded in checkpoints)."""
        return bool(getattr(params, "align_heading", False))

    def max_neighbours(self, params: WindowingParams) -> int | None:
        """The cap on context agents of ``params``, or None (recorded in checkpoints)."""
        return getattr(params, "max_neighbours", None)

    @abstractmethod
    def directory(
        self,
        cache_root: Path,
        spec: DatasetSpec,
        params: WindowingParams,
        splits: dict[str, list[Path]],
        extra: dict[str, Any],
    ) -> Path:
        """The deterministic cache directory of these sources and parameters (without preparing)."""

    @abstractmethod
    def prepare(
        self,
        spec: DatasetSpec,
        reader: Reader,
        splits: dict[str, list[Path]],
        cache_root: Path,
        params: WindowingParams,
        *,
        progress: Progress | None = None,
        extra: dict[str, Any] | None = None,
        lanes: Callable[..., Any] | None = None,
        workers: int | None = None,
        origins: Mapping[Any, str] | None = None,
    ) -> Prepared:
        """Convert (or find cached) the sources on ``workers`` processes (None: every core; 1: this process only);
        returns (directory, manifest, reused). The output does not depend on ``workers``. ``origins`` (source ->
        label, sources of several origins) names each recording ``<label>/<name>``; its labels are in ``extra``."""

    @abstractmethod
    def open(
        self, directory: Path, names: list[str], params: WindowingParams, spec: DatasetSpec, *, augment: bool, seed: int
    ) -> Dataset:
        """The prepared splits ``names`` of ``directory`` as one torch Dataset (batches from ``__getitems__``)."""

    def check_prepared(self, directory: Path, manifest: dict[str, Any], params: WindowingParams) -> None:
        """Refuse a given prepared directory windowed otherwise than ``params`` (a checkpoint's windowing); default:
        nothing to check (a store that cuts point sets per batch windows at load time).

        Raises:
            ValueError: the directory's windowing differs, naming the setting and both values.
        """
        return None

    def prediction_params(self, params: WindowingParams) -> WindowingParams:
        """The parameters that window raw *input* files (targets without a future kept); default: unchanged."""
        return params


@dataclass(frozen=True)
class Maps:
    """A dataset's lane maps (Argoverse): where they come from and the prepare hook that turns them into lanes.

    Attributes:
        needs_dir: maps come from ``--map-dir`` (Argoverse 1); False when every scenario ships its own (AV2).
        map_path: (recording, map_dir or None) -> the recording's map file, or None.
        hook: (spec, lane params, map_path of one recording) -> the ``prepare`` lane hook.
    """

    needs_dir: bool
    map_path: Callable[[Recording, Path | None], Path | None]
    hook: Callable[..., Callable[..., Any]]


@dataclass(frozen=True)
class Column:
    """One metric column of a :class:`PaperTable`.

    Attributes:
        label: the header.
        metric: the record metric key that fills it (a result record's ``metrics``).
        step: for a per-step metric (a list, NGSIM's ``rmse``), the 1-based step shown; None for a scalar metric.
    """

    label: str
    metric: str
    step: int | None = None

    @property
    def key(self) -> str:
        """The key of this column in a published row: the metric, or ``<metric>_<step>`` (e.g. ``rmse_25``, the
        forecaster's log key of the per-step value)."""
        return self.metric if self.step is None else f"{self.metric}_{self.step}"


class _PaperTableData:
    """What both table descriptions share: they are data, rendered by ``ust_bench.bench.tables.paper_table``."""


@dataclass(frozen=True)
class PaperTable(_PaperTableData):
    """A paper table as data: the published rows, and which record metrics fill the columns of ours.

    Rendered as ``method | source | <one column per Column>``: the published rows first (dimmed), then one row per
    run of the results (``bench.tables.latest_by_model``).

    Attributes:
        title: the table's caption (which paper table, units, where the published rows come from).
        columns: the metric columns.
        published: method -> its published values, keyed by :attr:`Column.key`; a missing key shows as ``-``.
        published_source: the source cell of every published row.
    """

    title: str
    columns: tuple[Column, ...]
    published: Mapping[str, Mapping[str, float]] = field(default_factory=dict)
    published_source: str = "published"


@dataclass(frozen=True)
class FoldTable(_PaperTableData):
    """A table of ADE / FDE pairs per cross-validation fold and their mean (ETH/UCY's Social-GAN Table 1).

    Rendered as ``method | source | protocol | <one column per fold> | avg``, one row per (method, protocol); our
    methods are the runs of the fold records (split = fold), AVG only when every fold is there.

    Attributes:
        title: the table's caption.
        folds: the fold columns, in order (``DatasetSpec.folds``).
        published: method -> (protocol, (ADE, FDE) in m per fold and then the average).
        published_source: the source cell of every published row.
        protocols: protocol label -> the (ADE, FDE) metric keys of a record.
        deterministic: the protocols shown for a model with one prediction.
        sampled: the protocols shown for a model with several samples.
        sampled_when: (best-of-N ADE key, first-sample ADE key): a model counts as sampled when the first is below
            the second on some fold.
    """

    title: str
    folds: tuple[str, ...]
    published: Mapping[str, tuple[str, tuple[tuple[float, float], ...]]]
    published_source: str
    protocols: Mapping[str, tuple[str, str]]
    deterministic: tuple[str, ...]
    sampled: tuple[str, ...]
    sampled_when: tuple[str, str]


@dataclass(frozen=True)
class Leaderboard:
    """A dataset's official evaluation: the submission files, the file scorer, and the paper table it feeds.

    Attributes:
        table: the paper's table as data (published rows, and which metrics fill ours), rendered beside our rows by
            ``ust_bench.bench.tables.paper_table``.
        write_submission: (world [N, K, Tf, 2], prob [N, K], meta, spec, out_dir) -> written paths; None when the
            dataset has no submission format.
        score: the official file scorer, called with the ``score`` command's options; None when there is none.
        score_options: which of the ``score`` command's options it takes (for a clear error when one is missing).
        render_scores: scores -> a rich Table, as ``score`` prints them.
    """

    table: PaperTable | FoldTable
    write_submission: Callable[..., list[Path]] | None = None
    score: Callable[..., dict[str, Any]] | None = None
    score_options: tuple[str, ...] = ()
    render_scores: Callable[[dict[str, Any], dict[str, Any]], Table] | None = None


@dataclass(frozen=True)
class Reproduction:
    """What ``ust-bench reproduce`` runs on a dataset whose public release is found under the data root.

    Attributes:
        train: the training data as released, relative to the data root (a folder or an archive).
        test_input: the official test input, when its ground truth is available too.
        test_gt: the official test ground truth (scored with the leaderboard's file scorer).
        baselines: the parameter-free baselines scored.
        groups: the ablation groups trained (``bench/ablate.py``: ``context``, ``models``, ``features``, ...).
        more_train: further training sources, pooled with ``train`` where the data root has them.
        val: a separate validation source (the official validation split), where the data root has it: every run
            and baseline is also scored on it (split ``heldout``, the reported rows; checkpoints are still chosen
            on the validation split carved from the training sources).
        map_dir: the lane maps, where the data root has them.
    """

    train: str
    test_input: str | None = None
    test_gt: str | None = None
    baselines: tuple[str, ...] = ("cv",)
    groups: tuple[str, ...] = ("context", "models")
    more_train: tuple[str, ...] = ()
    val: str | None = None
    map_dir: str | None = None


@dataclass(frozen=True)
class Combination:
    """A dataset's chosen prediction made of several recipe runs, combined when predicting (``train --combination``
    trains them; ``eval``/``predict --combination`` combine them).

    Attributes:
        seeds: the seeds of the general models (the recipe as is): their predictions are averaged.
        class_models: metric class -> the settings beyond the recipe its own models are trained with (e.g. the
            paper's pedestrian model, ``{"type_weights": "wsade"}``); classes with the same settings share runs.
        class_seeds: the seeds of each class model (their predictions averaged).
        rotations: test-time rotation averaging over this many angles (1: off).
        from_paper: the classes whose separate, loss-weighted model the paper itself describes (ApolloScape's
            pedestrians); the levers table marks the others, and every prediction-time lever, as beyond the paper.
    """

    seeds: tuple[int, ...]
    class_models: Mapping[str, Mapping[str, Any]] = field(default_factory=dict)
    class_seeds: tuple[int, ...] = (0,)
    rotations: int = 1
    from_paper: tuple[str, ...] = ()

    def variants(self) -> dict[str, Mapping[str, Any]]:
        """Variant name -> its settings beyond the recipe: ``general`` (none), then one per distinct class-model
        setting, named by it (``type_weights-wsade``)."""
        out: dict[str, Mapping[str, Any]] = {GENERAL: {}}
        for settings in self.class_models.values():
            out.setdefault(variant_name(settings), settings)
        return out

    def members(self) -> list[tuple[str, int, Mapping[str, Any]]]:
        """Every run to train, in order: (its :func:`member_name`, seed, settings beyond the recipe)."""
        return [
            (member_name(name, seed), seed, settings)
            for name, settings in self.variants().items()
            for seed in (self.seeds if name == GENERAL else self.class_seeds)
        ]

    def class_members(self) -> dict[str, list[str]]:
        """Metric class -> the member names of its models, in seed order."""
        return {
            cls: [member_name(variant_name(settings), s) for s in self.class_seeds]
            for cls, settings in self.class_models.items()
        }

    def general_members(self) -> list[str]:
        """The member names of the general models, in seed order."""
        return [member_name(GENERAL, s) for s in self.seeds]


#: The variant of a combination's general models: the recipe as is.
GENERAL = "general"


def variant_name(settings: Mapping[str, Any]) -> str:
    """A run-name part for settings beyond the recipe: ``{"type_weights": "wsade"}`` -> ``type_weights-wsade``."""
    return "-".join(f"{k}-{v}" for k, v in sorted(settings.items())) or GENERAL


def member_name(variant: str, seed: int) -> str:
    """A combination member's run folder: ``<variant>-s<seed>``."""
    return f"{variant}-s{seed}"


@dataclass(frozen=True)
class DatasetEntry:
    """One dataset: its facts and the parts the generic pipeline drives.

    Attributes:
        spec: the dataset's facts (lengths, rates, metrics).
        reader: its raw format.
        store: its prepared form.
        leaderboard: its official evaluation, or None.
        maps: its lane maps, or None.
        display: a one-line description (``--help`` and docs).
        recipe: the training recipe chosen for this dataset on its validation split (``epochs`` and
            :func:`~ust_bench.bench.runner.model_options` keys) that ``ablate`` and ``reproduce`` train with;
            docs/results.md says how each was chosen.
        published_ablations: the paper's ablation values on this dataset, ``{what: {variant: {metric: value}}}``.
        reproduction: what ``reproduce`` runs on the real release, or None.
        combination: the several-model prediction chosen on the validation split, or None (one model is chosen).
    """

    spec: DatasetSpec
    reader: Reader
    store: PreparedStore
    leaderboard: Leaderboard | None = None
    maps: Maps | None = None
    display: str = field(default="")
    recipe: Mapping[str, Any] = field(default_factory=dict)
    published_ablations: Mapping[str, Mapping[str, Mapping[str, float]]] = field(default_factory=dict)
    reproduction: Reproduction | None = None
    combination: Combination | None = None

    @property
    def name(self) -> str:
        return self.spec.name
