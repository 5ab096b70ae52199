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
from torch.utils.data import Dataset, DistributedSampler, Sampler

from ust_bench.data.batch import Batch
from ust_bench.data.hashing import MASK64, splitmix64
from ust_bench.data.perturb import augment_drop, select_samples
from ust_bench.data.schema import F_VX, F_VY, F_X, F_Y
from ust_bench.data.shards import SplitArrays, read_split


def identity_collate(batch: Batch) -> Batch:
    """``__getitems__`` already returns a collated batch."""
    return batch


def rotation_angles(seed: int, epoch: int, sample_id: np.ndarray) -> np.ndarray:
    """The augmentation angle of each sample in an epoch, uniform in [-pi, pi).

    A hash of (seed, epoch, sample id), not a generator's state: the angle does not depend on batch composition,
    worker count or rank, and a resumed run draws exactly the angles of an uninterrupted one.

    Args:
        seed: the run's seed.
        epoch: the training epoch (set by :class:`EpochSampler`).
        sample_id: [B] sample ids.

    Returns:
        [B] float64 angles (rad).
    """
    key = splitmix64(np.array([(seed & MASK64) ^ ((epoch & 0xFFFFFFFF) << 32)], dtype=np.uint64))  # [1]
    h = splitmix64(np.asarray(sample_id, dtype=np.int64).astype(np.uint64) ^ key)  # [B]
    return (h >> np.uint64(11)).astype(np.float64) * (2.0 * math.pi / float(1 << 53)) - math.pi


def sample_keys(meta: pa.Table) -> np.ndarray:
    """[N] int64 keys of samples from their identity (recording, track_id, frame): SplitMix64 of the recording's
    SHA-256 mixed with the track and the frame. Independent of split, order and batch."""
    import hashlib

    recordings = meta.column("recording").to_pylist()
    per_recording = {r: int.from_bytes(hashlib.sha256(str(r).encode()).digest()[:8], "little") for r in set(recordings)}
    rec = np.fromiter((per_recording[r] for r in recordings), dtype=np.uint64, count=len(recordings))  # [N]
    track = meta.column("track_id").to_numpy().astype(np.int64).astype(np.uint64)  # [N]
    frame = meta.column("frame").to_numpy().astype(np.int64).astype(np.uint64)  # [N]
    h = splitmix64(rec ^ splitmix64(track ^ splitmix64(frame)))  # [N]
    return h.view(np.int64)


class Augmented:
    """What both datasets share for training augmentation: the switch, the seed and the current epoch."""

    augment_rotation: bool
    seed: int
    epoch: int = 0

    def angles(self, sample_id: np.ndarray) -> np.ndarray | None:
        """[B] rotation angles of the current epoch, or None without augmentation."""
        return rotation_angles(self.seed, self.epoch, sample_id) if self.augment_rotation else None


class EpochSampler(DistributedSampler):
    """The training sampler: torch's seeded, epoch-indexed ``DistributedSampler`` that also tells its dataset the
    epoch (Lightning calls ``set_epoch`` before every epoch, after a resume too), for :func:`rotation_angles`."""

    def set_epoch(self, epoch: int) -> None:
        super().set_epoch(epoch)
        if isinstance(self.dataset, Augmented):
            self.dataset.epoch = epoch


class PointSetDataset(Augmented, Dataset):
    """Samples of one split.

    Args:
        source: a split directory of part files, or already decoded arrays.
        augment_rotation: rotate each sample by a random angle about its origin (training only; see
            :func:`gather_batch` and :func:`rotation_angles`).
        seed: seed of the augmentation.
        augment_drop: P of the missing-observation augmentation (training only): each epoch, each sample drops its
            history points at a rate drawn uniformly in [0, P] (:func:`ust_bench.data.perturb.augment_drop`); 0: off.
        dt: seconds between steps (``DatasetSpec.dt``); needed when ``augment_drop`` is on.
    """

    def __init__(
        self,
        source: Path | SplitArrays,
        *,
        augment_rotation: bool = False,
        seed: int = 0,
        augment_drop: float = 0.0,
        dt: float | None = None,
    ) -> None:
        self.data = source if isinstance(source, SplitArrays) else read_split(Path(source))
        self._noise_keys: np.ndarray | None = None
        self.augment_rotation = augment_rotation
        self.seed = seed
        self.set_augment_drop(augment_drop, dt)

    def set_augment_drop(self, augment_drop: float, dt: float | None) -> None:
        """Switch the missing-observation augmentation on (``augment_drop`` > 0, with the step ``dt`` in s) or off.

        Raises:
            ValueError: ``augment_drop`` outside [0, 1], or on without a positive ``dt``.
        """
        if not 0.0 <= augment_drop <= 1.0:
            raise ValueError(f"augment_drop must lie in [0, 1], got {augment_drop}")
        if augment_drop > 0 and (dt is None or not dt > 0):
            raise ValueError(f"augment_drop needs the dataset's step dt (s), got {dt}")
        self.augment_drop, self.dt = augment_drop, dt

    def __len__(self) -> int:
        return len(self.data)

    def __getitem__(self, index: int) -> Batch:
        return self.__getitems__([index])

    def __getitems__(self, indices: Sequence[int]) -> Batch:
        idx = np.asarray(indices, dtype=np.int64)  # [B]
        if self.augment_drop > 0:
            own = augment_drop(select_samples(self.data, idx), self.augment_drop, self.seed, self.epoch, self.dt, idx)
            batch = gather_batch(own, np.arange(len(idx)), idx, self.angles(idx))
        else:
            batch = gather_batch(self.data, idx, idx, self.angles(idx))
        return self.with_noise_keys(batch, idx)

    def with_noise_keys(self, batch: Batch, idx: np.ndarray) -> Batch:
        """``batch`` (of the samples ``idx`` [B]) with their evaluation-noise keys, when the samples have ids."""
        keys = self.noise_keys()
        if keys is not None:
            batch.noise_key = torch.from_numpy(keys[idx])
        return batch

    def noise_keys(self) -> np.ndarray | None:
        """[N] int64 per-sample keys of the evaluation noise: a hash of (recording, track id, last observed frame),
        so a sample keeps its key in any split or concatenation of splits; None without per-sample ids."""
        if self._noise_keys is None and self.data.meta is not None:
            self._noise_keys = sample_keys(self.data.meta)
        return self._noise_keys

    @property
    def meta(self) -> pa.Table:
        """Per-sample ids: sample_id, recording, track_id, frame, raw_type, t0 (maps predictions to raw ids)."""
        return self.data.meta

    @property
    def fut_steps(self) -> int:
        return int(self.data.fut.shape[1])


def gather_batch(d: SplitArrays, idx: np.ndarray, sample_id: np.ndarray, theta: np.ndarray | None) -> Batch:
    """Gather samples ``idx`` of decoded arrays into one packed batch.

    Args:
        d: decoded samples (a split, or one batch's freshly windowed samples).
        idx: [B] rows of ``d``, in batch order.
        sample_id: [B] ids the batch reports (``Batch.sample_id``).
        theta: when given, [B] angles (rad) to rotate each sample by about its origin (training augmentation).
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
    if theta is not None:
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
        group=None if d.group is None else torch.from_numpy(d.group[idx]),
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
