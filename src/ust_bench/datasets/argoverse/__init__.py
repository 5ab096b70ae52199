"""Argoverse 1 and 2 motion forecasting (paper Tables II and IV, Fig. 6): one window per sequence, the AGENT (AV1)
or focal (AV2) track as target, candidate centerlines from the lane maps.

Everything that knows Argoverse's formats lives in this folder: ``reader.py`` (the registry's reader functions) over
``av1.py`` (AV1 CSVs), ``av2.py`` (AV2 scenario parquet) and ``sequence.py`` (what both share); ``maps.py`` (which
map a recording reads) over ``lanes.py`` (the lane map and its index), ``av1_map.py`` (AV1 vector-map XML),
``av2_map.py`` (AV2 log-map JSON) and ``candidates.py`` (the candidate search); ``centerlines.py`` (the lane-table
rows), ``synthetic.py`` (the embedded default's writer), ``leaderboard.py`` (the argoverse-api metric on prediction
files and the submission writer) and ``spec.py`` (the datasets' facts and Table II as data). This module builds the
two registry entries and imports nothing heavy.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from ust_bench.data.entry import DatasetEntry, Lazy, Leaderboard, Maps, Reader, Reproduction
from ust_bench.data.store import POINT_SETS
from ust_bench.datasets.argoverse.spec import ARGOVERSE1, ARGOVERSE2, PAPER_TABLE

_READER = "ust_bench.datasets.argoverse.reader"
_BOARD = "ust_bench.datasets.argoverse.leaderboard"
_HOOK = Lazy("ust_bench.datasets.argoverse.centerlines", "lane_provider")


def _av1_map_path(rec: Any, map_dir: Path | None) -> Path | None:
    """AV1: ``pruned_argoverse_<CITY>_<id>_vector_map.xml`` under ``--map-dir``, by the sequence's city."""
    if map_dir is None or rec.map_key is None:
        return None
    path = map_dir / Lazy("ust_bench.datasets.argoverse.av1_map", "av1_vector_map_name")(rec.map_key)
    return path if path.is_file() else None


def _av2_map_path(rec: Any, map_dir: Path | None) -> Any:
    """AV2: the scenario's own ``log_map_archive_*.json`` (the reader records its path, or its ``archive!member``
    label when the scenario was read from an archive)."""
    return Lazy("ust_bench.data.archives", "source_from_label")(rec.map_key) if rec.map_key else None


def _score(options: dict[str, Any]) -> dict[str, Any]:
    return Lazy(_BOARD, "score_argoverse")(options["pred"], options["gt"], k=options["k"])


_LEADERBOARD = Leaderboard(
    table=PAPER_TABLE,
    write_submission=Lazy(_BOARD, "write_submission"),
    score=_score,
    score_options=("pred", "gt"),
    render_scores=Lazy(_BOARD, "render_scores"),
)

ENTRY = DatasetEntry(
    spec=ARGOVERSE1,
    reader=Reader(
        Lazy(_READER, "discover_av1"),
        Lazy(_READER, "split_files"),
        Lazy(_READER, "read_av1"),
        read_many=Lazy(_READER, "read_av1_many"),
    ),
    store=POINT_SETS,
    leaderboard=_LEADERBOARD,
    maps=Maps(needs_dir=True, map_path=_av1_map_path, hook=_HOOK),
    display="Argoverse 1 forecasting: 10 Hz, 2 s observed, 3 s predicted, the AGENT track (Table II)",
    # chosen on the validation split of the real sequences (CHANGELOG.md): the residual output adds corrections to
    # the last two-point velocity, which inherits AV1's timestamp jitter, and loses to the displacement output; no
    # context lever beat it on the official protocol's carve (docs/results.md)
    recipe={"epochs": 20, "schedule": "cosine", "dec_output": "displacement"},
    # paper Table IV (input features; top-1 on the Argoverse validation set, 3 s); Fig. 6 gives no numbers
    published_ablations={
        "features": {
            "position": {"ade": 3.46, "fde": 7.60},
            "position+time": {"ade": 2.71, "fde": 6.01},
            "position+time+velocity": {"ade": 2.68, "fde": 5.97},
        }
    },
    # the 2,927 real sequences of forecasting_3k.tar.gz (docs/datasets.md): no test split, no maps
    # the official protocol where the release has its parts (docs/results.md), else forecasting_3k alone
    reproduction=Reproduction(
        train="argoverse1/forecasting_3k.tar.gz",
        baselines=("cv_mean", "cv"),
        groups=("context", "models", "features", "iterations"),
        more_train=("argoverse1/tnt_train.tar.xz",),
        val="argoverse1/tnt_val.tar.xz",
        map_dir="argoverse1/map_files_reconstructed",
    ),
)

ENTRY_AV2 = DatasetEntry(
    spec=ARGOVERSE2,
    reader=Reader(Lazy(_READER, "discover_av2"), Lazy(_READER, "split_files"), Lazy(_READER, "read_av2")),
    store=POINT_SETS,
    leaderboard=Leaderboard(table=PAPER_TABLE, write_submission=Lazy(_BOARD, "write_submission")),
    maps=Maps(needs_dir=False, map_path=_av2_map_path, hook=_HOOK),
    display="Argoverse 2 motion forecasting: 10 Hz, 5 s observed, 6 s predicted, the focal track, log maps",
)
