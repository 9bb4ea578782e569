"""The selection program: which tasks to staff, exactly, as an integer program (HiGHS).

Variables: ``y[j]`` whether task ``j`` is staffed (binary) and ``f[T, s]`` the robots of type
``T`` doing service ``s`` (continuous). Maximise ``sum_j u_j y_j`` subject to
``sum_s f[T, s] <= |T|`` and ``sum_T f[T, s] = sum_j n_{j,s} y_j``. Slots of one service are
interchangeable, so these per-service totals are all a selection must satisfy, and for fixed
``y`` the rest is a transportation problem with an integral polytope: only the ``y`` need be
integers. One variable per robot type and service (not per type and *(task, service) pair*)
keeps the program small: 0.05 to 0.2 s at 1,000 robots, (10,5), 5 % of the robots removed.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import NDArray

__all__ = ["selection_program"]


def milp(*args: Any, **kwargs: Any) -> Any:
    """scipy's HiGHS ``milp``, imported on first use: ``scipy.optimize`` costs about as much
    to import as the whole max-flow path at 10,000 robots, and achievable missions never
    need it."""
    from scipy.optimize import milp as scipy_milp

    return scipy_milp(*args, **kwargs)


def selection_program(
    types: NDArray[np.bool_],
    counts: NDArray[np.int64],
    requirements: NDArray[np.int64],
    utilities: NDArray[np.float64] | NDArray[np.int64],
    *,
    time_limit: float | None,
    node_limit: int | None = None,
) -> tuple[NDArray[np.bool_] | None, int, bool, str]:
    """Which tasks to staff, exactly: the integer program aggregated by robot type and by
    service (the module docstring), solved by HiGHS.

    Parameters
    ----------
    types
        ``types[T]`` is the service set of robot type ``T``.
    counts
        ``counts[T]`` is the number of robots of type ``T``.
    requirements, utilities
        The tasks' robots per service and their utilities.
    time_limit
        Seconds for the solver (``None``: no limit).
    node_limit
        Bound on the branch-and-bound nodes (deterministic, unlike ``time_limit``).

    Returns
    -------
    keep : ndarray of bool or None
        The tasks of the best selection found (``None`` when the solver found none).
    bound : int
        The proven upper bound on the utility (rounded down, utilities being integers).
    solved : bool
        Whether the solver reports the selection optimal.
    message : str
        The solver's message.

    Notes
    -----
    The ``y`` are the only integer variables: for a fixed selection the flow constraints are a
    transportation problem with integer data, whose polytope is integral, so a fractional ``f``
    can always be realised robot by robot (:func:`~coalform.optimum.type_service_flow` on the
    selected tasks does it).

    Examples
    --------
    >>> keep, bound, solved, _ = selection_program(
    ...     np.array([[True]]), np.array([2]), np.array([[1], [2]]), np.array([3, 5]),
    ...     time_limit=None,
    ... )
    >>> keep.tolist(), bound, solved
    ([False, True], 5, True)
    >>> selection_program(np.zeros((0, 1), bool), np.zeros(0, np.int64), np.zeros((0, 1),
    ...     np.int64), np.zeros(0), time_limit=None)[:3]
    (array([], dtype=bool), 0, True)
    """
    import scipy.sparse as sp
    from scipy.optimize import Bounds, LinearConstraint

    m, S = requirements.shape
    util = np.asarray(utilities, dtype=float)
    total = math.floor(float(util.sum()) + 1e-6)
    tt, ts = np.nonzero(types)  # f[T, s]: robots of type T doing service s (T offers s)
    nf = len(tt)
    if nf + m == 0:  # no task and no robot offering a service: nothing to select
        return np.zeros(0, dtype=bool), 0, True, "nothing to select"
    # scipy minimises: the objective is -sum u_j y_j; variables [f..., y...].
    c = np.concatenate([np.zeros(nf), -util])
    a_type = sp.csr_array((np.ones(nf), (tt, np.arange(nf))), shape=(len(counts), nf + m))
    # per service s: sum_T f[T, s] = sum_j n_{j,s} y_j (the staffed tasks get exactly their robots)
    jj, ss = np.nonzero(requirements)
    rows = np.concatenate([ts, ss])
    cols = np.concatenate([np.arange(nf), nf + jj])
    vals = np.concatenate([np.ones(nf), -requirements[jj, ss].astype(float)])
    a_svc = sp.csr_array((vals, (rows, cols)), shape=(S, nf + m))
    # mip_rel_gap=0: HiGHS's default relative gap (1e-4) would call a solution "optimal" that
    # may be a few utility units short on large problems; we only report proofs.
    options: dict[str, Any] = {"disp": False, "mip_rel_gap": 0.0}
    if time_limit is not None:
        options["time_limit"] = float(time_limit)
    if node_limit is not None:
        options["node_limit"] = int(node_limit)
    res = milp(
        c,
        integrality=np.concatenate([np.zeros(nf), np.ones(m)]),
        bounds=Bounds(np.zeros(nf + m), np.concatenate([counts[tt].astype(float), np.ones(m)])),
        constraints=[
            LinearConstraint(a_type, -np.inf, counts.astype(float)),
            LinearConstraint(a_svc, 0.0, 0.0),
        ],
        options=options,
    )
    # mip_dual_bound is a lower bound on the minimised -utility: its negation bounds the
    # optimum from above; utilities are integers, so it rounds down (with a float tolerance).
    dual = getattr(res, "mip_dual_bound", None)
    bound = total
    if dual is not None and math.isfinite(float(dual)):
        bound = min(total, math.floor(-float(dual) + 1e-6))
    if res.x is None:
        return None, bound, False, str(res.message)
    keep = np.asarray(np.rint(res.x[nf:]) > 0, dtype=bool)
    return keep, bound, res.status == 0, str(res.message)
