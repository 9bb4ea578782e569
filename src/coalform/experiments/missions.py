"""One dynamic mission of a grid, run on a harness worker: the instance's problem, its generated
timeline, the algorithm and strategy replaying it (:func:`coalform.dynamics.run_mission`) in a
child process under the mission's wall-clock and memory limits, and the ``missions`` row
(:data:`coalform.experiments.store.MISSION_COLUMNS`) that records it.
"""

from __future__ import annotations

import contextlib
import json
import os
import socket
import sys
import time
from collections.abc import Iterator
from typing import Any

from coalform.experiments.grid import MissionTrial

__all__ = ["play_mission", "run_mission_trial"]


def _cell(trial: MissionTrial) -> dict[str, Any]:
    """The row's settings: the mission's cell, its network and seeds."""
    return {
        "key": trial.key,
        "algorithm": trial.algorithm,
        "strategy": trial.strategy,
        "robots": trial.robots,
        "percent_tasks": trial.percent_tasks,
        "service_types": trial.service_types,
        "services_per_robot": trial.services_per_robot,
        "instance": trial.instance,
        "arrival_rate": trial.arrival_rate,
        "lifetime": trial.lifetime,
        "fail_rate": trial.fail_rate,
        "rejoin_after": trial.rejoin_after,
        "horizon": trial.horizon,
        "channel": trial.channel,
        "topology": trial.topology,
        "failures": trial.failures,
        "mobility": trial.mobility,
        "radio": trial.radio,
        "registry_name": trial.registry_name,
        "params": json.dumps(dict(trial.params), sort_keys=True),
        "seed": trial.problem_seed,
        "timeline_seed": trial.timeline_seed,
        "time_limit_s": trial.time_limit_s,
        "memory_limit_bytes": trial.memory_limit_bytes,
        "grid": trial.grid,
        "spec_hash": trial.spec_hash,
    }


@contextlib.contextmanager
def _native_stdout_silenced() -> Iterator[None]:
    """Send what native code writes to file descriptor 1 to ``/dev/null`` meanwhile: HiGHS
    prints solver diagnostics there, between the harness's progress lines."""
    sys.stdout.flush()
    try:
        saved = os.dup(1)
        sink = os.open(os.devnull, os.O_WRONLY)
    except OSError:  # no real descriptors (embedded use): nothing to silence
        yield
        return
    try:
        os.dup2(sink, 1)
        yield
    finally:
        os.dup2(saved, 1)
        os.close(saved)
        os.close(sink)


def play_mission(trial: MissionTrial) -> dict[str, Any]:
    """The mission's numbers (the row's measurement columns): generate the instance and its
    timeline from the trial's seeds and replay it; ``status`` is ``not-applicable`` when the
    algorithm's own rule refuses the problem or the strategy is ``warm`` and the algorithm has
    no warm start. Runs where it is called (the harness calls it under limits)."""
    import numpy as np

    from coalform.algorithms.registry import get, load_plugins
    from coalform.dynamics.generate import generate_timeline
    from coalform.dynamics.mission import MissionNetwork, run_mission
    from coalform.problem.generate import generate

    load_plugins(trial.plugins)
    problem = generate(
        trial.robots,
        trial.percent_tasks,
        trial.service_types,
        trial.services_per_robot,
        trial.problem_seed,
    )
    algo_cls = get(trial.registry_name)
    if algo_cls().not_applicable(problem) is not None or (
        trial.strategy == "warm" and not algo_cls.supports_warm
    ):
        return {"status": "not-applicable"}
    timeline = generate_timeline(
        problem,
        arrival_rate=trial.arrival_rate,
        lifetime=trial.lifetime,
        fail_rate=trial.fail_rate,
        rejoin_after=trial.rejoin_after,
        horizon=trial.horizon,
        rng=np.random.default_rng(trial.timeline_seed),
    )
    net = trial.network()
    network = MissionNetwork(
        topology=trial.topology,
        channel=net.get("channel"),
        failures=net.get("failures"),
        mobility=net.get("mobility"),
        radio=net.get("radio"),
    )
    t0 = time.perf_counter()
    with _native_stdout_silenced():
        result = run_mission(
            problem,
            timeline,
            trial.registry_name,
            strategy=trial.strategy,  # type: ignore[arg-type]
            params=dict(trial.params),
            network=network,
            seed=trial.problem_seed,
        )
    elapsed = time.perf_counter() - t0
    s = result.summary()
    return {
        "status": "ok",
        "events": s["event_count"],
        "reformations": s["reformations"],
        "warm_reformations": s["warm_reformations"],
        "integrated_utility": s["integrated_utility"],
        "integrated_optimum": s["integrated_optimum"],
        "percent_integrated_utility": s["percent_integrated_utility"],
        "availability": s["availability"],
        "median_churn_ratio": s["median_churn_ratio"],
        "mean_event_bytes": s["mean_event_bytes"],
        "median_event_network_time_s": s["median_event_network_time_s"],
        "all_valid": int(s["all_valid"]),
        "runtime_s": elapsed,
        "records": json.dumps([result.initial, *result.events]),
        "series": json.dumps([list(p) for p in result.series]),
    }


def run_mission_trial(trial: MissionTrial) -> dict[str, Any]:
    """Run one mission under its limits and return its ``missions`` row (every column but the
    run's provenance). Never raises for the mission's own failure: a timeout, a memory
    overrun, an exception or a crash becomes a row with that status and a ``message``."""
    from coalform.limits import run_limited

    t0 = time.perf_counter()
    row = _cell(trial)
    limited = run_limited(
        play_mission,
        trial,
        time_limit=trial.time_limit_s,
        memory_limit=trial.memory_limit_bytes,
    )
    if limited.status == "ok":
        row.update(limited.value)
    else:
        row.update(status=limited.status, message=limited.message, runtime_s=limited.elapsed_s)
    row["trial_wall_s"] = time.perf_counter() - t0
    row["worker"] = f"{socket.gethostname()}:{os.getpid()}"
    row["finished_at"] = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
    return row
