"""The paper's findings as data, and their evaluation on a results database.

``findings.toml`` (package data next to this module) holds one record per claim of the paper's
results section: the claim in words, the algorithms and cells it covers, and a machine check.
:func:`evaluate` runs every check on a results frame and says, per claim, whether this database
reproduces it, differs from it in a documented way (the record names a known difference, with
its explanation in the same file and in ``docs/reproduction.md``), does not reproduce it, or
does not cover it (no trial of the algorithm in the claim's cells).

Checks (``kind``):

``range``
    ``quantity`` (``success_rate``, ``percent_utility``, ``runtime_s``, ``communication_mb``,
    ``rounds_per_robot``) within ``[min, max]`` for every trial (``over = "trial"``, successful
    trials), every cell's ``stat`` (``over = "cell"``; success rate, or the median / minimum /
    maximum over a cell's successful trials) or for all matching trials together
    (``over = "pooled"``).
``constant``
    ``quantity`` takes one value over the successful trials of every group of ``by``.
``trend``
    the cell median of ``quantity`` at the largest value of ``along`` is below
    (``direction = "decreasing"``) or above (``"increasing"``) the one at its smallest value,
    within every group of the other variables.
``largest-growth``
    the first algorithm's ``quantity`` grows fastest with the collective size of all algorithms
    in the database (slope of log median against log robots).
``viability``
    every matching combination meets each criterion of ``met``, and at least one does not meet
    each criterion of ``not_met`` (the paper's thresholds, :mod:`coalform.analysis.viability`).
"""

from __future__ import annotations

import enum
import math
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from importlib import resources
from typing import Any

import numpy as np
import pandas as pd

from coalform.analysis.stats import VARIABLES, InvalidResultsError
from coalform.analysis.tables import fmt_number
from coalform.analysis.viability import Thresholds, Verdict, classify

__all__ = [
    "Difference",
    "Evaluation",
    "Finding",
    "Status",
    "evaluate",
    "load_findings",
]

QUANTITIES: dict[str, str] = {
    "success_rate": "success rate (%)",
    "percent_utility": "percent utility (%)",
    "runtime_s": "runtime (s)",
    "communication_mb": "communication (MB)",
    "rounds_per_robot": "engine rounds / robots",
}
"""What a check can measure, with display labels."""

KINDS = ("range", "constant", "trend", "largest-growth", "viability")

_REL_TOL = 1e-9
"""Bounds are compared with this relative slack (100 * u / u* can be 99.99999999999999)."""


class Status(enum.StrEnum):
    """The outcome of one finding on one results database."""

    REPRODUCED = "reproduced"
    DIFFERS = "documented difference"
    NOT_REPRODUCED = "not reproduced"
    NOT_COVERED = "not covered by this database"


@dataclass(frozen=True)
class Difference:
    """A known, documented difference between coalform and the paper."""

    id: str
    title: str
    text: str
    docs: str
    """Where the full explanation and its evidence are (a docs page and anchor)."""


@dataclass(frozen=True)
class Finding:
    """One claim of the paper with its machine check (see the module docstring)."""

    id: str
    topic: str
    claim: str
    algorithms: tuple[str, ...]
    kind: str = "range"
    quantity: str = "success_rate"
    over: str = "cell"
    stat: str = "median"
    min: float | None = None
    max: float | None = None
    where: Mapping[str, Any] = field(default_factory=dict)
    exclude: tuple[Mapping[str, Any], ...] = ()
    by: tuple[str, ...] = ("robots",)
    along: str = "robots"
    direction: str = "decreasing"
    met: tuple[str, ...] = ()
    not_met: tuple[str, ...] = ()
    difference: str | None = None
    check: str = ""
    """The check in words (shown beside the claim)."""


@dataclass(frozen=True)
class Evaluation:
    """A finding evaluated on one database."""

    finding: Finding
    status: Status
    ours: str
    """Our figure, in words (beside the paper's claim)."""
    difference: Difference | None = None


def _as_tuple(value: Any) -> tuple[Any, ...]:
    if value is None:
        return ()
    if isinstance(value, list | tuple):
        return tuple(value)
    return (value,)


def load_findings(
    text: str | None = None,
) -> tuple[tuple[Finding, ...], dict[str, Difference]]:
    """The findings and known differences (default: the packaged ``findings.toml``).

    Raises
    ------
    InvalidResultsError
        When a record is malformed (unknown kind, quantity or difference, no algorithm).

    Examples
    --------
    >>> findings, differences = load_findings()
    >>> len(findings) > 20, "runtime" in differences
    (True, True)
    >>> load_findings('[[finding]]\\nid = "x"\\ntopic = "t"\\nclaim = "c"\\nalgorithm = "a"\\n'
    ...               'kind = "guess"')
    Traceback (most recent call last):
    ...
    coalform.analysis.stats.InvalidResultsError: finding x: unknown kind 'guess'
    """
    if text is None:
        text = resources.files("coalform.analysis").joinpath("findings.toml").read_text("utf-8")
    data = tomllib.loads(text)
    differences = {
        key: Difference(key, d["title"], " ".join(d["text"].split()), d["docs"])
        for key, d in data.get("difference", {}).items()
    }
    findings: list[Finding] = []
    seen: set[str] = set()
    for raw in data.get("finding", []):
        rec = dict(raw)
        fid = str(rec.get("id", "?"))

        def bad(why: str, fid: str = fid) -> InvalidResultsError:
            return InvalidResultsError(f"finding {fid}: {why}")

        if fid in seen:
            raise bad("duplicate id")
        seen.add(fid)
        algorithms = _as_tuple(rec.pop("algorithm", None)) + _as_tuple(rec.pop("algorithms", None))
        if not algorithms:
            raise bad("no algorithm")
        rec["algorithms"] = tuple(str(a) for a in algorithms)
        for key in ("by", "met", "not_met", "exclude"):
            if key in rec:
                rec[key] = _as_tuple(rec[key])
        if "claim" in rec:
            rec["claim"] = " ".join(str(rec["claim"]).split())
        try:
            finding = Finding(**rec)
        except TypeError as exc:
            raise bad(str(exc)) from exc
        if finding.kind not in KINDS:
            raise bad(f"unknown kind {finding.kind!r}")
        if finding.kind != "viability" and finding.quantity not in QUANTITIES:
            raise bad(f"unknown quantity {finding.quantity!r}")
        if finding.over not in ("trial", "cell", "pooled"):
            raise bad(f"unknown over {finding.over!r}")
        if finding.difference is not None and finding.difference not in differences:
            raise bad(f"unknown difference {finding.difference!r}")
        findings.append(finding)
    return tuple(findings), differences


def _match(frame: pd.DataFrame, cond: Mapping[str, Any]) -> pd.Series:
    mask = pd.Series(True, index=frame.index)
    for key, want in cond.items():
        if key == "collective":
            mask &= frame["collective"] == want
            continue
        if key not in VARIABLES:
            raise InvalidResultsError(f"unknown cell variable {key!r}")
        col = frame[key].astype(float)
        if isinstance(want, Mapping):
            if "min" in want:
                mask &= col >= float(want["min"])
            if "max" in want:
                mask &= col <= float(want["max"])
        elif isinstance(want, list | tuple):
            mask &= col.isin([float(w) for w in want])
        else:
            mask &= col == float(want)
    return mask


def _select(frame: pd.DataFrame, f: Finding, algorithm: str) -> pd.DataFrame:
    rows = frame[(frame["algorithm"] == algorithm) & (frame["status"] != "not_applicable")]
    rows = rows[_match(rows, f.where)]
    for ex in f.exclude:
        rows = rows[~_match(rows, ex)]
    return rows


def _values(rows: pd.DataFrame, quantity: str) -> pd.Series:
    if quantity == "rounds_per_robot":
        if "rounds" not in rows.columns:
            return pd.Series(dtype=float)
        return pd.to_numeric(rows["rounds"], errors="coerce") / rows["robots"]
    return rows[quantity].astype(float)


def _count(n: int, what: str) -> str:
    return f"{n} {what}" if n != 1 else f"1 {what[:-1]}"


def _within(value: float, lo: float | None, hi: float | None) -> bool:
    if math.isnan(value):
        return False
    if lo is not None and value < lo - _REL_TOL * max(1.0, abs(lo)):
        return False
    return not (hi is not None and value > hi + _REL_TOL * max(1.0, abs(hi)))


def _bounds(f: Finding) -> str:
    if f.min is not None and f.max is not None:
        if f.min == f.max:
            return f"= {fmt_number(f.min)}"
        return f"in [{fmt_number(f.min)}, {fmt_number(f.max)}]"
    if f.min is not None:
        return f">= {fmt_number(f.min)}"
    if f.max is not None:
        return f"<= {fmt_number(f.max)}"
    return "(any value)"


def describe(f: Finding) -> str:
    """The check of a finding in words (its ``check`` text when it has one).

    Examples
    --------
    >>> describe(Finding("x", "t", "c", ("a",), over="trial", quantity="percent_utility",
    ...     min=100))
    'percent utility (%) >= 100 in every successful trial'
    """
    if f.check:
        return f.check
    label = QUANTITIES.get(f.quantity, f.quantity)
    if f.kind == "range":
        if f.over == "trial":
            return f"{label} {_bounds(f)} in every successful trial"
        if f.over == "pooled":
            return f"{label} over all matching trials {_bounds(f)}"
        stat = "" if f.quantity == "success_rate" else f"{f.stat} "
        return f"{stat}{label} {_bounds(f)} in every cell"
    if f.kind == "constant":
        return f"{label} the same in every successful trial of one {', '.join(f.by)}"
    if f.kind == "trend":
        return (
            f"median {label} {f.direction} from the smallest to the largest {f.along}, "
            "in every group of the other variables"
        )
    if f.kind == "largest-growth":
        return f"{label} grows fastest with robots (log-log slope of the medians)"
    parts = [f"{c} met in every combination" for c in f.met]
    parts += [f"{c} not met in some combination" for c in f.not_met]
    return "; ".join(parts)


def _per_cell(rows: pd.DataFrame, f: Finding) -> pd.Series:
    keys = list(VARIABLES)
    if f.quantity == "success_rate":
        return rows.groupby(keys)["success"].mean() * 100.0
    ok = rows[rows["success"]]
    vals = _values(ok, f.quantity)
    stat = {"median": "median", "min": "min", "max": "max"}[f.stat]
    return vals.groupby([ok[k] for k in keys]).agg(stat).dropna()


def _range(rows: pd.DataFrame, f: Finding, algorithm: str) -> tuple[bool | None, str]:
    unit = " %" if f.quantity in ("success_rate", "percent_utility") else ""
    if f.over == "pooled":
        if f.quantity == "success_rate":
            value = 100.0 * float(rows["success"].mean())
            n = len(rows)
        else:
            ok = _values(rows[rows["success"]], f.quantity).dropna()
            if ok.empty:
                return None, f"{algorithm}: no successful trial"
            value = float(getattr(ok, f.stat)())
            n = len(ok)
        return _within(
            value, f.min, f.max
        ), f"{algorithm}: {fmt_number(value)}{unit} ({_count(n, 'trials')})"
    if f.over == "trial":
        if f.quantity == "success_rate":
            vals = rows["success"].astype(float) * 100.0
        else:
            vals = _values(rows[rows["success"]], f.quantity).dropna()
        what = "trials"
    else:
        vals = _per_cell(rows, f)
        what = "cells"
    if vals.empty:
        return None, f"{algorithm}: no successful trial"
    outside = int(sum(not _within(float(v), f.min, f.max) for v in vals))
    lo, hi = fmt_number(float(vals.min())), fmt_number(float(vals.max()))
    span = f"{lo}{unit}" if lo == hi else f"{lo} to {hi}{unit}"
    tail = f", {outside} outside" if outside else ""
    return outside == 0, f"{algorithm}: {span} ({_count(len(vals), what)}{tail})"


def _constant(rows: pd.DataFrame, f: Finding, algorithm: str) -> tuple[bool | None, str]:
    ok = rows[rows["success"]]
    vals = _values(ok, f.quantity)
    if vals.dropna().empty:
        return None, f"{algorithm}: no successful trial"
    groups = vals.groupby([ok[b] for b in f.by])
    spread = (groups.max() - groups.min()) / groups.max().abs().replace(0, 1)
    varied = int((spread > _REL_TOL).sum())
    n = len(spread)
    if not varied:
        return True, f"{algorithm}: one value per {', '.join(f.by)} ({n} groups)"
    worst = fmt_number(100.0 * float(spread.max()))
    return False, f"{algorithm}: varies in {varied} of {n} groups (up to {worst} % of the largest)"


def _trend(rows: pd.DataFrame, f: Finding, algorithm: str) -> tuple[bool | None, str]:
    ok = rows[rows["success"]]
    vals = _values(ok, f.quantity)
    others = [v for v in VARIABLES if v != f.along]
    medians = vals.groupby([ok[k] for k in [*others, f.along]]).median().dropna()
    total = held = 0
    for _, grp in medians.groupby(level=list(range(len(others)))):
        if len(grp) < 2:
            continue
        # the ends of the range, not every step: a millisecond's noise between neighbouring
        # values is not a trend
        series = grp.sort_index(level=-1).to_numpy(float)
        total += 1
        held += bool(
            series[-1] < series[0] if f.direction == "decreasing" else series[-1] > series[0]
        )
    if total == 0:
        return None, f"{algorithm}: no group with two values of {f.along}"
    return held == total, f"{algorithm}: {f.direction} in {held} of {total} groups"


def _slope(rows: pd.DataFrame, quantity: str) -> float:
    ok = rows[rows["success"]]
    med = _values(ok, quantity).groupby(ok["robots"]).median()
    med = med[med > 0]
    if len(med) < 2:
        return float("nan")
    x = np.log(med.index.to_numpy(float))
    y = np.log(med.to_numpy(float))
    return float(np.polyfit(x, y, 1)[0])


def _growth(frame: pd.DataFrame, f: Finding) -> tuple[bool | None, str]:
    target = f.algorithms[0]
    slopes = {}
    for alg in sorted(frame["algorithm"].unique()):
        rows = _select(frame, f, alg)
        s = _slope(rows, f.quantity)
        if not math.isnan(s):
            slopes[alg] = s
    if target not in slopes or len(slopes) < 2:
        return None, f"{target}: needs it and another algorithm at two or more sizes"
    ranked = sorted(slopes.items(), key=lambda kv: -kv[1])
    text = ", ".join(f"{a} n^{s:.2f}" for a, s in ranked)
    return ranked[0][0] == target, text


def _viability(
    frame: pd.DataFrame, f: Finding, classified: dict[str, pd.DataFrame]
) -> tuple[bool | None, str]:
    present = [a for a in f.algorithms if (frame["algorithm"] == a).any()]
    if not present:
        return None, "none of the algorithms is in this database"
    if "cells" not in classified:  # once per evaluation, with the paper's thresholds
        classified["cells"] = classify(frame, Thresholds())
    cells = classified["cells"]
    cells = cells[cells["algorithm"].isin(present) & (cells["verdict"] != Verdict.INVALID.value)]
    cells = cells.assign(
        collective=np.where(cells["homogeneous"].astype(bool), "homogeneous", "heterogeneous")
    )
    cells = cells[_match(cells, f.where)]
    if cells.empty:
        return None, "no valid combination in these cells"
    ok = True
    parts = []
    for alg in present:
        mine = cells[cells["algorithm"] == alg]
        if mine.empty:
            continue
        for crit in f.met:
            c = mine[mine["criterion"] == crit]
            n_met = int((c["verdict"] == Verdict.MET.value).sum())
            ok &= n_met == len(c)
            parts.append(f"{alg} {crit} met {n_met}/{len(c)}")
        for crit in f.not_met:
            c = mine[mine["criterion"] == crit]
            n_not = int((c["verdict"] != Verdict.MET.value).sum())
            ok &= n_not > 0
            parts.append(f"{alg} {crit} not met {n_not}/{len(c)}")
    return ok, "; ".join(parts)


def _evaluate_one(
    frame: pd.DataFrame, f: Finding, classified: dict[str, pd.DataFrame]
) -> tuple[bool | None, str]:
    if f.kind == "largest-growth":
        return _growth(frame, f)
    if f.kind == "viability":
        return _viability(frame, f, classified)
    verdicts: list[bool] = []
    texts: list[str] = []
    for alg in f.algorithms:
        rows = _select(frame, f, alg)
        if rows.empty:
            texts.append(f"{alg}: no trial in these cells")
            continue
        check = {"range": _range, "constant": _constant, "trend": _trend}[f.kind]
        verdict, text = check(rows, f, alg)
        texts.append(text)
        if verdict is not None:
            verdicts.append(verdict)
    if not verdicts:
        return None, "; ".join(texts)
    return all(verdicts), "; ".join(texts)


def evaluate(
    frame: pd.DataFrame,
    findings: Sequence[Finding] | None = None,
    differences: Mapping[str, Difference] | None = None,
) -> list[Evaluation]:
    """Evaluate every finding on a prepared results frame.

    ``frame`` must have been through :func:`coalform.analysis.stats.prepare`; ``findings`` and
    ``differences`` default to the packaged ones. A finding is *not covered* when none of its
    algorithms has an applicable trial in its cells (or, for a metric, a successful one); a
    finding that does not hold is a *documented difference* when it names one.

    Examples
    --------
    >>> from coalform.analysis.stats import prepare
    >>> df = prepare(pd.DataFrame({"algorithm": "a", "robots": 10, "percent_tasks": 10,
    ...     "service_types": 1, "services_per_robot": 1, "status": "ok",
    ...     "success": [True, False], "percent_utility": 100.0, "runtime_s": 1.0,
    ...     "communication_bytes": 0}))
    >>> f = Finding("a-success", "A", "100 % success", ("a",), min=100)
    >>> g = Finding("b-success", "B", "100 % success", ("b",), min=100)
    >>> [(e.status.value, e.ours) for e in evaluate(df, [f, g], {})]
    [('not reproduced', 'a: 50 % (1 cell, 1 outside)'), \
('not covered by this database', 'b: no trial in these cells')]
    """
    if findings is None or differences is None:
        loaded, known = load_findings()
        findings = loaded if findings is None else findings
        differences = known if differences is None else differences
    out: list[Evaluation] = []
    classified: dict[str, pd.DataFrame] = {}
    for f in findings:
        verdict, text = _evaluate_one(frame, f, classified)
        diff = differences.get(f.difference) if f.difference else None
        if verdict is None:
            status = Status.NOT_COVERED
        elif verdict:
            status = Status.REPRODUCED
        elif diff is not None:
            status = Status.DIFFERS
        else:
            status = Status.NOT_REPRODUCED
        out.append(Evaluation(f, status, text, diff if status is Status.DIFFERS else None))
    return out
