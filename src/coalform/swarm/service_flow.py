"""``service-flow`` as independent agents (docs/service-flow.md; docs/guide/deploying.md):
robots, task agents and service agents reacting to messages, on wall-clock timers.

The phases are the simulator's: setup (demand, open, join), flow pulses (relabel with
``status``, push with ``handover``), the leader's exact selection when the demand cannot all be
met (``census``, ``census-robots``, ``select``), and the finish (``assign``, ``roster``,
``dismiss``). What replaces the simulator's shared round clock:

* the service agents advance in **pulses**: each sends its ``status`` (with the pulse number)
  to every other service, and decides the pulse when it holds every peer's status, so all of
  them decide alike; ``handover`` (with its pulse number) is expected from every active
  service one level above (an empty one when it moves nothing there); the demands of the
  tasks hosted with a service precede its first status on their common link (FIFO per robot
  pair: one key expression per robot; Zenoh keeps no order across keys);
* a ``status`` also carries the robots a service holds and whether its join window (a
  wall-clock timer) has closed: the flow may end only once every robot alive has registered,
  or every window is closed;
* **recovery**: the host's reliable layer reports a robot gone silent; its service agents
  announce the silent robots (``restart``); the agents of those robots are re-hosted by a
  fixed rule (service ``s`` on the first live one of the primary hosts of ``s, s+1, ...``;
  task ``j`` with service ``j mod S``, from the copy of its definition kept on the next
  service's host) and everything starts again in a new **epoch** (the number of robots known
  silent), from the definitions: tasks demand, services open, live robots join; when every
  service host is silent, the reserve robots' :class:`Warden` finds it and the first live
  reserve robot takes every agent over;
* the greedy drop rules and re-admission (``drop=cheapest|cover``) run in the pulses too
  (:class:`GreedyDrop`).
"""

from __future__ import annotations

import random
from collections import defaultdict
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

from coalform.swarm.agent import Address, Agent, Context, Kind, Message

__all__ = [
    "GreedyDrop",
    "Keeper",
    "Placement",
    "RobotAgent",
    "ServiceAgent",
    "SwarmParams",
    "TaskAgent",
    "Warden",
]

_R, _T, _S = Kind.ROBOT, Kind.TASK, Kind.SERVICE
UNASSIGNED = -1


@dataclass(frozen=True)
class SwarmParams:
    """Wall-clock settings of the agents.

    ``join_window``: seconds after its ``open``, and after the last registration it received,
    a service stops waiting for registrations (only over the reliable layer: on the perfect
    transport no robot can crash, so it waits for all); a robot registers ``open_wait``
    seconds after the first ``open`` of its own services it heard even if some of them stayed
    silent;
    ``nudge`` debounces status rounds while registrations arrive; ``repeats`` copies of each
    broadcast go ``repeat_gap`` apart (more than one only over the reliable layer); silent
    robots are collected for ``collect`` seconds before a restart; a reserve robot's
    :class:`Warden` probes the robots before it in the takeover chain every ``watch`` seconds,
    and a service agent that took no step for ``watch`` seconds probes the other service hosts
    (both only over the reliable layer). ``drop`` and ``readmit`` are service-flow's parameters of
    the same names: ``exact`` (the leader's selection), or the greedy rules ``cheapest`` and
    ``cover`` with re-admission of the dropped tasks (:class:`GreedyDrop`)."""

    join_window: float = 3.0
    open_wait: float = 0.5
    nudge: float = 0.05
    repeats: int = 1
    repeat_gap: float = 0.1
    collect: float = 0.3
    select_time: float = 60.0
    select_nodes: int = 20_000
    watch: float = 2.0
    drop: str = "exact"
    readmit: bool = True


@dataclass(frozen=True)
class Placement:
    """Where agents run: deployment knowledge every agent has (not part of the problem).

    ``primary[s]`` is the robot that hosts service agent ``s`` at the start; a robot set
    ``dead`` (known silent) moves it to the first live one of ``primary[s], primary[s+1], ...``;
    when every primary host is silent, every service agent moves to the first live robot of
    ``reserve`` (robots that keep a copy of every task's definition for that case).
    Task agent ``j`` lives with service agent ``j mod S``.
    """

    n_robots: int
    primary: tuple[int, ...]
    reserve: tuple[int, ...] = ()

    @property
    def S(self) -> int:
        return len(self.primary)

    def service_host(self, s: int, dead: frozenset[int] | set[int]) -> int | None:
        S = self.S
        for k in range(S):
            h = self.primary[(s + k) % S]
            if h not in dead:
                return h
        for h in self.reserve:
            if h not in dead:
                return h
        return None

    def before(self, robot: int) -> tuple[int, ...]:
        """The robots that host the service agents before reserve robot ``robot`` takes them
        over: every primary host and every reserve robot ahead of it."""
        k = self.reserve.index(robot)
        return tuple(dict.fromkeys(self.primary)) + self.reserve[:k]

    def task_host(self, j: int, dead: frozenset[int] | set[int]) -> int | None:
        return self.service_host(j % self.S, dead)

    def replica_hosts(self, j: int, copies: int = 2) -> list[int]:
        """The robots that keep task ``j``'s definition."""
        S = self.S
        return list(dict.fromkeys(self.primary[(j + k) % S] for k in range(min(copies, S))))


def _bits(mask: int, S: int) -> list[int]:
    return [v for v in range(S) if mask >> v & 1]


class RobotAgent(Agent):
    """A robot: knows its own service set; registers with one of its services in demand (in
    proportion to the demands it heard) and applies ``assign``, ``release`` and ``dismiss``."""

    def __init__(
        self,
        index: int,
        services: Sequence[int],
        n_services: int,
        rng: random.Random,
        params: SwarmParams,
    ) -> None:
        self.address = Address(_R, index)
        self.words = (n_services + 31) // 32
        self.services = sorted(services)
        self.mask = sum(1 << s for s in self.services)
        self.rng, self.params = rng, params
        self.epoch = -1
        self.heard: dict[int, tuple[int, int]] = {}
        self.joined: int | None = None
        self.task = UNASSIGNED
        self.service = UNASSIGNED
        self.idle = False
        self.recalls: dict[int, dict[int, tuple[int, int]]] = defaultdict(dict)
        self.recall_done: set[int] = set()
        self.service_hosts: dict[int, int] = {}

    def on_message(self, ctx: Context, m: Message) -> None:
        if m.epoch < self.epoch:
            return
        if m.epoch > self.epoch:
            self.epoch, self.heard, self.joined = m.epoch, {}, None
            self.idle, self.recalls, self.recall_done = False, defaultdict(dict), set()
            self.task = self.service = UNASSIGNED
        t = m.type
        if t in ("open", "recall"):
            self.service_hosts[m.src.index] = m.via
        if t == "open":
            s = m.src.index
            if s in self.services:
                if not self.heard:  # the wait runs from the first open of its own services
                    ctx.set_timer(self.params.open_wait, f"join:{m.epoch}")
                self.heard[s] = (m.fields["demand"], m.via)
                if self.joined is None and len(self.heard) == len(self.services):
                    self._join(ctx)
        elif t == "assign":
            self.task, self.service = m.fields["task"], m.src.index
        elif t in ("release", "dismiss"):
            self.task = self.service = UNASSIGNED
            self.idle = t == "release"
        elif t == "recall":
            self._recalled(ctx, m)

    def on_timer(self, ctx: Context, key: str) -> None:
        if key == f"join:{self.epoch}" and self.joined is None and self.heard:
            self._join(ctx)
        elif key.startswith(f"recall:{self.epoch}:"):
            self._rejoin(ctx, int(key.rpartition(":")[2]))

    def _join(self, ctx: Context) -> None:
        heard = sorted(self.heard)
        weights = [max(self.heard[s][0], 0) for s in heard]
        if sum(weights) > 0:
            s = self.rng.choices(heard, weights=weights)[0]
        else:  # no service of mine is in demand: register with the first, which keeps me spare
            s = heard[0]
        self.joined = s
        words = {f"mask{w}": (self.mask >> (32 * w)) & 0xFFFFFFFF for w in range(self.words)}
        ctx.send(self.heard[s][1], Message("join", self.address, Address(_S, s), self.epoch, words))

    def _recalled(self, ctx: Context, m: Message) -> None:
        """A recall (greedy re-admission): once it heard the recall of the pulse from each of
        its services, a released robot registers again: with a recalling service it offers
        (in proportion to the shortfalls), else with one of its services in proportion to the
        demands it heard at the setup, else with its first service."""
        p, s = m.fields["pulse"], m.src.index
        if s not in self.services or p in self.recall_done:
            return
        if not self.idle:  # registered when the recall came: this recall is not for it
            self.recall_done.add(p)
            return
        got = self.recalls[p]
        if not got and self.idle:  # some copies may be lost: it waits open_wait at most
            ctx.set_timer(self.params.open_wait, f"recall:{self.epoch}:{p}")
        got[s] = (m.fields["demand"], m.via)
        if len(got) == len(self.services):
            self._rejoin(ctx, p)

    def _rejoin(self, ctx: Context, p: int) -> None:
        got = self.recalls[p]
        if not self.idle or not got or p in self.recall_done:
            return
        self.recall_done.add(p)
        heard = sorted(got)
        weights = [max(got[v][0], 0) for v in heard]
        hosts = {v: got[v][1] for v in heard}
        if sum(weights) == 0:
            weights = [max(self.heard.get(v, (0, 0))[0], 0) for v in heard]
        v = self.rng.choices(heard, weights=weights)[0] if sum(weights) > 0 else heard[0]
        self.idle = False
        words = {f"mask{w}": (self.mask >> (32 * w)) & 0xFFFFFFFF for w in range(self.words)}
        ctx.send(hosts[v], Message("join", self.address, Address(_S, v), self.epoch, words))

    def report(self) -> dict[str, Any]:
        return {
            "robot": self.address.index,
            "task": self.task,
            "service": self.service,
            "epoch": self.epoch,
        }


class TaskAgent(Agent):
    """A task: knows its requirements and utility; demands its robots from each service it
    needs, and dismisses its robots when its rosters fall short."""

    def __init__(
        self, index: int, requirements: dict[int, int], utility: float, keeper: Keeper
    ) -> None:
        self.address = Address(_T, index)
        self.req = {s: c for s, c in requirements.items() if c > 0}
        self.utility, self.keeper = utility, keeper
        self.epoch = -1
        self.rosters: dict[int, list[int]] = {}
        self.dropped = False
        self.done = False

    def begin_epoch(self, ctx: Context, epoch: int) -> None:
        self.epoch, self.rosters, self.dropped, self.done = epoch, {}, False, False
        for s, c in sorted(self.req.items()):
            host = self.keeper.service_host(s)
            if host is not None:
                ctx.send(
                    host,
                    Message(
                        "demand",
                        self.address,
                        Address(_S, s),
                        epoch,
                        {"count": c, "utility": float(self.utility)},
                    ),
                )

    def on_message(self, ctx: Context, m: Message) -> None:
        if m.epoch != self.epoch:
            return
        if m.type == "drop":
            self.dropped = True
        elif m.type == "readmit":
            self.dropped = False
        elif m.type == "roster":
            self.rosters[m.src.index] = [r for (r,) in m.items]
            if set(self.rosters) >= set(self.req):
                short = any(len(self.rosters[s]) < c for s, c in self.req.items())
                if short:
                    for robots in self.rosters.values():
                        for r in robots:
                            ctx.send(
                                r, Message("dismiss", self.address, Address(_R, r), self.epoch)
                            )
                self.done = True


class GreedyDrop:
    """service-flow's greedy drop rules and re-admission (docs/service-flow.md, "Shortage and
    task selection"; the simulator's ``drop=cheapest|cover``, ``readmit``) as the service
    agents' pulses run them. Every decision is taken alike by every service from what all of
    them heard at the same pulse:

    * **drop phase** (a shortage, no excess, every robot registered): each short service sends
      every other service its ``candidate`` records for the pulse: ``cheapest``, its live task
      of least utility per missing slot (one record); ``cover``, its cheapest tasks covering
      its shortage (every record). Once every short service's candidates are in, each service
      drops what they name (``cheapest``: the one of least score over all, ties by task), the
      proposers tell the task ``drop``, and the pulses resume with the smaller demand (no
      ``withdraw`` is needed: every service heard which task went);
    * **release**: a service at height ``S`` releases its excess robots (``release``) and
      counts them as *released* (a robot it accounted for, no longer held);
    * **re-admission** (``readmit``, after a greedy drop, once the flow fills every service):
      every service sends its best task dropped there and not tried yet (highest utility), or
      nothing; the highest of all is tried: its services take its demand back, the proposers
      tell it ``readmit``, every height goes back to 0 and every service broadcasts
      ``recall(shortfall)``; every released robot registers again (with a recalling service it
      offers, in proportion to the shortfalls; otherwise with one of its services in proportion
      to the demands it heard at the setup). If the flow then cannot fill every service, the
      try fails and the task is dropped again (its first proposer tells it); the next dropped
      task is tried, until none is left.

    What differs from the simulator: the robots' draws come from their own generators, so the
    flow (and with it which services are short) can differ, and with it which task a greedy
    phase drops; the kept set is maximal either way. Every service broadcasts its recall
    (zero shortfall included), so that a released robot knows when it heard all of its
    services; and a released robot with no service in demand registers with its first one
    (the simulator leaves it idle), which keeps every robot accounted for.
    """

    S: int
    s: int
    epoch: int
    pulse: int
    h: int
    D: int
    records: dict[int, list[Any]]
    members: dict[int, int]
    view_h: list[int]
    keeper: Keeper
    mode: str

    def _greedy_init(self) -> None:
        self.cands: dict[int, dict[int, list[tuple[Any, ...]]]] = defaultdict(dict)
        self.dropped_here: set[int] = set()
        self.tried: set[int] = set()
        self.released: set[int] = set()
        self.trying = -1
        self.trying_from = -1
        self.greedy_phases = 0
        self.expect_c: set[int] = set()
        self.recall_fields: dict[str, Any] = {}

    @property
    def greedy(self) -> bool:
        return self.keeper.params.drop != "exact"

    def _candidates_out(self, ctx: Context, p: int, items: list[tuple[Any, ...]]) -> None:
        self.cands[p][self.s] = items
        for v in range(self.S):
            if v != self.s:
                self._to_service(ctx, v, "candidate", {"pulse": p}, items)  # type: ignore[attr-defined]

    def _drop_phase(self, ctx: Context, p: int, xs: list[int]) -> None:
        """A shortage: a failed try drops the task tried; otherwise the short services send
        their candidates."""
        if self.trying >= 0:
            task, first = self.trying, self.trying_from
            self.trying = -1
            self._forget(ctx, {task}, {task} if first == self.s else set())
            self._relabel(ctx, self.pulse + 1)  # type: ignore[attr-defined]
            return
        self.mode = "drop"
        self.greedy_phases += 1
        self.expect_c = {v for v in range(self.S) if xs[v] < 0}
        if self.s in self.expect_c:
            short = -xs[self.s]
            live = sorted((u / c, j, c) for j, (c, u, lv) in self.records.items() if lv and c > 0)
            if self.keeper.params.drop == "cheapest":
                items = [(j, x) for x, j, _ in live[:1]]
            else:
                items, got = [], 0
                for x, j, c in live:
                    items.append((j, x))
                    got += c
                    if got >= short:
                        break
            self._candidates_out(ctx, p, items)

    def _apply_drop(self, ctx: Context, p: int) -> None:
        got = self.cands.pop(p)
        if self.keeper.params.drop == "cheapest":
            props = [(x, j, v) for v, items in got.items() for j, x in items]
            if not props:
                self._relabel(ctx, p + 1)  # type: ignore[attr-defined]
                return
            _, worst, _ = min(props)
            out = {worst}
            mine = {worst} if any(j == worst for j, _ in got.get(self.s, [])) else set()
        else:
            out = {j for items in got.values() for j, _ in items}
            mine = {j for j, _ in got.get(self.s, [])}
        self._forget(ctx, out, mine)
        self.tried -= out  # dropped anew: worth one more try
        self._relabel(ctx, p + 1)  # type: ignore[attr-defined]

    def _forget(self, ctx: Context, tasks: set[int], told: set[int]) -> None:
        """Every service drops its live records of ``tasks``; it tells those in ``told`` (the
        ones it proposed) ``drop``, and they count as dropped here."""
        for j in sorted(tasks):
            rec = self.records.get(j)
            if rec is None or not rec[2]:
                continue
            rec[2] = False
            self.D -= rec[0]
            if j in told:
                self.dropped_here.add(j)
                host = self.keeper.task_host(j)
                if host is not None:
                    ctx.send(host, Message("drop", Address(_S, self.s), Address(_T, j), self.epoch))

    def _readmit_phase(self, ctx: Context, p: int) -> bool:
        """The flow filled every service: try the next dropped task (``False`` when the run
        may finish instead)."""
        if not (self.keeper.params.readmit and self.greedy_phases):
            return False
        self.trying = -1
        best = sorted(
            (-self.records[j][1], j)
            for j in self.dropped_here
            if j not in self.tried and not self.records[j][2]
        )
        self.mode = "readmit"
        self._candidates_out(ctx, p, [(j, -nu) for nu, j in best[:1]])
        return True

    def _apply_readmit(self, ctx: Context, p: int) -> None:
        got = self.cands.pop(p)
        props = sorted((-u, j, v) for v, items in got.items() for j, u in items)
        if not props:
            self._finish(ctx)  # type: ignore[attr-defined]
            return
        _, chosen, first = props[0]
        self.tried.add(chosen)
        self.trying, self.trying_from = chosen, first
        rec = self.records.get(chosen)
        if rec is not None and not rec[2]:
            rec[2] = True
            self.D += rec[0]
        if chosen in self.dropped_here:
            self.dropped_here.discard(chosen)
            host = self.keeper.task_host(chosen)
            if host is not None:
                ctx.send(
                    host, Message("readmit", Address(_S, self.s), Address(_T, chosen), self.epoch)
                )
        # a new flow problem: heights 0, valid once every released robot is back
        self.h = 0
        self.view_h = [0] * self.S
        self.released = set()
        prm = self.keeper.params
        if not self.keeper.multicast:  # over the reliable layer: wait for them again
            self.closed, self.last_join = False, ctx.now()
            ctx.set_timer(prm.join_window, f"{self.epoch}:window")
        fields = {"pulse": p, "demand": max(self.D - len(self.members), 0)}
        self.recall_fields = fields
        for k in range(1, prm.repeats):
            ctx.set_timer(k * prm.repeat_gap, f"{self.epoch}:recall")
        ctx.broadcast(
            Message("recall", Address(_S, self.s), Address(_R, (1 << 30) - 1), self.epoch, fields)
        )
        self._relabel(ctx, p + 1)  # type: ignore[attr-defined]

    def _release(self, ctx: Context, robots: list[int]) -> None:
        for r in robots:
            self.members.pop(r)
            self.released.add(r)
            ctx.send(r, Message("release", Address(_S, self.s), Address(_R, r), self.epoch))


class ServiceAgent(GreedyDrop, Agent):
    """A service agent: knows its type and only what it is sent; runs the flow pulses, takes
    part in the leader's selection (the leader is service 0) and staffs its tasks."""

    def __init__(self, index: int, keeper: Keeper, rng: random.Random) -> None:
        self.address = Address(_S, index)
        self.s, self.keeper, self.rng = index, keeper, rng
        self.S = keeper.placement.S
        self.words = (self.S + 31) // 32
        self.epoch = -1
        self.dirty = False
        self.phase = "idle"
        self.future: list[Message] = []
        self.pending_dead: set[int] = set()

    # -- epochs --------------------------------------------------------------------------
    def begin_epoch(self, ctx: Context, epoch: int) -> None:
        S = self.S
        self.epoch = epoch
        self.records: dict[int, list[Any]] = {}  # task -> [count, utility, live]
        self.members: dict[int, int] = {}  # robot -> service-set mask
        self.spares: dict[int, int] = {}
        self.D = 0
        self.h = 0
        self.pulse = 0
        self.view_h = [0] * S
        self.view_x = [0] * S
        self.status: dict[int, dict[int, dict[str, Any]]] = defaultdict(dict)
        self.last_status: dict[int, int] = {}
        self.latest: dict[int, dict[str, Any]] = {}
        self.quiet: dict[int, frozenset[int]] = {}
        self.got_handover: dict[int, set[int]] = defaultdict(set)
        self.census: dict[int, dict[str, list[Any]]] = defaultdict(dict)
        self.expect: set[int] = set()
        self.pool: list[int] = []
        self.excess = 0
        self.closed = False
        self.last_join = 0.0
        self.nudging = False
        self.mode = "setup"
        self.select_msg: Message | None = None
        self._greedy_init()
        self.phase = "setup"
        self.steps = self.stall_mark = 0
        if not self.keeper.multicast:  # robots can crash: a stall is watched
            ctx.set_timer(self.keeper.params.watch, f"{epoch}:stall")
        self._send_status(ctx, 0)
        future, self.future = self.future, []
        for m in future:
            if m.epoch == epoch:
                self.on_message(ctx, m)
            elif m.epoch > epoch:
                self.future.append(m)
        self._progress(ctx)

    def _peers(self) -> list[int]:
        return [v for v in range(self.S) if v != self.s]

    def _to_service(
        self,
        ctx: Context,
        v: int,
        type_: str,
        fields: dict[str, Any] | None = None,
        items: list[tuple[Any, ...]] | None = None,
    ) -> None:
        host = self.keeper.service_host(v)
        if host is not None:
            ctx.send(
                host,
                Message(type_, self.address, Address(_S, v), self.epoch, fields or {}, items or []),
            )

    def _send_status(self, ctx: Context, pulse: int) -> None:
        self.pulse = pulse
        held = len(self.members) + len(self.spares) + len(self.released)
        f = {
            "pulse": pulse,
            "height": self.h,
            "excess": self.excess,
            "held": held,
            "closed": self.closed,
        }
        if pulse == 0:
            # its own first status counts once the demands of the tasks hosted with it are
            # in: they wait in the host's local queue, which runs before its timers
            self.own0 = f
            ctx.set_timer(0.0, f"{self.epoch}:self0")
        else:
            self.status[pulse][self.s] = f
            if self.s in self.quiet.get(pulse, ()):
                return
        if pulse > 0 or self.keeper.multicast:
            # one transmission to all services, in order with the unicasts to each of their
            # robots, so that a status follows the demands of the tasks hosted with its sender
            # (over the reliable layer, reliable too: the robots hosting them acknowledge it,
            # but in a stream of its own, so pulse 0 goes there by unicast)
            hosts = {self.keeper.service_host(v) for v in self._peers()}
            ctx.multicast(
                Message("status", self.address, Address(_S, (1 << 30) - 1), self.epoch, f),
                sorted(h for h in hosts if h is not None),
            )
            return
        for v in self._peers():
            self._to_service(ctx, v, "status", f)

    # -- reactions -----------------------------------------------------------------------
    def on_message(self, ctx: Context, m: Message) -> None:
        if m.type == "restart":
            self.keeper.learn(ctx, {h for (h,) in m.items})
            return
        if m.epoch < self.epoch:
            return
        if m.epoch > self.epoch:
            self.future.append(m)
            return
        t = m.type
        if t == "demand":
            rec = self.records.get(m.src.index)
            if rec is None:
                self.records[m.src.index] = [m.fields["count"], m.fields["utility"], True]
        elif t == "join":
            self.last_join = ctx.now()
            self.members[m.src.index] = _mask(m.fields)
            self.spares.pop(m.src.index, None)
            self.released.discard(m.src.index)
            self._changed(ctx)
        elif t == "status":
            v = m.src.index
            if v == self.s:
                return
            self.status[m.fields["pulse"]][v] = m.fields
            self.last_status[v] = m.fields["pulse"]
        elif t == "handover":
            v = m.src.index
            self.got_handover[m.fields["pulse"]].add(v)
            for item in m.items:
                self.members[item[0]] = _mask_items(item[1:])
            if m.items:
                self._changed(ctx)
        elif t in ("census", "census-robots"):
            self.census[m.src.index][t] = m.items
        elif t == "select":
            self.select_msg = m
        elif t == "candidate":
            self.cands[m.fields["pulse"]][m.src.index] = m.items
        self._progress(ctx)

    def on_timer(self, ctx: Context, key: str) -> None:
        ep, _, what = key.partition(":")
        if what == "collect":  # news of silent robots holds in any epoch (one timer at a time)
            dead, self.pending_dead = self.pending_dead, set()
            self.keeper.learn(ctx, dead)
            self._progress(ctx)
            return
        if int(ep) != self.epoch:
            return
        if what == "stall":
            self._watch_stall(ctx)
            return
        if what == "self0":
            self.status[0][self.s] = self.own0
        elif what == "window":
            left = self.last_join + self.keeper.params.join_window - ctx.now()
            if left > 0:  # registrations still arrive: the window stays open
                ctx.set_timer(left, f"{self.epoch}:window")
                return
            self.closed = True
            if self.mode == "wait":
                self._next_pulse(ctx)
        elif what == "nudge":
            self.nudging = False
            if self.mode == "wait":
                self._next_pulse(ctx)
        elif what.startswith("open"):
            self._broadcast_open(ctx)
        elif what == "recall":  # a repeated copy (over the reliable layer)
            ctx.broadcast(
                Message(
                    "recall",
                    self.address,
                    Address(_R, (1 << 30) - 1),
                    self.epoch,
                    self.recall_fields,
                )
            )
        self._progress(ctx)

    def on_peer_down(self, ctx: Context, host: int) -> None:
        if host in self.keeper.dead:
            return
        if not self.pending_dead:
            ctx.set_timer(self.keeper.params.collect, f"{self.epoch}:collect")
        self.pending_dead.add(host)

    def _changed(self, ctx: Context) -> None:
        self.dirty = True
        if self.mode == "wait" and not self.nudging:
            self.nudging = True
            ctx.set_timer(self.keeper.params.nudge, f"{self.epoch}:nudge")

    # -- the pulses ----------------------------------------------------------------------
    def _have_all(self, pulse: int) -> bool:
        got = self.status.get(pulse, {})
        quiet = self.quiet.get(pulse, ())
        return all(v in got or v in quiet for v in range(self.S))

    def _progress(self, ctx: Context) -> None:
        for _ in range(4 * self.S + 8):
            if not self._advance(ctx):
                return
            self.steps += 1

    def _watch_stall(self, ctx: Context) -> None:
        """No step for ``watch`` seconds: a peer it waits for may have crashed after every
        frame to it was acknowledged, so that no resend would find it silent; a probe to
        every other service host (acknowledged by its reliable layer) does."""
        if self.phase == "done":
            return
        if self.steps == self.stall_mark:
            hosts = {self.keeper.service_host(v) for v in self._peers()}
            for h in sorted(h for h in hosts if h is not None and h != ctx.host):
                ctx.send(h, Message("probe", self.address, _KEEPER, self.epoch))
        self.stall_mark = self.steps
        ctx.set_timer(self.keeper.params.watch, f"{self.epoch}:stall")

    def _advance(self, ctx: Context) -> bool:
        mode, p = self.mode, self.pulse
        if mode == "setup" and self._have_all(0):
            self.D = sum(c for c, _, live in self.records.values() if live)
            self._broadcast_open(ctx, first=True)
            self.last_join = ctx.now()
            if not self.keeper.multicast:
                # robots can crash only off the perfect transport: there, stop waiting for
                # registrations after a quiet window
                ctx.set_timer(self.keeper.params.join_window, f"{self.epoch}:window")
                self._relabel(ctx, 1)
            else:  # no status before registrations arrive (or a peer's says they did)
                self.mode = "wait"
            return True
        if mode == "flow" and self._have_all(p):
            self._decide(ctx, p)
            return True
        if mode == "drop" and set(self.cands.get(p, {})) >= self.expect_c:
            self._apply_drop(ctx, p)
            return True
        if mode == "readmit" and len(self.cands.get(p, {})) == self.S:
            self._apply_readmit(ctx, p)
            return True
        if mode == "push" and self._pushed_to(p):
            self._relabel(ctx, p + 1)
            return True
        if mode == "wait" and self.status.get(p + 1):
            self._relabel(ctx, p + 1)
            return True
        if (
            mode == "census"
            and self.s == 0
            and len(self.census) == self.S - 1
            and all(len(c) == 2 for c in self.census.values())
        ):
            self._select(ctx)
            return True
        if mode == "census" and self.select_msg is not None:
            m, self.select_msg = self.select_msg, None
            self._apply_select(ctx, {t for (t,) in m.items}, bool(m.fields["final"]))
            return True
        return False

    def _broadcast_open(self, ctx: Context, first: bool = False) -> None:
        ctx.broadcast(
            Message(
                "open", self.address, Address(_R, (1 << 30) - 1), self.epoch, {"demand": self.D}
            )
        )
        prm = self.keeper.params
        if first and prm.repeats > 1:
            for k in range(1, prm.repeats):
                ctx.set_timer(k * prm.repeat_gap, f"{self.epoch}:open{k}")

    def _relabel(self, ctx: Context, pulse: int) -> None:
        S = self.S
        excess = len(self.members) - self.D
        cnt = [0] * S
        for mask in self.members.values():
            for v in range(S):
                if mask >> v & 1 and v != self.s:
                    cnt[v] += 1
        if excess > 0 and self.h < S:
            adm = any(cnt[v] and self.view_h[v] == self.h - 1 for v in range(S))
            if not adm:
                reach = [self.view_h[v] for v in range(S) if cnt[v]]
                self.h = min(min(reach) + 1, S) if reach else S
        if excess > 0 and self.h >= S:  # no residual path to a short service: kept spare
            self.h = S
            out = self.rng.sample(sorted(self.members), excess)
            if self.greedy:  # the greedy rules release them (a recall brings them back)
                self._release(ctx, out)
            for r in out if not self.greedy else ():
                self.spares[r] = self.members.pop(r)
            excess = 0
        self.excess = excess
        self.dirty = False
        self.pool = sorted(self.members)
        self.mode = "flow"
        self._send_status(ctx, pulse)

    def _decide(self, ctx: Context, p: int) -> None:
        st = self.status[p]
        for v in self.quiet.pop(p, ()):
            st[v] = {**self.latest[v], "pulse": p}
        self.latest.update(st)
        for v, f in st.items():
            self.view_h[v], self.view_x[v] = f["height"], f["excess"]
        xs = [st[v]["excess"] for v in range(self.S)]
        held = sum(st[v]["held"] for v in range(self.S))
        joined = held >= self.keeper.n_live() or all(st[v]["closed"] for v in range(self.S))
        if any(x > 0 for x in xs):
            if joined and self.keeper.multicast:
                self.quiet[p + 1] = self._unchanged()
            self._push(ctx, p)
        elif not joined:
            self.mode = "wait"
            if self.status.get(p + 1) or (self.closed and not st[self.s]["closed"]):
                self._relabel(ctx, p + 1)
            elif self.dirty and not self.nudging:
                self.nudging = True
                ctx.set_timer(self.keeper.params.nudge, f"{self.epoch}:nudge")
        elif any(x < 0 for x in xs):
            if self.greedy:
                self._drop_phase(ctx, p, xs)
            else:
                self._census(ctx)
        elif not (self.greedy and self._readmit_phase(ctx, p)):
            self._finish(ctx)

    def _pushed_to(self, p: int) -> bool:
        """Every service expected to push here in pulse ``p`` did (its handover, or on the
        lossless protocol its next status, arrived)."""
        got = self.got_handover[p]
        if self.keeper.multicast:
            nxt = self.status.get(p + 1, {})
            return all(u in got or u in nxt for u in self.expect)
        return got >= self.expect

    def _unchanged(self) -> frozenset[int]:
        """The services whose next status every service knows to be the same: once every
        robot registered, on the lossless protocol, only a service with excess (it pushes,
        relabels or sets robots aside) or one level below one (it may receive robots) can
        change; the others send no status, and every service reads their last one."""
        S, h, x = self.S, self.view_h, self.view_x
        active = [u for u in range(S) if x[u] > 0]
        below = {h[u] - 1 for u in active if h[u] < S}
        return frozenset(v for v in range(S) if x[v] <= 0 and h[v] not in below)

    def _push(self, ctx: Context, p: int) -> None:
        S, h = self.S, self.h
        self.expect = {
            u
            for u in self._peers()
            if self.view_x[u] > 0 and self.view_h[u] < S and self.view_h[u] == h + 1
        }
        self.mode = "push"
        if not (self.excess > 0 and h < S):
            return
        below = [v for v in self._peers() if self.view_h[v] == h - 1]
        targets = sorted(below, key=lambda v: (self.view_x[v], v))
        pool = list(self.pool)
        self.rng.shuffle(pool)
        taken: set[int] = set()
        left = self.excess
        for v in targets:
            recs = []
            if left > 0:
                for r in pool:
                    if r not in taken and r in self.members and self.members[r] >> v & 1:
                        taken.add(r)
                        recs.append((r, *_split(self.members.pop(r), self.words)))
                        left -= 1
                        if left == 0:
                            break
            if recs or not self.keeper.multicast:
                # on the lossless protocol, no empty handover: the sender's next status,
                # which follows any handover on the link, says there is none
                self._to_service(ctx, v, "handover", {"pulse": p}, recs)

    # -- shortage: the leader's exact selection ------------------------------------------
    def _census_items(self) -> tuple[list[tuple[Any, ...]], list[tuple[Any, ...]]]:
        recs = [(j, c, float(u), bool(live)) for j, (c, u, live) in sorted(self.records.items())]
        groups: dict[int, int] = defaultdict(int)
        for mask in (*self.members.values(), *self.spares.values()):
            groups[mask] += 1
        robots = [(*_split(mask, self.words), k) for mask, k in sorted(groups.items())]
        return recs, robots

    def _census(self, ctx: Context) -> None:
        self.mode = "census"
        if self.s != 0:
            recs, robots = self._census_items()
            self._to_service(ctx, 0, "census", items=recs)
            self._to_service(ctx, 0, "census-robots", items=robots)

    def _select(self, ctx: Context) -> None:
        import numpy as np

        from coalform.optimum.selection import selection_program

        S = self.S
        recs, robots = self._census_items()
        all_recs = [(self.s, r) for r in recs]
        all_robots = list(robots)
        for v, c in self.census.items():
            all_recs += [(v, r) for r in c["census"]]
            all_robots += list(c["census-robots"])
        self.census = defaultdict(dict)
        tasks = sorted({r[0] for _, r in all_recs})
        pos = {j: k for k, j in enumerate(tasks)}
        req = np.zeros((len(tasks), S), dtype=np.int64)
        util = np.zeros(len(tasks))
        live = np.ones(len(tasks), dtype=bool)
        for v, (j, c, u, lv) in all_recs:
            req[pos[j], v] = c
            util[pos[j]] = u
            live[pos[j]] &= bool(lv)
        groups: dict[int, int] = defaultdict(int)
        for rec in all_robots:
            groups[_mask_items(rec[:-1])] += int(rec[-1])
        masks = sorted(groups)
        types = np.array([[bool(mk >> v & 1) for v in range(S)] for mk in masks], dtype=bool)
        counts = np.array([groups[mk] for mk in masks], dtype=np.int64)
        keep = None
        if len(tasks) and len(masks):
            keep, _, _, _ = selection_program(
                types.reshape(len(masks), S),
                counts,
                req,
                util,
                time_limit=self.keeper.params.select_time,
                node_limit=self.keeper.params.select_nodes,
            )
        elif len(tasks):
            keep = np.zeros(len(tasks), dtype=bool)
        final = keep is None or bool(np.array_equal(keep, live))
        kept = live if keep is None else keep
        out = [(tasks[k],) for k in range(len(tasks)) if not kept[k]]
        for v in self._peers():
            self._to_service(ctx, v, "select", {"final": final}, out)
        if not final:
            for k, j in enumerate(tasks):
                if bool(kept[k]) != bool(live[k]):
                    host = self.keeper.task_host(j)
                    if host is not None:
                        ctx.send(
                            host,
                            Message(
                                "drop" if live[k] else "readmit",
                                self.address,
                                Address(_T, j),
                                self.epoch,
                            ),
                        )
        self._apply_select(ctx, {t for (t,) in out}, final)

    def _apply_select(self, ctx: Context, out: set[int], final: bool) -> None:
        if final:
            self._finish(ctx)
            return
        for j, rec in self.records.items():
            rec[2] = j not in out
        self.D = sum(c for c, _, live in self.records.values() if live)
        self.members.update(self.spares)
        self.spares = {}
        self.h = 0
        self.view_h = [0] * self.S
        self._relabel(ctx, self.pulse + 1)

    def _next_pulse(self, ctx: Context) -> None:
        self._relabel(ctx, self.pulse + 1)

    # -- finish --------------------------------------------------------------------------
    def _finish(self, ctx: Context) -> None:
        self.mode = self.phase = "done"
        avail = sorted(self.members)
        self.rng.shuffle(avail)
        k = 0
        for j, (c, _, live) in sorted(self.records.items()):
            if not live:
                continue
            staff: list[int] = []
            if len(avail) - k >= c:
                staff = avail[k : k + c]
                k += c
            for r in staff:
                ctx.send(
                    r, Message("assign", self.address, Address(_R, r), self.epoch, {"task": j})
                )
            host = self.keeper.task_host(j)
            if host is not None:
                ctx.send(
                    host,
                    Message(
                        "roster",
                        self.address,
                        Address(_T, j),
                        self.epoch,
                        items=[(r,) for r in staff],
                    ),
                )
        for r in avail[k:]:
            ctx.send(r, Message("release", self.address, Address(_R, r), self.epoch))

    def report(self) -> dict[str, Any]:
        out = {"service": self.s, "epoch": self.epoch, "phase": self.phase}
        if self.phase != "idle":
            p = self.pulse
            out["debug"] = {
                "mode": self.mode,
                "pulse": p,
                "have": sorted(self.status.get(p, {})),
                "expect": sorted(self.expect),
                "got": sorted(self.got_handover.get(p, set())),
            }
        return out


def _mask(fields: dict[str, Any]) -> int:
    out, w = 0, 0
    while f"mask{w}" in fields:
        out |= int(fields[f"mask{w}"]) << (32 * w)
        w += 1
    return out


def _mask_items(words: Sequence[int]) -> int:
    out = 0
    for w, v in enumerate(words):
        out |= int(v) << (32 * w)
    return out


def _split(mask: int, words: int) -> tuple[int, ...]:
    return tuple((mask >> (32 * w)) & 0xFFFFFFFF for w in range(words))


@dataclass
class Keeper(Agent):
    """A robot's steward of the task and service agents it hosts (or may host): it knows the
    placement, the robots known silent and the definitions of the tasks it keeps copies of;
    on news of a silent robot it re-hosts and starts the new epoch. It receives what arrives
    for agents not hosted here yet."""

    host: int
    placement: Placement
    tasks: dict[int, tuple[dict[int, int], float]]
    params: SwarmParams
    spawn: Callable[[Agent], Context]
    seed: int
    multicast: bool = False
    dead: set[int] = field(default_factory=set)
    hosted: dict[Address, Agent] = field(default_factory=dict)
    held: dict[Address, list[Message]] = field(default_factory=lambda: defaultdict(list))

    def __post_init__(self) -> None:
        self.address = Address(_S, (1 << 30) - 2)

    def n_live(self) -> int:
        return self.placement.n_robots - len(self.dead)

    def epoch(self) -> int:
        """The epoch this keeper is in: the number of robots it knows silent (plus the
        offset of a takeover, so that it follows every epoch the robots have seen)."""
        return len(self.dead) + self.offset

    def take_over(self, ctx: Context, dead: set[int], at_least: int) -> None:
        """A reserve robot's takeover: robots ``dead`` are silent, and the new epoch is at
        least ``at_least`` (newer than its robot's)."""
        new = dead - self.dead - {self.host}
        self.offset = max(self.offset, at_least - len(self.dead | new))
        self.learn(ctx, dead)

    def service_host(self, s: int) -> int | None:
        return self.placement.service_host(s, self.dead)

    def task_host(self, j: int) -> int | None:
        return self.placement.task_host(j, self.dead)

    def on_start(self, ctx: Context) -> None:
        self.ctx = ctx
        self._apply(ctx)

    def on_message(self, ctx: Context, m: Message) -> None:
        if m.type == "restart":
            self.learn(ctx, {h for (h,) in m.items})
        elif m.type == "probe":
            return  # its acknowledgement, by the reliable layer, is the answer
        elif m.dst.kind in (_S, _T):
            self.held[m.dst].append(m)

    def learn(self, ctx: Context, dead: set[int]) -> None:
        """Robots ``dead`` are silent: tell every service (once per news), re-host, restart."""
        new = dead - self.dead - {self.host}
        if not new:
            return
        self.dead |= new
        items = [(h,) for h in sorted(self.dead)]
        for v in range(self.placement.S):
            host = self.service_host(v)
            if host is not None:
                self.ctx.send(
                    host,
                    Message("restart", self.address, Address(_S, v), self.epoch(), items=items),
                )
        self._apply(self.ctx)

    def _apply(self, ctx: Context) -> None:
        epoch = self.epoch()
        S = self.placement.S
        mine_t = [j for j in sorted(self.tasks) if self.task_host(j) == self.host]
        mine_s = [s for s in range(S) if self.service_host(s) == self.host]
        started = []
        for j in mine_t:
            a = Address(_T, j)
            if a not in self.hosted:
                req, util = self.tasks[j]
                self.hosted[a] = TaskAgent(j, req, util, self)
                self.contexts[a] = self.spawn(self.hosted[a])
            started.append(a)
        for s in mine_s:
            a = Address(_S, s)
            if a not in self.hosted:
                rng = random.Random(self.seed * 1_000_003 + 7919 * s + 1)
                self.hosted[a] = ServiceAgent(s, self, rng)
                self.contexts[a] = self.spawn(self.hosted[a])
            started.append(a)
        for a in started:
            agent = self.hosted[a]
            actx = self.contexts[a]
            agent.begin_epoch(actx, epoch)  # type: ignore[attr-defined]
            for m in self.held.pop(a, []):
                agent.on_message(actx, m)

    contexts: dict[Address, Context] = field(default_factory=dict)
    offset: int = 0


_KEEPER = Address(_S, (1 << 30) - 2)


class Warden(Agent):
    """A reserve robot's watch over the service hosts (only over the reliable layer): when
    every robot hosting service agents is silent, no service agent is left to detect it, so
    the robots of the reserve do.

    It reads its own robot's view (:class:`RobotAgent`: the robots the service agents were
    last heard from, in the open broadcasts, and the newest epoch) and probes every ``watch``
    seconds the current host of the leader (service 0) and, for ``reserve[k]`` with
    ``k > 0``, the reserve robot before it. A ``probe`` is acknowledged by the receiving
    host's reliable layer, so only a silent robot leaves it unacknowledged, and the layer
    reports that robot down. While any
    service agent lives, the service agents find a silent leader themselves and restart, and
    the robot hears the new epoch's open broadcasts from the new hosts; so only when no new
    epoch came within ``3 watch`` seconds of the leader's silence does the warden probe every
    other service host (and the reserve robots before it). When all of them are silent, its
    keeper takes every service agent over (with their task agents) and starts the next
    epoch, as a service agent does on news of a silent peer. The rule for who takes over is
    the simulator's (the lowest live declarer takes every silent service, one robot for all
    of them): here the declarers are the reserve robots, in their fixed order."""

    def __init__(self, host: int, keeper: Keeper, robot: RobotAgent) -> None:
        self.address = Address(_T, (1 << 30) - 3)
        self.host, self.keeper, self.robot = host, keeper, robot
        place = keeper.placement
        self.before = place.reserve[: place.reserve.index(host)]
        self.silent: dict[int, float] = {}
        self.took_over = False

    def on_start(self, ctx: Context) -> None:
        ctx.set_timer(0.0, "probe")

    def _hosts(self) -> list[int]:
        """Where the service agents were last heard from (the placement before any open)."""
        place, seen = self.keeper.placement, self.robot.service_hosts
        return [seen.get(v, place.primary[v]) for v in range(place.S)]

    def _targets(self, now: float) -> list[int]:
        hosts = self._hosts()
        out = [hosts[0], *self.before[-1:]]
        lead = self.silent.get(hosts[0])
        if lead is not None and now - lead >= 3 * self.keeper.params.watch:
            out = [*hosts, *self.before]  # no restart followed: is any service left?
        return [h for h in dict.fromkeys(out) if h not in self.silent]

    def _probe(self, ctx: Context) -> None:
        for h in self._targets(ctx.now()):
            ctx.send(h, Message("probe", self.address, _KEEPER, self.keeper.epoch()))

    def on_timer(self, ctx: Context, key: str) -> None:
        if key != "probe" or self.took_over:
            return
        self._probe(ctx)
        ctx.set_timer(self.keeper.params.watch, "probe")

    def on_peer_down(self, ctx: Context, host: int) -> None:
        if self.took_over or host in self.silent:
            return
        self.silent[host] = ctx.now()
        if set(self._hosts()) | set(self.before) <= set(self.silent):
            self.took_over = True
            place = self.keeper.placement
            # every primary host counts as silent: the services left those not current
            dead = set(self.silent) | set(place.primary) | set(self.before)
            self.keeper.take_over(ctx, dead, self.robot.epoch + 1)
