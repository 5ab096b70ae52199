"""A lane map in either Argoverse format, chosen by the file's suffix (paper section IV-A, Argoverse).

The parts: :mod:`~ust_bench.datasets.argoverse.lanes` (the lane graph and its grid index),
:mod:`~ust_bench.datasets.argoverse.av1_map` (Argoverse 1 vector-map XML), :mod:`~ust_bench.datasets.argoverse.av2_map`
(Argoverse 2 log-map JSON) and :mod:`~ust_bench.datasets.argoverse.candidates` (the candidate-centerline search).
"""

from __future__ import annotations

from pathlib import Path

from ust_bench.data.archives import ArchiveMember, as_source
from ust_bench.datasets.argoverse.av1_map import read_av1_vector_map
from ust_bench.datasets.argoverse.av2_map import read_av2_map
from ust_bench.datasets.argoverse.lanes import LaneMap
from ust_bench.errors import InputError


def read_lane_map(path: str | Path | ArchiveMember) -> LaneMap:
    """Read a lane map in either supported format, chosen by file suffix (``.json`` AV2, ``.xml`` AV1).

    Args:
        path: the map file (an AV2 map may be a member of its scenario's archive).

    Returns:
        The lane map.

    Raises:
        InputError: an unknown suffix, or what the format's reader raises on a bad file.
    """
    path = as_source(path)
    if path.suffix == ".json":
        return read_av2_map(path)
    if path.suffix == ".xml" and not isinstance(path, ArchiveMember):
        return read_av1_vector_map(path)
    raise InputError(path, None, None, "unknown map format: expected an AV2 .json or an AV1 vector map .xml file")
