"""service-flow over the swarm runtime under injected loss, on the virtual clock: a live robot
is never given up, every robot registers, and the allocation is optimal."""

from __future__ import annotations

import pytest

from coalform.allocation import Allocation, check
from coalform.problem import generate
from coalform.swarm.agent import Address, Agent, Context, Kind, Message
from coalform.swarm.launcher import run_swarm
from coalform.swarm.runtime import InProcTransport, ReliableSpec, Runtime, VirtualClock
from coalform.swarm.wire import catalogue


class _Sender(Agent):
    def __init__(self, n: int) -> None:
        self.address = Address(Kind.ROBOT, 0)
        self.n, self.sent, self.down = n, 0, set[int]()

    def on_start(self, ctx: Context) -> None:
        ctx.set_timer(0.0, "next")

    def on_timer(self, ctx: Context, key: str) -> None:
        ctx.send(1, Message("release", self.address, Address(Kind.ROBOT, 1), self.sent))
        self.sent += 1
        if self.sent < self.n:
            ctx.set_timer(0.05, "next")

    def on_peer_down(self, ctx: Context, host: int) -> None:
        self.down.add(host)


class _Receiver(Agent):
    def __init__(self) -> None:
        self.address = Address(Kind.ROBOT, 1)
        self.got: list[int] = []

    def on_message(self, ctx: Context, m: Message) -> None:
        self.got.append(m.epoch)


@pytest.mark.timeout(30)
def test_a_live_robot_under_heavy_loss_is_never_given_up() -> None:
    # 30 % loss each way: a round trip fails half the time, so over 400 frames runs of 7
    # failed round trips in a row are common, but the robot is heard between them and must
    # never be declared silent
    clock = VirtualClock()
    rt = Runtime(
        InProcTransport(), catalogue(1), reliable=ReliableSpec(), loss=0.3, seed=3, clock=clock
    )
    sender, receiver = _Sender(400), _Receiver()
    rt.add_agent(0, sender)
    rt.add_agent(1, receiver)
    rt.run(lambda: (sender.sent == sender.n and not rt.pending()) or clock() > 600)
    assert sender.down == set()
    assert receiver.got == list(range(400))  # every frame, once, in order


@pytest.mark.timeout(30)
@pytest.mark.parametrize(
    ("seed", "loss"),
    [
        (23, 0.2),  # a live robot given up: its registration lost for good
        (9, 0.3),  # a robot's join wait ran out before any open of its own services came
    ],
)
def test_small_lossy_runs_are_optimal(seed: int, loss: float) -> None:
    p = generate(10, 10, 10, 5, seed=seed)
    doc = run_swarm(
        p,
        transport="inproc",
        processes=4,
        loss=loss,
        seed=seed,
        clock="virtual",
        simulate=False,
    )
    verdict = check(p, Allocation.from_records(p, doc["allocation"]))
    assert verdict.feasible, verdict.violations
    assert doc["status"] == "ok"
    assert verdict.utility == doc["optimal_utility"]


@pytest.mark.timeout(30)
def test_a_kill_under_loss_once_the_crashed_hosts_acknowledged_everything() -> None:
    # the crashed service hosts had acknowledged every frame sent to them, so no resend could
    # find them silent: the stalled services' probes do
    p = generate(20, 10, 10, 5, seed=22)
    doc = run_swarm(
        p,
        transport="inproc",
        processes=4,
        loss=0.1,
        kill=(1, 1.0),
        seed=22,
        clock="virtual",
        simulate=False,
        timeout=120,
    )
    assert doc["failed_robots"]
    verdict = check(p, Allocation.from_records(p, doc["allocation"]), failed=doc["failed_robots"])
    assert doc["status"] == "ok" and verdict.feasible, verdict.violations
    assert verdict.utility == doc["optimal_utility_survivors"]
