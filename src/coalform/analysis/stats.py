"""The paper's statistics over a results frame (one row per trial), and the frame's validation.

Kruskal-Wallis across collective sizes and across percent tasks, with pairwise
Mann-Whitney-Wilcoxon post-hoc tests corrected by Holm's step-down method; Mann-Whitney-Wilcoxon
across service types and across services per robot. Every test uses successful trials only, over
the combinations where the algorithm had successful trials for every value of the variable (for
a pairwise Mann-Whitney test: for both of the pair's values).
"""

from __future__ import annotations

import itertools
import warnings
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd
from scipy import stats as sps

from coalform.errors import CoalformError

__all__ = [
    "CORRECTION",
    "METRICS",
    "NO_VARIATION",
    "REQUIRED_COLUMNS",
    "VARIABLES",
    "InvalidResultsError",
    "PairTest",
    "TestResult",
    "compare",
    "holm",
    "prepare",
    "retained_combinations",
    "statistics",
]

VARIABLES: tuple[str, ...] = ("robots", "percent_tasks", "service_types", "services_per_robot")
"""The independent variables besides the algorithm; together they name a *combination*."""

METRICS: dict[str, str] = {
    "runtime_s": "runtime (s)",
    "communication_mb": "communication (MB)",
    "percent_utility": "percent utility (%)",
}
"""The dependent variables measured on successful trials, with their display labels."""

REQUIRED_COLUMNS: tuple[str, ...] = (
    "algorithm",
    *VARIABLES,
    "status",
    "success",
    "percent_utility",
    "runtime_s",
    "communication_bytes",
)
"""Columns a results frame must have (the experiment store has these and more)."""

NO_VARIATION = "no variation"
"""The note of a test whose successful trials all have the same value (nothing to test)."""

CORRECTION = "Holm"
"""The multiple-comparison correction applied to every family of pairwise tests."""

KRUSKAL_VARIABLES = ("robots", "percent_tasks")
"""Variables compared with Kruskal-Wallis plus post-hoc tests; the others with Mann-Whitney."""


class InvalidResultsError(CoalformError, ValueError):
    """A results frame or database cannot be analysed (missing columns, no trials)."""


def _as_bool(values: pd.Series) -> pd.Series:
    if values.dtype == bool:
        return values
    text = values.astype(str).str.strip().str.lower()
    return text.isin(("1", "true", "t", "yes", "1.0"))


def prepare(frame: pd.DataFrame) -> pd.DataFrame:
    """Validate a results frame and return a typed copy with the derived columns.

    Adds ``communication_mb`` (bytes / 1e6), ``homogeneous`` (``service_types ==
    services_per_robot``), ``collective`` ("homogeneous" / "heterogeneous") and ``composition``
    (a label such as ``"S=5, k=1"``). ``success`` becomes a real boolean (SQLite stores 0/1).

    Raises
    ------
    InvalidResultsError
        When a required column is missing or there are no rows.

    Examples
    --------
    >>> df = pd.DataFrame({"algorithm": ["a"], "robots": [10], "percent_tasks": [10],
    ...     "service_types": [5], "services_per_robot": [5], "status": ["ok"], "success": [1],
    ...     "percent_utility": [100.0], "runtime_s": [0.5], "communication_bytes": [2_500_000]})
    >>> p = prepare(df)
    >>> bool(p.success[0]), float(p.communication_mb[0]), p.composition[0], p.collective[0]
    (True, 2.5, 'S=5, k=5', 'homogeneous')
    """
    missing = [c for c in REQUIRED_COLUMNS if c not in frame.columns]
    if missing:
        raise InvalidResultsError(f"results: missing column(s) {', '.join(missing)}")
    if len(frame) == 0:
        raise InvalidResultsError("results: no trials")
    df = frame.copy()
    df["algorithm"] = df["algorithm"].astype(str)
    df["status"] = df["status"].astype(str)
    for col in ("robots", "service_types", "services_per_robot"):
        df[col] = pd.to_numeric(df[col], errors="raise").astype(np.int64)
    pct = pd.to_numeric(df["percent_tasks"], errors="raise").astype(float)
    df["percent_tasks"] = pct.astype(np.int64) if (pct == pct.round()).all() else pct
    df["success"] = _as_bool(df["success"])
    for col in ("percent_utility", "runtime_s", "communication_bytes"):
        df[col] = pd.to_numeric(df[col], errors="coerce").astype(float)
    df["communication_mb"] = df["communication_bytes"] / 1e6
    df["homogeneous"] = df["service_types"] == df["services_per_robot"]
    df["collective"] = np.where(df["homogeneous"], "homogeneous", "heterogeneous")
    df["composition"] = (
        "S=" + df["service_types"].astype(str) + ", k=" + df["services_per_robot"].astype(str)
    )
    return df


def holm(pvalues: Sequence[float] | np.ndarray) -> np.ndarray:
    """Holm's step-down adjusted p-values (family-wise error control; NaNs are left out).

    With the ``m`` finite p-values sorted ascending, ``p_(i)`` becomes
    ``max_{j <= i} min(1, (m - j + 1) p_(j))``.

    Examples
    --------
    >>> holm([0.01, 0.04, 0.03]).round(4).tolist()
    [0.03, 0.06, 0.06]
    >>> holm([0.5, float("nan")]).tolist()
    [0.5, nan]
    """
    p = np.asarray(pvalues, dtype=float)
    out = np.full(p.shape, np.nan)
    finite = np.flatnonzero(np.isfinite(p))
    m = finite.size
    if m == 0:
        return out
    order = finite[np.argsort(p[finite], kind="stable")]
    scaled = np.minimum(1.0, (m - np.arange(m)) * p[order])
    out[order] = np.maximum.accumulate(scaled)
    return out


@dataclass(frozen=True)
class PairTest:
    """One two-sided Mann-Whitney-Wilcoxon test between two values of a variable."""

    a: Any
    b: Any
    n_a: int
    n_b: int
    statistic: float
    """The U statistic of the first sample."""
    p: float
    p_holm: float
    """``p`` after Holm's correction over the family (equal to ``p`` for a single pair)."""
    combinations: int = 0
    """Combinations the pair was tested over."""


@dataclass(frozen=True)
class TestResult:
    """A comparison of one metric of one algorithm across the values of one variable."""

    algorithm: str
    metric: str
    variable: str
    test: str
    """``"Kruskal-Wallis"`` or ``"Mann-Whitney U"``; empty when no test could be run."""
    values: tuple[Any, ...]
    sizes: tuple[int, ...]
    """Successful trials per value, over the retained combinations."""
    statistic: float
    """H (Kruskal-Wallis) or U (Mann-Whitney, two values); NaN when not computed."""
    p: float
    combinations: int
    """Combinations retained (successful trials for every value of the variable)."""
    combinations_total: int
    pairs: tuple[PairTest, ...] = ()
    """Post-hoc (Kruskal-Wallis) or pairwise (more than two values) Mann-Whitney tests."""
    note: str = ""

    __test__ = False  # not a pytest test class


def _applicable(frame: pd.DataFrame, algorithm: str) -> pd.DataFrame:
    rows = frame[frame["algorithm"] == algorithm]
    return rows[rows["status"] != "not_applicable"]


def retained_combinations(
    frame: pd.DataFrame,
    algorithm: str,
    variable: str,
    *,
    values: Sequence[Any] | None = None,
) -> tuple[tuple[Any, ...], list[tuple[Any, ...]], int]:
    """The values of ``variable`` and the combinations of the other variables to test over.

    The values are those the algorithm was applied to (trials other than ``not_applicable``).
    A combination of the other three variables is retained when the algorithm had at least one
    successful trial for *every* one of those values in it (or of ``values``, when given: a
    pairwise test needs only its two values).

    Returns
    -------
    (values, retained, total)
        Sorted values, the retained combinations (tuples in :data:`VARIABLES` order without
        ``variable``) and the number of combinations the algorithm was applied to.

    Examples
    --------
    >>> df = prepare(pd.DataFrame({"algorithm": "a", "robots": [10, 20, 10],
    ...     "percent_tasks": [10, 10, 50], "service_types": 1, "services_per_robot": 1,
    ...     "status": "ok", "success": True, "percent_utility": 100.0, "runtime_s": 1.0,
    ...     "communication_bytes": 0}))
    >>> retained_combinations(df, "a", "robots")
    ((10, 20), [(10, 1, 1)], 2)
    """
    if variable not in VARIABLES:
        raise InvalidResultsError(f"unknown variable {variable!r}; expected one of {VARIABLES}")
    rows = _applicable(frame, algorithm)
    others = [v for v in VARIABLES if v != variable]
    if values is None:
        values = tuple(sorted(rows[variable].unique().tolist()))
    values = tuple(values)
    total = int(rows[others].drop_duplicates().shape[0])
    ok = rows[rows["success"]]
    need = set(values)
    retained = [
        tuple(k.item() if isinstance(k, np.generic) else k for k in key)
        for key, grp in ok.groupby(others, sort=True)
        if set(grp[variable].unique().tolist()) >= need
    ]
    return values, retained, total


def _mwu(a: np.ndarray, b: np.ndarray) -> tuple[float, float]:
    res = sps.mannwhitneyu(a, b, alternative="two-sided")
    return float(res.statistic), float(res.pvalue)


def _groups(
    frame: pd.DataFrame,
    algorithm: str,
    variable: str,
    metric: str,
    values: Sequence[Any],
    retained: Sequence[tuple[Any, ...]],
) -> dict[Any, np.ndarray]:
    """Finite ``metric`` of the successful trials per value, over the retained combinations."""
    others = [v for v in VARIABLES if v != variable]
    rows = _applicable(frame, algorithm)
    rows = rows[rows["success"]]
    keys = pd.MultiIndex.from_frame(rows[others])
    rows = rows[keys.isin(pd.MultiIndex.from_tuples(list(retained), names=others))]
    rows = rows[np.isfinite(rows[metric])]
    return {v: rows.loc[rows[variable] == v, metric].to_numpy(dtype=float) for v in values}


def _holm_pairs(raw: list[tuple[Any, Any, int, int, float, float, int]]) -> tuple[PairTest, ...]:
    adjusted = holm([r[5] for r in raw])
    return tuple(
        PairTest(a, b, na, nb, u, p, float(ph), nc)
        for (a, b, na, nb, u, p, nc), ph in zip(raw, adjusted, strict=True)
    )


def _posthoc(groups: dict[Any, np.ndarray], combinations: int) -> tuple[PairTest, ...]:
    raw = [
        (a, b, len(groups[a]), len(groups[b]), *_mwu(groups[a], groups[b]), combinations)
        for a, b in itertools.combinations(groups, 2)
    ]
    return _holm_pairs(raw)


def compare(frame: pd.DataFrame, algorithm: str, variable: str, metric: str) -> TestResult:
    """Compare ``metric`` of ``algorithm``'s successful trials across the values of ``variable``.

    ``robots`` and ``percent_tasks``: Kruskal-Wallis (:func:`scipy.stats.kruskal`) with
    pairwise two-sided Mann-Whitney-Wilcoxon post-hoc tests, Holm-corrected.
    Only the combinations of :func:`retained_combinations` take part.
    ``service_types`` and ``services_per_robot``: two-sided Mann-Whitney-Wilcoxon
    (:func:`scipy.stats.mannwhitneyu`); with more than two values, every pair, each over the
    combinations with successful trials for both of its values, Holm-corrected (grids rarely
    pair every service-type count with every services-per-robot count). ``frame`` must have
    been through :func:`prepare`.

    Examples
    --------
    >>> df = prepare(pd.DataFrame({"algorithm": "a", "robots": [10] * 3 + [20] * 3,
    ...     "percent_tasks": 10, "service_types": 1, "services_per_robot": 1, "status": "ok",
    ...     "success": True, "percent_utility": 100.0,
    ...     "runtime_s": [1.0, 2.0, 3.0, 4.0, 5.0, 6.0], "communication_bytes": 0}))
    >>> r = compare(df, "a", "robots", "runtime_s")
    >>> r.test, r.sizes, round(r.statistic, 3), round(r.p, 4)
    ('Kruskal-Wallis', (3, 3), 3.857, 0.0495)
    """
    if metric not in frame.columns:
        raise InvalidResultsError(f"unknown metric {metric!r}")
    values, retained, total = retained_combinations(frame, algorithm, variable)
    nan = float("nan")
    base: dict[str, Any] = {
        "algorithm": algorithm,
        "metric": metric,
        "variable": variable,
        "values": values,
        "combinations": len(retained),
        "combinations_total": total,
    }
    if len(values) < 2:
        note = f"only one value of {variable}" if values else "no applicable trials"
        return TestResult(test="", sizes=(), statistic=nan, p=nan, note=note, **base)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        if variable in KRUSKAL_VARIABLES:
            return _kruskal(frame, base, retained)
        return _mann_whitney(frame, base)


def _no_test(base: dict[str, Any], note: str, sizes: tuple[int, ...]) -> TestResult:
    nan = float("nan")
    return TestResult(test="", sizes=sizes, statistic=nan, p=nan, note=note, **base)


def _kruskal(
    frame: pd.DataFrame, base: dict[str, Any], retained: list[tuple[Any, ...]]
) -> TestResult:
    algorithm, variable, metric, values = (
        base["algorithm"],
        base["variable"],
        base["metric"],
        base["values"],
    )
    if not retained:
        note = f"no combination with successful trials for every value of {variable}"
        return _no_test(base, note, (0,) * len(values))
    groups = _groups(frame, algorithm, variable, metric, values, retained)
    sizes = tuple(len(g) for g in groups.values())
    if min(sizes) == 0:
        return _no_test(base, f"no finite {metric}", sizes)
    pooled = np.concatenate(list(groups.values()))
    if np.all(pooled == pooled[0]):
        h, p, note = float("nan"), float("nan"), NO_VARIATION
    else:
        res = sps.kruskal(*groups.values())
        h, p, note = float(res.statistic), float(res.pvalue), ""
    return TestResult(
        test="Kruskal-Wallis",
        sizes=sizes,
        statistic=h,
        p=p,
        pairs=_posthoc(groups, len(retained)),
        note=note,
        **base,
    )


def _mann_whitney(frame: pd.DataFrame, base: dict[str, Any]) -> TestResult:
    algorithm, variable, metric, values = (
        base["algorithm"],
        base["variable"],
        base["metric"],
        base["values"],
    )
    raw = []
    used: set[tuple[Any, ...]] = set()
    for a, b in itertools.combinations(values, 2):
        # each pair over the combinations with successful trials for both of its values
        _, kept, _ = retained_combinations(frame, algorithm, variable, values=(a, b))
        if not kept:
            continue
        g = _groups(frame, algorithm, variable, metric, (a, b), kept)
        if len(g[a]) == 0 or len(g[b]) == 0:
            continue
        used.update(kept)
        raw.append((a, b, len(g[a]), len(g[b]), *_mwu(g[a], g[b]), len(kept)))
    base = {**base, "combinations": len(used)}
    if not raw:
        note = f"no combination with successful trials for two values of {variable}"
        return _no_test(base, note, (0,) * len(values))
    pairs = _holm_pairs(raw)
    everything = _groups(frame, algorithm, variable, metric, values, sorted(used))
    sizes = tuple(len(g) for g in everything.values())
    pooled = np.concatenate(list(everything.values()))
    if pooled.size and np.all(pooled == pooled[0]):
        # every value identical: U and p say nothing (p = 1 by construction)
        nan = float("nan")
        return TestResult(
            test="Mann-Whitney U",
            sizes=sizes,
            statistic=nan,
            p=nan,
            pairs=(),
            note=NO_VARIATION,
            **base,
        )
    if len(values) == 2:
        return TestResult(
            test="Mann-Whitney U",
            sizes=sizes,
            statistic=pairs[0].statistic,
            p=pairs[0].p,
            pairs=pairs,
            **base,
        )
    nan = float("nan")
    return TestResult(
        test="Mann-Whitney U",
        sizes=sizes,
        statistic=nan,
        p=nan,
        pairs=pairs,
        note=f"{len(pairs)} pairs, each over its own combinations, {CORRECTION}-corrected"
        if len(pairs) > 1
        else f"1 pair, {CORRECTION}-corrected",
        **base,
    )


def _fmt_values(values: Iterable[Any], sizes: Iterable[int]) -> str:
    return ", ".join(f"{v}: {n}" for v, n in zip(values, sizes, strict=False))


def statistics(
    frame: pd.DataFrame,
    *,
    metrics: Sequence[str] = tuple(METRICS),
    variables: Sequence[str] = VARIABLES,
) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Every test for every algorithm, metric and variable, as two tidy frames.

    Returns
    -------
    (tests, pairs)
        ``tests``: one row per (algorithm, metric, variable) with ``test``, ``n`` (successful
        trials per value), ``statistic``, ``p``, ``combinations`` and ``note``. ``pairs``: one
        row per pairwise Mann-Whitney test (post-hoc or direct) with ``n_a``, ``n_b``, ``U``,
        ``p`` and ``p_holm``. ``frame`` must have been through :func:`prepare`.

    Examples
    --------
    >>> df = prepare(pd.DataFrame({"algorithm": "a", "robots": [10, 10, 20, 20],
    ...     "percent_tasks": 10, "service_types": 1, "services_per_robot": 1, "status": "ok",
    ...     "success": True, "percent_utility": 100.0, "runtime_s": [1.0, 2.0, 3.0, 4.0],
    ...     "communication_bytes": 0}))
    >>> tests, pairs = statistics(df, metrics=["runtime_s"], variables=["robots"])
    >>> tests[["test", "n", "combinations"]].values.tolist()
    [['Kruskal-Wallis', '10: 2, 20: 2', '1/1']]
    >>> int(pairs.a[0]), int(pairs.b[0]), float(pairs.U[0]), float(pairs.p_holm[0])
    (10, 20, 0.0, 0.333...)
    """
    test_rows: list[dict[str, Any]] = []
    pair_rows: list[dict[str, Any]] = []
    for algorithm in sorted(frame["algorithm"].unique()):
        for metric in metrics:
            for variable in variables:
                r = compare(frame, algorithm, variable, metric)
                common = {"algorithm": algorithm, "metric": metric, "variable": variable}
                test_rows.append(
                    {
                        **common,
                        "test": r.test,
                        "n": _fmt_values(r.values, r.sizes),
                        "statistic": r.statistic,
                        "p": r.p,
                        "combinations": f"{r.combinations}/{r.combinations_total}",
                        "note": r.note,
                    }
                )
                kind = "post-hoc" if r.test == "Kruskal-Wallis" else "pairwise"
                for pt in r.pairs:
                    pair_rows.append(
                        {
                            **common,
                            "kind": kind,
                            "a": pt.a,
                            "b": pt.b,
                            "n_a": pt.n_a,
                            "n_b": pt.n_b,
                            "U": pt.statistic,
                            "p": pt.p,
                            "p_holm": pt.p_holm,
                            "combinations": pt.combinations,
                        }
                    )
    tests = pd.DataFrame(
        test_rows,
        columns=[
            "algorithm",
            "metric",
            "variable",
            "test",
            "n",
            "statistic",
            "p",
            "combinations",
            "note",
        ],
    )
    pairs = pd.DataFrame(
        pair_rows,
        columns=[
            "algorithm",
            "metric",
            "variable",
            "kind",
            "a",
            "b",
            "n_a",
            "n_b",
            "U",
            "p",
            "p_holm",
            "combinations",
        ],
    )
    return tests, pairs
