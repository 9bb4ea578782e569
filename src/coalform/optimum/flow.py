"""The max-flow of the optimum: robot types to services against the total demand per service.

Tasks only count robots per service, so every task can be staffed at once exactly when the
flow source -> robot type (capacity: robots of the type) -> service it offers -> sink
(capacity: total demand for the service) saturates the demand. On such an *achievable* mission
the optimum is the sum of all utilities, proven in polynomial time.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from coalform.allocation import UNASSIGNED, Allocation
from coalform.arrays import group_by
from coalform.problem.model import Problem

__all__ = ["allocate_type_flow", "type_service_flow"]


def type_service_flow(problem: Problem) -> tuple[int, NDArray[np.int64]]:
    """Max-flow from robot types to services against the total demand per service.

    Returns ``(flow_value, f)`` with ``f[T, s]`` the robots of type ``T`` doing service ``s``.
    The demand is saturated (``flow_value == problem.requirements.sum()``) exactly when every
    task can be staffed at once.

    Examples
    --------
    >>> p = Problem.from_arrays(np.array([[1, 0], [1, 1]], bool), np.array([[1, 1]]), [5])
    >>> value, f = type_service_flow(p)
    >>> value, f.tolist()
    (2, [[1, 0], [0, 1]])
    """
    import scipy.sparse as sp
    from scipy.sparse.csgraph import maximum_flow

    types, _, counts = problem.robot_types
    T, S = types.shape
    n = int(counts.sum())
    # A demand above n can never be met; clipping keeps capacities within int32.
    demand = np.minimum(problem.requirements.sum(axis=0), n + 1)
    src, sink = 0, T + S + 1
    t_nodes = 1 + np.arange(T)
    s_nodes = 1 + T + np.arange(S)
    tt, ss = np.nonzero(types)
    rows = np.concatenate([np.full(T, src), t_nodes[tt], s_nodes])
    cols = np.concatenate([t_nodes, s_nodes[ss], np.full(S, sink)])
    caps = np.concatenate([counts, np.full(len(tt), n + 1), demand]).astype(np.int32)
    # maximum_flow needs int32 indices, which scipy before 1.12 does not choose by itself
    graph = sp.csr_array(
        (caps, (rows.astype(np.int32), cols.astype(np.int32))), shape=(sink + 1, sink + 1)
    )
    res = maximum_flow(graph, src, sink)
    flow = sp.csr_array(res.flow)
    f = np.asarray(flow[t_nodes[:, None], s_nodes[None, :]].toarray(), dtype=np.int64)
    return int(res.flow_value), np.maximum(f, 0)


def allocate_type_flow(problem: Problem, f: NDArray[np.int64]) -> Allocation:
    """The allocation realising the type flow ``f`` (as :func:`type_service_flow` returns it).

    Robots of type ``T`` take the services of ``f[T]`` (lowest positions first); then each
    service's robots fill that service's slots task by task. A robot left without a slot is
    unassigned.

    Examples
    --------
    >>> p = Problem.from_arrays(np.array([[1, 0], [1, 1]], bool), np.array([[1, 1]]), [5])
    >>> alloc = allocate_type_flow(p, type_service_flow(p)[1])
    >>> alloc.task.tolist(), alloc.service.tolist()
    ([0, 0], [0, 1])
    """
    _, type_of, _ = problem.robot_types
    n, S = problem.n_robots, problem.service_types
    service = np.full(n, UNASSIGNED, dtype=np.int64)
    order, starts = group_by(type_of, f.shape[0])
    for t in range(f.shape[0]):
        robots = order[starts[t] : starts[t] + int(f[t].sum())]
        service[robots] = np.repeat(np.arange(S), f[t])
    task = np.full(n, UNASSIGNED, dtype=np.int64)
    req = problem.requirements
    for s in range(S):
        slots = np.repeat(np.arange(problem.n_tasks), req[:, s])
        robots = np.flatnonzero(service == s)[: len(slots)]
        task[robots] = slots[: len(robots)]
    service[task == UNASSIGNED] = UNASSIGNED
    return Allocation(task, service)
