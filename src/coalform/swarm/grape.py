"""GRAPE (docs/grape.md) as independent robot agents: each robot holds its belief about the
partition, an evolution number and a time stamp; it moves on a strict improvement, broadcasts
its state when it moves, and adopts a state it hears when that state's ``(evolution, stamp)``
beats its own (the distributed mutex), then decides again.

The simulator's robots broadcast every round and decide in lock step; here a robot speaks only
when it moves (on the complete network every robot hears every broadcast, so nothing else is
needed) and decides whenever it adopts, so the order of moves, and with it the Nash-stable
partition reached, can differ from the simulator's on the same seed.

Off the perfect transport (:class:`Watch` given: loss, crashes), what the simulator's
``recovery="timeout"`` does, per agent and on wall-clock timers:

* **loss**: the simulator's robots re-broadcast their state every round, so a lost state is
  only late. Here a robot re-broadcasts its newest state ``repeats - 1`` more times,
  ``repeat_gap`` seconds apart, after each change; and when a robot speaks from a state older
  than the newest, the next robot after it that knows the newer one sends it (a stale robot
  that moved on a stale belief learns the newer partition, finds its move overridden and
  decides again, as the mutex wants);
* **silence**: a robot presumes failed a robot that stays silent. The swarm's silence is the
  reliable layer's: once its state has not changed for ``probe_delay`` seconds, a robot sends
  every other robot a ``probe``, acknowledged by that robot's host; when a probe stays
  unacknowledged past every retry, the layer reports the robot down and the prober moves it
  to the void in its own belief, as a move (new evolution number and stamp), so the mutex
  spreads it and the others re-decide. A robot keeps the robots it presumed failed void in
  every belief it adopts (re-voiding them, again as a move), so presumptions made by
  different robots all reach the partition;
* **the stop**: the simulator's stop is its global check (every robot satisfied, none moved,
  and ``timeout + 1`` quiet rounds once a silence was seen). The launcher's is: every robot
  ``settled`` (it probed everyone since its last change), no frame unacknowledged, and quiet.
  A robot that crashes after every robot settled stays in the partition, as one that crashes
  within the simulator's last ``timeout`` rounds does.
"""

from __future__ import annotations

import math
import random
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from coalform.swarm.agent import Address, Agent, Context, Kind, Message

__all__ = ["GrapeRobot", "Watch"]

VOID = -1
_ALL = Address(Kind.ROBOT, (1 << 30) - 1)


@dataclass(frozen=True)
class Watch:
    """GRAPE's wall-clock recovery settings off the perfect transport: copies of each new
    state (``repeats``, ``repeat_gap`` seconds apart) and the delay of the probe round after a
    change."""

    repeats: int = 3
    repeat_gap: float = 0.1
    probe_delay: float = 0.2


def _reward(u: float, size: float, c: float, reward: str) -> float:
    if reward == "equal-share":
        return u / size * math.exp(1.0 - c / size)
    return u * (c / size) * math.exp(1.0 - c / size) - u * ((c - 1.0) / size) * math.exp(
        1.0 - (c - 1.0) / size
    )


class GrapeRobot(Agent):
    """A GRAPE robot: knows the mission's tasks (utility, required size), as GRAPE's robots
    do, and the number of robots; everything about the others arrives in broadcasts."""

    def __init__(
        self,
        index: int,
        n_robots: int,
        tasks: Sequence[tuple[float, int]],
        rng: random.Random,
        *,
        reward: str = "equal-share",
        join: str = "any",
        tolerance: float = 1e-9,
        watch: Watch | None = None,
    ) -> None:
        self.address = Address(Kind.ROBOT, index)
        self.i = index
        self.tasks = [(float(u), float(k)) for u, k in tasks]
        self.rng, self.reward, self.join, self.tol = rng, reward, join, tolerance
        self.belief = [VOID] * n_robots
        self.counts = [0] * len(self.tasks)
        self.evolution = 0
        self.stamp = rng.random()
        self.moves = 0
        self.watch = watch
        self.gone: set[int] = set()
        self.answered: dict[int, int] = {}
        self.probed = -1
        self.probe_due = False
        self.last_change = 0.0
        self.version = 0  # local count of changes (moves, adoptions, presumptions)

    @property
    def task(self) -> int:
        return self.belief[self.i]

    @property
    def service(self) -> int:
        return 0 if self.task != VOID else VOID

    @property
    def settled(self) -> bool:
        """Off the perfect transport: it probed every robot since its last change."""
        return self.watch is None or self.probed == self.version

    def on_start(self, ctx: Context) -> None:
        self._changed(ctx)
        self._decide(ctx)

    def on_message(self, ctx: Context, m: Message) -> None:
        if m.type != "grape_state" or m.src.index == self.i:
            return
        theirs = (m.fields["evolution"], m.fields["stamp"])
        if theirs <= (self.evolution, self.stamp):
            if self.watch is not None and theirs < (self.evolution, self.stamp):
                self._answer(ctx, m.src.index)
            return
        self.evolution, self.stamp = theirs
        self.belief = [t for (t,) in m.items]
        stale = [g for g in self.gone if self.belief[g] != VOID]
        for g in stale:
            self.belief[g] = VOID
        self._count()
        self._changed(ctx)
        if stale:  # a robot it presumed failed is back in the adopted belief: void again
            self._new_state(ctx)
        self._decide(ctx)

    def on_timer(self, ctx: Context, key: str) -> None:
        kind, _, arg = key.partition(":")
        if kind == "repeat" and int(arg) == self.evolution:
            ctx.broadcast(self._state(_ALL))
        elif kind == "probe":
            left = self.last_change + self.watch.probe_delay - ctx.now() if self.watch else 0.0
            if left > 0:  # changes still arrive: the round waits for them to stop
                ctx.set_timer(left, "probe")
                return
            self.probe_due = False
            for h in range(len(self.belief)):
                if h != self.i and h not in self.gone:
                    ctx.send(h, Message("probe", self.address, Address(Kind.ROBOT, h)))
            self.probed = self.version

    def on_peer_down(self, ctx: Context, host: int) -> None:
        """Robot ``host`` stayed silent past every retry: presumed failed, moved to the void
        (a move, spread by the mutex), then this robot decides again."""
        if self.watch is None or host == self.i or host in self.gone:
            return
        self.gone.add(host)
        if self.belief[host] != VOID:
            self.belief = list(self.belief)
            self.belief[host] = VOID
            self._count()
            self._changed(ctx)
            self._new_state(ctx)
        self._decide(ctx)

    def _count(self) -> None:
        counts = [0] * len(self.tasks)
        for t in self.belief:
            if t != VOID:
                counts[t] += 1
        self.counts = counts

    def _changed(self, ctx: Context) -> None:
        """Something changed: a probe round follows (debounced), off the perfect transport."""
        self.version += 1
        self.last_change = ctx.now()
        if self.watch is not None and not self.probe_due:
            self.probe_due = True
            ctx.set_timer(self.watch.probe_delay, "probe")

    def _state(self, dst: Address) -> Message:
        fields = {"evolution": self.evolution, "stamp": self.stamp}
        return Message("grape_state", self.address, dst, 0, fields, [(t,) for t in self.belief])

    def _answer(self, ctx: Context, robot: int) -> None:
        """A robot spoke from an older state: the next live robot after it (in index order,
        as this robot knows them) sends it this one, once per state."""
        n = len(self.belief)
        nxt = next((h for h in ((robot + k) % n for k in range(1, n)) if h not in self.gone), None)
        if nxt != self.i or self.answered.get(robot) == self.evolution or robot in self.gone:
            return
        self.answered[robot] = self.evolution
        ctx.send(robot, self._state(Address(Kind.ROBOT, robot)))

    def _new_state(self, ctx: Context) -> None:
        """A new state of its own: evolution number up, a new stamp, broadcast (with its
        repeats off the perfect transport)."""
        self.evolution += 1
        self.stamp = self.rng.random()
        ctx.broadcast(self._state(_ALL))
        w = self.watch
        if w is not None:
            for k in range(1, w.repeats):
                ctx.set_timer(k * w.repeat_gap, f"repeat:{self.evolution}")

    def _choice(self) -> int:
        o, cnt, rw = self.task, self.counts, self.reward
        cur = 0.0 if o == VOID else _reward(*self.tasks[o], cnt[o], rw)
        best_v, best_j = -math.inf, VOID
        for j, (u, k) in enumerate(self.tasks):
            if j == o or (self.join == "open" and cnt[j] >= k):
                continue
            v = _reward(u, k, cnt[j] + 1.0, rw)
            if v > best_v:
                best_v, best_j = v, j
        if o != VOID and best_v < 0.0:
            best_v, best_j = 0.0, VOID
        gain = best_v - cur
        if math.isfinite(best_v) and gain > self.tol * max(1.0, abs(cur)):
            return best_j
        return o

    def _decide(self, ctx: Context) -> None:
        j = self._choice()
        if j == self.task:
            return
        o = self.task
        if o != VOID:
            self.counts[o] -= 1
        if j != VOID:
            self.counts[j] += 1
        self.belief = list(self.belief)
        self.belief[self.i] = j
        self.moves += 1
        self._changed(ctx)
        self._new_state(ctx)

    def report(self) -> dict[str, Any]:
        return {
            "robot": self.i,
            "task": self.task,
            "service": self.service,
            "settled": self.settled,
        }
