"""The paper's viability verdicts: per algorithm x combination x criterion, and per algorithm.

A *combination* is (robots, percent tasks, service types, services per robot). Criteria: 100 %
success, runtime < 5 min, communication < 500 MB and percent utility > 95 %, each met for all
trials, *close* when only the relaxed thresholds hold (< 10 min, < 600 MB, > 90 %), not met, or
invalid (the algorithm does not apply there, or has no trials there although the grid does).
"""

from __future__ import annotations

import enum
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd

from coalform.analysis.stats import VARIABLES, InvalidResultsError

__all__ = ["CRITERIA", "Thresholds", "Verdict", "cell_verdicts", "classify", "summarize"]


class Verdict(enum.StrEnum):
    """The class of one algorithm x combination x criterion cell."""

    MET = "met"
    CLOSE = "close"
    NOT_MET = "not met"
    INVALID = "invalid"


CRITERIA: dict[str, str] = {
    "success": "success rate",
    "runtime": "runtime",
    "communication": "communication",
    "utility": "percent utility",
    "all": "all four",
}
"""Criterion keys and labels; ``all`` is met when the four are, close when none is not met."""


@dataclass(frozen=True)
class Thresholds:
    """Viability thresholds (the paper's by default). Comparisons are strict except success.

    Success is met when the success rate is at least ``success_percent`` (and close when at
    least ``success_relaxed_percent``, if given: the paper has no relaxed success level).
    Runtime and communication are met when *every* successful trial is strictly below the
    threshold, close when every one is strictly below the relaxed one; percent utility likewise
    strictly above. Summary levels: the share of valid combinations meeting a criterion (close
    cells counting one half) is ``> levels[0]``, ``> levels[1]`` or at most ``levels[1]``
    percent.

    Examples
    --------
    >>> Thresholds().runtime_s, Thresholds(runtime_s=60, runtime_relaxed_s=120).runtime_s
    (300.0, 60)
    >>> Thresholds(runtime_s=700)
    Traceback (most recent call last):
    ...
    coalform.errors.InvalidParameterError: thresholds: runtime_relaxed_s must be >= runtime_s
    """

    success_percent: float = 100.0
    success_relaxed_percent: float | None = None
    runtime_s: float = 300.0
    runtime_relaxed_s: float = 600.0
    communication_mb: float = 500.0
    communication_relaxed_mb: float = 600.0
    percent_utility: float = 95.0
    percent_utility_relaxed: float = 90.0
    levels: tuple[float, float] = (90.0, 80.0)

    def __post_init__(self) -> None:
        from coalform.errors import InvalidParameterError

        def bad(why: str) -> InvalidParameterError:
            return InvalidParameterError(f"thresholds: {why}")

        if self.runtime_relaxed_s < self.runtime_s:
            raise bad("runtime_relaxed_s must be >= runtime_s")
        if self.communication_relaxed_mb < self.communication_mb:
            raise bad("communication_relaxed_mb must be >= communication_mb")
        if self.percent_utility_relaxed > self.percent_utility:
            raise bad("percent_utility_relaxed must be <= percent_utility")
        if (
            self.success_relaxed_percent is not None
            and self.success_relaxed_percent > self.success_percent
        ):
            raise bad("success_relaxed_percent must be <= success_percent")
        hi, lo = self.levels
        if not 0 <= lo <= hi <= 100:
            raise bad("levels must be (high, low) with 0 <= low <= high <= 100")

    def describe(self) -> dict[str, str]:
        """Human-readable met / close rules per criterion (for the report)."""
        relaxed = self.success_relaxed_percent
        return {
            "success": f">= {self.success_percent:g} % of trials successful"
            + ("" if relaxed is None else f" (close: >= {relaxed:g} %)"),
            "runtime": f"every successful trial < {self.runtime_s:g} s "
            f"(close: < {self.runtime_relaxed_s:g} s)",
            "communication": f"every successful trial < {self.communication_mb:g} MB "
            f"(close: < {self.communication_relaxed_mb:g} MB)",
            "utility": f"every successful trial > {self.percent_utility:g} % "
            f"(close: > {self.percent_utility_relaxed:g} %)",
            "all": "all four met (close: none not met)",
        }


def _verdict(met: bool, close: bool) -> Verdict:
    if met:
        return Verdict.MET
    return Verdict.CLOSE if close else Verdict.NOT_MET


def cell_verdicts(
    rows: pd.DataFrame, th: Thresholds, *, utility: str = "percent_utility"
) -> dict[str, tuple[Verdict, float]]:
    """Verdict and deciding value per criterion for the applicable trials of one cell.

    ``utility`` names the percent-utility column judged (the Networks section judges
    ``percent_utility_survivors``, the utility against the survivors' optimum).

    Examples
    --------
    >>> rows = pd.DataFrame({"success": [True, False], "runtime_s": [1.0, 2.0],
    ...     "communication_mb": [1.0, 1.0], "pu": [99.0, 0.0]})
    >>> v = cell_verdicts(rows, Thresholds(), utility="pu")
    >>> v["success"][0].value, v["utility"][0].value, v["all"][0].value
    ('not met', 'met', 'not met')
    """
    rate = 100.0 * float(rows["success"].mean())
    relaxed = th.success_relaxed_percent
    out: dict[str, tuple[Verdict, float]] = {
        "success": (
            _verdict(rate >= th.success_percent, relaxed is not None and rate >= relaxed),
            rate,
        )
    }
    ok = rows[rows["success"]]
    nan = float("nan")
    if ok.empty:
        # no successful trial: nothing meets a metric criterion (the paper's rule: only
        # successful trials are measured, and an algorithm that never succeeds is not viable)
        for key in ("runtime", "communication", "utility"):
            out[key] = (Verdict.NOT_MET, nan)
    else:
        rt = ok["runtime_s"].to_numpy(float)
        mb = ok["communication_mb"].to_numpy(float)
        pu = ok[utility].to_numpy(float)
        # NaN compares False, so a missing measurement never meets a criterion
        worst_rt = float(np.max(rt)) if not np.isnan(rt).any() else nan
        worst_mb = float(np.max(mb)) if not np.isnan(mb).any() else nan
        worst_pu = float(np.min(pu)) if not np.isnan(pu).any() else nan
        out["runtime"] = (
            _verdict(worst_rt < th.runtime_s, worst_rt < th.runtime_relaxed_s),
            worst_rt,
        )
        out["communication"] = (
            _verdict(worst_mb < th.communication_mb, worst_mb < th.communication_relaxed_mb),
            worst_mb,
        )
        out["utility"] = (
            _verdict(worst_pu > th.percent_utility, worst_pu > th.percent_utility_relaxed),
            worst_pu,
        )
    four = [out[k][0] for k in ("success", "runtime", "communication", "utility")]
    out["all"] = (
        _verdict(
            all(v is Verdict.MET for v in four),
            all(v is not Verdict.NOT_MET for v in four),
        ),
        nan,
    )
    return out


def classify(
    frame: pd.DataFrame,
    thresholds: Thresholds | None = None,
    *,
    combinations: Iterable[tuple[Any, ...]] | None = None,
) -> pd.DataFrame:
    """Classify every algorithm x combination x criterion cell.

    Parameters
    ----------
    frame
        A results frame that has been through :func:`coalform.analysis.stats.prepare`.
    thresholds
        The criteria (default: the paper's).
    combinations
        The grid's combinations as (robots, percent_tasks, service_types, services_per_robot);
        default: every combination with a trial of any algorithm in ``frame``.

    Returns
    -------
    pandas.DataFrame
        One row per algorithm x combination x criterion: the four variables, ``homogeneous``,
        ``criterion``, ``verdict`` (a :class:`Verdict` value), ``value`` (success rate in %,
        the slowest runtime in s, the largest communication in MB, or the lowest percent
        utility over successful trials) and ``trials`` (applicable trials). A combination where
        the algorithm has no trials, or only ``not_applicable`` ones, is ``invalid``.

    Examples
    --------
    >>> from coalform.analysis.stats import prepare
    >>> df = prepare(pd.DataFrame({"algorithm": "a", "robots": 10, "percent_tasks": 10,
    ...     "service_types": 1, "services_per_robot": 1, "status": "ok", "success": True,
    ...     "percent_utility": [100.0, 92.0], "runtime_s": [1.0, 400.0],
    ...     "communication_bytes": [1e6, 7e8]}))
    >>> cells = classify(df)
    >>> dict(zip(cells.criterion, cells.verdict))
    {'success': 'met', 'runtime': 'close', 'communication': 'not met', 'utility': 'close', \
'all': 'not met'}
    """
    th = thresholds or Thresholds()
    if combinations is None:
        present = frame[list(VARIABLES)].drop_duplicates()
        combos = sorted(
            tuple(v.item() if isinstance(v, np.generic) else v for v in row)
            for row in present.itertuples(index=False, name=None)
        )
    else:
        combos = sorted({tuple(c) for c in combinations})
        if any(len(c) != len(VARIABLES) for c in combos):
            raise InvalidResultsError(f"combinations must be tuples of {VARIABLES}")
    groups = {
        key: grp
        for key, grp in frame[frame["status"] != "not_applicable"].groupby(
            ["algorithm", *VARIABLES], sort=False
        )
    }
    rows: list[dict[str, Any]] = []
    for algorithm in sorted(frame["algorithm"].unique()):
        for combo in combos:
            grp = groups.get((algorithm, *combo))
            base = dict(zip(VARIABLES, combo, strict=True))
            base["homogeneous"] = combo[2] == combo[3]
            if grp is None or grp.empty:
                for crit in CRITERIA:
                    rows.append(
                        {
                            "algorithm": algorithm,
                            **base,
                            "criterion": crit,
                            "verdict": Verdict.INVALID.value,
                            "value": float("nan"),
                            "trials": 0,
                        }
                    )
                continue
            for crit, (verdict, value) in cell_verdicts(grp, th).items():
                rows.append(
                    {
                        "algorithm": algorithm,
                        **base,
                        "criterion": crit,
                        "verdict": verdict.value,
                        "value": value,
                        "trials": len(grp),
                    }
                )
    return pd.DataFrame(
        rows,
        columns=["algorithm", *VARIABLES, "homogeneous", "criterion", "verdict", "value", "trials"],
    )


def _level(score: float, th: Thresholds) -> str:
    hi, lo = th.levels
    if np.isnan(score):
        return "n/a"
    if score > hi:
        return f"> {hi:g} %"
    if score > lo:
        return f"> {lo:g} %"
    return f"<= {lo:g} %"


def summarize(cells: pd.DataFrame, thresholds: Thresholds | None = None) -> pd.DataFrame:
    """Per algorithm, homogeneous and heterogeneous separately, how widely each criterion holds.

    ``score`` = 100 x (met + close / 2) / valid combinations; ``level`` is ``"> 90 %"``,
    ``"> 80 %"`` or ``"<= 80 %"`` (levels from ``thresholds``), ``"n/a"`` with no valid
    combination.

    Examples
    --------
    >>> cells = pd.DataFrame({"algorithm": "a", "homogeneous": True, "criterion": "runtime",
    ...     "verdict": ["met"] * 8 + ["close"] * 2 + ["invalid"]})
    >>> s = summarize(cells)
    >>> s[["collective", "valid", "met", "close", "score", "level"]].values.tolist()
    [['homogeneous', 10, 8, 2, 90.0, '> 80 %']]
    """
    th = thresholds or Thresholds()
    rows: list[dict[str, Any]] = []
    for (algorithm, homogeneous, criterion), grp in cells.groupby(
        ["algorithm", "homogeneous", "criterion"], sort=False
    ):
        counts = grp["verdict"].value_counts()
        met = int(counts.get(Verdict.MET.value, 0))
        close = int(counts.get(Verdict.CLOSE.value, 0))
        not_met = int(counts.get(Verdict.NOT_MET.value, 0))
        valid = met + close + not_met
        score = 100.0 * (met + 0.5 * close) / valid if valid else float("nan")
        rows.append(
            {
                "algorithm": algorithm,
                "collective": "homogeneous" if homogeneous else "heterogeneous",
                "criterion": criterion,
                "valid": valid,
                "met": met,
                "close": close,
                "not_met": not_met,
                "invalid": int(counts.get(Verdict.INVALID.value, 0)),
                "score": score,
                "level": _level(score, th),
            }
        )
    out = pd.DataFrame(
        rows,
        columns=[
            "algorithm",
            "collective",
            "criterion",
            "valid",
            "met",
            "close",
            "not_met",
            "invalid",
            "score",
            "level",
        ],
    )
    order = {c: i for i, c in enumerate(CRITERIA)}
    out["_c"] = out["criterion"].map(order).fillna(len(order))
    out = out.sort_values(["algorithm", "collective", "_c"], ascending=[True, False, True])
    return out.drop(columns="_c").reset_index(drop=True)
