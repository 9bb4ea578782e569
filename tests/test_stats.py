"""The paper's statistics: checked against scipy on known data, Holm by hand, the retention rule."""

from __future__ import annotations

import itertools

import numpy as np
import pandas as pd
import pytest
from hypothesis import given
from hypothesis import strategies as st
from scipy import stats as sps

from coalform.analysis.stats import (
    NO_VARIATION,
    InvalidResultsError,
    compare,
    holm,
    prepare,
    retained_combinations,
    statistics,
)
from coalform.analysis.tables import cell_table, display_table, success_table


def frame(rows: list[dict]) -> pd.DataFrame:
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
        "communication_bytes": 0,
    }
    return prepare(pd.DataFrame([{**base, **r} for r in rows]))


RUNTIMES = {
    25: [0.8, 1.1, 0.9, 1.4, 1.0, 1.2],
    50: [2.1, 1.9, 2.6, 2.2, 3.0, 2.4],
    100: [4.4, 5.1, 3.9, 4.8, 6.2, 5.5],
}


def known_frame() -> pd.DataFrame:
    rows = []
    for n, values in RUNTIMES.items():
        for i, v in enumerate(values):
            rows.append(
                {"robots": n, "runtime_s": v, "percent_tasks": 10 if i % 2 else 50, "instance": i}
            )
    return frame(rows)


def test_kruskal_and_posthoc_equal_scipy() -> None:
    df = known_frame()
    r = compare(df, "a", "robots", "runtime_s")
    groups = list(RUNTIMES.values())
    ref = sps.kruskal(*groups)
    assert r.test == "Kruskal-Wallis"
    assert r.values == (25, 50, 100)
    assert r.sizes == (6, 6, 6)
    assert r.statistic == pytest.approx(ref.statistic, rel=1e-12)
    assert r.p == pytest.approx(ref.pvalue, rel=1e-12)
    assert r.combinations == r.combinations_total == 2
    raw = []
    for pt, (a, b) in zip(r.pairs, itertools.combinations(RUNTIMES, 2), strict=True):
        ref_u = sps.mannwhitneyu(RUNTIMES[a], RUNTIMES[b], alternative="two-sided")
        assert (pt.a, pt.b, pt.n_a, pt.n_b) == (a, b, 6, 6)
        assert pt.statistic == pytest.approx(ref_u.statistic)
        assert pt.p == pytest.approx(ref_u.pvalue, rel=1e-12)
        raw.append(ref_u.pvalue)
    # Holm by hand: sort ascending, multiply by (m - rank), running maximum, cap at 1
    order = np.argsort(raw)
    expect = np.empty(3)
    running = 0.0
    for rank, i in enumerate(order):
        running = max(running, min(1.0, (3 - rank) * raw[i]))
        expect[i] = running
    assert [pt.p_holm for pt in r.pairs] == pytest.approx(expect.tolist(), rel=1e-12)


def test_mann_whitney_across_service_types_equals_scipy() -> None:
    a = [10.0, 12.0, 9.5, 14.0, 11.0]
    b = [20.0, 18.5, 25.0, 19.0, 30.0, 22.0]
    rows = [{"service_types": 3, "services_per_robot": 1, "runtime_s": v} for v in a]
    rows += [{"service_types": 5, "services_per_robot": 1, "runtime_s": v} for v in b]
    r = compare(frame(rows), "a", "service_types", "runtime_s")
    ref = sps.mannwhitneyu(a, b, alternative="two-sided")
    assert r.test == "Mann-Whitney U"
    assert r.sizes == (5, 6)
    assert r.statistic == pytest.approx(ref.statistic)
    assert r.p == pytest.approx(ref.pvalue, rel=1e-12)
    assert r.pairs[0].p_holm == pytest.approx(ref.pvalue, rel=1e-12)  # one pair: no change


def test_only_successful_trials_and_retained_combinations_count() -> None:
    rows = []
    # combination (P=10): successes at both sizes -> retained
    rows += [{"robots": 10, "runtime_s": v} for v in (1.0, 2.0, 3.0)]
    rows += [{"robots": 20, "runtime_s": v} for v in (4.0, 5.0, 6.0)]
    # a failed trial with a huge runtime must not enter the test
    rows += [{"robots": 20, "runtime_s": 1e6, "success": False, "status": "timeout"}]
    # combination (P=50): no success at 20 robots -> dropped entirely
    rows += [{"robots": 10, "percent_tasks": 50, "runtime_s": 100.0}]
    rows += [{"robots": 20, "percent_tasks": 50, "success": False, "status": "memory"}]
    # a not-applicable trial at a new size does not add a value that must be covered
    rows += [{"robots": 40, "status": "not_applicable", "success": False}]
    df = frame(rows)
    values, retained, total = retained_combinations(df, "a", "robots")
    assert values == (10, 20)
    assert retained == [(10, 1, 1)]
    assert total == 2
    r = compare(df, "a", "robots", "runtime_s")
    ref = sps.kruskal([1.0, 2.0, 3.0], [4.0, 5.0, 6.0])
    assert r.sizes == (3, 3)
    assert r.statistic == pytest.approx(ref.statistic)
    assert r.p == pytest.approx(ref.pvalue)


def test_untestable_cases_say_why() -> None:
    one = compare(frame([{"runtime_s": 1.0}]), "a", "robots", "runtime_s")
    assert np.isnan(one.p) and one.test == "" and "one value" in one.note
    rows = [{"robots": 10}, {"robots": 20, "success": False, "status": "timeout"}]
    none = compare(frame(rows), "a", "robots", "runtime_s")
    assert none.combinations == 0 and "no combination" in none.note
    same = compare(frame([{"robots": 10}, {"robots": 20}]), "a", "robots", "percent_utility")
    assert same.note == NO_VARIATION and np.isnan(same.statistic)
    rows = [{"service_types": s, "services_per_robot": 1} for s in (1, 2) for _ in range(3)]
    flat = compare(frame(rows), "a", "service_types", "percent_utility")
    # Mann-Whitney on identical values would print p = 1: say there is nothing to test instead
    assert flat.test == "Mann-Whitney U" and flat.note == NO_VARIATION
    assert np.isnan(flat.p) and flat.pairs == ()


def test_more_than_two_values_get_pairwise_holm_tests() -> None:
    rows = [
        {"service_types": s, "services_per_robot": 1, "runtime_s": s + 0.1 * i}
        for s in (1, 5, 10)
        for i in range(4)
    ]
    r = compare(frame(rows), "a", "service_types", "runtime_s")
    assert len(r.pairs) == 3
    assert np.isnan(r.p) and "Holm" in r.note
    raw = [p.p for p in r.pairs]
    assert [p.p_holm for p in r.pairs] == pytest.approx(holm(raw).tolist())


def test_statistics_frames_cover_every_algorithm_metric_and_variable() -> None:
    df = known_frame()
    df2 = df.assign(algorithm="b")
    tests, pairs = statistics(pd.concat([df, df2], ignore_index=True))
    assert len(tests) == 2 * 3 * 4
    kw = tests[
        (tests.algorithm == "b") & (tests.metric == "runtime_s") & (tests.variable == "robots")
    ]
    assert kw.iloc[0]["n"] == "25: 6, 50: 6, 100: 6"
    assert set(pairs["kind"]) <= {"post-hoc", "pairwise"}


def test_holm_known_values() -> None:
    # Holm (1979) style example: m = 4
    p = [0.01, 0.04, 0.03, 0.005]
    assert holm(p).tolist() == pytest.approx([0.03, 0.06, 0.06, 0.02])
    assert holm([]).size == 0


@given(st.lists(st.floats(0, 1, allow_nan=False), min_size=1, max_size=12))
def test_holm_invariants(p: list[float]) -> None:
    adj = holm(p)
    raw = np.asarray(p)
    assert np.all(adj >= raw - 1e-15) and np.all(adj <= 1.0)
    order = np.argsort(raw, kind="stable")
    assert np.all(np.diff(adj[order]) >= -1e-15)  # monotone in the raw order
    assert adj.min() == pytest.approx(min(1.0, len(p) * raw.min()))


def test_prepare_rejects_bad_frames_and_coerces_sqlite_types() -> None:
    with pytest.raises(InvalidResultsError, match="missing column"):
        prepare(pd.DataFrame({"algorithm": ["a"]}))
    with pytest.raises(InvalidResultsError, match="no trials"):
        prepare(frame([{}]).iloc[0:0])
    df = prepare(
        pd.DataFrame(
            {
                "algorithm": ["a", "a"],
                "robots": [10, 10],
                "percent_tasks": [10.0, 50.0],
                "service_types": [3, 3],
                "services_per_robot": [1, 3],
                "status": ["ok", "timeout"],
                "success": [1, 0],
                "percent_utility": [100.0, None],
                "runtime_s": [0.5, 10.0],
                "communication_bytes": [1_500_000, None],
            }
        )
    )
    assert df["success"].tolist() == [True, False]
    assert df["percent_tasks"].tolist() == [10, 50]
    assert df["homogeneous"].tolist() == [False, True]
    assert df["communication_mb"].iloc[0] == 1.5


def test_cell_tables_use_successful_trials_for_metrics_only() -> None:
    rows = [
        {"runtime_s": 1.0, "communication_bytes": 1e6, "percent_utility": 90.0},
        {"runtime_s": 2.0, "communication_bytes": 3e6, "percent_utility": 100.0},
        {"runtime_s": 9.0, "communication_bytes": 8e6, "percent_utility": 95.0},
        {"runtime_s": 600.0, "success": False, "status": "timeout", "percent_utility": None},
        {"robots": 20, "success": False, "status": "not_applicable"},
    ]
    cells = cell_table(frame(rows))
    c = cells[cells.robots == 10].iloc[0]
    assert (c.trials, c.successes, c.success_rate) == (4, 3, 75.0)
    assert (c.runtime_s_median, c.runtime_s_min, c.runtime_s_max) == (2.0, 1.0, 9.0)
    assert (c.communication_mb_median, c.communication_mb_max) == (3.0, 8.0)
    assert c.percent_utility_median == 95.0
    na = cells[cells.robots == 20].iloc[0]
    assert na.trials == 0 and na.not_applicable == 1
    shown = display_table(cells, "runtime_s")
    assert shown.loc[shown.robots == 10, "a"].item() == "2 (1, 9)"
    assert shown.loc[shown.robots == 20, "a"].item() == "n/a"
    st_ = success_table(frame(rows))
    assert st_.iloc[0].success_rate == 75.0 and st_.iloc[0].not_applicable == 1


def test_pairwise_mann_whitney_uses_the_combinations_of_each_pair() -> None:
    # the quick profile's compositions: S=1 and S=3 meet only at k=1; S=5 only at k=2
    rows = []
    for s, k in ((1, 1), (3, 1), (3, 3), (5, 2)):
        for i in range(4):
            rows.append({"service_types": s, "services_per_robot": k, "runtime_s": s * k + i})
    r = compare(frame(rows), "a", "service_types", "runtime_s")
    assert [(p.a, p.b, p.combinations) for p in r.pairs] == [(1, 3, 1)]
    ref = sps.mannwhitneyu([1, 2, 3, 4], [3, 4, 5, 6], alternative="two-sided")
    assert r.pairs[0].p == pytest.approx(ref.pvalue) and r.pairs[0].p_holm == r.pairs[0].p
    assert r.combinations == 1 and r.sizes == (4, 4, 0)
