"""ETH/UCY pedestrians under the Social-GAN protocol: 0.4 s steps, 8 observed + 12 predicted, five
leave-one-scene-out folds (eth, hotel, univ, zara1, zara2), ADE/FDE and best-of-20 (Social-GAN, Gupta et al. 2018).

Everything that knows the format lives in this folder: ``reader.py`` (the 4-column text files and the fold split),
``sequences.py`` (Social-GAN's window rule), ``synthetic.py`` (the embedded default's writer) and ``spec.py`` (the
protocol's facts and Social-GAN's Table 1 as data; ETH/UCY has no submission format and no file scorer). This
module builds the registry entry and imports nothing heavy.
"""

from __future__ import annotations

from ust_bench.data.entry import DatasetEntry, Lazy, Leaderboard, Reader
from ust_bench.data.store import POINT_SETS
from ust_bench.datasets.ethucy.spec import ETHUCY, PAPER_TABLE

_READER = "ust_bench.datasets.ethucy.reader"

ENTRY = DatasetEntry(
    spec=ETHUCY,
    reader=Reader(Lazy(_READER, "discover"), Lazy(_READER, "split_files"), Lazy(_READER, "read"), split_aware=True),
    store=POINT_SETS,
    leaderboard=Leaderboard(table=PAPER_TABLE),
    display="ETH/UCY pedestrians (Social-GAN protocol): 0.4 s steps, 3.2 s observed, 4.8 s predicted, 5 folds",
)
