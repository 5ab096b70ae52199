"""ApolloScape-format writers of the built-in synthetic traffic (:mod:`ust_bench.datasets.traffic`): the embedded
default data of ``make demo`` and the tests.

Format (dataset-api ``trajectory_prediction/readme.md``): 10 space-separated fields ``frame_id object_id
object_type x y z length width height heading``, 2 Hz, world metres; the test ground truth uses the evaluator's
5 fields ``frame_id object_id object_type x y``. The writers sample the 10 Hz simulation every 0.5 s, keep what an
ego sensor in the middle of the street sees, add measurement noise (a few cm), drop single observations at random
and occasionally drop whole frames (the frame id jumps), as in the real data. The same seed gives byte-identical
files.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Final

import numpy as np

from ust_bench.atomic import atomic_write_text
from ust_bench.datasets.apolloscape.spec import APOLLOSCAPE
from ust_bench.datasets.traffic import KIND_FOLLOWER, SIM_DT, SceneTracks, random_scene_config, simulate

FRAME_DT: Final[float] = APOLLOSCAPE.dt  # s; ApolloScape's 2 Hz
FRAME_STRIDE: Final[int] = round(FRAME_DT / SIM_DT)
APOLLO_HIST: Final[int] = APOLLOSCAPE.hist_steps  # observed frames of one ApolloScape test sequence
APOLLO_FUT: Final[int] = APOLLOSCAPE.fut_steps  # predicted frames
TEST_DROPOUT: Final[float] = 0.03  # observation dropout of the synthetic test input


@dataclass(frozen=True)
class _Noise:
    """Measurement noise of the synthetic perception (standard deviations)."""

    pos: float = 0.04  # m; LiDAR box centres are good to a few cm
    z: float = 0.05  # m
    size_rel: float = 0.04  # relative box size jitter per frame
    yaw_vehicle: float = 0.02  # rad
    yaw_walker: float = 0.12  # rad; pedestrian boxes turn a lot frame to frame in the real data


def _frames_of(tracks: SceneTracks, n_frames: int) -> np.ndarray:
    cols = np.arange(n_frames) * FRAME_STRIDE
    if cols[-1] >= tracks.num_steps:
        raise ValueError(f"scene has {tracks.num_steps} steps, too few for {n_frames} frames")
    return cols


def _rows(
    tracks: SceneTracks,
    cols: np.ndarray,
    frame_ids: np.ndarray,
    obs: np.ndarray,
    ids: np.ndarray,
    rng: np.random.Generator,
    noise: _Noise,
) -> np.ndarray:
    """Observation rows [R, 10] for the observed (agent, frame) cells, sorted by frame then object id."""
    ai, fi = np.nonzero(obs)  # agent row, frame index
    c = cols[fi]
    r = len(ai)
    typ = tracks.agent_type[ai]
    walker = tracks.kind[ai] != KIND_FOLLOWER
    size = tracks.size[ai] * (1.0 + noise.size_rel * rng.standard_normal((r, 3)))
    x = tracks.x[ai, c] + noise.pos * rng.standard_normal(r)
    y = tracks.y[ai, c] + noise.pos * rng.standard_normal(r)
    z = tracks.road.ground_z + tracks.size[ai, 2] / 2 + noise.z * rng.standard_normal(r)
    yaw = tracks.heading[ai, c] + np.where(walker, noise.yaw_walker, noise.yaw_vehicle) * rng.standard_normal(r)
    yaw = (yaw + math.pi) % (2 * math.pi) - math.pi
    out = np.stack([frame_ids[fi], ids[ai], typ, x, y, z, size[:, 0], size[:, 1], size[:, 2], yaw], axis=1)  # [R, 10]
    order = np.lexsort((out[:, 1], out[:, 0]))
    return out[order]


def _format(rows: np.ndarray, n_fields: int) -> str:
    """ApolloScape text: integer frame/id/type, 3 decimals elsewhere (as the real files)."""
    lines = []
    ints = rows[:, :3].astype(np.int64).tolist()
    flo = np.round(rows[:, 3:n_fields], 3).tolist()
    for (f, o, t), vals in zip(ints, flo, strict=True):
        lines.append(f"{f} {o} {t} " + " ".join(f"{v:.3f}" for v in vals))
    return "\n".join(lines) + "\n"


def _check_common(seed: int, dropout: float) -> None:
    if seed < 0:
        raise ValueError(f"seed must be >= 0, got {seed}")
    if not 0.0 <= dropout < 1.0:
        raise ValueError(f"dropout must lie in [0, 1), got {dropout}")


def write_apolloscape(
    out_dir: Path, *, n_files: int = 12, frames_per_file: int = 120, seed: int = 0, dropout: float = 0.03
) -> list[Path]:
    """Write synthetic ApolloScape training files ``result_<n>_<m>_frame.txt``.

    Each file is one independently drawn scene (:func:`random_scene_config`), recorded for
    ``frames_per_file`` frames at 2 Hz. Frame ids start at 0 and step by 1, except where a file drops a run of
    2-5 whole frames (about one file in three), where the id jumps as in the real data. Object ids are unique per
    file, numbered from 1 in order of first appearance.

    Args:
        out_dir: directory to write into (created).
        n_files: number of files (scenes).
        frames_per_file: 2 Hz frames per file (>= 12, one history plus future window).
        seed: random seed; the same seed gives byte-identical files.
        dropout: probability that one (object, frame) observation is missing.

    Returns:
        The written paths, in order.
    """
    _check_common(seed, dropout)
    if n_files < 1:
        raise ValueError(f"n_files must be >= 1, got {n_files}")
    if frames_per_file < APOLLO_HIST + APOLLO_FUT:
        raise ValueError(f"frames_per_file must be >= {APOLLO_HIST + APOLLO_FUT}, got {frames_per_file}")
    out_dir = Path(out_dir)
    noise = _Noise()
    paths = []
    for k, child in enumerate(np.random.SeedSequence([seed, 0x0A90]).spawn(n_files)):
        rng = np.random.default_rng(child)
        cfg = random_scene_config(rng)
        tracks = simulate(cfg, duration=frames_per_file * FRAME_DT, rng=rng)
        cols = _frames_of(tracks, frames_per_file)
        obs = tracks.in_view()[:, cols]  # [N, F]
        obs &= rng.random(obs.shape) >= dropout
        frame_ids = np.arange(frames_per_file)
        if frames_per_file >= 40 and rng.random() < 0.35:
            g0 = int(rng.integers(15, frames_per_file - 20))
            obs[:, g0 : g0 + int(rng.integers(2, 6))] = False  # a dropped run of frames: the frame id jumps
        ids = np.zeros(tracks.num_agents, dtype=np.int64)
        seen = obs.any(axis=1)
        first = np.where(seen, np.argmax(obs, axis=1), frames_per_file)
        order = np.lexsort((np.arange(tracks.num_agents), first))
        ids[order[: int(seen.sum())]] = np.arange(1, int(seen.sum()) + 1)
        rows = _rows(tracks, cols, frame_ids, obs, ids, rng, noise)
        path = out_dir / f"result_{8000 + seed}_{k + 1}_frame.txt"
        atomic_write_text(path, _format(rows, 10))
        paths.append(path)
    return paths


def write_apolloscape_test(out_dir: Path, *, n_sequences: int = 40, seed: int = 1) -> tuple[Path, Path, Path]:
    """Write a synthetic ApolloScape test set with its ground truth, to exercise leaderboard scoring.

    ``prediction_test.txt`` holds ``n_sequences`` independent sequences of 6 consecutive observed frames in the
    10-field format; frame ids jump by 6 between sequences (200..205, 212..217, ...) as in the real test input,
    the skipped ids being the 6 future frames. ``prediction_gt.txt`` holds those future frames in the official
    5-field format ``frame_id object_id object_type x y`` for every considered object that still exists in the
    scene (noise as in the observations, no dropout), and ``considered_objects.txt`` one line per sequence: the
    ids of types 1-4 observed in its last observed frame. Object ids are unique over the whole file.

    Args:
        out_dir: directory to write into (created).
        n_sequences: number of test sequences.
        seed: random seed.

    Returns:
        (prediction_test.txt, prediction_gt.txt, considered_objects.txt) paths.
    """
    _check_common(seed, TEST_DROPOUT)
    if n_sequences < 1:
        raise ValueError(f"n_sequences must be >= 1, got {n_sequences}")
    out_dir = Path(out_dir)
    noise = _Noise()
    win = APOLLO_HIST + APOLLO_FUT
    per_scene = 10  # back-to-back 12-frame windows of a 60 s scene; a future never reappears as an input
    test_rows, gt_rows, considered = [], [], []
    next_id = 10001
    scenes = np.random.SeedSequence([seed, 0x7E57])
    while len(considered) < n_sequences:
        rng = np.random.default_rng(scenes.spawn(1)[0])
        cfg = random_scene_config(rng)
        n_frames = per_scene * win
        tracks = simulate(cfg, duration=n_frames * FRAME_DT, rng=rng)
        cols_all = _frames_of(tracks, n_frames)
        view = tracks.in_view()[:, cols_all]  # [N, F]
        for w in range(per_scene):
            if len(considered) == n_sequences:
                break
            f0 = win * w
            cols = cols_all[f0 : f0 + win]
            obs = np.zeros((tracks.num_agents, win), dtype=bool)  # [N, 12] observed part only
            obs[:, :APOLLO_HIST] = view[:, f0 : f0 + APOLLO_HIST]
            obs[:, :APOLLO_HIST] &= rng.random((tracks.num_agents, APOLLO_HIST)) >= TEST_DROPOUT
            last = obs[:, APOLLO_HIST - 1] & np.isin(tracks.agent_type, (1, 2, 3, 4))
            fut = np.zeros_like(obs)
            fut[:, APOLLO_HIST:] = last[:, None] & tracks.present[:, cols[APOLLO_HIST:]]
            # The evaluator finds frames as runs of one frame id: every frame must have a row.
            if not (obs[:, :APOLLO_HIST].any(axis=0).all() and fut[:, APOLLO_HIST:].any(axis=0).all()):
                continue
            base = 200 + win * len(considered)
            frame_ids = np.arange(base, base + win)
            seen = obs.any(axis=1)
            ids = np.zeros(tracks.num_agents, dtype=np.int64)
            ids[seen] = np.arange(next_id, next_id + int(seen.sum()))
            next_id += int(seen.sum())
            test_rows.append(_rows(tracks, cols, frame_ids, obs, ids, rng, noise))
            gt_rows.append(_rows(tracks, cols, frame_ids, fut, ids, rng, noise))
            considered.append(np.sort(ids[last]))
    test_path = out_dir / "prediction_test.txt"
    gt_path = out_dir / "prediction_gt.txt"
    cons_path = out_dir / "considered_objects.txt"
    atomic_write_text(test_path, _format(np.concatenate(test_rows), 10))
    atomic_write_text(gt_path, _format(np.concatenate(gt_rows), 5))
    atomic_write_text(cons_path, "".join(" ".join(str(i) for i in c.tolist()) + "\n" for c in considered))
    return test_path, gt_path, cons_path
