"""The refactored ``service-flow`` against outcomes recorded from the code before it
(``tests/service_flow_golden.py``: allocation, communication bytes and rounds, hashed).

The suite checks the small cases (random problems that cannot all be staffed, and generated
missions of 40 robots) under every recorded condition, except the one recorded as a run to the
round cap (``random5|ring|cheapest|faults|s5``: about 100,000 rounds, a minute of CPU, no
assignment); ``python tests/service_flow_golden.py`` checks all of them."""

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


def test_the_comparison_can_fail():
    """A changed recording is reported (the check compares, it does not just run)."""
    case = SMALL[0]
    wrong = dict(RECORDED)
    wrong[golden.key(case)] = dict(wrong[golden.key(case)], hash="0" * 64)
    assert golden.check_case(case, wrong)
