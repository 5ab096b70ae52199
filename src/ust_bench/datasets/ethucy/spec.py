"""ETH/UCY pedestrians under the Social-GAN protocol: the dataset's facts (agrimgupta92/sgan,
``sgan/data/trajectories.py`` and ``scripts/evaluate_model.py``; docs/datasets.md states every choice)."""

from __future__ import annotations

from typing import Final

from ust_bench.data.entry import FoldTable
from ust_bench.data.spec import AgentType, DatasetSpec

#: The raw files have no class column; every row is a pedestrian, given this one raw code.
RAW_TYPE: Final[int] = 0
#: Positions are rounded to 4 decimals, as the loader's ``np.around(curr_ped_seq, decimals=4)``.
DECIMALS: Final[int] = 4
#: A window counts only if it keeps more than ``MIN_PED`` pedestrians (the loader's ``min_ped=1``, tested with ``>``).
MIN_PED: Final[int] = 1
#: Social-GAN's best-of-N: 20 samples per pedestrian (SGAN-20V-20).
NUM_SAMPLES: Final[int] = 20

#: Leave-one-scene-out folds: fold -> the file stems of its test scene (sgan ``datasets/<fold>/test``).
TEST_FILES: Final[dict[str, tuple[str, ...]]] = {
    "eth": ("biwi_eth",),
    "hotel": ("biwi_hotel",),
    "univ": ("students001", "students003"),
    "zara1": ("crowds_zara01",),
    "zara2": ("crowds_zara02",),
}
#: Files that are only ever training data (no fold tests on them).
TRAIN_ONLY: Final[tuple[str, ...]] = ("crowds_zara03", "uni_examples")
#: The protocol's eight files, in sorted order.
FILES: Final[tuple[str, ...]] = tuple(sorted({s for v in TEST_FILES.values() for s in v} | set(TRAIN_ONLY)))
#: The original train/val cut of the training scenes is not released with these files, so ours is deterministic:
#: the last 20 % of each file's frames (by frame index) are validation, the first 80 % training; windows that
#: straddle the cut belong to neither. It never looks at a test scene.
VAL_FRACTION: Final[float] = 0.2

ETHUCY: Final = DatasetSpec(
    name="ethucy",
    dt=0.4,  # 2.5 fps: one step is 0.4 s (frame ids step by 10 at 25 fps)
    hist_steps=8,  # obs_len = 8 (3.2 s)
    fut_steps=12,  # pred_len = 12 (4.8 s)
    type_map={RAW_TYPE: AgentType.PEDESTRIAN},
    target_types=frozenset({RAW_TYPE}),  # unused: each window names its kept pedestrians in Recording.targets
    splits=("train", "val", "test"),
    window="fixed",  # one window per Recording: the reader cuts Social-GAN's windows itself
    has_types=False,  # no class labels (every agent is a pedestrian, so the type feature is constant)
    min_future=12,  # kept pedestrians are present in all 20 steps, so every future step is valid
    # m; larger than every scene (the widest, ZARA/UNIV, is about 16 x 14 m), so every pedestrian observed in the
    # 8 history steps is context, as Social-GAN's pooling sees every pedestrian of the sequence.
    context_range=50.0,
    # ADE/FDE pooled; best of 20 per window (Social-GAN) and per pedestrian (later papers); the window count
    metrics=("ade", "fde", "min_ade_20", "min_fde_20", "min_ade_20_ped", "min_fde_20_ped", "windows"),
    primary_metric="ade",  # on the validation cut of the training scenes, never the test scene
    folds=tuple(TEST_FILES),
    num_modes=NUM_SAMPLES,
)

#: Social-GAN (Gupta et al., CVPR 2018) Table 1, 12-step (4.8 s) ADE / FDE in metres, as quoted in issue 11:
#: eth, hotel, univ, zara1, zara2, avg.
PUBLISHED: Final[dict[str, tuple[str, tuple[tuple[float, float], ...]]]] = {
    "Linear": ("deterministic", ((1.33, 2.94), (0.39, 0.72), (0.82, 1.59), (0.62, 1.21), (0.77, 1.48), (0.79, 1.59))),
    "LSTM": ("deterministic", ((1.09, 2.41), (0.86, 1.91), (0.61, 1.31), (0.41, 0.88), (0.52, 1.11), (0.70, 1.52))),
    "S-LSTM": ("deterministic", ((1.09, 2.35), (0.79, 1.76), (0.67, 1.40), (0.47, 1.00), (0.56, 1.17), (0.72, 1.54))),
    "SGAN-20V-20": (
        "best of 20, per window",
        ((0.81, 1.52), (0.72, 1.61), (0.60, 1.26), (0.34, 0.69), (0.42, 0.84), (0.58, 1.18)),
    ),
}
#: Our protocols: row label -> the (ADE, FDE) metric keys of a record.
PROTOCOLS: Final[dict[str, tuple[str, str]]] = {
    "deterministic": ("ade", "fde"),
    "1 sample": ("ade", "fde"),
    "best of 20, per window": ("min_ade_20", "min_fde_20"),
    "best of 20, per pedestrian": ("min_ade_20_ped", "min_fde_20_ped"),
}

#: Social-GAN's Table 1 beside ours, as ``table`` shows it. Each row names its protocol: *deterministic* (one
#: prediction per pedestrian), *best of 20 per window* (Social-GAN's ``evaluate_model.py``: per window the sample
#: with the lowest error summed over its pedestrians) or *best of 20 per pedestrian* (the later papers' reading).
#: Our rows come from ``eval ethucy --split <fold>`` records (one per test scene); a model with several samples
#: (its best of 20 below its first sample's error on some scene) shows its first sample and both bests.
PAPER_TABLE: Final = FoldTable(
    title="ETH/UCY (Social-GAN protocol), ADE / FDE in m over 12 steps (4.8 s); AVG = mean of the 5 scenes",
    folds=ETHUCY.folds,
    published=PUBLISHED,
    published_source="published: Social-GAN Table 1",
    protocols=PROTOCOLS,
    deterministic=("deterministic",),
    sampled=("1 sample", "best of 20, per window", "best of 20, per pedestrian"),
    sampled_when=("min_ade_20", "ade"),
)
