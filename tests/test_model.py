"""The problem model: validation, immutability, numpy views and robot types."""

from __future__ import annotations

import functools
import pickle

import numpy as np
import pytest
from hypothesis import given

from coalform.errors import InvalidProblemError
from coalform.problem.model import FrozenMap, Problem, Robot, Task
from strategies import arbitrary_problems


def small() -> Problem:
    return Problem(
        3,
        (Robot(10, frozenset({0, 2})), Robot(11, frozenset({1})), Robot(12, frozenset({2}))),
        (Task(7, 5, {0: 1, 2: 1}), Task(3, 9, {1: 1})),
    )


def issues_of(make) -> list[str]:
    with pytest.raises(InvalidProblemError) as info:
        make()
    return [str(i) for i in info.value.issues]


def test_views_match_the_objects() -> None:
    p = small()
    assert p.capability.tolist() == [
        [True, False, True],
        [False, True, False],
        [False, False, True],
    ]
    assert p.requirements.tolist() == [[1, 0, 1], [0, 1, 0]]
    assert p.utilities.tolist() == [5, 9]
    assert p.task_sizes.tolist() == [2, 1]
    assert p.robot_ids.tolist() == [10, 11, 12]
    assert p.task_index == {7: 0, 3: 1}
    assert (p.n_robots, p.n_tasks, p.homogeneous) == (3, 2, False)


def test_views_are_read_only_and_objects_immutable() -> None:
    p = small()
    for view in (p.capability, p.requirements, p.utilities, p.task_sizes, *p.robot_types):
        with pytest.raises(ValueError, match="read-only"):
            view.flat[0] = 0
    with pytest.raises(TypeError):
        p.tasks[0].requirements[0] = 5  # type: ignore[index]
    with pytest.raises(AttributeError):
        p.tasks[0].utility = 3  # type: ignore[misc]
    mutable = {0: 1}
    t = Task(0, 1, mutable)
    mutable[0] = 99
    assert t.requirements == {0: 1}
    r = Robot(0, {1, 2})  # type: ignore[arg-type]
    assert isinstance(r.services, frozenset)


def test_generator_metadata_is_read_only() -> None:
    g = {"seed": 1}
    p = Problem(1, (Robot(0, frozenset({0})),), (Task(0, 1, {0: 1}),), g)
    g["seed"] = 2
    assert p.generator == {"seed": 1}
    with pytest.raises(TypeError):
        p.generator["seed"] = 3  # type: ignore[index]


@pytest.mark.parametrize(
    ("make", "expected"),
    [
        (lambda: Problem(0, (), ()), "service_types: must be an integer in 1..1000, got 0"),
        (
            lambda: Problem(
                2, (Robot(0, frozenset({0})), Robot(0, frozenset({1}))), (Task(0, 1, {0: 1}),)
            ),
            "robots[1].id: duplicate robot id 0",
        ),
        (
            lambda: Problem(2, (Robot(0, frozenset({2})),), (Task(0, 1, {0: 1}),)),
            "robots[0].services: unknown service type 2",
        ),
        (
            lambda: Problem(2, (Robot(0, frozenset()),), (Task(0, 1, {0: 1}),)),
            "robots[0].services: a robot needs at least one service",
        ),
        (
            lambda: Problem(2, (Robot(0, frozenset({0})),), (Task(0, 0, {0: 1}),)),
            "tasks[0].utility: must be in 1..1000000000, got 0",
        ),
        (
            lambda: Problem(2, (Robot(0, frozenset({0})),), (Task(0, 2.5, {0: 1}),)),  # type: ignore[arg-type]
            "tasks[0].utility: must be an integer, got 2.5",
        ),
        (
            lambda: Problem(2, (Robot(0, frozenset({0})),), (Task(0, 1, {1: 0}),)),
            "tasks[0].requirements.1: count must be an integer in 1..1000000000, got 0",
        ),
        (
            lambda: Problem(2, (Robot(0, frozenset({0})),), (Task(0, 1, {}),)),
            "tasks[0].requirements: a task needs a requirement",
        ),
        (
            lambda: Problem(
                2, (Robot(0, frozenset({0})),), (Task(0, 1, {0: 1}), Task(0, 1, {0: 1}))
            ),
            "tasks[1].id: duplicate task id 0",
        ),
        (
            lambda: Problem(2, (), (Task(0, 1, {0: 1}),)),
            "robots: a problem needs at least one robot",
        ),
        (
            lambda: Problem(2, (Robot(0, frozenset({0})),), ()),
            "tasks: a problem needs at least one task",
        ),
        (
            lambda: Problem(2, (Robot(-1, frozenset({0})),), (Task(0, 1, {0: 1}),)),
            "robots[0].id: must be an integer in 0..2**63-1, got -1",
        ),
    ],
)
def test_invalid_problems_are_rejected(make, expected: str) -> None:
    assert expected in issues_of(make)


def test_every_issue_is_reported() -> None:
    found = issues_of(
        lambda: Problem(
            2,
            (Robot(0, frozenset({5})), Robot(0, frozenset({0}))),
            (Task(1, 0, {0: -1}),),
        )
    )
    assert len(found) == 4, found


def test_from_arrays_checks_shapes_and_integers() -> None:
    cap = np.array([[1, 0], [1, 1]], bool)
    with pytest.raises(InvalidProblemError, match="do not fit"):
        Problem.from_arrays(cap, np.array([[1, 1, 1]]), [5])
    with pytest.raises(InvalidProblemError, match="do not fit"):
        Problem.from_arrays(cap, np.array([[1, 1]]), [5, 6])
    with pytest.raises(InvalidProblemError, match="integers"):
        Problem.from_arrays(cap, np.array([[1.5, 1]]), [5])
    with pytest.raises(InvalidProblemError, match="integers"):
        Problem.from_arrays(cap, np.array([[1, 1]]), [5.5])
    with pytest.raises(InvalidProblemError, match="boolean"):
        Problem.from_arrays(np.array([[2, 0], [1, 1]]), np.array([[1, 1]]), [5])


problems = functools.partial(
    arbitrary_problems, max_robots=8, max_services=4, max_tasks=5, max_count=3
)


@given(problems())
def test_from_arrays_views_equal_views_built_from_the_objects(p: Problem) -> None:
    rebuilt = Problem(p.service_types, p.robots, p.tasks)  # views computed from the objects
    assert np.array_equal(rebuilt.capability, p.capability)
    assert np.array_equal(rebuilt.requirements, p.requirements)
    assert np.array_equal(rebuilt.utilities, p.utilities)
    assert rebuilt.fingerprint() == p.fingerprint()


@given(problems())
def test_robot_types_aggregate_identical_service_sets(p: Problem) -> None:
    types, type_of, counts = p.robot_types
    assert np.array_equal(types[type_of], p.capability)
    assert counts.sum() == p.n_robots
    assert np.array_equal(np.bincount(type_of, minlength=len(counts)), counts)
    assert len({tuple(row) for row in types.tolist()}) == len(types)


@given(problems())
def test_problems_pickle_and_fingerprint(p: Problem) -> None:
    q = pickle.loads(pickle.dumps(p))
    assert q.fingerprint() == p.fingerprint()
    assert q.tasks == p.tasks and q.robots == p.robots


def test_fingerprint_sees_every_field() -> None:
    base = small()
    variants = [
        Problem(4, base.robots, base.tasks),
        Problem(3, (*base.robots[:2], Robot(13, frozenset({2}))), base.tasks),
        Problem(3, base.robots, (Task(7, 6, {0: 1, 2: 1}), base.tasks[1])),
        Problem(3, base.robots, (Task(7, 5, {0: 2, 2: 1}), base.tasks[1])),
    ]
    prints = {v.fingerprint() for v in variants} | {base.fingerprint()}
    assert len(prints) == 5


def test_frozen_map() -> None:
    m = FrozenMap({"a": 1})
    assert m == {"a": 1} and hash(m) == hash(FrozenMap({"a": 1}))
    assert pickle.loads(pickle.dumps(m)) == m
    assert repr(m) == "{'a': 1}"


def test_from_arrays_applies_the_model_rules() -> None:
    cap = np.array([[1, 0], [0, 0]], bool)
    with pytest.raises(InvalidProblemError) as info:
        Problem.from_arrays(cap, np.array([[1, -1], [0, 0]]), [0, 5])
    assert [str(i) for i in info.value.issues] == [
        "robots[1].services: a robot needs at least one service",
        "tasks[1].requirements: a task needs a requirement",
        "tasks[0].requirements.1: count must be an integer in 1..1000000000, got -1",
        "tasks[0].utility: must be in 1..1000000000, got 0",
    ]
    with pytest.raises(InvalidProblemError, match="at least one robot"):
        Problem.from_arrays(np.zeros((0, 2), bool), np.array([[1, 0]]), [1])
    p = Problem.from_arrays(np.array([[1, 1]]), np.array([[2, 1]]), np.array([3]))
    assert all(type(s) is int for s in p.robots[0].services)
    assert all(type(k) is int and type(v) is int for k, v in p.tasks[0].requirements.items())
    assert type(p.tasks[0].utility) is int


def test_columnar_problems_build_their_objects_on_demand_and_stay_frozen() -> None:
    import dataclasses

    p = Problem.from_arrays(np.array([[1, 0], [1, 1]], bool), np.array([[1, 1]]), [5])
    assert "robots" not in p.__dict__  # not built yet
    q = pickle.loads(pickle.dumps(p))
    assert "robots" not in q.__dict__ and q.fingerprint() == p.fingerprint()
    assert p.robots == (Robot(0, frozenset({0})), Robot(1, frozenset({0, 1})))
    assert p.tasks == (Task(0, 5, {0: 1, 1: 1}),)
    with pytest.raises(dataclasses.FrozenInstanceError):
        p.service_types = 3  # type: ignore[misc]
    with pytest.raises(dataclasses.FrozenInstanceError):
        del p.generator
