"""The swarm runtime: wire encoding, service-flow as independent agents on both transports,
recovery from a killed process, and the launcher's hygiene (no process left, exit 2)."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from coalform.allocation import Allocation, check
from coalform.optimum import optimal_utility, optimal_utility_survivors
from coalform.problem import Problem, generate
from coalform.problem.io import dump_problem
from coalform.swarm.agent import Address, Kind, Message
from coalform.swarm.launcher import SwarmInputError, run_swarm
from coalform.swarm.runtime import ReliableSpec
from coalform.swarm.service_flow import SwarmParams
from coalform.swarm.wire import catalogue, decode_frame, encode_messages, frame_header, size_table
from strategies import arbitrary_problems

swarm_extra = pytest.mark.extra("swarm")
# loopback timers for the crash tests: a silent robot is given up in 1.4 s
FAST = {
    "params": SwarmParams(repeats=3, join_window=1.0),
    "reliable_spec": ReliableSpec(rto=0.1, max_rto=0.4, retries=5),
}


def _allocation(problem: Problem, doc: dict) -> Allocation:
    return Allocation.from_records(problem, doc["allocation"])


def _verify(problem: Problem, doc: dict, failed: list[int] | None = None) -> None:
    """The launcher's verdict, checked again here from the allocation it printed."""
    verdict = check(problem, _allocation(problem, doc), failed=failed or None)
    assert verdict.feasible, verdict.violations
    assert doc["status"] == "ok"
    assert verdict.utility == doc["utility"]


def test_every_message_type_round_trips() -> None:
    cat = catalogue(2)
    src, dst = Address(Kind.SERVICE, 3), Address(Kind.ROBOT, 12345)
    msgs = []
    for name, spec in cat.by_name.items():
        fields = {k: (1.5 if c == "d" else True if c == "?" else 7) for k, c in spec.fields}
        items = [tuple(2.5 if c == "d" else False if c == "?" else 9 for _, c in spec.items)] * 3
        msgs.append(Message(name, src, dst, 5, fields, items if spec.items else []))
    frame = frame_header(1, 42, 9) + encode_messages(cat, msgs)
    kind, sender, seq, out = decode_frame(cat, frame)
    back = list(out)
    assert (kind, sender, seq) == (1, 42, 9)
    assert [(m.type, m.src, m.dst, m.epoch, m.fields, m.items) for m in back] == [
        (m.type, m.src, m.dst, m.epoch, m.fields, m.items) for m in msgs
    ]
    assert len(frame) == 9 + sum(cat[m.type].size(len(m.items)) for m in msgs)


def test_encoded_sizes_stay_near_the_size_model() -> None:
    # docs/guide/deploying.md: within 4 bytes of the model except status (pulse, held, closed)
    for name, ours, sim, _ in size_table(1):
        if sim is None:
            continue
        assert ours <= sim + (4 if name != "status" else 5), (name, ours, sim)


@pytest.mark.timeout(60)
@pytest.mark.parametrize("processes", [1, 3])
def test_inproc_allocations_are_optimal(processes: int) -> None:
    p = generate(60, 10, 5, 3, seed=4)
    doc = run_swarm(p, transport="inproc", processes=processes, seed=1)
    _verify(p, doc)
    assert doc["utility"] == doc["optimal_utility"] == optimal_utility(p)[0]
    assert doc["simulated"]["utility"] == doc["utility"]


@pytest.mark.timeout(60)
def test_message_counts_match_the_simulator_within_tolerance() -> None:
    p = generate(80, 10, 6, 3, seed=2)
    doc = run_swarm(p, transport="inproc", processes=2, seed=3)
    ours, sim = doc["messages_by_type"], doc["simulated"]["messages_by_type"]
    # one each per demanded pair, service, robot: exactly the simulator's
    for t in ("demand", "open", "join", "assign", "roster"):
        assert ours.get(t, 0) == sim.get(t, 0), t
    S = p.service_types
    pulses = (doc["simulated"]["rounds"] - 6) // 2
    # statuses: one multicast per service at pulse 0, then at most one per service per pulse
    # (the simulator skips services with nothing to say; here the services every service knows
    # unchanged skip it), up to 4 more pulses while registrations arrive
    assert S <= ours["status"] <= S * (pulses + 5)
    # handovers: only those with records (the next status closes a pulse); the flow starts
    # while registrations arrive, so its pushes differ from the simulator's
    assert ours.get("handover", 0) <= S * (S - 1) * (pulses + 4)
    assert doc["bytes_by_type"].get("handover", 0) >= ours.get("handover", 0) * catalogue(1)[
        "handover"
    ].size(1)
    assert "ack" not in ours  # the perfect transport: the lossless protocol, no acknowledgements
    assert doc["wire_bytes"] <= 2 * doc["simulated"]["communication_bytes"]


@pytest.mark.timeout(60)
def test_unachievable_problem_gets_the_exact_optimum() -> None:
    base = generate(40, 10, 4, 2, seed=5)
    keep = [i for i in range(base.n_robots) if i % 3]  # a third of the robots gone
    p = Problem.from_arrays(base.capability[keep], base.requirements, base.utilities)
    doc = run_swarm(p, transport="inproc", processes=2, seed=0)
    _verify(p, doc)
    assert doc["utility"] == optimal_utility(p)[0] < p.utilities.sum()
    assert doc["messages_by_type"].get("select", 0) >= 1


@pytest.mark.timeout(60)
def test_inproc_loss_still_optimal() -> None:
    p = generate(50, 10, 5, 3, seed=6)
    doc = run_swarm(p, transport="inproc", processes=2, loss=0.1, seed=2)
    _verify(p, doc)
    assert doc["frames_lost"] > 0 and doc["resent"] > 0
    assert doc["utility"] == doc["optimal_utility"]


@pytest.mark.timeout(90)
def test_inproc_killed_process_gives_the_survivors_optimum() -> None:
    p = generate(40, 10, 4, 2, seed=7)
    doc = run_swarm(p, transport="inproc", processes=4, kill=(1, 0.0), seed=0, **FAST)
    ids = doc["failed_robots"]
    assert ids and doc["killed_processes"]
    _verify(p, doc, ids)
    failed = [int(p.robot_index[i]) for i in ids]
    assert doc["utility"] == doc["optimal_utility_survivors"]
    assert doc["utility"] == optimal_utility_survivors(p, failed)[0]


@pytest.mark.timeout(120)
@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(problem=arbitrary_problems(), processes=st.integers(1, 3), seed=st.integers(0, 3))
def test_any_small_problem_gets_the_exact_optimum(
    problem: Problem, processes: int, seed: int
) -> None:
    # achievable or not, S = 1 included: the leader's selection makes the staffing optimal
    doc = run_swarm(
        problem,
        transport="inproc",
        processes=min(processes, problem.n_robots),
        seed=seed,
        simulate=False,
    )
    _verify(problem, doc)
    assert doc["utility"] == optimal_utility(problem)[0]


@pytest.mark.parametrize(
    ("kwargs", "needle"),
    [
        ({"algorithm": "sda"}, "--algorithm"),
        ({"processes": 0}, "--processes"),
        ({"transport": "udp"}, "--transport"),
        ({"loss": 1.0}, "--loss"),
        ({"processes": 2, "kill": (2, 0.0)}, "--kill"),
    ],
)
def test_bad_options_are_refused(kwargs: dict, needle: str) -> None:
    with pytest.raises(SwarmInputError, match=needle):
        run_swarm(generate(10, 10, 2, 1, seed=0), **kwargs)


# -- the command and the Zenoh transport -------------------------------------------------


def _cli(*args: str, **kw: object) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "coalform.cli", "swarm", *args],
        capture_output=True,
        text=True,
        timeout=120,
        **kw,  # type: ignore[arg-type]
    )


def _workers(parent: int | None = None) -> list[int]:
    """Pids of the swarm's host processes still running on this machine, from ``/proc``.

    With ``parent``, only that process's children: other swarm runs on a shared machine then
    do not count.
    """
    out = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            cmd = (d / "cmdline").read_bytes().split(b"\0")
            fields = (d / "stat").read_text().split(") ")[-1].split()
        except OSError:
            continue
        if b"coalform.swarm.worker" not in cmd or fields[0] == "Z":
            continue
        if parent is None or int(fields[1]) == parent:
            out.append(int(d.name))
    return out


def _orphans() -> list[int]:
    """Host processes whose launcher is gone (its pid opens the run id, ``r<pid>x...``)."""
    out = []
    for pid in _workers():
        try:
            run = (Path(f"/proc/{pid}") / "cmdline").read_bytes().split(b"\0")[-2]
            launcher = int(run[1:].split(b"x")[0])
        except (OSError, IndexError, ValueError):
            continue
        if not _alive({launcher}):
            out.append(pid)
    return out


def _alive(pids: set[int]) -> set[int]:
    """Those of ``pids`` that still run (not gone, not a zombie)."""
    left = set()
    for pid in pids:
        try:
            state = Path(f"/proc/{pid}/stat").read_text().split(") ")[-1][:1]
        except OSError:
            continue
        if state != "Z":
            left.add(pid)
    return left


@pytest.fixture
def problem_file(tmp_path: Path) -> tuple[Problem, Path]:
    p = generate(30, 10, 4, 2, seed=8)
    path = tmp_path / "p.json"
    path.write_text(dump_problem(p))
    return p, path


@pytest.mark.parametrize(
    ("args", "needle"),
    [(["-a", "no-such"], "--algorithm"), (["--processes", "0"], "--processes")],
)
def test_cli_bad_input_exits_2(
    problem_file: tuple[Problem, Path], args: list[str], needle: str
) -> None:
    r = _cli(str(problem_file[1]), *args)
    assert r.returncode == 2
    assert needle in r.stderr and "Traceback" not in r.stderr


@swarm_extra
@pytest.mark.timeout(120)
def test_cli_port_in_use_exits_2(problem_file: tuple[Problem, Path]) -> None:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        r = _cli(
            str(problem_file[1]), "--transport", "zenoh", "--processes", "2", "--port", str(port)
        )
    assert r.returncode == 2
    assert f"port {port}" in r.stderr and "in use" in r.stderr


@swarm_extra
@pytest.mark.timeout(120)
def test_zenoh_allocation_is_optimal_and_beside_the_simulator(
    problem_file: tuple[Problem, Path],
) -> None:
    import json

    p, path = problem_file
    r = _cli(str(path), "--transport", "zenoh", "--processes", "3", "--json")
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout)
    _verify(p, doc)
    assert doc["utility"] == doc["optimal_utility"] == doc["simulated"]["utility"]
    assert doc["transport_bytes"] > 0 and doc["wall_s"] > 0
    for t in ("demand", "open", "join", "assign", "roster"):
        assert doc["messages_by_type"][t] == doc["simulated"]["messages_by_type"][t]
    # a multicast is one frame on the wire, one put per receiving robot through Zenoh
    assert doc["wire_bytes"] <= 2 * doc["simulated"]["communication_bytes"]
    assert sum(doc["wire_by_layer"].values()) == doc["wire_bytes"]
    assert not _orphans()


@swarm_extra
@pytest.mark.timeout(120)
def test_zenoh_one_robot_per_process() -> None:
    p = generate(6, 34, 3, 2, seed=1)
    doc = run_swarm(p, transport="zenoh", processes=6, seed=0)
    _verify(p, doc)
    assert doc["utility"] == doc["optimal_utility"]


@swarm_extra
@pytest.mark.timeout(120)
def test_zenoh_killed_process_gives_the_survivors_optimum() -> None:
    p = generate(30, 10, 4, 2, seed=9)
    doc = run_swarm(p, transport="zenoh", processes=3, kill=(1, 0.0), seed=0, **FAST)
    ids = doc["failed_robots"]
    assert ids
    _verify(p, doc, ids)
    assert doc["utility"] == doc["optimal_utility_survivors"]
    assert not _workers(os.getpid())


@swarm_extra
@pytest.mark.timeout(120)
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGKILL])
def test_no_host_process_outlives_the_launcher(
    problem_file: tuple[Problem, Path], sig: signal.Signals
) -> None:
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "coalform.cli",
            "swarm",
            str(problem_file[1]),
            "--transport",
            "zenoh",
            "--processes",
            "3",
            "--loss",
            "0.3",
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    end = time.monotonic() + 60
    while time.monotonic() < end and len(_workers(proc.pid)) < 3:
        time.sleep(0.02)
    hosts = set(_workers(proc.pid))
    assert len(hosts) == 3
    os.kill(proc.pid, sig)
    proc.wait(timeout=30)
    if sig == signal.SIGINT:
        assert proc.returncode == 130
        assert "Traceback" not in (proc.stderr.read() if proc.stderr else "")
    end = time.monotonic() + 10
    while time.monotonic() < end and _alive(hosts):
        time.sleep(0.05)
    assert not _alive(hosts)


# -- GRAPE, the second protocol ------------------------------------------------------------


def _one_service(n: int, seed: int) -> Problem:
    import numpy as np

    rng = np.random.default_rng(seed)
    m = max(1, n // 8)
    sizes = rng.integers(1, 8, m).reshape(-1, 1)
    return Problem.from_arrays(np.ones((n, 1), bool), sizes, rng.integers(10, 100, m))


@pytest.mark.timeout(60)
def test_grape_per_agent_reaches_a_nash_stable_partition() -> None:
    from coalform.stability import is_nash_stable

    p = _one_service(40, 3)
    doc = run_swarm(p, algorithm="grape", transport="inproc", processes=2, seed=1)
    _verify(p, doc)
    tasks = _allocation(p, doc).task
    assert is_nash_stable(p, tasks)
    # the robots speak only when they move: fewer broadcasts than the simulator's every-round
    assert (
        0
        < doc["messages_by_type"]["grape_state"]
        <= doc["simulated"]["messages_by_type"]["grape_state"]
    )


def test_grape_refuses_several_service_types() -> None:
    with pytest.raises(SwarmInputError, match="one service type"):
        run_swarm(generate(10, 10, 2, 1, seed=0), algorithm="grape")


@swarm_extra
@pytest.mark.timeout(120)
def test_grape_over_zenoh_is_nash_stable() -> None:
    from coalform.stability import is_nash_stable

    p = _one_service(24, 4)
    doc = run_swarm(p, algorithm="grape", transport="zenoh", processes=3, seed=0)
    _verify(p, doc)
    assert is_nash_stable(p, _allocation(p, doc).task)
