"""ETH/UCY-format writer of a synthetic pedestrian plaza: the embedded default data of the ETH/UCY pipeline and its
tests (the real files are research-only and not shipped).

Format (Social-GAN's ``datasets/*/*.txt``): 4 tab-separated fields ``frame ped x y``, world metres, frame ids stepping
by 10 (one step is 0.4 s), pedestrian ids as floats (``1.0``). The writer produces the protocol's eight files by name
(``spec.FILES``), so that the fold split works on them unchanged.

The scene: pedestrians enter a 15 x 12 m plaza from a random edge at a random step, walk towards a goal on the
opposite edge at their own preferred speed (0.9-1.5 m/s), step aside for the others within 2 m (an isotropic
repulsion, a simplified social force, Helbing & Molnar 1995) and leave at the goal. About one in three walks in a
pair with a companion at 0.7 m. Positions carry small noise and 8 decimals, so the loader's 4-decimal rounding
matters; now and then the frame id jumps by 20-60 (frames nobody annotated), which the loader does not count as a
gap. The same seed gives byte-identical files.
"""

from __future__ import annotations

from pathlib import Path
from typing import Final

import numpy as np

from ust_bench.atomic import atomic_write_text
from ust_bench.datasets.ethucy.spec import ETHUCY, FILES

PLAZA: Final[tuple[float, float]] = (15.0, 12.0)  # m, the plaza's width and depth (ZARA/UNIV are about 15 x 13)
FRAME_STEP: Final[int] = 10  # raw frame ids per 0.4 s step (25 fps annotated every 10th frame)
_REPULSE_RANGE: Final[float] = 2.0  # m
_REPULSE_GAIN: Final[float] = 0.6  # m/s of sidestep at contact, falling linearly to 0 at the range
_POS_NOISE: Final[float] = 0.02  # m, annotation noise
_ID_JUMP: Final[float] = 0.03  # probability that a step's frame id jumps (20-60 ids instead of 10)


def _edge_point(rng: np.random.Generator, edge: int) -> np.ndarray:
    w, h = PLAZA
    u = rng.uniform(0.1, 0.9)
    return np.array([[u * w, -0.5], [w + 0.5, u * h], [u * w, h + 0.5], [-0.5, u * h]][edge])


def _simulate(rng: np.random.Generator, n_steps: int, n_peds: int) -> tuple[np.ndarray, np.ndarray]:
    """Positions [N, S, 2] (m) and presence [N, S] of ``n_peds`` walkers over ``n_steps`` steps of 0.4 s."""
    dt = ETHUCY.dt
    start = np.sort(rng.integers(0, max(n_steps - 25, 1), size=n_peds))  # [N] entry step
    pos0 = np.zeros((n_peds, 2))
    goal = np.zeros((n_peds, 2))
    speed = rng.uniform(0.9, 1.5, size=n_peds)  # [N] m/s
    i = 0
    while i < n_peds:
        edge = int(rng.integers(4))
        pos0[i], goal[i] = _edge_point(rng, edge), _edge_point(rng, (edge + 2) % 4)
        if i + 1 < n_peds and rng.random() < 0.35:  # a pair: same entry step, goal and speed, 0.7 m beside
            d = goal[i] - pos0[i]
            side = np.array([-d[1], d[0]]) / max(np.hypot(*d), 1e-9) * 0.7
            start[i + 1], speed[i + 1] = start[i], speed[i]
            pos0[i + 1], goal[i + 1] = pos0[i] + side, goal[i] + side
            i += 1
        i += 1
    xy = np.zeros((n_peds, n_steps, 2))
    present = np.zeros((n_peds, n_steps), dtype=bool)
    cur = pos0.copy()
    active = np.zeros(n_peds, dtype=bool)
    done = np.zeros(n_peds, dtype=bool)
    for s in range(n_steps):
        active |= (start == s) & ~done
        to_goal = goal - cur  # [N, 2]
        dist = np.hypot(to_goal[:, 0], to_goal[:, 1])  # [N]
        vel = to_goal / np.maximum(dist, 1e-9)[:, None] * speed[:, None]  # [N, 2] m/s, desired
        diff = cur[:, None] - cur[None]  # [N, N, 2]
        d = np.hypot(diff[..., 0], diff[..., 1])  # [N, N]
        near = active[:, None] & active[None] & (d < _REPULSE_RANGE) & ~np.eye(n_peds, dtype=bool)
        push = np.where(near, _REPULSE_GAIN * (1.0 - d / _REPULSE_RANGE) / np.maximum(d, 1e-3), 0.0)  # [N, N]
        vel += (push[..., None] * diff).sum(axis=1) + rng.normal(0.0, 0.05, size=(n_peds, 2))
        cur = np.where(active[:, None], cur + vel * dt, cur)
        arrived = active & (dist < speed * dt)
        done |= arrived
        active &= ~arrived
        present[:, s] = active
        xy[:, s] = cur
    return xy, present


def write_ethucy(out_dir: Path, *, n_steps: int = 160, n_peds: int = 40, seed: int = 0) -> list[Path]:
    """Write the protocol's eight files (``spec.FILES``), one synthetic plaza scene each.

    Args:
        out_dir: directory to write into (created).
        n_steps: 0.4 s steps per file (>= 20, one window).
        n_peds: pedestrians entering over the file.
        seed: random seed; the same seed gives byte-identical files.

    Returns:
        The written paths, in ``spec.FILES`` order.
    """
    if seed < 0:
        raise ValueError(f"seed must be >= 0, got {seed}")
    if n_steps < ETHUCY.hist_steps + ETHUCY.fut_steps:
        raise ValueError(f"n_steps must be >= {ETHUCY.hist_steps + ETHUCY.fut_steps}, got {n_steps}")
    if n_peds < 2:
        raise ValueError(f"n_peds must be >= 2 (a window counts with more than one pedestrian), got {n_peds}")
    out_dir = Path(out_dir)
    paths = []
    for stem, child in zip(FILES, np.random.SeedSequence([seed, 0xE7C]).spawn(len(FILES)), strict=True):
        rng = np.random.default_rng(child)
        xy, present = _simulate(rng, n_steps, n_peds)
        xy = xy + rng.normal(0.0, _POS_NOISE, size=xy.shape)
        jumps = np.where(rng.random(n_steps) < _ID_JUMP, rng.integers(2, 7, size=n_steps), 1)  # [S] steps of 10 ids
        frame_ids = np.cumsum(jumps) * FRAME_STEP - FRAME_STEP  # [S], from 0
        seen = present.any(axis=1)
        ped_id = np.zeros(len(present), dtype=np.int64)
        ped_id[seen] = np.arange(1, int(seen.sum()) + 1)  # numbered in order of entry (start is sorted)
        ni, si = np.nonzero(present.T)[::-1]  # frame-major order: step, then pedestrian
        lines = [
            f"{frame_ids[s]:.1f}\t{ped_id[n]:.1f}\t{xy[n, s, 0]:.8f}\t{xy[n, s, 1]:.8f}"
            for n, s in zip(ni.tolist(), si.tolist(), strict=True)
        ]
        path = out_dir / f"{stem}.txt"
        atomic_write_text(path, "\n".join(lines) + "\n")
        paths.append(path)
    return paths
