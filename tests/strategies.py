"""Hypothesis strategies shared by the test files."""

from __future__ import annotations

import numpy as np
from hypothesis import strategies as st

from coalform.problem.model import Problem


@st.composite
def arbitrary_problems(
    draw: st.DrawFn,
    *,
    max_robots: int = 8,
    max_services: int = 3,
    max_tasks: int = 5,
    max_count: int = 2,
    max_utility: int = 50,
) -> Problem:
    """Any small problem, achievable or not: every robot offers at least one service and every
    task needs at least one robot (the rest of both matrices is random)."""
    n = draw(st.integers(1, max_robots))
    S = draw(st.integers(1, max_services))
    m = draw(st.integers(1, max_tasks))
    cap = np.array(
        draw(st.lists(st.lists(st.booleans(), min_size=S, max_size=S), min_size=n, max_size=n)),
        dtype=bool,
    )
    cap[np.arange(n), draw(st.lists(st.integers(0, S - 1), min_size=n, max_size=n))] = True
    req = np.array(
        draw(
            st.lists(
                st.lists(st.integers(0, max_count), min_size=S, max_size=S),
                min_size=m,
                max_size=m,
            )
        ),
        dtype=np.int64,
    )
    req[np.arange(m), draw(st.lists(st.integers(0, S - 1), min_size=m, max_size=m))] += 1
    util = draw(st.lists(st.integers(1, max_utility), min_size=m, max_size=m))
    return Problem.from_arrays(cap, req, util)
