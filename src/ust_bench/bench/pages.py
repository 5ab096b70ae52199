"""Results from records: the committed records behind the reported rows, and the pages built from them.

``ust-bench publish`` copies result records (and the submission files of test rows) from the working
``results/`` into the committed records folder (``docs/records/``: one ``<dataset>.jsonl`` per dataset and
``submissions/<name>/``), with machine paths replaced by ``$UST_BENCH_HOME`` and ``$UST_BENCH_DATA``.
``ust-bench pages`` regenerates every block of README.md and docs/results.md that stands between

    <!-- BEGIN ust-bench pages: DATASET [split=SPLIT] [model~TEXT] [ablation=WHAT | robustness [metric=M] | levers] -->
    <!-- END ust-bench pages -->

from those records (the dataset's paper table; with ``ablation=`` that ablation's table; with ``robustness`` the
robustness curves of ``records/robustness/``; with ``levers`` the levers table of ``bench/levers.py``; rendered
as markdown by the same code as ``ust-bench table``), so no figure in such a block is typed by hand; a test
regenerates the pages and fails when a committed page differs.
``publish --robustness`` copies robustness records (``results/robustness/``) into ``records/robustness/``.
"""

from __future__ import annotations

import re
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Final

from ust_bench import paths
from ust_bench.atomic import atomic_write_text

#: The committed records folder, relative to the repository root.
RECORDS_DIR: Final[Path] = Path("docs") / "records"
#: The robustness records' folder inside the records folder (as ``robustness/`` is inside the results root).
ROBUSTNESS: Final[str] = "robustness"
#: The pages with generated blocks, relative to the repository root.
PAGES: Final[tuple[Path, ...]] = (Path("README.md"), Path("docs") / "results.md")
BEGIN: Final[str] = "<!-- BEGIN ust-bench pages:"
END: Final[str] = "<!-- END ust-bench pages -->"
_BLOCK = re.compile(re.escape(BEGIN) + r"(?P<spec>[^>]*)-->\n(?P<body>.*?)" + re.escape(END), re.S)


@dataclass(frozen=True)
class BlockSpec:
    """What one generated block shows: a dataset's paper table over the records that match, or one ablation's.

    Attributes:
        dataset: registry name.
        split: only records of this split (None: all; an ablation's table: ``val``).
        model: only records whose model name contains this text (None: all).
        ablation: an ablation (a key of ``bench.ablate.ABLATIONS``): its table instead of the paper's.
        robustness: the robustness curves (``ust-bench robustness``'s records, in ``robustness/`` of the records
            folder) instead of the paper's table.
        metric: the robustness table's metric (None: the dataset's primary).
        levers: the levers table (``bench/levers.py``) of ``split`` (default ``val``) instead of the paper's.
    """

    dataset: str
    split: str | None = None
    model: str | None = None
    ablation: str | None = None
    robustness: bool = False
    metric: str | None = None
    levers: bool = False

    @classmethod
    def parse(cls, text: str) -> BlockSpec:
        """``"apolloscape split=test model~UST"`` -> BlockSpec.

        Raises:
            ValueError: an empty spec or an unknown term.
        """
        words = text.split()
        if not words:
            raise ValueError("a generated block names no dataset")
        split = model = ablation = metric = None
        robustness = levers = False
        for w in words[1:]:
            if w.startswith("split="):
                split = w[len("split=") :]
            elif w.startswith("model~"):
                model = w[len("model~") :].replace("_", " ")
            elif w.startswith("ablation="):
                ablation = w[len("ablation=") :]
            elif w == "robustness":
                robustness = True
            elif w == "levers":
                levers = True
            elif w.startswith("metric="):
                metric = w[len("metric=") :]
            else:
                raise ValueError(
                    f"unknown term {w!r} in a generated block "
                    "(split=SPLIT, model~TEXT, ablation=WHAT, robustness, metric=NAME, levers)"
                )
        return cls(words[0], split, model, ablation, robustness, metric, levers)

    def select(self, records: list[dict[str, Any]]) -> list[dict[str, Any]]:
        return [
            r
            for r in records
            if (self.split is None or r.get("split") == self.split)
            and (self.model is None or self.model in str(r.get("model", "")))
        ]


def render_block(spec: BlockSpec, records_dir: Path) -> str:
    """A block's markdown: the dataset's paper table over the selected committed records, and how many."""
    from ust_bench.bench.records import read_records
    from ust_bench.bench.tables import ABLATION_ONLY, paper_table, to_markdown
    from ust_bench.datasets import get_dataset

    entry = get_dataset(spec.dataset)
    where = f"`{RECORDS_DIR.as_posix()}/{spec.dataset}.jsonl`"
    if spec.robustness:
        from ust_bench.bench.robustness import robustness_table

        chosen = spec.select(read_records(spec.dataset, records_dir / ROBUSTNESS))
        where = f"`{(RECORDS_DIR / ROBUSTNESS).as_posix()}/{spec.dataset}.jsonl`"
        table = to_markdown(robustness_table(chosen, metric=spec.metric)) if chosen else "_No records yet._\n"
    elif spec.levers:
        from ust_bench.bench.levers import levers_table

        every = read_records(spec.dataset, records_dir)  # every split's: a model's training seconds, once
        found = levers_table(entry, every, spec.split or "val")
        chosen = [r for r in every if r.get("split") == (spec.split or "val")]
        table = to_markdown(found) if found is not None else "_No records yet._\n"
    elif spec.ablation is not None:
        from ust_bench.bench.ablate import ABLATIONS, ablation_table

        if spec.ablation not in ABLATIONS:
            raise ValueError(f"unknown ablation {spec.ablation!r} in a generated block; valid: {sorted(ABLATIONS)}")
        chosen = [r for r in spec.select(read_records(spec.dataset, records_dir)) if r.get("ablation") == spec.ablation]
        found = ablation_table(spec.dataset, spec.ablation, chosen, spec.split or "val")
        table = to_markdown(found) if found is not None else "_No records yet._\n"
    else:
        if entry.leaderboard is None:
            raise ValueError(f"{spec.dataset} has no paper table")
        # the feature and iteration ablations have tables of their own (ablation=WHAT)
        chosen = [
            r for r in spec.select(read_records(spec.dataset, records_dir)) if r.get("ablation") not in ABLATION_ONLY
        ]
        table = to_markdown(paper_table(entry.leaderboard.table, chosen))
    return f"{table.rstrip()}\n\n_Generated by `ust-bench pages` from {len(chosen)} records in {where}._\n"


def render_page(text: str, records_dir: Path) -> str:
    """``text`` with every generated block rebuilt from ``records_dir``."""

    def block(m: re.Match[str]) -> str:
        spec = m.group("spec")
        return f"{BEGIN}{spec}-->\n{render_block(BlockSpec.parse(spec), records_dir)}{END}"

    return _BLOCK.sub(block, text)


def update_pages(root: Path, records_dir: Path | None = None, pages: tuple[Path, ...] = PAGES) -> list[Path]:
    """Rebuild the generated blocks of ``pages`` (relative to ``root``) in place; returns the pages that changed."""
    records_dir = records_dir or root / RECORDS_DIR
    changed = []
    for rel in pages:
        path = root / rel
        text = path.read_text()
        new = render_page(text, records_dir)
        if new != text:
            atomic_write_text(path, new)
            changed.append(path)
    return changed


def _portable(value: Any, prefixes: list[tuple[str, str]]) -> Any:
    """``value`` with each absolute path prefix replaced by its variable (nested dicts and lists too)."""
    if isinstance(value, str):  # every occurrence: a data label may list several sources
        for prefix, var in prefixes:
            value = re.sub(re.escape(prefix) + r"(?=$|[/,;\s])", lambda _, v=var: v, value)
        return value
    if isinstance(value, dict):
        return {_portable(k, prefixes): _portable(v, prefixes) for k, v in value.items()}  # keys: member paths
    if isinstance(value, list):
        return [_portable(v, prefixes) for v in value]
    return value


def publish(
    records: list[dict[str, Any]],
    records_dir: Path,
    *,
    data_root: Path | None = None,
    home: Path | None = None,
) -> list[dict[str, Any]]:
    """Copy records (and each test row's submission files) into the committed records folder; a record already
    there (same dataset, model, split, checkpoint and date) is not copied again.

    Returns:
        The records added, as written (paths under the data root and the home replaced by ``$UST_BENCH_DATA`` and
        ``$UST_BENCH_HOME``; ``submission`` relative to the records folder).
    """
    from ust_bench.bench.records import append_record, read_records

    prefixes = sorted(
        [(str(Path(data_root or paths.real_data_root()).resolve()), "$UST_BENCH_DATA"),
         (str(Path(home or paths.home()).resolve()), "$UST_BENCH_HOME")],
        key=lambda p: -len(p[0]),
    )  # fmt: skip
    have: dict[str, set[tuple[Any, ...]]] = {}  # dataset -> the identities of its committed records
    added = []
    for record in records:
        out = _portable(record, prefixes)
        committed = have.setdefault(out["dataset"], {_identity(r) for r in read_records(out["dataset"], records_dir)})
        if _identity(out) in committed:
            continue
        sub = record.get("submission")
        if sub and Path(sub).is_dir():
            dest = records_dir / "submissions" / Path(sub).name
            dest.mkdir(parents=True, exist_ok=True)
            for f in sorted(Path(sub).iterdir()):
                if f.is_file():
                    shutil.copyfile(f, dest / f.name)
            out["submission"] = dest.relative_to(records_dir).as_posix()
        added.append(append_record(out, records_dir))  # the record's own date is kept
        committed.add(_identity(out))
    return added


def _identity(record: dict[str, Any]) -> tuple[Any, ...]:
    """What makes a committed record the same measurement: dataset, model, split, checkpoint and date, and a
    robustness record's perturbation, level and seed."""
    keys = ("dataset", "model", "split", "checkpoint", "date", "perturbation", "level", "perturb_seed")
    return tuple(record.get(k) for k in keys)
