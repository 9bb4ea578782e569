"""Every registered algorithm against the shipped conformance suite (:mod:`coalform.testing`).

Parametrized over :func:`coalform.algorithms.available` (built-ins, entry points, anything
registered before collection), so an algorithm registered later is covered without editing this
file; one test per algorithm and check. A case is skipped by a check only when the algorithm
itself declares it not applicable, and the report says so.
"""

from __future__ import annotations

import dataclasses
import json
import random
import textwrap
from collections.abc import Iterator
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from coalform import testing
from coalform.algorithms import available
from coalform.algorithms.base import Algorithm, RunResult, RunState
from coalform.allocation import Allocation
from coalform.network.message import AgentKind, message_type
from coalform.problem import generate
from coalform.testing import CHECKS, ConformanceError, Session, check_algorithm

ALGORITHMS = available()

# Known failures of algorithms owned elsewhere, each fixed (or to be fixed) on its own branch
# (none at the moment: an entry makes its test an expected failure).
_KNOWN: dict[tuple[str, str], str] = {}


def _pairs() -> list[Any]:
    out = []
    for name in ALGORITHMS:
        for check in CHECKS:
            reason = _KNOWN.get((name, check))
            marks = [pytest.mark.xfail(reason=reason, raises=ConformanceError)] if reason else []
            out.append(pytest.param(name, check, marks=marks, id=f"{name}-{check}"))
    return out


@pytest.fixture(scope="module")
def spawned() -> Iterator[ProcessPoolExecutor]:
    """One spawned worker for every algorithm's ``spawned`` check (spawning costs seconds)."""
    with testing.spawn_pool() as pool:
        yield pool


@pytest.fixture(scope="module")
def sessions() -> Iterator[dict[str, Session]]:
    """The session of the algorithm under test; the tests run algorithm by algorithm, so one
    session is kept at a time and the previous algorithm's runs are dropped."""
    held: dict[str, Session] = {}
    yield held
    held.clear()


def _session(held: dict[str, Session], name: str) -> Session:
    if name not in held:
        for old in held.values():
            old.clear()
        held.clear()
        held[name] = Session(name)
    return held[name]


@pytest.mark.parametrize(("name", "check"), _pairs())
def test_conformance(
    name: str, check: str, sessions: dict[str, Session], request: pytest.FixtureRequest
) -> None:
    pool = request.getfixturevalue("spawned") if check == "spawned" else None
    report = check_algorithm(
        name, checks=[check], spawn_executor=pool, session=_session(sessions, name)
    )
    assert report.results, f"{name}: check {check} ran on nothing"


# -- the suite itself catches what it claims to ----------------------------------------------
PROBLEM = generate(12, 50, 2, 1, seed=4)
HELLO = message_type("test.hello", AgentKind.ROBOT, AgentKind.SERVICE, fields={"x": "int"})


@dataclasses.dataclass(frozen=True)
class _Opts:
    max_rounds: int = dataclasses.field(default=50, metadata={"doc": "engine round cap"})
    flaw: str = dataclasses.field(default="", metadata={"doc": "which rule to break"})


class _Chatty(RunState[_Opts]):
    """Robots greet their first service for up to 6 rounds, each declaring its work; one
    optional flaw breaks one rule of the suite."""

    def run(self) -> RunResult:
        n, flaw, eng = self.problem.n_robots, self.params.flaw, self.engine
        robots = np.arange(n)
        for _ in range(6):
            if eng.round >= self.params.max_rounds and flaw != "cap":
                return RunResult(Allocation.empty(n), round_cap_hit=True)
            if flaw == "no-compute":
                x = self.rng.integers(0, 5, n)
            elif flaw == "shared-work":
                with eng.compute(AgentKind.ROBOT, work=np.ones(1)):  # one shared table
                    x = self.rng.integers(0, 5, n)
            else:
                with eng.compute(AgentKind.ROBOT, work=np.ones(n)):
                    x = self.rng.integers(0, 5, n)
            if flaw == "global-rng":
                np.random.random()  # noqa: NPY002 - the flaw under test
            if flaw == "global-random":
                random.random()
            eng.send(HELLO, robots, np.zeros(n, dtype=np.int64), fields={"x": x})
            eng.deliver()
        extras: dict[str, Any] = {"greetings": 6 * n}
        if flaw == "extras":
            extras["bad"] = object()
        alloc = Allocation.empty(n)
        if flaw == "invalid":
            alloc = Allocation(np.zeros(n, dtype=np.int64), np.full(n, 99, dtype=np.int64))
        return RunResult(alloc, extras=extras)


class Chatty(Algorithm[_Opts]):
    name = "test-chatty"
    summary = "greets; breaks one rule on request"
    source = "coalform"
    Params = _Opts
    State = _Chatty


def _failed(params: dict[str, str], checks: list[str]) -> set[str]:
    try:
        check_algorithm(Chatty, params=params, checks=checks, problems=[PROBLEM])
    except ConformanceError as exc:
        return {line.split()[0] for line in str(exc).splitlines()[1:] if "failed:" in line}
    return set()


def test_a_conforming_class_passes_every_check() -> None:
    report = check_algorithm(Chatty, problems=[PROBLEM])
    assert not report.failures
    assert {c for c, _, _ in report.results} == set(CHECKS)
    assert "ok" in str(report)


@pytest.mark.parametrize(
    ("flaw", "check"),
    [
        ("no-compute", "compute"),
        ("shared-work", "work-per-agent"),
        ("global-rng", "global-rng"),
        ("global-random", "global-rng"),
        ("extras", "extras"),
        ("invalid", "valid"),
        ("cap", "max-rounds"),
    ],
)
def test_each_flaw_is_caught_by_its_check(flaw: str, check: str) -> None:
    assert check in _failed({"flaw": flaw}, [check])
    assert not _failed({}, [check])


def test_the_params_contract() -> None:
    @dataclasses.dataclass
    class Loose:  # not frozen, no doc
        k: int = 3

    class Bad(Chatty):
        name = "test-bad-params"
        Params = Loose  # type: ignore[assignment]

    with pytest.raises(ConformanceError, match="not frozen"):
        check_algorithm(Bad, checks=["params"], problems=[PROBLEM])

    @dataclasses.dataclass(frozen=True)
    class Undocumented:
        k: int = 3

    class Bad2(Chatty):
        name = "test-bad-params2"
        Params = Undocumented  # type: ignore[assignment]

    with pytest.raises(ConformanceError, match="no metadata doc"):
        check_algorithm(Bad2, checks=["params"], problems=[PROBLEM])


def test_unknown_check_and_non_algorithm_are_refused() -> None:
    with pytest.raises(ValueError, match="unknown check"):
        check_algorithm("optimal", checks=["nope"])
    with pytest.raises(TypeError):
        check_algorithm(dict)  # type: ignore[arg-type]


def test_a_grid_plugin_file_is_checked_also_in_a_spawned_process(tmp_path: Path) -> None:
    plugin = tmp_path / "my_plugin.py"
    plugin.write_text(
        textwrap.dedent(
            """
            from dataclasses import dataclass, field

            import numpy as np

            from coalform.algorithms import Algorithm, RunResult, register
            from coalform.algorithms.base import RunState
            from coalform.allocation import Allocation


            @dataclass(frozen=True)
            class PickParams:
                seed_offset: int = field(default=0, metadata={"doc": "ignored"})


            class _Pick(RunState[PickParams]):
                def run(self):
                    # idle robots only: valid on any problem, random draw from the given rng
                    self.rng.random(3)
                    return RunResult(Allocation.empty(self.problem.n_robots))


            @register
            class Pick(Algorithm[PickParams]):
                name = "test-grid-plugin"
                summary = "assigns nothing"
                source = "coalform"
                Params = PickParams
                State = _Pick
            """
        )
    )
    report = check_algorithm(
        "test-grid-plugin", plugins=[str(plugin)], checks=["spawned", "reproducible"]
    )
    assert not report.failures and ("spawned", "-", "ok") in report.results


def test_report_lists_not_applicable_cases_as_skipped() -> None:
    report = check_algorithm("grape", checks=["valid", "not-applicable"])
    skipped = [r for r in report.results if r[2].startswith("skipped")]
    assert skipped and all("GRAPE" in r[2] for r in skipped)
    assert any(c == "not-applicable" and r == "ok" for c, _, r in report.results)


def test_cases_are_json_describable() -> None:
    doc = [dataclasses.asdict(c) | {"given": None} for c in testing.CASES]
    assert json.loads(json.dumps(doc))[0]["name"] == "one-service"


def _window_run(steps: list[tuple[str, Any]]) -> list[str]:
    """Drive an observed engine by hand: ("phase", (kind, work)), ("send", robots), "deliver"."""
    eng = testing.ObservedEngine(n_robots=10, n_tasks=2, n_services=1)
    for step in steps:
        if step == "deliver":
            eng.deliver()
            continue
        what, arg = step
        if what == "phase":
            kind, work = arg
            with eng.compute(kind, work=work):
                pass
        else:
            eng.send(HELLO, arg, 0, fields={"x": 0})
    return testing.work_per_agent_violations(eng)


R, T = AgentKind.ROBOT, AgentKind.TASK
ALL = np.arange(10)


@pytest.mark.parametrize(
    ("steps", "ok"),
    [
        ([("phase", (R, np.ones(3))), ("send", ALL[:3])], True),
        ([("phase", (R, np.ones(3))), ("send", ALL)], False),
        ([("phase", (R, np.ones(10))), ("send", ALL)], True),
        ([("phase", (R, np.zeros(10))), ("send", ALL)], True),  # full length: always passes
        ([("phase", (R, None)), ("send", ALL)], True),
        # a later phase without work names no actors: the short window stays open
        ([("phase", (R, np.ones(3))), ("phase", (R, None)), ("send", ALL)], False),
        # ... one with explicit work ends it (the documented way to declare a second phase)
        ([("phase", (R, np.ones(3))), ("phase", (R, np.ones(10))), ("send", ALL)], True),
        # the window ends with the round
        ([("phase", (R, np.ones(3))), "deliver", ("send", ALL)], True),
        # only senders of the phase's own kind count
        ([("phase", (T, np.ones(1))), ("send", ALL)], True),
    ],
)
def test_the_work_window_rule(steps: list[tuple[str, Any]], ok: bool) -> None:
    problems = _window_run(steps)
    assert (not problems) is ok, problems
