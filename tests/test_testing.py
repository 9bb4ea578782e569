"""The conformance package itself: checks that raise (also under ``python -O``), sessions that
own bounded caches, one function per check, and the pytest base class for plugin authors."""

from __future__ import annotations

import gc
import re
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from coalform import testing
from coalform.errors import CoalformError, ConformanceError
from coalform.problem import generate
from coalform.testing import (
    CHECKS,
    Case,
    ConformanceTests,
    ObservedEngine,
    Session,
    check_algorithm,
    check_global_rng,
    check_valid,
)

# A plugin that breaks one rule: it draws from numpy's global generator.
BROKEN_PLUGIN = textwrap.dedent(
    """
    from dataclasses import dataclass, field

    import numpy as np

    from coalform.algorithms import Algorithm, RunResult, RunState, register
    from coalform.allocation import Allocation


    @dataclass(frozen=True)
    class GlobalParams:
        draws: int = field(default=3, metadata={"doc": "global draws per run"})


    class _GlobalRun(RunState[GlobalParams]):
        def run(self):
            np.random.random(self.params.draws)  # the flaw: numpy's global generator
            return RunResult(Allocation.empty(self.problem.n_robots))


    @register
    class GlobalRng(Algorithm[GlobalParams]):
        name = "test-global-rng"
        summary = "assigns nothing, draws from the global generator"
        source = "coalform tests"
        Params = GlobalParams
        State = _GlobalRun
    """
)


def _failed_checks(report_text: str) -> set[str]:
    return {line.split()[0] for line in report_text.splitlines()[1:] if "failed:" in line}


def test_conformance_error_is_in_the_exception_tree() -> None:
    assert issubclass(ConformanceError, CoalformError)
    assert issubclass(ConformanceError, AssertionError)
    assert testing.ConformanceError is ConformanceError


def test_a_global_rng_plugin_fails_check_algorithm_under_python_O(tmp_path: Path) -> None:
    plugin = tmp_path / "global_rng_plugin.py"
    plugin.write_text(BROKEN_PLUGIN)
    code = textwrap.dedent(
        f"""
        import sys
        assert False, "not reached without -O"
        print("OPTIMIZE", sys.flags.optimize)
        from coalform.problem import generate
        from coalform.testing import ConformanceError, check_algorithm
        try:
            problem = generate(12, 50, 2, 1, seed=4)
            check_algorithm("test-global-rng", plugins=[{str(plugin)!r}], problems=[problem])
        except ConformanceError as exc:
            print("CONFORMANCE-ERROR")
            print(exc)
        else:
            print("PASSED")
        """
    )
    proc = subprocess.run(
        [sys.executable, "-O", "-c", code], capture_output=True, text=True, timeout=300
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    lines = proc.stdout.splitlines()
    assert lines[0] == "OPTIMIZE 1"  # asserts are stripped in that process
    assert lines[1] == "CONFORMANCE-ERROR", proc.stdout
    report = "\n".join(lines[2:])
    assert _failed_checks(report) == {"global-rng"}, report
    assert "draw only from the rng argument" in report


def test_each_check_is_a_function_that_raises() -> None:
    plugin_globals: dict[str, object] = {}
    exec(compile(BROKEN_PLUGIN.replace("@register\n", ""), "<plugin>", "exec"), plugin_globals)
    broken = plugin_globals["GlobalRng"]
    case = Case("small", 12, 50, 2, 1, gen_seed=4)
    with Session(broken) as session:  # type: ignore[arg-type]
        check_valid(session, case)  # the allocation itself is valid
        with pytest.raises(ConformanceError, match="global generators"):
            check_global_rng(session, case)
    for name in CHECKS:
        fn = getattr(testing, "check_" + name.replace("-", "_"))
        assert callable(fn) and fn.__doc__ and f"``{name}``" in fn.__doc__


def test_a_session_keeps_a_bounded_number_of_runs() -> None:
    cases = [Case(f"c{i}", 12, 50, 2, 1, gen_seed=i) for i in range(3)]
    session = Session("service-flow", max_entries=2)
    for case in cases:
        check_valid(session, case)
        assert session.cached_runs <= 2
    assert session.cached_runs == 2
    first = session.observed(cases[2])
    assert session.observed(cases[2]) is first  # kept: not run again
    session.clear()
    assert session.cached_runs == 0
    with pytest.raises(ValueError, match="max_entries"):
        Session("service-flow", max_entries=0)


def test_check_algorithm_keeps_no_engine_after_it_returns() -> None:
    gc.collect()
    before = sum(isinstance(o, ObservedEngine) for o in gc.get_objects())
    check_algorithm(
        "service-flow", checks=["valid", "messages"], problems=[generate(12, 50, 2, 1, seed=4)]
    )
    gc.collect()
    after = sum(isinstance(o, ObservedEngine) for o in gc.get_objects())
    assert after == before


def test_a_session_is_reused_and_must_match_the_algorithm() -> None:
    problems = [generate(12, 50, 2, 1, seed=4)]
    with Session("service-flow") as session:
        check_algorithm("service-flow", checks=["valid"], problems=problems, session=session)
        assert session.cached_runs == 1
        check_algorithm("service-flow", checks=["messages"], problems=problems, session=session)
        assert session.cached_runs == 1  # the same run, read by the second check
        with pytest.raises(ValueError, match="session of service-flow"):
            check_algorithm("optimal", checks=["valid"], session=session)
        with pytest.raises(ValueError, match="not with session="):
            check_algorithm("service-flow", params={"retries": 2}, session=session)


def test_the_pytest_base_class_has_one_test_per_check() -> None:
    tests = sorted(n for n in dir(ConformanceTests) if n.startswith("test_"))
    assert tests == sorted("test_" + c.replace("-", "_") for c in CHECKS)


def test_the_pytest_base_class_gives_one_item_per_check_also_under_python_O(
    tmp_path: Path,
) -> None:
    (tmp_path / "global_rng_plugin.py").write_text(BROKEN_PLUGIN)
    (tmp_path / "test_plugin.py").write_text(
        textwrap.dedent(
            """
            from coalform.problem import generate
            from coalform.testing import ConformanceTests

            import global_rng_plugin


            class TestGlobalRng(ConformanceTests):
                algorithm = global_rng_plugin.GlobalRng
                problems = [generate(12, 50, 2, 1, seed=4)]
            """
        )
    )
    proc = subprocess.run(
        [sys.executable, "-O", "-m", "pytest", "-v", "-p", "no:cacheprovider", "test_plugin.py"],
        capture_output=True,
        text=True,
        cwd=tmp_path,
        timeout=300,
    )
    items = re.findall(
        r"^test_plugin\.py::TestGlobalRng::(\w+) (PASSED|FAILED|SKIPPED)", proc.stdout, re.M
    )
    outcomes = dict(items)
    assert len(items) == len(outcomes), proc.stdout[-3000:]
    assert len(outcomes) == len(CHECKS), proc.stdout[-3000:]
    assert outcomes.pop("test_global_rng") == "FAILED", proc.stdout[-3000:]
    assert outcomes.pop("test_not_applicable") == "SKIPPED"  # applies to its one case
    assert set(outcomes.values()) == {"PASSED"}, outcomes
