"""Counter-based hashing for seeded, batch-independent randomness (augmentation angles, perturbation draws).

A draw is a hash of (seed, epoch, sample id, ...), not a generator's state, so it does not depend on batch
composition, worker count or rank, and a resumed run draws exactly what an uninterrupted one does. The mixer is
SplitMix64's finaliser (Steele, Lea and Flood, "Fast splittable pseudorandom number generators", OOPSLA 2014).
"""

from __future__ import annotations

from typing import Final

import numpy as np

__all__ = ["MASK64", "splitmix64"]

#: Keeps Python ints (seeds may be negative or wider) within uint64 before they become hash input.
MASK64: Final[int] = (1 << 64) - 1


def splitmix64(x: np.ndarray) -> np.ndarray:
    """SplitMix64's finaliser on uint64 arrays: a fast, well-mixed integer hash (wrapping arithmetic).

    Args:
        x: uint64 array of any shape.

    Returns:
        uint64 array of the same shape.
    """
    with np.errstate(over="ignore"):
        x = x + np.uint64(0x9E3779B97F4A7C15)
        x = (x ^ (x >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
        x = (x ^ (x >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    return x ^ (x >> np.uint64(31))
