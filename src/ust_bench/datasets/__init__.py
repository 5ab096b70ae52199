"""The dataset registry: name -> :class:`~ust_bench.data.entry.DatasetEntry`. The CLI's dataset Enum is built from it.

One folder per dataset holds everything that knows its raw format (trajdata's ``dataset_specific/<name>/`` is the
anchor). Adding a dataset is one new folder and one line here; the parametrised tests then cover it.
"""

from __future__ import annotations

from typing import Final

from ust_bench.data.entry import DatasetEntry
from ust_bench.datasets import apolloscape, argoverse, ethucy, ngsim

DATASETS: Final[dict[str, DatasetEntry]] = {
    "apolloscape": apolloscape.ENTRY,
    "argoverse": argoverse.ENTRY,
    "argoverse2": argoverse.ENTRY_AV2,
    "ethucy": ethucy.ENTRY,
    "ngsim": ngsim.ENTRY,
}


def get_dataset(name: str) -> DatasetEntry:
    """The registry entry of ``name``.

    Raises:
        ValueError: for an unknown name, listing the valid ones.
    """
    if name not in DATASETS:
        raise ValueError(f"unknown dataset {name!r}; valid datasets: {sorted(DATASETS)}")
    return DATASETS[name]
