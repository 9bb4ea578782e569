"""The paper's findings as data and their evaluator, on a synthetic results database."""

from __future__ import annotations

from pathlib import Path

import pandas as pd
import pytest

from coalform.analysis.report import load_results
from coalform.analysis.reproduction import Status, evaluate, load_findings
from coalform.analysis.stats import InvalidResultsError, prepare
from coalform.experiments.store import ResultStore

SIZES = (25, 50, 100)


def _row(alg: str, n: int, pct: int, i: int, **kw: object) -> dict[str, object]:
    row: dict[str, object] = {
        "algorithm": alg,
        "robots": n,
        "percent_tasks": pct,
        "service_types": 1,
        "services_per_robot": 1,
        "instance": i,
        "seed": 1000 * n + 10 * pct + i,
        "status": "ok",
        "success": True,
        "percent_utility": 100.0,
        "runtime_s": 0.001 * n * (60 - pct) / 50,
        "communication_bytes": n**3,
        "rounds": n + 1,
        "key": f"{alg}/{n}/{pct}/{i}",
        "spec_hash": "synthetic",
    }
    row.update(kw)
    return row


def synthetic_rows() -> list[dict[str, object]]:
    """``perfect`` meets every claim it is checked against; ``flaky`` misses some."""
    rows = []
    for n in SIZES:
        for pct in (10, 50):
            for i in range(3):
                rows.append(_row("perfect", n, pct, i))
                bad = n == 25 and pct == 10 and i == 0
                rows.append(
                    _row(
                        "flaky",
                        n,
                        pct,
                        i,
                        status="no_assignment" if bad else "ok",
                        success=not bad,
                        percent_utility=None if bad else 90.0 + i,
                        communication_bytes=10 * n + i,
                        runtime_s=1.0 / n,
                    )
                )
    return rows


@pytest.fixture(scope="module")
def db(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("repro") / "results.db"
    store = ResultStore(path)
    try:
        assert sum(store.record(r) for r in synthetic_rows()) == len(synthetic_rows())
    finally:
        store.close()
    return path


FINDINGS = """
[difference.known]
title = "a known difference"
docs = "docs/reproduction.md#known"
text = "explained"

[[finding]]
id = "perfect-success"
topic = "T"
algorithm = "perfect"
claim = "100 % success"
min = 100

[[finding]]
id = "flaky-success"
topic = "T"
algorithm = "flaky"
claim = "100 % success"
min = 100

[[finding]]
id = "flaky-success-explained"
topic = "T"
algorithm = "flaky"
claim = "100 % success"
min = 100
difference = "known"

[[finding]]
id = "absent-success"
topic = "T"
algorithm = "grape-paper"
claim = "100 % success"
min = 100
difference = "known"

[[finding]]
id = "perfect-optimal"
topic = "T"
algorithm = "perfect"
claim = "optimal in every trial"
over = "trial"
quantity = "percent_utility"
min = 100

[[finding]]
id = "flaky-near-optimal"
topic = "T"
algorithm = "flaky"
claim = "cell medians at least 91.2"
over = "cell"
stat = "median"
quantity = "percent_utility"
min = 91.2

[[finding]]
id = "flaky-pooled"
topic = "T"
algorithm = "flaky"
claim = "about 95 % success over the 25-robot trials"
where = { robots = 25 }
over = "pooled"
min = 80
max = 90

[[finding]]
id = "rounds"
topic = "T"
algorithm = "perfect"
claim = "about n rounds"
over = "trial"
quantity = "rounds_per_robot"
min = 0.9
max = 1.1
where = { robots = { min = 50 } }

[[finding]]
id = "perfect-constant"
topic = "T"
algorithm = "perfect"
claim = "communication depends on n only"
kind = "constant"
quantity = "communication_mb"

[[finding]]
id = "flaky-constant"
topic = "T"
algorithm = "flaky"
claim = "communication depends on n only"
kind = "constant"
quantity = "communication_mb"

[[finding]]
id = "perfect-runtime-pct"
topic = "T"
algorithm = "perfect"
claim = "runtime falls as percent tasks rises"
kind = "trend"
quantity = "runtime_s"
along = "percent_tasks"
direction = "decreasing"

[[finding]]
id = "flaky-runtime-n"
topic = "T"
algorithm = "flaky"
claim = "runtime grows with n"
kind = "trend"
quantity = "runtime_s"
along = "robots"
direction = "increasing"

[[finding]]
id = "growth"
topic = "T"
algorithm = "perfect"
claim = "communication grows fastest"
kind = "largest-growth"
quantity = "communication_mb"

[[finding]]
id = "growth-flaky"
topic = "T"
algorithm = "flaky"
claim = "communication grows fastest"
kind = "largest-growth"
quantity = "communication_mb"

[[finding]]
id = "viable"
topic = "T"
algorithm = "perfect"
claim = "perfect meets success and utility, flaky's utility does not"
kind = "viability"
met = ["success", "utility"]

[[finding]]
id = "not-viable"
topic = "T"
algorithms = ["flaky", "grape-paper"]
claim = "no algorithm meets all four"
kind = "viability"
not_met = ["all"]

[[finding]]
id = "no-cells"
topic = "T"
algorithm = "perfect"
claim = "1000 robots"
where = { robots = 1000 }
min = 100
"""


def test_each_status_is_reachable_on_a_results_database(db: Path) -> None:
    frame, _ = load_results(db)
    findings, differences = load_findings(FINDINGS)
    got = {e.finding.id: e for e in evaluate(prepare(frame), findings, differences)}
    status = {k: e.status for k, e in got.items()}
    assert status == {
        "perfect-success": Status.REPRODUCED,
        "flaky-success": Status.NOT_REPRODUCED,
        "flaky-success-explained": Status.DIFFERS,
        "absent-success": Status.NOT_COVERED,
        "perfect-optimal": Status.REPRODUCED,
        "flaky-near-optimal": Status.NOT_REPRODUCED,  # medians 91, only 25/10 has 91.5
        "flaky-pooled": Status.REPRODUCED,  # 5 of 6 trials at 25 robots: 83.3 %
        "rounds": Status.REPRODUCED,  # n + 1 rounds at 50 and 100 robots
        "perfect-constant": Status.REPRODUCED,
        "flaky-constant": Status.NOT_REPRODUCED,  # 10 n + instance
        "perfect-runtime-pct": Status.REPRODUCED,
        "flaky-runtime-n": Status.NOT_REPRODUCED,  # 1 / n falls
        "growth": Status.REPRODUCED,  # n^3 against n^1
        "growth-flaky": Status.NOT_REPRODUCED,
        "viable": Status.REPRODUCED,
        "not-viable": Status.REPRODUCED,  # flaky's utility (90 to 92 %) is not met
        "no-cells": Status.NOT_COVERED,
    }
    assert got["flaky-success-explained"].difference == differences["known"]
    assert got["flaky-success"].difference is None
    assert got["perfect-success"].ours == "perfect: 100 % (6 cells)"
    assert got["flaky-success"].ours == "flaky: 66.7 to 100 % (6 cells, 1 outside)"
    assert got["flaky-pooled"].ours == "flaky: 83.3 % (6 trials)"
    assert "perfect n^3.00" in got["growth"].ours and "flaky n^1.00" in got["growth"].ours
    assert got["absent-success"].ours == "grape-paper: no trial in these cells"


def test_a_metric_claim_without_successful_trials_is_not_covered() -> None:
    rows = [
        _row("a", 25, 10, i, success=False, status="timeout", percent_utility=None)
        for i in range(2)
    ]
    findings, differences = load_findings(FINDINGS.replace('"perfect"', '"a"'))
    got = {e.finding.id: e for e in evaluate(prepare(pd.DataFrame(rows)), findings, differences)}
    assert got["perfect-optimal"].status is Status.NOT_COVERED
    assert got["perfect-success"].status is Status.NOT_REPRODUCED


def test_the_packaged_findings_load_and_cover_the_paper() -> None:
    findings, differences = load_findings()
    ids = [f.id for f in findings]
    assert len(ids) == len(set(ids))
    topics = {f.topic for f in findings}
    assert topics == {"GRAPE", "RACHNA", "RACHNA_dt", "SDA_M", "SDA_SCO", "Viability"}
    # every success or utility claim of the paper has a record
    quantities = {(f.topic, f.quantity) for f in findings if f.kind == "range"}
    for topic in ("GRAPE", "RACHNA", "RACHNA_dt", "SDA_M", "SDA_SCO"):
        assert (topic, "success_rate") in quantities or topic == "SDA_SCO"
        assert (topic, "percent_utility") in quantities
    assert {"runtime", "grape-communication", "sda-sco-limits"} <= set(differences)
    for d in differences.values():
        assert d.docs.startswith("docs/") and d.text and d.title


def test_grape_paper_is_evaluated_when_present_and_not_covered_when_absent() -> None:
    rows = [_row("grape", n, 50, i, percent_utility=86.0) for n in SIZES for i in range(2)]
    by_id = {e.finding.id: e for e in evaluate(prepare(pd.DataFrame(rows)))}
    assert by_id["grape-optimal"].status is Status.NOT_COVERED
    assert by_id["grape-optimal-printed"].status is Status.DIFFERS
    rows += [_row("grape-paper", n, 50, i) for n in SIZES for i in range(2)]
    by_id = {e.finding.id: e for e in evaluate(prepare(pd.DataFrame(rows)))}
    assert by_id["grape-optimal"].status is Status.REPRODUCED
    assert by_id["grape-iterations"].status is Status.REPRODUCED
    assert by_id["grape-communication-constant"].status is Status.REPRODUCED


def test_malformed_findings_are_rejected() -> None:
    base = '[[finding]]\nid = "x"\ntopic = "t"\nclaim = "c"\n'
    with pytest.raises(InvalidResultsError, match="no algorithm"):
        load_findings(base)
    with pytest.raises(InvalidResultsError, match="unknown quantity"):
        load_findings(base + 'algorithm = "a"\nquantity = "speed"\n')
    with pytest.raises(InvalidResultsError, match="unknown difference"):
        load_findings(base + 'algorithm = "a"\ndifference = "nope"\n')
    with pytest.raises(InvalidResultsError, match="duplicate"):
        load_findings(base + 'algorithm = "a"\n' + base + 'algorithm = "a"\n')
    with pytest.raises(InvalidResultsError, match="frobnicate"):
        load_findings(base + 'algorithm = "a"\nfrobnicate = 1\n')


def test_sda_sco_communication_is_checked_per_policy_label() -> None:
    """The default sends SDA_M's bytes (a documented difference); a grid's
    ``sda-sco-evaluated`` label (coalition_bids=evaluated) is checked on its own rows, on the
    median over all finished trials of one size (one small cell does not decide it)."""
    rows = []
    for n, mb in ((25, (0.5, 15.0, 20.0)), (50, (19.0, 176.0, 529.0))):
        for i, v in enumerate(mb):
            rows.append(_row("sda-sco", n, 50, i, communication_bytes=40_000))
            rows.append(_row("sda-sco-evaluated", n, 50, i, communication_bytes=int(v * 1e6)))
    by_id = {e.finding.id: e for e in evaluate(prepare(pd.DataFrame(rows)))}
    for size in (25, 50):
        assert by_id[f"sda-sco-communication-{size}"].status is Status.DIFFERS
        assert by_id[f"sda-sco-evaluated-communication-{size}"].status is Status.REPRODUCED
    assert by_id["sda-sco-evaluated-communication-25"].ours == "sda-sco-evaluated: 15 (3 trials)"
    rows = [r for r in rows if r["algorithm"] == "sda-sco"]
    by_id = {e.finding.id: e for e in evaluate(prepare(pd.DataFrame(rows)))}
    assert by_id["sda-sco-evaluated-communication-50"].status is Status.NOT_COVERED
