"""The launcher of ``coalform swarm``: starts the processes that host the robots, waits for
quiescence, gathers every robot's final assignment, checks it with the independent checker
and sets it beside the simulator's outcome on the same problem and seed.

It computes no part of the allocation: it reads the problem only to hand each process its
own part (:func:`coalform.swarm.deploy.plan`) and to check the result.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import os
import random
import signal
import socket
import subprocess
import sys
import time
from collections import defaultdict
from dataclasses import asdict, dataclass
from typing import Any

from coalform.errors import CoalformError

__all__ = ["ALGORITHMS", "TRANSPORTS", "SwarmInputError", "parse_kill", "run_swarm"]

ALGORITHMS = ("service-flow", "grape")
TRANSPORTS = ("inproc", "zenoh")


class SwarmInputError(CoalformError):
    """A bad option of ``coalform swarm`` (exit status 2)."""


def parse_kill(spec: str | None) -> tuple[int, float] | None:
    """``K@T``: kill ``K`` host processes ``T`` seconds after the start."""
    if spec is None:
        return None
    k, at, t = spec.partition("@")
    try:
        out = (int(k), float(t))
    except ValueError:
        raise SwarmInputError(f"--kill: expected K@T (e.g. 1@0.5), got {spec!r}") from None
    if not at or out[0] < 0 or not out[1] >= 0:
        raise SwarmInputError(f"--kill: expected K@T with K >= 0 and T >= 0, got {spec!r}")
    return out


def _free_ports(k: int) -> list[int]:
    socks = []
    try:
        for _ in range(k):
            s = socket.socket()
            s.bind(("127.0.0.1", 0))
            socks.append(s)
        return [s.getsockname()[1] for s in socks]
    finally:
        for s in socks:
            s.close()


def _check_ports(base: int, k: int) -> list[int]:
    ports = list(range(base, base + k))
    if base < 1 or ports[-1] > 65535:
        raise SwarmInputError(f"--port: {base}..{ports[-1]} is not a range of TCP ports")
    for p in ports:
        with socket.socket() as s:
            try:
                s.bind(("127.0.0.1", p))
            except OSError:
                raise SwarmInputError(f"--port: port {p} on 127.0.0.1 is in use") from None
    return ports


@dataclass
class _Run:
    robots: dict[int, tuple[int, int]]
    counters: list[dict[str, Any]]
    wall_s: float
    failed: list[int]
    killed: list[int]
    timed_out: bool


def run_swarm(
    problem: Any,
    *,
    algorithm: str = "service-flow",
    transport: str = "inproc",
    processes: int = 1,
    kill: tuple[int, float] | None = None,
    loss: float = 0.0,
    seed: int = 0,
    port: int | None = None,
    timeout: float = 300.0,
    simulate: bool = True,
    params: Any = None,
    reliable_spec: Any = None,
    drop: str | None = None,
    clock: str = "real",
) -> dict[str, Any]:
    """Run ``algorithm`` on ``problem`` as a swarm and return the result document
    (``coalform swarm --json``).

    ``clock="virtual"`` (``inproc`` only) runs the robots on a
    :class:`~coalform.swarm.runtime.VirtualClock`: no waiting, every frame arriving at once,
    the whole run (timers, loss draws, bytes) reproducible from ``seed``; ``wall_s``, the kill
    time and ``timeout`` are then virtual seconds.

    ``drop`` is service-flow's drop rule (``exact``, ``cheapest``, ``cover``; it overrides
    ``params.drop``). ``params`` (:class:`~coalform.swarm.service_flow.SwarmParams`) and
    ``reliable_spec`` (:class:`~coalform.swarm.runtime.ReliableSpec`) tune the agents' and the
    reliable layer's timers; the reliable layer runs when frames can be lost (``loss > 0``)
    or robots crash (``kill``), as the simulator's fault-tolerant protocol runs only off the
    perfect deployment.

    Raises
    ------
    SwarmInputError
        An unknown algorithm, transport or drop rule, ``processes`` out of range, a bad kill
        or loss, or a port in use.
    """
    from coalform.swarm.service_flow import SwarmParams

    if algorithm not in ALGORITHMS:
        raise SwarmInputError(
            f"--algorithm: {algorithm!r} has no swarm runtime; expected one of "
            f"{', '.join(ALGORITHMS)}"
        )
    if transport not in TRANSPORTS:
        raise SwarmInputError(
            f"--transport: expected one of {', '.join(TRANSPORTS)}, got {transport!r}"
        )
    n = problem.n_robots
    if algorithm == "grape" and problem.service_types != 1:
        raise SwarmInputError(
            f"--algorithm grape: needs one service type (GRAPE's model), the problem has "
            f"{problem.service_types}"
        )
    if not 1 <= processes <= max(n, 1):
        raise SwarmInputError(
            f"--processes: expected 1..{n} (at most one process per robot), got {processes}"
        )
    if not 0.0 <= loss < 1.0:
        raise SwarmInputError(f"--loss: expected a probability in [0, 1), got {loss}")
    if drop is not None and drop not in ("exact", "cheapest", "cover"):
        raise SwarmInputError(f"--drop: expected exact, cheapest or cover, got {drop!r}")
    if clock not in ("real", "virtual") or (clock == "virtual" and transport != "inproc"):
        raise SwarmInputError(
            f"clock: expected 'real', or 'virtual' with the inproc transport, got {clock!r}"
        )
    if kill is not None and kill[0] >= processes:
        raise SwarmInputError(f"--kill: {kill[0]} of {processes} processes would leave no survivor")
    ports = None
    if transport == "zenoh":
        import importlib.util

        if importlib.util.find_spec("zenoh") is None:
            raise SwarmInputError(
                "--transport zenoh needs the swarm extra: pip install 'coalform[swarm]'"
            )
        ports = _check_ports(port, processes) if port is not None else _free_ports(processes)
    reliable = loss > 0 or (kill is not None and kill[0] > 0)
    if params is None:
        params = SwarmParams(repeats=3 if reliable else 1)
    if drop is not None:
        params = dataclasses.replace(params, drop=drop)
    rel = (reliable_spec or _reliable_spec(True)) if reliable else None
    t_cmd = time.monotonic()
    if transport == "inproc":
        run = _run_inproc(
            problem, processes, kill, loss, seed, params, rel, timeout, algorithm, clock
        )
    else:
        assert ports is not None
        with _terminate_as_exit():
            run = _run_zenoh(
                problem, processes, kill, loss, seed, params, rel, timeout, ports, algorithm
            )
    options = None
    if algorithm == "service-flow" and (params.drop != "exact" or not params.readmit):
        options = {"drop": params.drop, "readmit": params.readmit}
    doc = _result(
        problem, algorithm, transport, processes, loss, seed, run, t_cmd, simulate, options
    )
    doc["clock"] = clock
    return doc


@contextlib.contextmanager
def _terminate_as_exit() -> Any:
    """SIGTERM unwinds like Ctrl-C, so the host processes are ended on the way out."""
    import threading

    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def stop(signum: int, frame: Any) -> None:
        raise SystemExit(128 + signum)

    old = signal.signal(signal.SIGTERM, stop)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, old)


def format_result(doc: dict[str, Any]) -> str:
    """The human summary of :func:`run_swarm`'s result, beside the simulator's."""
    sim = doc.get("simulated", {})
    lines = [
        f"{doc['algorithm']} over {doc['transport']}: {doc['robots']} robots, "
        f"{doc['tasks']} tasks, {doc['processes']} process(es)",
        f"status      {doc['status']}{': ' + doc['message'] if doc['message'] else ''}",
        f"utility     {doc['utility']:g} (optimum {doc['optimal_utility']:g}"
        + (
            f", survivors' optimum {doc['optimal_utility_survivors']:g}"
            if doc["failed_robots"]
            else ""
        )
        + f"; simulator {sim.get('utility', float('nan')):g})",
        f"wall        {doc['wall_s']:.3f} s to quiescence ({doc['command_s']:.2f} s in all)",
        f"wire bytes  {doc['wire_bytes']:,} (simulator {sim.get('communication_bytes', 0):,}"
        f" in {sim.get('rounds', 0)} rounds, same conditions)",
        "  by layer  " + ", ".join(f"{k} {v:,}" for k, v in doc["wire_by_layer"].items()),
    ]
    if doc["failed_robots"]:
        lines.append(
            f"failed      {len(doc['failed_robots'])} robots (processes "
            f"{', '.join(map(str, doc['killed_processes']))})"
        )
    sim_m = sim.get("messages_by_type", {})
    lines.append("messages    type: swarm (simulator)")
    for k, v in doc["messages_by_type"].items():
        lines.append(f"  {k:<14} {v:>8,} ({sim_m.get(k, 0):,})")
    return "\n".join(lines)


def _reliable_spec(reliable: bool) -> Any:
    from coalform.swarm.runtime import ReliableSpec

    return ReliableSpec() if reliable else None


def _killed(processes: int, kill: tuple[int, float] | None, seed: int) -> list[int]:
    if kill is None or kill[0] == 0:
        return []
    return sorted(random.Random(seed).sample(range(processes), kill[0]))


def _done(services: list[dict[str, Any]], algorithm: str, settled: bool = True) -> bool:
    """Every service agent of the newest epoch has finished (those of crashed robots report
    nothing: with every frame acknowledged and nothing happening, no one is left to act);
    GRAPE's robots act only on what they hear, so its quiet is its end once every robot has
    ``settled`` (off the perfect transport: probed every robot since its last change)."""
    if algorithm == "grape":
        return settled
    if not services:
        return False
    top = max(s["epoch"] for s in services)
    return all(s["phase"] == "done" for s in services if s["epoch"] == top)


def _run_inproc(
    problem: Any,
    processes: int,
    kill: tuple[int, float] | None,
    loss: float,
    seed: int,
    params: Any,
    rel: Any,
    timeout: float,
    algorithm: str,
    clock: str = "real",
) -> _Run:
    from coalform.swarm.agent import Kind
    from coalform.swarm.deploy import blocks, build, plan
    from coalform.swarm.runtime import InProcTransport, Runtime, VirtualClock
    from coalform.swarm.service_flow import ServiceAgent
    from coalform.swarm.wire import catalogue

    S = problem.service_types
    now_fn = VirtualClock() if clock == "virtual" else time.monotonic
    rt = Runtime(
        InProcTransport(),
        catalogue((S + 31) // 32),
        reliable=rel,
        loss=loss,
        seed=seed,
        clock=now_fn,
    )
    parts = plan(problem, processes, algorithm)
    t0 = now_fn()
    for part in parts:
        build(rt, part, params, seed)
    victims = _killed(processes, kill, seed)
    failed: list[int] = []
    bl = blocks(problem.n_robots, processes)
    quiet = 0.3 if rel is not None else 0.1
    state = {"killed": not victims, "timed_out": False}

    def until() -> bool:
        now = now_fn()
        if not state["killed"] and kill is not None and now - t0 >= kill[1]:
            for k in victims:
                failed.extend(bl[k])
            rt.kill(failed)
            state["killed"] = True
        if now - t0 > timeout:
            state["timed_out"] = True
            return True
        if rt.pending() or now - rt.last_activity < quiet:
            return False
        services = [a.report() for _, a in rt.agents() if isinstance(a, ServiceAgent)]
        settled = all(getattr(a, "settled", True) for _, a in rt.agents())
        return _done(services, algorithm, settled)

    rt.run(until)
    robots = {
        a.address.index: (a.task, a.service)  # type: ignore[attr-defined]
        for _, a in rt.agents()
        if a.address.kind is Kind.ROBOT
    }
    return _Run(
        robots, [rt.counters.to_dict()], rt.last_activity - t0, failed, victims, state["timed_out"]
    )


def _run_zenoh(
    problem: Any,
    processes: int,
    kill: tuple[int, float] | None,
    loss: float,
    seed: int,
    params: Any,
    rel: Any,
    timeout: float,
    ports: list[int],
    algorithm: str,
) -> _Run:
    from coalform.swarm.deploy import blocks, plan

    parts = plan(problem, processes, algorithm)
    run_id = f"r{os.getpid()}x{seed}x{int(time.time() * 1000) % 10**8}"
    procs: list[subprocess.Popen[str]] = []
    victims = _killed(processes, kill, seed)
    bl = blocks(problem.n_robots, processes)
    failed: list[int] = []
    alive = set(range(processes))
    try:
        for k, part in enumerate(parts):
            spec = {
                "run": run_id,
                "index": k,
                "listen": [f"tcp/127.0.0.1:{ports[k]}"],
                "connect": [f"tcp/127.0.0.1:{p}" for p in ports[:k]],
                "peers": processes - 1,
                "part": part,
                "params": asdict(params),
                "reliable": None if rel is None else asdict(rel),
                "loss": loss,
                "seed": seed,
            }
            p = subprocess.Popen(
                [sys.executable, "-m", "coalform.swarm.worker", run_id],
                stdin=subprocess.PIPE,
                stdout=subprocess.PIPE,
                text=True,
                start_new_session=True,
            )
            assert p.stdin is not None
            p.stdin.write(json.dumps(spec) + "\n")
            p.stdin.flush()
            procs.append(p)
        for k, p in enumerate(procs):
            doc = _ask(p, None)
            if not doc.get("ready"):
                raise CoalformError(f"swarm process {k} did not connect to its peers")
        t0 = time.monotonic()
        for p in procs:
            _tell(p, "start")
        killed = not victims
        timed_out = False
        last = t0
        while True:
            time.sleep(0.05)
            now = time.monotonic()
            if not killed and kill is not None and now - t0 >= kill[1]:
                for k in victims:
                    os.killpg(procs[k].pid, signal.SIGKILL)
                    procs[k].wait()
                    alive.discard(k)
                    failed.extend(bl[k])
                killed = True
            if now - t0 > timeout:
                timed_out = True
                if os.environ.get("COALFORM_SWARM_DEBUG"):
                    for k in sorted(alive):
                        print(_ask(procs[k], "poll"), file=sys.stderr)
                break
            polls = [_ask(procs[k], "poll") for k in sorted(alive)]
            services = [s for d in polls for s in d["services"]]
            last = max(d["last"] for d in polls)
            quiet = 0.3 if rel is not None else 0.15
            if (
                all(d["pending"] == 0 for d in polls)
                and min(d["now"] - d["last"] for d in polls) >= quiet
                and _done(services, algorithm, all(d.get("settled", True) for d in polls))
            ):
                break
        robots: dict[int, tuple[int, int]] = {}
        counters = []
        if os.environ.get("COALFORM_SWARM_DEBUG"):
            for k in sorted(alive):
                print(_ask(procs[k], "poll"), file=sys.stderr)
        for k in sorted(alive):
            doc = _ask(procs[k], "report")
            if os.environ.get("COALFORM_SWARM_DEBUG"):
                print(doc["robots"], file=sys.stderr)
            for r in doc["robots"]:
                robots[r["robot"]] = (r["task"], r["service"])
            counters.append(doc["counters"])
        for k in sorted(alive):
            _tell(procs[k], "stop")
        for k in sorted(alive):
            with contextlib.suppress(subprocess.TimeoutExpired):
                procs[k].wait(timeout=5)
        return _Run(robots, counters, last - t0, failed, victims, timed_out)
    finally:
        for p in procs:
            if p.poll() is None:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(p.pid, signal.SIGKILL)
                p.wait()
            for f in (p.stdin, p.stdout):
                if f is not None:
                    with contextlib.suppress(OSError):
                        f.close()


def _tell(p: subprocess.Popen[str], cmd: str) -> None:
    assert p.stdin is not None
    p.stdin.write(cmd + "\n")
    p.stdin.flush()


def _ask(p: subprocess.Popen[str], cmd: str | None) -> dict[str, Any]:
    if cmd is not None:
        _tell(p, cmd)
    assert p.stdout is not None
    line = p.stdout.readline()
    if not line:
        raise CoalformError(f"swarm process {p.pid} exited (status {p.wait()})")
    doc: dict[str, Any] = json.loads(line)
    return doc


def simulated(
    problem: Any,
    seed: int,
    algorithm: str = "service-flow",
    options: dict[str, Any] | None = None,
    *,
    loss: float = 0.0,
    failed: list[int] | None = None,
    crash_round: int | None = None,
) -> dict[str, Any]:
    """The simulator's outcome of ``algorithm`` (with parameters ``options``) on ``problem``
    with ``seed``, under the same conditions as the swarm's run: ``loss`` on the channel (the
    simulator's ``loss=P``, drawn from the run's ``channel`` stream), robots ``failed``
    (positions) down from ``crash_round`` (default: the first round of the flow, once every
    robot registered: where a kill during the flow pulses strikes). Off the perfect deployment
    the simulator runs its fault-tolerant protocol, acknowledgements and resends counted.
    Utility, communication bytes (``radio_bytes``: without the messages between agents on one
    robot), rounds and messages and bytes by type."""
    import numpy as np

    from coalform.algorithms.registry import create
    from coalform.allocation import check
    from coalform.network.channel import ChannelSpec
    from coalform.network.engine import Engine
    from coalform.network.failures import FailureSchedule
    from coalform.network.model import Network
    from coalform.network.topology import Topology
    from coalform.seeding import run_generators

    n = problem.n_robots
    down = np.array(sorted(failed or []), dtype=np.int64)

    class _Found(Exception):
        pass

    def run(at: int | None, find: bool = False) -> tuple[Any, Any, int]:
        algo = create(algorithm, options)
        algo.prepare()
        gens = run_generators(seed)
        topo = Topology(n)
        network = None
        if loss > 0 or len(down):
            never = np.full(len(down), -1, np.int64)
            crash = np.full(len(down), 10**9 if at is None else at, np.int64)
            network = Network(
                topo,
                channel=ChannelSpec(loss=loss) if loss > 0 else None,
                failures=FailureSchedule(n, down, crash, never) if len(down) else None,
                channel_rng=gens["channel"],
            )
        engine = Engine(
            n_robots=n,
            n_tasks=problem.n_tasks,
            n_services=problem.service_types,
            topology=topo,
            network=network,
        )
        first = {"join": -1, "status": -1}

        def watch(batch: Any, _: Any) -> None:
            kind = batch.type.name.removeprefix("sf-")
            if kind == "join" and first["join"] < 0:
                first["join"] = engine.round
            elif kind == "status" and 0 <= first["join"] < engine.round:
                first["status"] = engine.round
                raise _Found

        if find:
            engine.observe(watch)
        try:
            res = algo.run(problem, engine=engine, rng=gens["algorithm"])
        except _Found:
            return None, None, first["status"]
        return res, engine.stats(), max(first["join"], 0)

    conditions = {"loss": loss, "failed": len(down), "crash_round": None}
    if len(down):
        if crash_round is None:
            # the first status after the registrations began, on a run where nobody crashes
            # (stopped there)
            crash_round = run(None, find=True)[2]
        conditions["crash_round"] = crash_round
    res, st, _ = run(crash_round)
    ids = [int(problem.robot_ids[i]) for i in down] or None
    return {
        "utility": float(check(problem, res.allocation, failed=ids).utility),
        "communication_bytes": int(st.bytes),
        "radio_bytes": int(st.radio_bytes),
        "rounds": int(st.rounds),
        "conditions": conditions,
        "messages_by_type": {k.removeprefix("sf-"): int(v) for k, v in st.messages_by_type.items()},
        "bytes_by_type": {k.removeprefix("sf-"): int(v) for k, v in st.bytes_by_type.items()},
    }


def _result(
    problem: Any,
    algorithm: str,
    transport: str,
    processes: int,
    loss: float,
    seed: int,
    run: _Run,
    t_cmd: float,
    simulate: bool,
    options: dict[str, Any] | None = None,
) -> dict[str, Any]:
    import numpy as np

    from coalform.allocation import Allocation, allocation_document, check
    from coalform.optimum import optimal_utility, optimal_utility_survivors

    n = problem.n_robots
    task = np.full(n, -1, dtype=np.int64)
    service = np.full(n, -1, dtype=np.int64)
    for i, (t, s) in run.robots.items():
        if t >= 0:
            task[i], service[i] = t, s
    alloc = Allocation(task, service)
    ids = [int(problem.robot_ids[i]) for i in run.failed]
    verdict = check(problem, alloc, failed=ids or None)
    opt, proven = optimal_utility(problem)
    msgs: dict[str, int] = defaultdict(int)
    byts: dict[str, int] = defaultdict(int)
    wire_type: dict[str, int] = defaultdict(int)
    layers: dict[str, int] = defaultdict(int)
    for c in run.counters:
        for total, part in (
            (msgs, c["messages_by_type"]),
            (byts, c["bytes_by_type"]),
            (wire_type, c["wire_by_type"]),
            (layers, c["wire_by_layer"]),
        ):
            for k, v in part.items():
                total[k] += v
    doc: dict[str, Any] = {
        "algorithm": algorithm,
        "transport": transport,
        "processes": processes,
        "robots": n,
        "tasks": problem.n_tasks,
        "seed": seed,
        "loss": loss,
        "status": "ok"
        if verdict.feasible and not run.timed_out
        else ("timeout" if run.timed_out else "infeasible"),
        "message": "; ".join(verdict.violations),
        "success": bool(verdict.feasible and verdict.utility > 0 and not run.timed_out),
        "utility": float(verdict.utility),
        "optimal_utility": float(opt),
        "optimal_proven": bool(proven),
        "wall_s": round(run.wall_s, 4),
        "command_s": round(time.monotonic() - t_cmd, 4),
        "wire_bytes": sum(c["wire_bytes"] for c in run.counters),
        "transport_bytes": sum(c["transport_bytes"] for c in run.counters),
        "rendezvous_bytes": sum(c.get("rendezvous_bytes", 0) for c in run.counters),
        "wire_by_layer": dict(layers),
        "wire_by_type": dict(sorted(wire_type.items())),
        "local_bytes": sum(c["local_bytes"] for c in run.counters),
        "message_bytes": sum(byts.values()),
        "frames": sum(c["frames"] for c in run.counters),
        "frames_lost": sum(c["frames_lost"] for c in run.counters),
        "resent": sum(c["resent"] for c in run.counters),
        "messages_by_type": dict(sorted(msgs.items())),
        "bytes_by_type": dict(sorted(byts.items())),
        "failed_robots": ids,
        "killed_processes": run.killed,
        "allocation": allocation_document(problem, alloc, "records"),
    }
    if ids:
        doc["optimal_utility_survivors"] = float(optimal_utility_survivors(problem, run.failed)[0])
    else:
        doc["optimal_utility_survivors"] = float(opt)
    if simulate:
        doc["simulated"] = simulated(
            problem, seed, algorithm, options, loss=loss, failed=run.failed
        )
    return doc
