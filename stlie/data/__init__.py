"""Recorded motion datasets: finding them, reading their text files, splits and statistics.

- :mod:`stlie.data.paths`: :func:`find_data_root` (``--data``, ``$STLIE_DATA``, ``../shared/data``).
- :mod:`stlie.data.textfile`: :func:`read_table`, the fast, cached, clearly-failing text reader.
- :mod:`stlie.data.h36m`: Human3.6M expmap (99 columns, 50 Hz), splits, SRNN test windows.
- :mod:`stlie.data.cmu`: CMU expmap (117 columns, 120 Hz), held-out takes, SO(3) resampling.
- :mod:`stlie.data.assembly`: camera keypoints of operators' arms, with cleaning and segments.
- :mod:`stlie.data.normalization`: :class:`NormStats` z-scoring with constant dims left out.

Loaders return raw numpy arrays and metadata; skeletons and representations live elsewhere.
"""

from stlie.data.normalization import NormStats, compute_stats
from stlie.data.paths import find_data_root
from stlie.data.textfile import read_table

__all__ = ["NormStats", "compute_stats", "find_data_root", "read_table"]
