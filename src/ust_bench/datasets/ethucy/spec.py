"""ETH/UCY pedestrians under the Social-GAN protocol: the dataset's facts (agrimgupta92/sgan,
``sgan/data/trajectories.py`` and ``scripts/evaluate_model.py``; docs/datasets.md states every choice)."""

from __future__ import annotations

from typing import Final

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
