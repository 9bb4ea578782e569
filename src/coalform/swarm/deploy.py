"""How a swarm is laid out on OS processes, and each process's own part of the problem.

:func:`plan` splits the robots into contiguous blocks, one per process, places the service
agents on robots of different processes in turn, and gives each process only what its robots
and the agents they host (or keep a copy of, for re-hosting) know: each robot's service set,
each hosted task's requirements and utility. :func:`build` turns a part into agents on a
:class:`~coalform.swarm.runtime.Runtime`.
"""

from __future__ import annotations

import random
from typing import Any

from coalform.swarm.runtime import Runtime
from coalform.swarm.service_flow import Keeper, Placement, RobotAgent, SwarmParams, Warden

__all__ = ["blocks", "build", "plan", "primary_hosts", "reserve_hosts"]


def blocks(n: int, processes: int) -> list[range]:
    """The robots of each process: ``processes`` contiguous, nearly equal blocks."""
    base, extra = divmod(n, processes)
    out, start = [], 0
    for k in range(processes):
        size = base + (k < extra)
        out.append(range(start, start + size))
        start += size
    return out


def primary_hosts(n: int, n_services: int, processes: int) -> tuple[int, ...]:
    """Service ``s`` starts on a robot of process ``s mod P`` (consecutive services on
    different processes, so a task's two copies do not share one)."""
    parts = [b for b in blocks(n, processes) if len(b)]
    out = []
    for s in range(n_services):
        b = parts[s % len(parts)]
        out.append(b[(s // len(parts)) % len(b)])
    return tuple(out)


def reserve_hosts(n: int, n_services: int, processes: int) -> tuple[int, ...]:
    """The takeover chain after the primary hosts: the first robot of each process that
    hosts no service agent, in process order (one per process, so that killing some
    processes leaves the rest of the chain)."""
    primary = set(primary_hosts(n, n_services, processes))
    out = []
    for b in blocks(n, processes):
        free = [i for i in b if i not in primary]
        if free:
            out.append(free[0])
    return tuple(out)


def plan(problem: Any, processes: int, algorithm: str = "service-flow") -> list[dict[str, Any]]:
    """Each process's part: its robots (index and services), the placement, and the task
    definitions its robots keep (``grape``: every robot knows every task's utility and size,
    as GRAPE's robots do)."""
    n, S = problem.n_robots, problem.service_types
    if algorithm == "grape":
        tasks = [
            [float(u), int(k)] for u, k in zip(problem.utilities, problem.task_sizes, strict=True)
        ]
        return [
            {
                "algorithm": "grape",
                "n": n,
                "S": S,
                "primary": [],
                "tasks": tasks,
                "robots": [[i, [0]] for i in b],
            }
            for b in blocks(n, processes)
        ]
    primary = primary_hosts(n, S, processes)
    reserve = reserve_hosts(n, S, processes)
    place = Placement(n, primary, reserve)
    caps = problem.capability
    req = problem.requirements
    util = problem.utilities
    keep: dict[int, dict[int, list[Any]]] = {}
    for j in range(problem.n_tasks):
        d = {int(s): int(c) for s, c in enumerate(req[j]) if c > 0}
        for h in (*place.replica_hosts(j), *reserve):
            keep.setdefault(h, {})[j] = [d, float(util[j])]
    parts = []
    for b in blocks(n, processes):
        robots = [[i, [int(s) for s in caps[i].nonzero()[0]]] for i in b]
        kept = {str(h): {str(j): v for j, v in keep[h].items()} for h in b if h in keep}
        parts.append(
            {
                "algorithm": "service-flow",
                "n": n,
                "S": S,
                "primary": list(primary),
                "reserve": list(reserve),
                "robots": robots,
                "tasks": kept,
            }
        )
    return parts


def build(rt: Runtime, part: dict[str, Any], params: SwarmParams, seed: int) -> list[Keeper]:
    """Host the part's robots and, on the robots that host or keep task and service agents,
    their keepers (which start those agents)."""
    S = part["S"]
    if part.get("algorithm") == "grape":
        from coalform.swarm.grape import GrapeRobot, Watch

        mission = [(u, k) for u, k in part["tasks"]]
        watch = None if rt.reliable is None else Watch(params.repeats, params.repeat_gap)
        for i, _ in part["robots"]:
            rng = random.Random(seed * 1_000_003 + 2 * i)
            rt.add_agent(i, GrapeRobot(i, part["n"], mission, rng, watch=watch))
        return []
    place = Placement(part["n"], tuple(part["primary"]), tuple(part.get("reserve", ())))
    robots = {}
    for i, services in part["robots"]:
        rng = random.Random(seed * 1_000_003 + 2 * i)
        robots[i] = RobotAgent(i, services, S, rng, params)
        rt.add_agent(i, robots[i])
    keepers = []
    hosts = set(place.primary) | set(place.reserve) | {int(h) for h in part["tasks"]}
    for i, _ in part["robots"]:
        if i not in hosts:
            continue
        defs = part["tasks"].get(str(i), {})
        tasks = {int(j): ({int(s): c for s, c in d.items()}, u) for j, (d, u) in defs.items()}

        def spawn(agent: Any, i: int = i) -> Any:
            return rt.add_agent(i, agent, start=False)

        k = Keeper(i, place, tasks, params, spawn, seed, multicast=rt.reliable is None)
        keepers.append(k)
        rt.set_fallback(i, k)
        if rt.reliable is not None and i in place.reserve:
            rt.add_agent(i, Warden(i, k, robots[i]))
    return keepers
