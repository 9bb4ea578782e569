"""The refactored ``service-flow`` against outcomes recorded from the code before it
(``tests/service_flow_golden.py``: allocation, communication bytes and rounds, hashed).

The suite checks the small cases (random problems that cannot all be staffed, and generated
missions of 40 robots) under every recorded condition, except any recorded as a run to the
round cap; ``python tests/service_flow_golden.py`` checks all of them. Two cases were recorded
again by design (``--rerecord``): a re-admission under faults counted a record that was still
live twice in its service's demand, so ``random5|ring|cheapest|faults|s5`` ran to the round cap
and ``gen150-10-5-5-1|complete|timeout|faults|s1`` staffed less than it could."""

from __future__ import annotations

import json

import pytest

import service_flow_golden as golden

RECORDED = json.loads(golden.GOLDEN.read_text())
MAX_ROUNDS_IN_SUITE = 20_000
"""Cases recorded with more rounds than this ran to the round cap; the script checks them."""
SMALL = [
    c
    for c in golden.cases()
    if (
        ("random" in c["problem"] and c["problem"]["random"] < 6)
        or ("gen" in c["problem"] and c["problem"]["gen"][0] == 40)
    )
    and RECORDED[golden.key(c)]["rounds"] <= MAX_ROUNDS_IN_SUITE
]


def test_every_case_is_recorded():
    assert {golden.key(c) for c in golden.cases()} == set(RECORDED)
    assert len(SMALL) > 100


@pytest.mark.parametrize("case", SMALL, ids=golden.key)
def test_outcome_is_the_recorded_one(case):
    assert golden.check_case(case, RECORDED) == []


def test_a_readmission_under_faults_ends():
    """The re-admission's reinstated records are counted once: the case that once ran to the
    round cap (a task dropped, re-admitted, short again, forever) ends with an assignment."""
    case = next(c for c in SMALL if golden.key(c) == "random5|ring|cheapest|faults|s5")
    assert RECORDED[golden.key(case)]["status"] == "ok"
    assert golden.check_case(case, RECORDED) == []


def test_the_comparison_can_fail():
    """A changed recording is reported (the check compares, it does not just run)."""
    case = SMALL[0]
    wrong = dict(RECORDED)
    wrong[golden.key(case)] = dict(wrong[golden.key(case)], hash="0" * 64)
    assert golden.check_case(case, wrong)
