"""The array helpers of :mod:`coalform.arrays`, under the algorithms' package.

The same objects as in :mod:`coalform.arrays` (the bottom layer, which the network engine and
the optimum use too); :mod:`coalform.algorithms` exports them as well.
"""

from __future__ import annotations

from coalform.arrays import (
    first_of_runs,
    group_by,
    offsets,
    ranges,
    rank_within_runs,
    segment_ids,
    unique_rows,
    weighted_choice,
)

__all__ = [
    "first_of_runs",
    "group_by",
    "offsets",
    "ranges",
    "rank_within_runs",
    "segment_ids",
    "unique_rows",
    "weighted_choice",
]
