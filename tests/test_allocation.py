"""The independent checker and the allocation records."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from coalform.allocation import UNASSIGNED, Allocation, check
from coalform.errors import InvalidAllocationError
from coalform.problem.model import Problem, Robot, Task


def hand_problem() -> Problem:
    """Robot ids 100..105; task ids 7 (u 10), 8 (u 4), 9 (u 1).

    robot 100: {0}      robot 101: {0, 1}   robot 102: {1}
    robot 103: {2}      robot 104: {0, 2}   robot 105: {1, 2}
    task 7 needs 2 x service 0 and 1 x service 1; task 8 needs 1 x service 2;
    task 9 needs 1 x service 0 and 1 x service 2.
    """
    robots = (
        Robot(100, frozenset({0})),
        Robot(101, frozenset({0, 1})),
        Robot(102, frozenset({1})),
        Robot(103, frozenset({2})),
        Robot(104, frozenset({0, 2})),
        Robot(105, frozenset({1, 2})),
    )
    tasks = (Task(7, 10, {0: 2, 1: 1}), Task(8, 4, {2: 1}), Task(9, 1, {0: 1, 2: 1}))
    return Problem(3, robots, tasks)


U = UNASSIGNED


@pytest.mark.parametrize(
    ("task", "service", "complete", "utility", "assigned", "useful"),
    [
        # nobody assigned
        ([U] * 6, [U] * 6, [False, False, False], 0, 0, 0),
        # task 7 by 100 (0), 101 (0), 102 (1); task 8 by 103 (2): 10 + 4
        ([0, 0, 0, 1, U, U], [0, 0, 1, 2, U, U], [True, True, False], 14, 4, 4),
        # as above plus a wasted extra robot 105 doing 1 at task 7, and task 9 half staffed
        ([0, 0, 0, 1, 2, 0], [0, 0, 1, 2, 0, 1], [True, True, False], 14, 6, 4),
        # task 7 lacks its second service-0 robot (101 does 1 instead), task 9 complete
        ([0, 0, U, 1, 2, 2], [0, 1, U, 2, 0, 2], [False, True, True], 5, 5, 3),
        # everything: 7 by 100, 101 (0), 102 (1); 8 by 103; 9 by 104 (0), 105 (2)
        ([0, 0, 0, 1, 2, 2], [0, 0, 1, 2, 0, 2], [True, True, True], 15, 6, 6),
    ],
)
def test_complete_tasks_and_utility_by_hand(task, service, complete, utility, assigned, useful):
    result = check(hand_problem(), Allocation(task, service))
    assert result.feasible and result.violations == ()
    assert result.complete.tolist() == complete
    assert result.utility == utility
    assert result.tasks_complete == sum(complete)
    assert (result.robots_assigned, result.robots_useful) == (assigned, useful)


@pytest.mark.parametrize(
    ("task", "service", "fragment"),
    [
        ([0, U, U, U, U, U], [1, U, U, U, U, U], "robot 100 (index 0) does not offer service 1"),
        ([U, U, U, U, U, 1], [U, U, U, U, U, 0], "robot 105 (index 5) does not offer service 0"),
        (
            [3, U, U, U, U, U],
            [0, U, U, U, U, U],
            "robot 100 (index 0) is assigned to no valid task",
        ),
        (
            [-2, U, U, U, U, U],
            [0, U, U, U, U, U],
            "robot 100 (index 0) is assigned to no valid task",
        ),
        ([0, U, U, U, U, U], [3, U, U, U, U, U], "robot 100 (index 0) performs no valid service"),
        ([0, U, U, U, U, U], [-7, U, U, U, U, U], "robot 100 (index 0) performs no valid service"),
        ([0, U, U, U, U, U], [U, U, U, U, U, U], "robot 100 (index 0) has a task xor a service"),
        ([U, U, U, U, U, U], [0, U, U, U, U, U], "robot 100 (index 0) has a task xor a service"),
        ([0, 0, 0, 0, 0], [0, 0, 1, 2, 0], "allocation has 5 entries for 6 robots"),
        ([0] * 7, [0] * 7, "allocation has 7 entries for 6 robots"),
    ],
)
def test_every_kind_of_infeasible_allocation_is_rejected(task, service, fragment) -> None:
    result = check(hand_problem(), Allocation(task, service))
    assert not result.feasible
    assert any(fragment in v for v in result.violations), result.violations
    assert result.utility == 0 and result.tasks_complete == 0


def test_a_violation_anywhere_voids_the_whole_allocation() -> None:
    # the complete allocation of the hand problem, plus robot 105 doing a service it lacks
    result = check(hand_problem(), Allocation([0, 0, 0, 1, 2, 2], [0, 0, 1, 2, 0, 0]))
    assert not result.feasible and result.utility == 0
    assert result.violations == ("robot 105 (index 5) does not offer service 0",)


def test_many_violations_are_counted_not_all_listed() -> None:
    p = Problem.from_arrays(np.ones((50, 1), bool), np.array([[50]]), [3])
    result = check(p, Allocation(np.zeros(50, int), np.full(50, 4)))
    assert len(result.violations) == 21
    assert result.violations[-1].startswith("... and 30 more such robots")


def test_allocation_arrays_are_validated_and_read_only() -> None:
    a = Allocation([0, 1], [2, 3])
    with pytest.raises(ValueError, match="read-only"):
        a.task[0] = 5
    with pytest.raises(InvalidAllocationError, match="differ in length"):
        Allocation([0, 1], [0])
    with pytest.raises(InvalidAllocationError, match="integers"):
        Allocation([0.5, 1], [0, 0])
    with pytest.raises(InvalidAllocationError, match="one-dimensional"):
        Allocation([[0, 1]], [[0, 0]])
    assert Allocation(np.array([1.0, -1.0]), [0, -1]).task.tolist() == [1, -1]
    source = np.array([0, 1])
    b = Allocation(source, source)
    source[0] = 9
    assert b.task.tolist() == [0, 1]


def test_records_round_trip_with_ids() -> None:
    p = hand_problem()
    a = Allocation([0, 0, 0, 1, 2, 2], [0, 0, 1, 2, 0, 2])
    records = a.to_records(p)
    assert records[0] == {"robot": 100, "task": 7, "service": 0}
    assert records[-1] == {"robot": 105, "task": 9, "service": 2}
    for doc in (records, {"allocation": records}):
        back = Allocation.from_records(p, doc)
        assert back.task.tolist() == a.task.tolist()
        assert back.service.tolist() == a.service.tolist()
    assert Allocation.from_records(p, []).assigned.sum() == 0


def test_malformed_records_are_all_reported() -> None:
    p = hand_problem()
    records = [
        {"robot": 100, "task": 7, "service": 0},
        {"robot": 100, "task": 8, "service": 2},
        {"robot": 999, "task": 7, "service": 0},
        {"robot": 101, "task": 55, "service": 0},
        {"robot": 102, "task": 7},
        {"robot": 103, "task": 8, "service": "2"},
        {"robot": 104, "task": 8, "service": 3},
        "x",
    ]
    with pytest.raises(InvalidAllocationError) as info:
        Allocation.from_records(p, records, source="a.json")
    assert [str(i) for i in info.value.issues] == [
        "[1].robot: robot 100 listed twice",
        "[2].robot: unknown robot id 999",
        "[3].task: unknown task id 55",
        "[4].service: missing",
        "[5].service: must be an integer, got '2'",
        "[6].service: unknown service type 3 (service_types is 3)",
        "[7]: must be an object",
    ]
    assert str(info.value).startswith("a.json: 7 problem(s) found")
    with pytest.raises(InvalidAllocationError, match="must be a list"):
        Allocation.from_records(p, {"robots": []})


def reference_utility(problem: Problem, task: list[int], service: list[int]) -> int:
    """Task by task, with plain Python: a task pays when each service has enough robots."""
    total = 0
    for j, t in enumerate(problem.tasks):
        ok = all(
            sum(1 for i in range(problem.n_robots) if task[i] == j and service[i] == s) >= c
            for s, c in t.requirements.items()
        )
        total += t.utility if ok else 0
    return total


@st.composite
def problem_and_allocation(draw: st.DrawFn) -> tuple[Problem, list[int], list[int]]:
    S = draw(st.integers(1, 3))
    n = draw(st.integers(1, 9))
    m = draw(st.integers(1, 4))
    robots = tuple(
        Robot(i, frozenset(draw(st.sets(st.integers(0, S - 1), min_size=1)))) for i in range(n)
    )
    tasks = tuple(
        Task(
            j,
            draw(st.integers(1, 50)),
            draw(st.dictionaries(st.integers(0, S - 1), st.integers(1, 3), min_size=1)),
        )
        for j in range(m)
    )
    p = Problem(S, robots, tasks)
    task, service = [], []
    for r in robots:
        if draw(st.booleans()):
            task.append(draw(st.integers(0, m - 1)))
            service.append(draw(st.sampled_from(sorted(r.services))))
        else:
            task.append(U)
            service.append(U)
    return p, task, service


@given(problem_and_allocation())
def test_checker_utility_matches_a_plain_recount(case) -> None:
    p, task, service = case
    result = check(p, Allocation(task, service))
    assert result.feasible
    assert result.utility == reference_utility(p, task, service)
    assert result.robots_assigned == sum(t != U for t in task)


# ---------------------------------------------------------------- forms, fast paths, bounds
from coalform.allocation import (  # noqa: E402
    ALLOCATION_FORMAT,
    allocation_document,
    dump_allocation,
    load_allocation,
)


@pytest.mark.parametrize("form", ["records", "columns", "parquet"])
def test_every_form_round_trips_through_a_file(tmp_path, form: str) -> None:
    p = hand_problem()
    a = Allocation([0, U, 0, 1, 2, 2], [0, U, 1, 2, 0, 2])
    path = tmp_path / ("a.parquet" if form == "parquet" else "a.json")
    path.write_bytes(dump_allocation(p, a, form))  # type: ignore[arg-type]
    back = load_allocation(p, path)
    assert back.task.tolist() == a.task.tolist() and back.service.tolist() == a.service.tolist()
    if form != "parquet":
        doc = {"status": "ok", "allocation": allocation_document(p, a, form)}  # solve --json
        path.write_text(__import__("json").dumps(doc))
        assert load_allocation(p, path).task.tolist() == a.task.tolist()


def test_the_compact_form_reports_with_its_own_paths() -> None:
    p = hand_problem()
    doc = {
        "format": ALLOCATION_FORMAT,
        "robot": [100, 100, 999, 101],
        "task": [7, 8, 7, 7],
        "service": [0, 2, 0, "x"],
    }
    with pytest.raises(InvalidAllocationError) as info:
        Allocation.from_records(p, {"allocation": doc})
    assert [str(i) for i in info.value.issues] == [
        "allocation.robot[1]: robot 100 listed twice",
        "allocation.robot[2]: unknown robot id 999",
        "allocation.service[3]: must be an integer, got 'x'",
    ]
    with pytest.raises(InvalidAllocationError, match="differ in length"):
        Allocation.from_records(p, {**doc, "task": [7]})
    with pytest.raises(InvalidAllocationError, match="task: missing"):
        Allocation.from_records(p, {"format": ALLOCATION_FORMAT, "robot": [], "service": []})


@st.composite
def records_for(draw: st.DrawFn) -> tuple[Problem, list]:
    p = hand_problem()
    value = st.one_of(
        st.integers(-2, 110),
        st.sampled_from([100, 105, 7, 9, 0, 2]),
        st.just("1"),
        st.just(True),
        st.just(2**70),
    )
    rec = st.dictionaries(st.sampled_from(["robot", "task", "service"]), value)
    records = draw(st.lists(st.one_of(rec, st.just(5)), max_size=8))
    return p, records


class _NotPlain(list):  # type: ignore[type-arg]
    """A list the fast path does not take (it takes exactly ``list``)."""


@given(records_for())
def test_the_fast_path_agrees_with_the_record_by_record_path(case) -> None:
    from coalform import allocation as mod

    p, records = case

    def outcome(fn):
        try:
            a = fn()
            return (a.task.tolist(), a.service.tolist())
        except InvalidAllocationError as exc:
            return str(exc)

    fast = mod._fast_records(p, records)
    slow = outcome(lambda: Allocation.from_records(p, _NotPlain(records)))  # record by record
    if fast is not None:
        assert slow == (fast[0].tolist(), fast[1].tolist())
    assert outcome(lambda: Allocation.from_records(p, records)) == slow


def test_allocation_reports_are_capped() -> None:
    p = hand_problem()
    with pytest.raises(InvalidAllocationError) as info:
        Allocation.from_records(p, [{"robot": 5}] * 10_000)
    assert len(info.value.issues) == 50
    assert str(info.value).splitlines()[-1].startswith("  ... and more: checking stopped at [")


def test_load_allocation_refuses_big_files_and_bad_parquet(tmp_path) -> None:
    p = hand_problem()
    path = tmp_path / "a.json"
    path.write_text("[]" + " " * 100)
    with pytest.raises(InvalidAllocationError, match="larger than the input limit"):
        load_allocation(p, path, max_bytes=10)
    (tmp_path / "a.parquet").write_text("no")
    with pytest.raises(InvalidAllocationError, match="not a Parquet file"):
        load_allocation(p, tmp_path / "a.parquet")
