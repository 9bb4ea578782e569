"""The achievable-mission generator: the planted structure, the documented procedure, seeds."""

from __future__ import annotations

import hashlib
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from coalform.errors import CoalformError, InvalidParameterError
from coalform.optimum import type_service_flow
from coalform.problem.generate import GeneratorParams, generate
from coalform.problem.io import dump_problem, save_problem
from coalform.problem.model import Problem


def max_matching(problem: Problem) -> int:
    """Robots matched to requirement slots (one slot per required robot), by Kuhn's augmenting
    paths: written here, independently of the library's max-flow."""
    slots = [
        s for row in problem.requirements.tolist() for s, c in enumerate(row) for _ in range(c)
    ]
    cap = problem.capability.tolist()
    owner = [-1] * len(slots)
    by_service: dict[int, list[int]] = {}
    for k, s in enumerate(slots):
        by_service.setdefault(s, []).append(k)

    def augment(i: int, seen: set[int]) -> bool:
        for s, has in enumerate(cap[i]):
            if not has:
                continue
            for k in by_service.get(s, []):
                if k in seen:
                    continue
                seen.add(k)
                if owner[k] == -1 or augment(owner[k], seen):
                    owner[k] = i
                    return True
        return False

    return sum(augment(i, set()) for i in range(problem.n_robots))


@st.composite
def generator_args(draw: st.DrawFn, max_robots: int = 60) -> tuple[int, float, int, int, int]:
    """Arguments with P = a / 10 (so that m = floor(n a / 1000) exactly) and m >= 1."""
    n = draw(st.integers(1, max_robots))
    a = draw(st.integers(-(-1000 // n), 1000))  # smallest a with n a >= 1000, up to 100 %
    p = a // 10 if a % 10 == 0 else a / 10
    S = draw(st.integers(1, 6))
    k = draw(st.integers(1, S))
    seed = draw(st.integers(0, 2**32))
    return n, p, S, k, seed


def expected_tasks(n: int, p: float) -> int:
    return n * round(p * 10) // 1000


@given(generator_args())
def test_missions_are_achievable_with_exactly_n_robots(args) -> None:
    n, p, S, k, seed = args
    prob = generate(n, p, S, k, seed)
    m = expected_tasks(n, p)
    assert GeneratorParams(n, p, S, k, seed).n_tasks == m
    assert (prob.n_robots, prob.n_tasks, prob.service_types) == (n, m, S)
    assert (prob.capability.sum(axis=1) == k).all()
    assert prob.homogeneous == (k == S)
    # the planted structure: every robot needed, every task staffed by at least one robot
    assert int(prob.requirements.sum()) == n
    assert (prob.task_sizes >= 1).all()
    assert ((prob.utilities >= 1) & (prob.utilities <= 50)).all()
    # achievable: all n robots can be matched to the n slots (two independent computations)
    value, _ = type_service_flow(prob)
    assert value == n
    assert max_matching(prob) == n


def reference_generate(n: int, p: float, S: int, k: int, seed: int) -> tuple[np.ndarray, ...]:
    """The procedure exactly as the module docstring states it."""
    m = expected_tasks(n, p)
    rng = np.random.default_rng(seed)
    keys = rng.random((n, S))
    cap = np.zeros((n, S), bool)
    for i in range(n):
        cap[i, np.argsort(keys[i], kind="stable")[:k]] = True
    choice = rng.integers(0, k, n)
    planted_service = np.array(
        [np.argsort(keys[i], kind="stable")[:k][choice[i]] for i in range(n)], dtype=int
    )
    order = rng.permutation(n)
    planted_task = np.empty(n, int)
    for pos, robot in enumerate(order):
        planted_task[robot] = pos if pos < m else -1
    rest = rng.integers(0, m, n - m)
    planted_task[order[m:]] = rest
    req = np.zeros((m, S), int)
    for i in range(n):
        req[planted_task[i], planted_service[i]] += 1
    util = rng.integers(1, 51, m)
    return cap, req, util


@settings(max_examples=15)
@given(generator_args(max_robots=40))
def test_generator_follows_the_documented_procedure(args) -> None:
    n, p, S, k, seed = args
    cap, req, util = reference_generate(n, p, S, k, seed)
    prob = generate(n, p, S, k, seed)
    assert np.array_equal(prob.capability, cap)
    assert np.array_equal(prob.requirements, req)
    assert np.array_equal(prob.utilities, util)


@settings(max_examples=15)
@given(generator_args())
def test_same_seed_same_bytes(tmp_path_factory, args) -> None:
    a, b = generate(*args), generate(*args)
    assert dump_problem(a) == dump_problem(b)
    d = tmp_path_factory.mktemp("gen")
    save_problem(a, d / "a.json")
    save_problem(b, d / "b.json")
    assert (d / "a.json").read_bytes() == (d / "b.json").read_bytes()
    assert a.generator == {
        "robots": args[0],
        "percent_tasks": args[1],
        "service_types": args[2],
        "services_per_robot": args[3],
        "seed": args[4],
    }


def test_seeds_matter() -> None:
    prints = {generate(100, 10, 5, 2, seed).fingerprint() for seed in range(10)}
    assert len(prints) == 10


def test_file_bytes_reproduce_in_a_fresh_process(tmp_path: Path) -> None:
    here = tmp_path / "here.json"
    save_problem(generate(300, 10, 10, 5, 42), here)
    code = (
        "import sys; from coalform.problem import generate; from coalform.problem.io import "
        "save_problem; save_problem(generate(300, 10, 10, 5, 42), sys.argv[1])"
    )
    there = tmp_path / "there.json"
    subprocess.run([sys.executable, "-c", code, str(there)], check=True)
    assert here.read_bytes() == there.read_bytes()
    # a pinned digest guards against silent changes of the procedure (numpy's PCG64 streams
    # are stable across versions)
    assert hashlib.sha256(here.read_bytes()).hexdigest() == PINNED_300_10_10_5_42


PINNED_300_10_10_5_42 = "d59dcdb5560016dcbd89a3e692e53676ae39ff0db5b1147b71976dd9e35d59e0"


def test_services_and_tasks_are_uniform() -> None:
    """Chi-square checks at a fixed seed: services per robot and planted tasks are uniform."""
    from scipy.stats import chisquare

    p = generate(20000, 1, 10, 3, seed=5)
    service_counts = p.capability.sum(axis=0)
    assert chisquare(service_counts).pvalue > 1e-3
    # tasks beyond the first robot each get a uniform share of the remaining robots
    assert chisquare(p.task_sizes - 1).pvalue > 1e-3
    assert chisquare(np.bincount(p.utilities, minlength=51)[1:]).pvalue > 1e-3


@pytest.mark.parametrize(
    ("args", "fragment"),
    [
        ((0, 10, 5, 2, 0), "robots: must be >= 1"),
        ((9, 10, 5, 2, 0), "at least 1 is needed"),
        ((100, 0, 5, 2, 0), "percent_tasks: must be in (0, 100]"),
        ((100, 101, 5, 2, 0), "percent_tasks: must be in (0, 100]"),
        ((100, float("nan"), 5, 2, 0), "percent_tasks"),
        ((100, True, 5, 2, 0), "percent_tasks: must be a number"),
        ((100, 10, 5, 6, 0), "services_per_robot: must be in 1..service_types=5"),
        ((100, 10, 5, 0, 0), "services_per_robot"),
        ((100, 10, 0, 1, 0), "service_types"),
        ((100, 10, 5, 2, -1), "seed: must be >= 0"),
        ((100, 10, 5, 2, 1.5), "seed: must be an integer"),
    ],
)
def test_bad_arguments(args, fragment: str) -> None:
    with pytest.raises(InvalidParameterError) as info:
        generate(*args)
    assert fragment in str(info.value)
    assert isinstance(info.value, CoalformError)


def test_decimal_percentages_floor_exactly() -> None:
    # 0.1 % of 1000 is exactly 1 task, though 1000 * 0.1 / 100 is 0.1000...0002 in floats;
    # 29 % of 100 is 29 tasks, though 100 * 0.29 is 28.999... in floats
    assert generate(1000, 0.1, 2, 1, 0).n_tasks == 1
    assert generate(100, 29, 2, 1, 0).n_tasks == 29
    assert generate(100, 0.29 * 100, 2, 1, 0).n_tasks in (28, 29)


def test_keys_drawn_in_blocks_equal_one_draw(monkeypatch) -> None:
    import importlib

    mod = importlib.import_module("coalform.problem.generate")
    whole = generate(300, 10, 7, 3, seed=5)
    monkeypatch.setattr(mod, "_BLOCK_KEYS", 50)  # 7 rows a block
    blocked = generate(300, 10, 7, 3, seed=5)
    assert blocked.fingerprint() == whole.fingerprint()


def test_problems_beyond_the_memory_are_refused() -> None:
    from coalform.errors import InvalidParameterError
    from coalform.problem.generate import GeneratorParams, check_memory, memory_needed

    params = GeneratorParams(10**6, 10, 10, 5, 0)
    need = memory_needed(params)
    assert 2**28 < need < 2**31  # hundreds of MB for a million robots
    check_memory(params, available=need)
    with pytest.raises(InvalidParameterError, match="GiB of memory"):
        check_memory(params, available=need - 1)
