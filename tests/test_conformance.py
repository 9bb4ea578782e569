"""Every registered algorithm against the conformance suite (``tests/conformance.py``).

Parametrized over :func:`coalform.algorithms.available`, so an algorithm registered later is
covered without editing this file. A case is skipped only when the algorithm itself declares
the problem not applicable, and the skip carries its reason.
"""

from __future__ import annotations

import multiprocessing
import sys
from collections.abc import Iterator
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))
import conformance as cf
from coalform.algorithms import available
from coalform.solve import solve

ALGORITHMS = available()
PAIRS = [(a, c) for a in ALGORITHMS for c in cf.CASES]
IDS = [f"{a}-{c.name}" for a, c in PAIRS]


def _applies(name: str, case: cf.Case) -> None:
    reason = cf.applicable(name, case)
    if reason is not None:
        pytest.skip(f"{name} does not apply to {case.name}: {reason}")


@pytest.fixture(scope="module")
def spawned() -> Iterator[ProcessPoolExecutor]:
    from multiprocessing import resource_tracker

    tracker = resource_tracker._resource_tracker
    was_running = getattr(tracker, "_pid", None) is not None
    ctx = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(max_workers=1, mp_context=ctx) as pool:
        yield pool
    # spawning started multiprocessing's resource tracker; stop it again so that no child
    # process outlives this module (other tests check that they leave no children)
    if not was_running and hasattr(tracker, "_stop"):
        tracker._stop()


@pytest.mark.parametrize("name", ALGORITHMS)
def test_applies_to_some_case(name: str) -> None:
    assert any(cf.applicable(name, c) is None for c in cf.CASES), f"{name} applies nowhere"


@pytest.mark.parametrize(("name", "case"), PAIRS, ids=IDS)
def test_allocation_valid(name: str, case: cf.Case) -> None:
    _applies(name, case)
    cf.check_valid(name, case)


@pytest.mark.parametrize(("name", "case"), PAIRS, ids=IDS)
def test_message_totals(name: str, case: cf.Case) -> None:
    _applies(name, case)
    cf.check_messages(name, case)


@pytest.mark.parametrize(("name", "case"), PAIRS, ids=IDS)
def test_input_untouched(name: str, case: cf.Case) -> None:
    _applies(name, case)
    cf.check_untouched(name, case)


@pytest.mark.parametrize(("name", "case"), PAIRS, ids=IDS)
def test_terminates(name: str, case: cf.Case) -> None:
    _applies(name, case)
    cf.check_terminates(name, case)


@pytest.mark.parametrize("name", ALGORITHMS)
def test_reproducible_also_in_a_spawned_process(name: str, spawned: ProcessPoolExecutor) -> None:
    cases = [c for c in cf.CASES if cf.applicable(name, c) is None]
    futures = [
        spawned.submit(solve, c.problem(), name, seed=c.seed, topology=c.topology) for c in cases
    ]
    for case, fut in zip(cases, futures, strict=True):
        here = cf.check_reproducible(name, case)
        there = cf.outcome_key(fut.result(timeout=120))
        assert here == there, f"{name} on {case.name}: spawned process disagrees"


def test_not_applicable_is_an_unsuccessful_outcome() -> None:
    for name in ALGORITHMS:
        for case in cf.CASES:
            reason = cf.applicable(name, case)
            if reason is None:
                continue
            out = solve(case.problem(), name, seed=case.seed)
            assert out.status.value == "not_applicable" and not out.success
            assert out.message == reason and reason.strip()
