"""What the Argoverse 1 and 2 readers share: the side information of a sequence, and Arrow's dictionary columns.

Track ids are strings in both formats. A reader maps them to int64 per file (the index of the id in
:attr:`SequenceInfo.track_ids`) and returns a :class:`SequenceInfo` beside the :class:`~ust_bench.data.windows.
Recording`, so that predictions can be written back under the raw ids (``SequenceInfo.seq_id`` is the key of the
official submission, ``target_id`` the AGENT/focal track's raw id).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pyarrow as pa


@dataclass(frozen=True)
class SequenceInfo:
    """What a Recording cannot hold: raw ids and names needed to write predictions back.

    Attributes:
        seq_id: sequence key of the official submission (AV1: the CSV stem; AV2: the scenario id).
        city: city name (AV1 ``PIT``/``MIA``; AV2 e.g. ``austin``).
        track_ids: raw track id strings; the Recording's int64 track id ``k`` is ``track_ids[k]``.
        target_track: the Recording's int64 id of the AGENT (AV1) / focal (AV2) track.
        target_id: the raw id string of that track.
        t_origin: s, absolute time of step 0 (AV1: the first TIMESTAMP; AV2: ``start_timestamp`` in seconds).
        num_steps: number of distinct steps in the file.
        has_future: whether the file holds steps after the observed ones (False for test-split input).
        map_id: AV2 ``map_id`` (None for AV1, whose maps are per city).
    """

    seq_id: str
    city: str
    track_ids: tuple[str, ...]
    target_track: int
    target_id: str
    t_origin: float
    num_steps: int
    has_future: bool
    map_id: int | None = None


def dictionary_codes(col: pa.ChunkedArray) -> tuple[np.ndarray, list[str]]:
    """Dictionary column -> (int32 codes [R], dictionary values); the chunks' dictionaries are unified first."""
    if col.num_chunks == 0:
        return np.zeros(0, dtype=np.int32), []
    if col.num_chunks > 1:
        col = col.unify_dictionaries()
    values = col.chunk(0).dictionary.to_pylist()
    codes = np.concatenate([np.asarray(c.indices, dtype=np.int32) for c in col.chunks])
    return codes, values
