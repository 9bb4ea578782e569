"""``greedy-claim``: the worked example of a coalform algorithm plugin.

See ``docs/adding-an-algorithm.md`` in coalform.
"""

from coalform_greedy.algorithm import GreedyClaim, GreedyClaimParams

__all__ = ["GreedyClaim", "GreedyClaimParams"]
