"""Viability classification on hand-made results: every class, half counting, invalid cells."""

from __future__ import annotations

import dataclasses

import pandas as pd
import pytest

from coalform.analysis.stats import prepare
from coalform.analysis.viability import CRITERIA, Thresholds, Verdict, classify, summarize
from coalform.errors import InvalidParameterError

MB = 1_000_000


def trial(**kw: object) -> dict:
    base = {
        "algorithm": "a",
        "robots": 10,
        "percent_tasks": 10,
        "service_types": 1,
        "services_per_robot": 1,
        "status": "ok",
        "success": True,
        "percent_utility": 100.0,
        "runtime_s": 1.0,
        "communication_bytes": 1 * MB,
    }
    return {**base, **kw}


def verdicts(rows: list[dict], th: Thresholds | None = None, **kw: object) -> dict:
    cells = classify(prepare(pd.DataFrame(rows)), th, **kw)
    return {(r.algorithm, r.robots, r.criterion): r.verdict for r in cells.itertuples(index=False)}


@pytest.mark.parametrize(
    ("field", "values", "expected"),
    [
        ("runtime_s", [1.0, 299.9], Verdict.MET),
        ("runtime_s", [1.0, 300.0], Verdict.CLOSE),  # < 5 min is strict
        ("runtime_s", [1.0, 599.0], Verdict.CLOSE),
        ("runtime_s", [1.0, 600.0], Verdict.NOT_MET),
        ("communication_bytes", [499 * MB, 1 * MB], Verdict.MET),
        ("communication_bytes", [500 * MB, 1 * MB], Verdict.CLOSE),
        ("communication_bytes", [599.9 * MB], Verdict.CLOSE),
        ("communication_bytes", [600 * MB], Verdict.NOT_MET),
        ("percent_utility", [100.0, 95.1], Verdict.MET),
        ("percent_utility", [100.0, 95.0], Verdict.CLOSE),  # > 95 % is strict
        ("percent_utility", [90.5], Verdict.CLOSE),
        ("percent_utility", [100.0, 90.0], Verdict.NOT_MET),
    ],
)
def test_metric_criteria_classes(field: str, values: list[float], expected: Verdict) -> None:
    crit = {"runtime_s": "runtime", "communication_bytes": "communication"}.get(field, "utility")
    rows = [trial(**{field: v}) for v in values]
    assert verdicts(rows)[("a", 10, crit)] == expected.value


def test_metric_criteria_ignore_unsuccessful_trials_and_success_needs_all() -> None:
    rows = [trial(), trial(status="timeout", success=False, runtime_s=10_000.0)]
    v = verdicts(rows)
    assert v[("a", 10, "runtime")] == "met"  # the timeout's runtime is not measured
    assert v[("a", 10, "success")] == "not met"  # 50 % success
    assert v[("a", 10, "all")] == "not met"
    only_failures = verdicts([trial(status="memory", success=False)])
    assert {only_failures[("a", 10, c)] for c in CRITERIA} == {"not met"}


def test_all_criterion_combines_the_four() -> None:
    assert verdicts([trial()])[("a", 10, "all")] == "met"
    assert verdicts([trial(runtime_s=400.0)])[("a", 10, "all")] == "close"
    assert verdicts([trial(runtime_s=400.0, percent_utility=50.0)])[("a", 10, "all")] == "not met"


def test_invalid_combinations_not_applicable_and_not_in_grid() -> None:
    rows = [
        trial(algorithm="a", robots=10),
        trial(algorithm="a", robots=20, status="not_applicable", success=False),
        trial(algorithm="b", robots=10),
        trial(algorithm="b", robots=20),
        # only b ran at 40 robots: a has no trial there although the grid has the combination
        trial(algorithm="b", robots=40),
    ]
    v = verdicts(rows)
    for crit in CRITERIA:
        assert v[("a", 20, crit)] == "invalid"
        assert v[("a", 40, crit)] == "invalid"
        assert v[("b", 40, crit)] == "met"
    # an explicit grid adds a combination nobody ran: invalid for everyone
    extra = (80, 10, 1, 1)
    v = verdicts(rows, combinations=[(10, 10, 1, 1), (20, 10, 1, 1), (40, 10, 1, 1), extra])
    assert v[("a", 80, "success")] == v[("b", 80, "success")] == "invalid"


def test_summary_counts_close_as_half_and_separates_compositions() -> None:
    rows = []
    # homogeneous (S = k = 1): 10 combinations for runtime: 8 met, 2 close -> 90 % -> "> 80 %"
    for n in range(10):
        rows.append(trial(robots=10 + n, runtime_s=400.0 if n < 2 else 1.0))
    # heterogeneous (S=3, k=1): 4 combinations: 3 met, 1 not met -> 75 % -> "<= 80 %"
    for n in range(4):
        rows.append(trial(robots=10 + n, service_types=3, runtime_s=700.0 if n == 0 else 1.0))
    cells = classify(prepare(pd.DataFrame(rows)))
    s = summarize(cells).set_index(["collective", "criterion"])
    hom = s.loc[("homogeneous", "runtime")]
    assert (hom.valid, hom.met, hom.close, hom.not_met) == (10, 8, 2, 0)
    assert hom.score == pytest.approx(90.0) and hom.level == "> 80 %"
    # the 4 heterogeneous combinations are invalid for the homogeneous summary and vice versa
    assert hom.invalid == 0
    het = s.loc[("heterogeneous", "runtime")]
    assert (het.valid, het.met, het.not_met) == (4, 3, 1)
    assert het.score == pytest.approx(75.0) and het.level == "<= 80 %"
    assert s.loc[("homogeneous", "success")].level == "> 90 %"
    assert s.loc[("homogeneous", "all")].score == pytest.approx(90.0)


def test_summary_levels_boundaries_and_no_valid_combination() -> None:
    def level(met: int, close: int, not_met: int) -> str:
        verdict = ["met"] * met + ["close"] * close + ["not met"] * not_met
        cells = pd.DataFrame(
            {"algorithm": "a", "homogeneous": False, "criterion": "runtime", "verdict": verdict}
        )
        return summarize(cells).iloc[0].level

    assert level(91, 0, 9) == "> 90 %"
    assert level(90, 0, 10) == "> 80 %"  # exactly 90 % is not > 90 %
    assert level(80, 2, 18) == "> 80 %"  # 81 %
    assert level(80, 0, 20) == "<= 80 %"
    assert level(0, 2, 0) == "<= 80 %"  # close everywhere: 50 %
    cells = pd.DataFrame(
        {"algorithm": "a", "homogeneous": True, "criterion": "runtime", "verdict": ["invalid"]}
    )
    row = summarize(cells).iloc[0]
    assert row.valid == 0 and row.level == "n/a"


def test_thresholds_are_parameters() -> None:
    rows = [trial(runtime_s=100.0, communication_bytes=50 * MB, percent_utility=97.0)]
    assert verdicts(rows)[("a", 10, "runtime")] == "met"
    strict = Thresholds(
        runtime_s=60,
        runtime_relaxed_s=120,
        communication_mb=10,
        communication_relaxed_mb=20,
        percent_utility=99,
        percent_utility_relaxed=98,
    )
    v = verdicts(rows, strict)
    assert v[("a", 10, "runtime")] == "close"
    assert v[("a", 10, "communication")] == "not met"
    assert v[("a", 10, "utility")] == "not met"
    half = [trial(), trial(success=False, status="no_assignment")]
    assert verdicts(half)[("a", 10, "success")] == "not met"
    relaxed = Thresholds(success_percent=90, success_relaxed_percent=50)
    assert verdicts(half, relaxed)[("a", 10, "success")] == "close"
    with pytest.raises(dataclasses.FrozenInstanceError):
        strict.runtime_s = 1  # type: ignore[misc]
    with pytest.raises(InvalidParameterError):
        Thresholds(percent_utility=90, percent_utility_relaxed=95)
    with pytest.raises(InvalidParameterError):
        Thresholds(levels=(80.0, 90.0))
