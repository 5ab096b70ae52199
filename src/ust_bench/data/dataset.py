"""A torch Dataset over one prepared split, yielding packed batches (dataset-agnostic).

``__getitems__`` gathers a whole batch with one vectorised index computation over the list offsets (no
per-sample Python), so the DataLoader's collate step is the identity.
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Sequence
from pathlib import Path

import numpy as np
import pyarrow as pa
import torch
from torch.utils.data import Dataset, Sampler

from ust_bench.data.batch import Batch
from ust_bench.data.schema import F_VX, F_VY, F_X, F_Y
from ust_bench.data.shards import SplitArrays, read_split


def identity_collate(batch: Batch) -> Batch:
    """``__getitems__`` already returns a collated batch."""
    return batch


class PointSetDataset(Dataset):
    """Samples of one split.

    Args:
        source: a split directory of part files, or already decoded arrays.
        augment_rotation: rotate each sample by a uniform random angle about its origin (training only; see
            :func:`gather_batch`).
        seed: seed of the augmentation generator.
    """

    def __init__(self, source: Path | SplitArrays, *, augment_rotation: bool = False, seed: int = 0) -> None:
        self.data = source if isinstance(source, SplitArrays) else read_split(Path(source))
        self.augment_rotation = augment_rotation
        self.rng = np.random.default_rng(seed)

    def __len__(self) -> int:
        return len(self.data)

    def __getitem__(self, index: int) -> Batch:
        return self.__getitems__([index])

    def __getitems__(self, indices: Sequence[int]) -> Batch:
        idx = np.asarray(indices, dtype=np.int64)  # [B]
        return gather_batch(self.data, idx, idx, self.rng if self.augment_rotation else None)

    @property
    def meta(self) -> pa.Table:
        """Per-sample ids: sample_id, recording, track_id, frame, raw_type, t0 (maps predictions to raw ids)."""
        return self.data.meta

    @property
    def fut_steps(self) -> int:
        return int(self.data.fut.shape[1])


def gather_batch(d: SplitArrays, idx: np.ndarray, sample_id: np.ndarray, rng: np.random.Generator | None) -> Batch:
    """Gather samples ``idx`` of decoded arrays into one packed batch.

    Args:
        d: decoded samples (a split, or one batch's freshly windowed samples).
        idx: [B] rows of ``d``, in batch order.
        sample_id: [B] ids the batch reports (``Batch.sample_id``).
        rng: when given, rotate each sample by a uniform random angle about its origin (training augmentation).
            The scene is rotated as a whole (points, velocities, history, future, lanes), so it is a symmetry of
            the task whenever the target frame is not heading-aligned.
    """
    starts = d.offsets[idx]  # [B]
    counts = d.offsets[idx + 1] - starts  # [B]
    b = len(idx)
    total = int(counts.sum())
    first = np.zeros(b, dtype=np.int64)
    np.cumsum(counts[:-1], out=first[1:])
    gather = np.repeat(starts - first, counts) + np.arange(total)  # [P] rows of the flat point table
    points = d.points[gather]  # [P, F]
    point_sample = np.repeat(np.arange(b), counts)  # [P]
    hist, fut = d.hist[idx], d.fut[idx]  # [B, Th, 2], [B, Tf, 2]
    heading = d.heading[idx].copy()  # [B]
    lane_kw: dict[str, torch.Tensor] = {}
    lanes = oracle = None
    if d.lanes is not None:
        lanes, oracle = d.lanes.lanes[idx], d.lanes.oracle[idx]  # [B, L, S, 2], [B, S, 2]
        n_lanes = d.lanes.num_lanes[idx]  # [B]
        lane_kw["lane_mask"] = torch.from_numpy(np.arange(lanes.shape[1])[None, :] < n_lanes[:, None])
        lane_kw["has_oracle"] = torch.from_numpy(d.lanes.has_oracle[idx])
    if rng is not None:
        theta = rng.uniform(-math.pi, math.pi, size=b)  # [B]
        c, s = np.cos(theta).astype(np.float32), np.sin(theta).astype(np.float32)
        pc, ps = c[point_sample], s[point_sample]  # [P]
        for fx, fy in ((F_X, F_Y), (F_VX, F_VY)):  # points is a fresh copy (fancy indexing)
            x, y = points[:, fx].copy(), points[:, fy]
            points[:, fx] = pc * x - ps * y
            points[:, fy] = ps * x + pc * y
        hist = _rotate(hist, c, s)
        fut = _rotate(fut, c, s)
        if lanes is not None:
            b_, l_, s_, _ = lanes.shape
            lanes = _rotate(lanes.reshape(b_, l_ * s_, 2), c, s).reshape(b_, l_, s_, 2)
            oracle = _rotate(oracle, c, s)
        heading = heading - theta.astype(np.float32)  # keeps to_world exact for the rotated frame
    return Batch(
        points=torch.from_numpy(np.ascontiguousarray(points)),
        point_sample=torch.from_numpy(point_sample),
        hist=torch.from_numpy(np.ascontiguousarray(hist)),
        hist_mask=torch.from_numpy(d.hist_mask[idx]),
        fut=torch.from_numpy(np.ascontiguousarray(fut)),
        fut_mask=torch.from_numpy(d.fut_mask[idx]),
        agent_type=torch.from_numpy(d.agent_type[idx]),
        sample_id=torch.from_numpy(np.asarray(sample_id, dtype=np.int64)),
        origin=torch.from_numpy(d.origin[idx]),
        heading=torch.from_numpy(heading),
        lanes=None if lanes is None else torch.from_numpy(np.ascontiguousarray(lanes)),
        oracle_lane=None if oracle is None else torch.from_numpy(np.ascontiguousarray(oracle)),
        **lane_kw,
    )


def _rotate(xy: np.ndarray, c: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Rotate [B, T, 2] positions by per-sample angles given as cos/sin [B]."""
    x, y = xy[..., 0], xy[..., 1]
    return np.stack([c[:, None] * x - s[:, None] * y, s[:, None] * x + c[:, None] * y], axis=-1).astype(np.float32)


class ContiguousShardSampler(Sampler[int]):
    """Evaluation sampler for distributed runs: rank r gets a contiguous block, and no index is repeated.

    torch's ``DistributedSampler`` pads the last ranks with duplicates so every rank has equal length; with sum
    states that would count samples twice. Ranks here may get blocks differing in length by one.
    """

    def __init__(self, n: int, num_replicas: int, rank: int) -> None:
        self.n, self.num_replicas, self.rank = n, num_replicas, rank
        per, extra = divmod(n, num_replicas)
        self.start = rank * per + min(rank, extra)
        self.stop = self.start + per + (1 if rank < extra else 0)

    def __iter__(self) -> Iterator[int]:
        return iter(range(self.start, self.stop))

    def __len__(self) -> int:
        return self.stop - self.start
