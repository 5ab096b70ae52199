"""``ust-bench reproduce``: everything the paper reports that the data found here allows, in order, resumable.

For every dataset whose entry has a :class:`~ust_bench.data.entry.Reproduction` and whose release is under the data
root (``$UST_BENCH_DATA`` or ``../shared/data``):

1. the parameter-free baselines, on the validation split (and on the official test set where its ground truth is
   available, and on the separate validation source where the release has one: Argoverse 1's ``tnt_val``, the
   official protocol of docs/results.md);
2. every trained group (``bench/ablate.py``: the context control, the other trained rows, Table IV, Fig. 6), one
   run per variant and seed with the dataset's recipe, each scored on the validation split (its checkpoint chosen
   there) and on the separate validation source where there is one;
3. on a dataset with a test set: each trained run of the ``context`` and ``models`` groups scored once on it, with
   the official file scorer (the final rows; the count of test evaluations is written beside them);
4. ``<out>/results.md``: every table as markdown with the commands, seeds, splits and seconds, and the figures.

Records go to ``<out>/results/<dataset>.jsonl`` (not the user's results root), runs to ``<out>/<dataset>/<group>/
<variant>/s<seed>``. A step with a saved record is skipped, so an interrupted ``reproduce`` resumes where it
stopped. ``--quick`` runs one seed, two short epochs and the first two refinement counts: minutes, not hours.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path
from typing import Any, Final

from ust_bench import paths
from ust_bench.atomic import atomic_write_text
from ust_bench.bench.ablate import (
    ABLATIONS,
    DEFAULT_SEEDS,
    ablation_table,
    plot_refinement,
    run_ablation,
    scored_splits,
)
from ust_bench.bench.tables import paper_table, to_markdown
from ust_bench.data.entry import Reproduction
from ust_bench.datasets import DATASETS


@dataclass(frozen=True)
class Budget:
    """How much a reproduction trains.

    Attributes:
        seeds: one run per seed and variant.
        epochs: None: each dataset's recipe.
        limit_train_batches: batches per epoch (None: all).
        variants: group -> only these of its variants (a group not named: all of them).
        groups: only these trained groups (None: each dataset's).
        train: False: assemble what exists (finished runs are scored, nothing is trained).
    """

    seeds: tuple[int, ...] = DEFAULT_SEEDS
    epochs: int | None = None
    limit_train_batches: int | None = None
    variants: Mapping[str, tuple[str, ...]] = field(default_factory=dict)
    groups: tuple[str, ...] | None = None
    train: bool = True


FULL: Final[Budget] = Budget()
#: ``--quick``: a newcomer sees every step run, in minutes on 2 cores; its numbers mean nothing.
QUICK: Final[Budget] = Budget(seeds=(0,), epochs=2, limit_train_batches=20, variants={"iterations": ("1", "2")})

#: Groups whose runs are also scored on the official test set (the final rows; never the ablations).
TEST_GROUPS: Final[tuple[str, ...]] = ("context", "models")


def available(data_root: Path | None = None) -> dict[str, Path]:
    """Dataset name -> its training release, for the datasets that ``reproduce`` can run here."""
    root = data_root or paths.real_data_root()
    out = {}
    for name, entry in DATASETS.items():
        plan = entry.reproduction
        if plan is not None and (root / plan.train).exists():
            out[name] = root / plan.train
    return out


def _saved(path: Path, make: Callable[[], dict[str, Any]], results: Path) -> dict[str, Any]:
    """The record saved at ``path``, or ``make()`` appended to the results and saved there."""
    from ust_bench.bench.records import append_record, ensure_recorded

    if path.is_file():
        record = json.loads(path.read_text())
        ensure_recorded(record, results)
        return record
    record = append_record(make(), results)
    atomic_write_text(path, json.dumps(record, indent=1, sort_keys=True))
    return record


@dataclass(frozen=True)
class Sources:
    """The data a reproduction of one dataset runs on: what of its :class:`~ust_bench.data.entry.Reproduction` the
    data root holds.

    Attributes:
        raw: the training sources (pooled when several).
        val_raw: the separate validation source (split ``heldout``), or None.
        map_dir: the lane maps, or None.
    """

    raw: list[Path]
    val_raw: list[Path] | None = None
    map_dir: Path | None = None

    @property
    def splits(self) -> tuple[str, ...]:
        """The splits every run and baseline is scored on."""
        return scored_splits(self.val_raw)

    def options(self) -> str:
        """The data options of ``train``/``eval``/``ablate`` that give these sources (``<data>`` the data root)."""
        words = [f"--raw {_under(p)}" for p in self.raw]
        words += [f"--val-raw {_under(p)}" for p in self.val_raw or ()]
        return " ".join(words + ([f"--map-dir {_under(self.map_dir)}"] if self.map_dir else []))


def _under(path: Path) -> str:
    return f"<data>/{'/'.join(path.parts[-2:])}"


def sources(plan: Reproduction, root: Path) -> Sources:
    """The sources of ``plan`` found under ``root``: the training release, and the optional parts it has."""

    def found(rel: str | None) -> Path | None:
        return root / rel if rel and (root / rel).exists() else None

    more = [p for p in map(found, plan.more_train) if p is not None]
    val = found(plan.val)
    return Sources([root / plan.train, *more], [val] if val else None, found(plan.map_dir))


def _baseline_record(
    out: Path, dataset: str, baseline: str, data: Sources, split: str, test: tuple[Path, Path] | None
) -> dict[str, Any]:
    from ust_bench.bench.workflow import score
    from ust_bench.config import resolve_eval

    ecfg = resolve_eval(dataset, split=split, record=False)
    if test is not None:
        return score(ecfg, baseline=baseline, raw=[test[0]], gt=test[1], submissions=out / "submissions").record
    return score(ecfg, baseline=baseline, raw=data.raw, map_dir=data.map_dir, val_raw=data.val_raw).record


def _test_record(out: Path, dataset: str, train_record: dict[str, Any], test_input: Path, gt: Path) -> dict[str, Any]:
    """A trained run's best checkpoint scored once on the official test set (the leaderboard's file scorer)."""
    from ust_bench.bench.workflow import score
    from ust_bench.config import resolve_eval

    keep = {k: train_record[k] for k in ("seed", "epochs", "train_seconds", "machine", "ablation", "variant")
            if k in train_record}  # fmt: skip
    return score(
        resolve_eval(dataset, record=False),
        checkpoint=Path(train_record["checkpoint"]),
        raw=[test_input],
        gt=gt,
        submissions=out / "submissions",
        extra=keep,
    ).record


def reproduce(
    out: Path,
    *,
    budget: Budget = FULL,
    datasets: list[str] | None = None,
    data_root: Path | None = None,
    report: Callable[[str], None] = print,
) -> Path:
    """Run the reproduction (see the module docstring) and write ``<out>/results.md``; returns its path.

    Raises:
        ValueError: none of the requested datasets is available here.
    """
    root = data_root or paths.real_data_root()
    found = available(root)
    names = [n for n in (datasets or list(found)) if n in found]
    if not names:
        want = datasets or [n for n, e in DATASETS.items() if e.reproduction]
        raise ValueError(f"no release of {', '.join(want)} under {root} (see docs/datasets.md)")
    results = out / "results"
    t0 = time.perf_counter()
    for name in names:
        plan = DATASETS[name].reproduction
        assert plan is not None
        data = sources(plan, root)
        test = (root / plan.test_input, root / plan.test_gt) if plan.test_input and plan.test_gt else None
        report(f"[{name}] baselines {', '.join(plan.baselines)}")
        for b in plan.baselines:
            base = out / name / "baselines"
            for split in data.splits:
                make = partial(_baseline_record, out, name, b, data, split, None)
                _saved(base / f"{b}-{split}.json", make, results)
            if test is not None:
                _saved(base / f"{b}-test.json", partial(_baseline_record, out, name, b, data, "test", test), results)
        for group in [g for g in plan.groups if budget.groups is None or g in budget.groups]:
            report(f"[{name}] {group}: {', '.join(ABLATIONS[group])} x seeds {','.join(map(str, budget.seeds))}")
            records = run_ablation(
                name,
                group,
                raw=data.raw[0] if len(data.raw) == 1 else data.raw,
                data=None,
                out=out / name,
                seeds=budget.seeds,
                epochs=budget.epochs,
                limit_train_batches=budget.limit_train_batches,
                results_root=results,
                report=partial(_prefixed, report, name),
                variants=budget.variants.get(group),
                train=budget.train,
                val_raw=data.val_raw,
                map_dir=data.map_dir,
            )
            if test is None or group not in TEST_GROUPS:
                continue
            for r in (r for r in records if r["split"] == "val"):
                saved = out / name / group / r["variant"] / f"s{r['seed']}" / "test_record.json"
                rec = _saved(saved, partial(_test_record, out, name, r, *test), results)
                report(f"[{name}] test {rec['model']} s{rec.get('seed')}: {_primary(name, rec)}")
    path = write_results(out, names, seconds=time.perf_counter() - t0, budget=budget, root=root)
    report(f"wrote {path}")
    return path


def _prefixed(report: Callable[[str], None], dataset: str, line: str) -> None:
    report(f"[{dataset}] {line}")


def _primary(dataset: str, record: dict[str, Any]) -> str:
    spec = DATASETS[dataset].spec
    m = record.get("metrics", {})
    key = next((k for k in (spec.primary_metric, "wsade", "ade") if k in m), None)
    return f"{key} {m[key]:.4f}" if key else "-"


def write_results(out: Path, names: list[str], *, seconds: float, budget: Budget, root: Path | None = None) -> Path:
    """``<out>/results.md``: each dataset's paper table and ablation tables as markdown, the runs' seconds, the
    commands that make each row, and the refinement figure."""
    from ust_bench.bench.records import cpu_model, read_records

    results = out / "results"
    lines = [
        "# ust-bench reproduce",
        "",
        f"Machine: `{cpu_model()}`. Seeds {','.join(map(str, budget.seeds))}; epochs "
        f"{budget.epochs or 'per dataset recipe'}; batches per epoch {budget.limit_train_batches or 'all'}. "
        f"This run: {seconds / 60:.1f} min (steps done before were reused).",
        "",
        "Protocol: every checkpoint is chosen on the validation split of the training files; a test set is scored "
        "only for the final rows (the `context` and `models` runs and the baselines), once per run.",
        "",
    ]
    for name in names:
        entry = DATASETS[name]
        records = read_records(name, results)
        plan = entry.reproduction
        assert plan is not None and entry.leaderboard is not None
        data = sources(plan, root or paths.real_data_root())
        lines += [f"## {name}", "", f"Data: `{data.options()}` (the data root's copies of the public releases)."]
        if data.val_raw:
            lines.append(
                "Checkpoints are chosen on the validation split carved from the training sources (`val`); the "
                "separate validation source (`heldout`) is scored once per run, for the reported rows."
            )
        lines.append("")
        for split in data.splits:
            chosen = records if len(data.splits) == 1 else [r for r in records if r.get("split") == split]
            lines += [to_markdown(paper_table(entry.leaderboard.table, chosen)), ""]
            for what in plan.groups:
                table = ablation_table(name, what, records, split)
                if table is not None:
                    lines += [to_markdown(table), ""]
        tests = [r for r in records if r.get("split") == "test"]
        if tests:
            lines += [f"Test-set evaluations made by this reproduction: {len(tests)} (one per final run).", ""]
        trained = [r for r in records if "train_seconds" in r and r.get("split") == "val"]  # one row per run
        if trained:
            lines += ["| run | seed | epochs | train s | samples scored |", "|---|---|---|---|---|"]
            for r in trained:
                run = f"{r.get('ablation')}/{r.get('variant')}"
                lines.append(f"| {run} ({r['model']}) | {r.get('seed')} | {r.get('epochs')} | "
                             f"{r['train_seconds']:.0f} | {r.get('count')} |")  # fmt: skip
            lines.append("")
        if "iterations" in plan.groups and any(r.get("ablation") == "iterations" for r in records):
            split = data.splits[-1]  # the reported split
            fig = plot_refinement(records, out / "figures" / f"{name}-refinement.png", name, split)
            lines += [f"![Fig. 6 on {name}, {split}](figures/{fig.name})", ""]
        lines += ["Commands (each row, by hand):", "", "```"]
        lines += [f"ust-bench eval {name} --baseline {b} {data.options()} --split {split}"
                  for b in plan.baselines for split in data.splits]  # fmt: skip
        lines += [f"ust-bench ablate {name} --what {g} {data.options()} --seeds "
                  f"{','.join(map(str, budget.seeds))}" for g in plan.groups]  # fmt: skip
        if plan.test_input and plan.test_gt:
            lines.append(f"ust-bench eval {name} --checkpoint <run>/checkpoints/best.ckpt "
                         f"--raw <data>/{plan.test_input} --gt <data>/{plan.test_gt}")  # fmt: skip
        lines += ["```", ""]
    path = out / "results.md"
    atomic_write_text(path, "\n".join(lines))
    return path
