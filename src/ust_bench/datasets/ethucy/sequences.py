"""Social-GAN's window rule for ETH/UCY (agrimgupta92/sgan, ``sgan/data/trajectories.py``, ``TrajectoryDataset``),
producing one :class:`~ust_bench.data.windows.Recording` per window for the generic windowing.

The loader's rule, reproduced exactly:

- **Steps are frame indices.** The file's unique frame ids, sorted, are the steps; a jump in the ids (a run of
  frames nobody annotated) is not a gap, the next id is simply the next step.
- **Windows** start at every step (``skip=1``) and are ``hist_steps + fut_steps`` = 20 steps long.
- **Who counts.** A pedestrian is kept in a window only if present in all 20 of its steps. The loader tests the
  first and last step only (``pad_end - pad_front == seq_len``) and would crash on a pedestrian missing in between;
  no real file has one, and we drop such a pedestrian, so both agree wherever the loader runs.
- A window is kept only if it keeps more than ``MIN_PED`` = 1 pedestrian. Each kept pedestrian is one sample.
- Positions are rounded to 4 decimals (``np.around(..., decimals=4)``).

What the loader does not define is UST's input, the point set. Ours: every pedestrian observed in the window's 8
history steps is context (all of their observed history points, whether or not they stay for the whole window),
and the target's own 8 points carry ``is_target``. That uses only what is observable at the last history step; the
loader's own models see only the kept pedestrians, a choice that depends on who is still there 4.8 s later.

The generic windowing then puts each window in each kept pedestrian's target frame (origin at its last observed
position, translation only). Every sample of a window shares the recording name (the file stem) and the anchor
frame index, which is how per-window metrics find the window (``shards.scene_groups``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ust_bench.data.archives import ArchiveMember
from ust_bench.data.windows import Recording
from ust_bench.datasets.ethucy.spec import DECIMALS, ETHUCY, MIN_PED, RAW_TYPE, VAL_FRACTION


@dataclass(frozen=True)
class Grid:
    """One file on its frame-index grid.

    Attributes:
        frames: [F] sorted unique raw frame ids; step i is ``frames[i]``.
        peds: [N] sorted pedestrian ids.
        present: [N, F] bool, pedestrian n observed at step i.
        xy: [N, F, 2] float64 positions rounded to 4 decimals (m; 0 where absent).
    """

    frames: np.ndarray
    peds: np.ndarray
    present: np.ndarray
    xy: np.ndarray

    @property
    def num_steps(self) -> int:
        return len(self.frames)


def grid(rows: np.ndarray) -> Grid:
    """Put parsed rows ``[R, 4]`` (frame, ped, x, y; (frame, ped) unique) on the frame-index grid."""
    frames, step = np.unique(rows[:, 0], return_inverse=True)
    peds, ped = np.unique(rows[:, 1], return_inverse=True)
    step, ped = step.reshape(-1), ped.reshape(-1)
    present = np.zeros((len(peds), len(frames)), dtype=bool)  # [N, F]
    present[ped, step] = True
    xy = np.zeros((len(peds), len(frames), 2), dtype=np.float64)  # [N, F, 2]
    xy[ped, step] = np.round(rows[:, 2:4], DECIMALS)
    return Grid(frames=frames, peds=peds, present=present, xy=xy)


def kept(g: Grid, seq_len: int) -> np.ndarray:
    """[N, W] bool: pedestrian n is present in all ``seq_len`` steps of the window starting at step w.

    W = F - seq_len + 1 windows (none when the file is shorter than one window).
    """
    n, f = g.present.shape
    if f < seq_len:
        return np.zeros((n, 0), dtype=bool)
    cs = np.zeros((n, f + 1), dtype=np.int64)
    np.cumsum(g.present, axis=1, out=cs[:, 1:])
    return (cs[:, seq_len:] - cs[:, :-seq_len]) == seq_len  # [N, W]


def val_cut(num_steps: int) -> int:
    """First step of a file's validation part: its last ``VAL_FRACTION`` of frame indices (floor of 80 %)."""
    return math.floor(round(num_steps * (1.0 - VAL_FRACTION), 9))


def window_starts(g: Grid, part: str | None) -> tuple[np.ndarray, np.ndarray]:
    """The counted windows of one file (or of one part of it).

    Args:
        g: the file's grid.
        part: ``"train"`` (windows ending before :func:`val_cut`), ``"val"`` (windows starting at it or later), or
            None / any other split name (every window: a test scene).

    Returns:
        (starts [W'] int64 first step of each counted window, keep [N, W'] bool its kept pedestrians).
    """
    seq_len = ETHUCY.hist_steps + ETHUCY.fut_steps
    full = kept(g, seq_len)  # [N, W]
    starts = np.arange(full.shape[1], dtype=np.int64)  # [W]
    counted = full.sum(axis=0) > MIN_PED  # [W]
    cut = val_cut(g.num_steps)
    if part == "train":
        counted &= starts + seq_len <= cut
    elif part == "val":
        counted &= starts >= cut
    return starts[counted], full[:, counted]


def window_recordings(name: str, source: Path | ArchiveMember, g: Grid, part: str | None) -> list[Recording]:
    """One Recording per counted window: the kept pedestrians' 20 steps (targets) and every other pedestrian's
    observed history steps (context), anchored at the last history step.

    Args:
        name: recording name (the file stem).
        source: the raw file.
        g: its grid.
        part: as in :func:`window_starts`.
    """
    th, tf = ETHUCY.hist_steps, ETHUCY.fut_steps
    starts, keep = window_starts(g, part)
    recs = []
    for w, s in enumerate(starts.tolist()):
        cells = g.present[:, s : s + th + tf].copy()  # [N, 20] the window's observations
        cells[:, th:] &= keep[:, w, None]  # future steps of the kept pedestrians only
        ni, ki = np.nonzero(cells)  # ordered by pedestrian, then step
        si = s + ki
        recs.append(
            Recording(
                name=name,
                source=source,
                step=si.astype(np.int64),
                t=si * ETHUCY.dt,
                track=g.peds[ni].astype(np.int64),
                raw_type=np.full(len(ni), RAW_TYPE, dtype=np.int16),
                x=g.xy[ni, si, 0].copy(),
                y=g.xy[ni, si, 1].copy(),
                targets=g.peds[keep[:, w]].astype(np.int64),
                anchors=np.array([s + th - 1], dtype=np.int64),
            )
        )
    return recs
