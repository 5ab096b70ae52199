"""ApolloScape trajectory (paper Table I): 2 Hz, 6 observed + 6 future frames, a file-level train/val split.

Everything that knows ApolloScape's formats lives in this folder: ``reader.py`` (the 10-column training and test
input files), ``synthetic.py`` (the embedded default's writer), ``leaderboard.py`` (the official evaluator's file
scorer and the submission writer) and ``spec.py`` (the dataset's facts, its metric classes and the paper's Table I as
data). This module builds the registry entry and imports nothing heavy (the parts are imported when first called),
so the CLI starts fast.
"""

from __future__ import annotations

from typing import Any

from ust_bench.data.entry import Combination, DatasetEntry, Lazy, Leaderboard, Reader, Reproduction
from ust_bench.data.store import POINT_SETS
from ust_bench.datasets.apolloscape.spec import APOLLOSCAPE, PAPER_TABLE

_READER = "ust_bench.datasets.apolloscape.reader"
_BOARD = "ust_bench.datasets.apolloscape.leaderboard"


def _score(options: dict[str, Any]) -> dict[str, Any]:
    return Lazy(_BOARD, "score_apolloscape")(options["result"], options["gt"], options["considered"])


ENTRY = DatasetEntry(
    spec=APOLLOSCAPE,
    reader=Reader(Lazy(_READER, "discover"), Lazy(_READER, "split_files"), Lazy(_READER, "read")),
    store=POINT_SETS,
    leaderboard=Leaderboard(
        table=PAPER_TABLE,
        write_submission=Lazy(_BOARD, "write_submission"),
        score=_score,
        score_options=("result", "gt", "considered"),
        render_scores=Lazy(_BOARD, "render_scores"),
    ),
    display="ApolloScape trajectory: 2 Hz, 3 s observed, 3 s predicted, typed agents (Table I)",
    # chosen on the validation files (docs/results.md; CHANGELOG.md, 2026-12-20 and 2026-12-21): the paper's 50
    # epochs with a cosine schedule (validation WSADE 1.312 against 1.387 after 20), the residual output (the train
    # default), and neighbours within 30 m rather than the store's 50 m (three seeds: 1.300 against 1.313, in half
    # the training time), and three Linear-BN-ReLU blocks per stage rather than two (seeds 0 and 1: 1.272 against
    # 1.300, in 1.8x the training time); the paper's pedestrian loss weighting is the combination's class model, not
    # the recipe's
    recipe={"epochs": 50, "schedule": "cosine", "dec_output": "residual", "context_range": 30.0, "n_layers": 3},
    reproduction=Reproduction(
        train="apolloscape/prediction_train",
        test_input="apolloscape/prediction_test/prediction_test.txt",
        test_gt="apolloscape/official_test_eval_data/prediction_gt.txt",
        baselines=("cv",),
        groups=("context", "models"),
    ),
    # chosen on the validation files (docs/results.md, issue 20): the recipe (seed 0) for the vehicles, the paper's
    # separate pedestrian model (the pedestrians' loss weight raised, two seeds) for the pedestrians and the bicycles,
    # and 8-fold test-time rotation averaging. The class models keep the two blocks per stage they were chosen and
    # scored on the test set at; a three-block one, measured after (seed 0: validation 1.240 against 1.253), has no
    # final fit yet
    combination=Combination(
        seeds=(0,),
        class_models={
            "pedestrian": {"type_weights": "wsade", "n_layers": 2},
            "bicycle": {"type_weights": "wsade", "n_layers": 2},
        },
        class_seeds=(0, 1),
        rotations=8,
        from_paper=("pedestrian",),  # "we separate the model for pedestrians by increasing the pedestrians' weight"
    ),
)
