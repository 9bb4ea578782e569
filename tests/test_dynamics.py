"""Dynamic missions: timelines (format, validation, generator), the integrated optimum, minimum
churn against brute force, the runner's invariants, and the CLI's bad-input handling."""

from __future__ import annotations

import itertools
import json
import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from coalform.allocation import check
from coalform.cli import app
from coalform.dynamics import (
    FORMAT,
    dump_timeline,
    generate_timeline,
    load_timeline,
    min_churn,
    run_mission,
    save_timeline,
    timeline_from_dict,
)
from coalform.dynamics.timeline import timeline_parquet
from coalform.errors import InvalidProblemError
from coalform.problem import generate
from coalform.problem.io import save_problem
from coalform.problem.model import Problem

runner = CliRunner()


def _timeline(p: Problem, seed: int, **kw: float):
    args = {"arrival_rate": 0.3, "lifetime": 15.0, "horizon": 30.0, "fail_rate": 0.01}
    args.update(kw)
    return generate_timeline(p, rejoin_after=4.0, rng=np.random.default_rng(seed), **args)


# -- format and generator ------------------------------------------------------------------
def test_timelines_reproduce_byte_for_byte() -> None:
    p = generate(40, 10, 4, 2, seed=3)
    a, b = _timeline(p, 7), _timeline(p, 7)
    assert dump_timeline(a) == dump_timeline(b)
    assert timeline_parquet(a) == timeline_parquet(b)
    assert dump_timeline(_timeline(p, 8)) != dump_timeline(a)
    kinds = {e.kind for e in a.events}
    assert kinds == {"task-arrive", "task-leave", "robot-fail", "robot-join"}


def test_timeline_round_trips_through_json_and_parquet(tmp_path) -> None:
    p = generate(40, 10, 4, 2, seed=3)
    t = _timeline(p, 1)
    for name in ("t.json", "t.parquet"):
        save_timeline(t, tmp_path / name)
        assert load_timeline(tmp_path / name, problem=p) == t


def test_generator_keeps_the_problem_generator_bytes() -> None:
    # the generator's task sampling is shared: generate() must be unchanged by the refactoring
    p = generate(100, 10, 5, 2, seed=7)  # measured before plant_tasks was factored out
    assert p.fingerprint() == "4eeb046ae96b124f905898c7a3126f7373a6b14714278352ae02f636f8288a66"
    from coalform.problem.generate import plant_tasks

    rng = np.random.default_rng(0)
    services = np.array([[0, 1], [1, 2], [2, 0], [0, 2]])
    req, util = plant_tasks(services, 3, 2, rng)
    assert req.sum() == 4 and (req.sum(axis=1) >= 1).all()
    assert ((util >= 1) & (util <= 50)).all()


@pytest.mark.parametrize(
    ("events", "path", "reason"),
    [
        (
            [
                {"time": 2, "kind": "task-leave", "task_id": 0},
                {"time": 1, "kind": "task-leave", "task_id": 1},
            ],
            "events[1].time",
            "out of order",
        ),
        (
            [{"time": 1, "kind": "task-leave", "task_id": 99}],
            "events[0].task_id",
            "unknown task 99",
        ),
        (
            [
                {"time": 1, "kind": "task-leave", "task_id": 0},
                {"time": 2, "kind": "task-leave", "task_id": 0},
            ],
            "events[1].task_id",
            "left already",
        ),
        ([{"time": math.nan, "kind": "robot-fail", "robot_id": 0}], "events[0].time", "finite"),
        (
            [{"time": 1, "kind": "robot-fail", "robot_id": 77}],
            "events[0].robot_id",
            "unknown robot",
        ),
        ([{"time": 1, "kind": "jump", "robot_id": 0}], "events[0].kind", "must be one of"),
        (
            [
                {
                    "time": 1,
                    "kind": "task-arrive",
                    "task": {"id": 0, "utility": 3, "requirements": {"0": 1}},
                }
            ],
            "events[0].task.id",
            "ids are never reused",
        ),
        (
            [
                {
                    "time": 1,
                    "kind": "task-arrive",
                    "task": {"id": 50, "utility": 3, "requirements": {"9": 1}},
                }
            ],
            "events[0].task.requirements",
            "",
        ),
        (
            [{"time": 11, "kind": "robot-fail", "robot_id": 0}],
            "events[0].time",
            "after the horizon",
        ),
    ],
)
def test_bad_timelines_exit_2_with_the_path(tmp_path, events, path, reason) -> None:
    p = generate(20, 10, 3, 2, seed=0)
    save_problem(p, tmp_path / "p.json")
    doc = {"format": FORMAT, "horizon": 10, "events": events}
    (tmp_path / "t.json").write_text(json.dumps(doc))  # NaN is written as the JSON extension NaN
    with pytest.raises(InvalidProblemError) as info:
        load_timeline(tmp_path / "t.json", problem=p)
    assert any(i.path.startswith(path) and reason in i.reason for i in info.value.issues), (
        info.value
    )
    res = runner.invoke(
        app, ["mission", str(tmp_path / "p.json"), "--timeline", str(tmp_path / "t.json")]
    )
    assert res.exit_code == 2
    assert path in res.output and "Traceback" not in res.output


def test_cli_generates_and_runs_a_mission(tmp_path) -> None:
    p = generate(30, 10, 3, 2, seed=2)
    save_problem(p, tmp_path / "p.json")
    args = ["--arrival-rate", "0.3", "--lifetime", "10", "--horizon", "20", "--seed", "4"]
    for name in ("a.json", "b.json"):
        res = runner.invoke(
            app, ["generate-timeline", str(tmp_path / "p.json"), *args, "-o", str(tmp_path / name)]
        )
        assert res.exit_code == 0, res.output
    assert (tmp_path / "a.json").read_bytes() == (tmp_path / "b.json").read_bytes()
    res = runner.invoke(
        app,
        [
            "mission",
            str(tmp_path / "p.json"),
            "--timeline",
            str(tmp_path / "a.json"),
            "-a",
            "service-flow",
            "--strategy",
            "warm",
            "--json",
        ],
    )
    assert res.exit_code == 0, res.output
    doc = json.loads(res.stdout)
    for key in (
        "integrated_utility",
        "integrated_optimum",
        "percent_integrated_utility",
        "availability",
        "final_allocation",
    ):
        assert key in doc
    ran = [e for e in doc["events"] if "rounds" in e]
    assert ran and all(
        {"time", "kind", "rounds", "network_time_s", "communication_bytes", "churn", "min_churn"}
        <= e.keys()
        for e in ran
    )
    res = runner.invoke(
        app,
        [
            "generate-timeline",
            str(tmp_path / "p.json"),
            "--arrival-rate",
            "-1",
            "--lifetime",
            "1",
            "--horizon",
            "1",
        ],
    )
    assert res.exit_code == 2


# -- the optimum over time and minimum churn, against brute force ----------------------------
def _brute_staffings(p: Problem):
    """Every exact staffing: each task staffed exactly or not at all (brute force)."""
    cap, req = p.capability, p.requirements
    n, m = p.n_robots, p.n_tasks
    options = [
        [(-1, -1)] + [(j, s) for j in range(m) for s in np.flatnonzero(cap[i]).tolist()]
        for i in range(n)
    ]
    for choice in itertools.product(*options):
        got = np.zeros_like(req)
        for j, s in choice:
            if j >= 0:
                got[j, s] += 1
        staffed = (got == req).all(axis=1)
        if ((got == 0).all(axis=1) | staffed).all():
            yield choice, int(p.utilities[staffed].sum())


def _brute_opt(p: Problem) -> int:
    return max(u for _, u in _brute_staffings(p))


def _small_problem(rng: np.random.Generator) -> Problem:
    n, m, S = int(rng.integers(2, 6)), int(rng.integers(1, 4)), int(rng.integers(1, 4))
    cap = rng.random((n, S)) < 0.6
    cap[np.arange(n), rng.integers(0, S, n)] = True
    req = rng.integers(0, 3, (m, S))
    req[np.arange(m), rng.integers(0, S, m)] = np.maximum(
        req[np.arange(m), rng.integers(0, S, m)], 1
    )
    req[req.sum(axis=1) == 0, 0] = 1
    return Problem.from_arrays(cap, req, rng.integers(1, 10, m))


@pytest.mark.parametrize("seed", range(24))
def test_min_churn_equals_brute_force(seed: int) -> None:
    rng = np.random.default_rng(seed)
    p = _small_problem(rng)
    opt = _brute_opt(p)
    cap = p.capability
    task = np.full(p.n_robots, -1)
    service = np.full(p.n_robots, -1)
    for i in range(p.n_robots):  # a random standing assignment (valid pairs, any counts)
        if rng.random() < 0.7:
            task[i] = rng.integers(0, p.n_tasks)
            service[i] = rng.choice(np.flatnonzero(cap[i]))
    churns = [
        sum(
            (a, b) != (int(task[i]), int(service[i])) and not (a < 0 and task[i] < 0)
            for i, (a, b) in enumerate(choice)
        )
        for choice, u in _brute_staffings(p)
        if u == opt
    ]
    best = min(churns)
    assert min_churn(p, task, service, opt) == best
    # a known optimal staffing's churn as the upper bound (the worst one too) changes nothing
    assert min_churn(p, task, service, opt, upper=max(churns)) == best
    assert min_churn(p, task, service, opt, upper=best) == best


def _replayed_brute_optimum(p: Problem, timeline) -> float:
    """The integrated optimum by replaying the events on id sets and brute-forcing each
    interval's optimum (independent of the runner's state and of coalform.optimum)."""
    robots = {
        int(r): frozenset(np.flatnonzero(p.capability[i]).tolist())
        for i, r in enumerate(p.robot_ids)
    }
    tasks = {
        int(t): (int(p.utilities[j]), p.requirements[j].copy()) for j, t in enumerate(p.task_ids)
    }
    total, t = 0.0, 0.0
    S = p.service_types

    def opt_now() -> int:
        if not robots or not tasks:
            return 0
        cap = np.zeros((len(robots), S), bool)
        for i, sv in enumerate(robots.values()):
            cap[i, sorted(sv)] = True
        req = np.array([r for _, r in tasks.values()])
        util = np.array([u for u, _ in tasks.values()])
        return _brute_opt(Problem.from_arrays(cap, req, util))

    value = opt_now()
    for e in timeline.events:
        total += value * (e.time - t)
        t = e.time
        if e.kind == "task-arrive":
            row = np.zeros(S, np.int64)
            for s, c in e.task.requirements.items():
                row[s] = c
            tasks[e.ident] = (int(e.task.utility), row)
        elif e.kind == "task-leave":
            del tasks[e.ident]
        elif e.kind == "robot-fail":
            del robots[e.ident]
        else:
            robots[e.ident] = frozenset(e.robot.services)
        value = opt_now()
    return total + value * (timeline.horizon - t)


@pytest.mark.parametrize("seed", range(3))
def test_integrated_optimum_equals_brute_force_sum(seed: int) -> None:
    p = generate(5, 40, 2, 1, seed=seed)
    t = generate_timeline(
        p,
        arrival_rate=0.2,
        lifetime=8,
        fail_rate=0.02,
        rejoin_after=3,
        horizon=20,
        rng=np.random.default_rng(seed),
    )
    t = type(t)(
        t.horizon, tuple(e for e in t.events if e.kind != "task-arrive" or e.task.size <= 3)
    )
    t = timeline_from_dict(json.loads(dump_timeline(t)), problem=p)  # still a valid story
    r = run_mission(p, t, "optimal")
    assert r.integrated_optimum == pytest.approx(_replayed_brute_optimum(p, t), rel=1e-12)
    assert r.integrated_utility <= r.integrated_optimum + 1e-9


# -- the runner ------------------------------------------------------------------------------
@pytest.mark.timeout(120)
@pytest.mark.parametrize("algorithm", ["service-flow", "sda-m", "rachna-dt", "grape", "optimal"])
def test_every_algorithm_runs_with_restart_and_stays_valid(algorithm: str) -> None:
    p = generate(12, 20, 1 if algorithm == "grape" else 3, 1, seed=5)
    t = _timeline(p, 2, horizon=5.0)
    r = run_mission(p, t, algorithm, strategy="restart")
    assert r.all_valid
    assert all(e.get("valid", True) for e in r.events)
    assert 0 <= r.availability <= 1
    assert r.integrated_utility <= r.integrated_optimum + 1e-9
    if r.final_problem is not None:
        assert check(r.final_problem, r.final_allocation).feasible


@settings(max_examples=8, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    seed=st.integers(0, 2**32 - 1),
    rate=st.floats(0.05, 0.6),
    fail=st.floats(0.0, 0.05),
    during=st.sampled_from(["queue", "restart"]),
)
def test_random_timelines_keep_the_invariants(
    seed: int, rate: float, fail: float, during: str
) -> None:
    p = generate(15, 20, 3, 2, seed=seed % 1000)
    t = generate_timeline(
        p,
        arrival_rate=rate,
        lifetime=6,
        fail_rate=fail,
        rejoin_after=3,
        horizon=8,
        rng=np.random.default_rng(seed),
    )
    r = run_mission(p, t, "optimal", during=during)
    assert r.all_valid
    assert r.integrated_utility <= r.integrated_optimum + 1e-9
    for e in (r.initial, *r.events):
        if "rounds" in e:  # the optimal algorithm reaches the optimum: never below min churn
            assert e["churn"] >= e["min_churn"] >= 0
    s = r.summary()
    assert 0.0 <= s["availability"] <= 1.0


# -- warm start ------------------------------------------------------------------------------
def test_warm_start_without_a_change_sends_nothing_and_moves_nobody() -> None:
    from coalform.algorithms.base import WarmStart
    from coalform.algorithms.registry import create
    from coalform.pipeline import setup_run

    p = generate(60, 10, 5, 2, seed=1)
    algo = create("service-flow")
    engine, rng = setup_run(p, seed=1)
    first = algo.run(p, engine=engine, rng=rng)
    engine, rng = setup_run(p, seed=2)
    again = algo.warm_start(p, WarmStart(first.memory), engine=engine, rng=rng)
    assert again is not None
    assert engine.stats().bytes == 0
    assert (again.allocation.task == first.allocation.task).all()
    assert (again.allocation.service == first.allocation.service).all()


@pytest.mark.timeout(120)
@pytest.mark.parametrize("seed", range(2))
def test_warm_reaches_the_utility_of_restart_on_a_perfect_network(seed: int) -> None:
    p = generate(40, 10, 4, 2, seed=seed)
    t = _timeline(p, seed, arrival_rate=0.4, horizon=12.0)
    runs = {
        s: run_mission(p, t, "service-flow", strategy=s, seed=seed) for s in ("warm", "restart")
    }
    for strategy, r in runs.items():
        assert r.all_valid, strategy
        ran = [e for e in (r.initial, *r.events) if "rounds" in e]
        # every re-formation of either strategy staffs the optimum of its state
        assert all(e["utility"] == e["optimum"] for e in ran), strategy
    warm = [e for e in runs["warm"].events if "rounds" in e]
    assert all(e["strategy_used"] == "warm" for e in warm)
    assert sum(e["communication_bytes"] for e in warm) < sum(
        e["communication_bytes"] for e in runs["restart"].events if "rounds" in e
    )
    assert (
        runs["warm"].summary()["median_churn_ratio"]
        <= runs["restart"].summary()["median_churn_ratio"]
    )


def test_warm_falls_back_to_restart_where_it_cannot_resume() -> None:
    from coalform.dynamics import MissionNetwork

    p = generate(20, 10, 3, 2, seed=4)
    t = _timeline(p, 1, horizon=5.0)
    r = run_mission(  # the warm start needs drop=exact
        p,
        t,
        "service-flow",
        strategy="warm",
        params={"drop": "cheapest"},
        network=MissionNetwork(channel="loss=0.1"),
    )
    ran = [e for e in r.events if "rounds" in e]
    assert ran and all(e["strategy_used"] == "restart" for e in ran)
    assert r.all_valid
    r = run_mission(p, t, "sda-m", strategy="warm")
    assert all(e["strategy_used"] == "restart" for e in r.events if "rounds" in e)


@settings(max_examples=8, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    seed=st.integers(0, 2**32 - 1),
    rate=st.floats(0.1, 1.0),
    fail=st.floats(0.0, 0.05),
    topology=st.sampled_from(["complete", "ring", "geometric:0.6"]),
)
def test_warm_service_flow_reaches_every_state_optimum(
    seed: int, rate: float, fail: float, topology: str
) -> None:
    from coalform.dynamics import MissionNetwork

    p = generate(24, 20, 4, 2, seed=seed % 997)
    t = generate_timeline(
        p, arrival_rate=rate, lifetime=5, fail_rate=fail, rejoin_after=2, horizon=8,
        rng=np.random.default_rng(seed),
    )  # fmt: skip
    r = run_mission(p, t, "service-flow", strategy="warm", network=MissionNetwork(topology))
    assert r.all_valid
    ran = [e for e in (r.initial, *r.events) if "rounds" in e]
    assert all(e["utility"] == e["optimum"] for e in ran)
    assert all(e["strategy_used"] == "warm" for e in ran[1:])


@pytest.mark.parametrize("seed", range(3))
def test_reused_optimum_equals_a_fresh_one(seed: int, monkeypatch: pytest.MonkeyPatch) -> None:
    """The runner skips the optimum where one max-flow proves an event's effect on it (an
    unstaffed task leaves, the staffing survives a robot failure or takes an arriving task);
    every breakpoint still equals the optimum solved afresh."""
    import coalform.dynamics.mission as mission_mod
    from coalform.dynamics.state import MissionState
    from coalform.optimum import optimal

    p = generate(40, 30, 3, 2, seed=seed)
    t = generate_timeline(
        p,
        arrival_rate=1.0,
        lifetime=20,
        fail_rate=0.01,
        rejoin_after=3,
        horizon=20,
        rng=np.random.default_rng(seed),
    )
    calls = []
    real = mission_mod._Optimum._solve

    def counted(self, snap):  # type: ignore[no-untyped-def]
        calls.append(1)
        return real(self, snap)

    monkeypatch.setattr(mission_mod._Optimum, "_solve", counted)
    r = run_mission(p, t, "service-flow", strategy="warm")
    state = MissionState(p)
    fresh = [optimal(state.snapshot().problem, cache=False).utility]
    for e in t.events:
        state.apply(e)
        snap = state.snapshot()
        fresh.append(0 if snap.problem is None else optimal(snap.problem, cache=False).utility)
    # a breakpoint per event (after it) and per adoption (the state, so the optimum, unchanged)
    seen: dict[float, list[int]] = {}
    for time_, _, o in r.series:
        seen.setdefault(time_, []).append(o)
    assert [seen[e.time][-1] for e in t.events] == fresh[1:]
    assert r.series[0][2] == fresh[0]
    assert len(calls) < 1 + len(t.events)  # some events reused the optimum
