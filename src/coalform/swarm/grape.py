"""GRAPE (docs/grape.md) as independent robot agents: each robot holds its belief about the
partition, an evolution number and a time stamp; it moves on a strict improvement, broadcasts
its state when it moves, and adopts a state it hears when that state's ``(evolution, stamp)``
beats its own (the distributed mutex), then decides again.

The simulator's robots broadcast every round and decide in lock step; here a robot speaks only
when it moves (on the complete network every robot hears every broadcast, so nothing else is
needed) and decides whenever it adopts, so the order of moves, and with it the Nash-stable
partition reached, can differ from the simulator's on the same seed.
"""

from __future__ import annotations

import math
import random
from collections.abc import Sequence
from typing import Any

from coalform.swarm.agent import Address, Agent, Context, Kind, Message

__all__ = ["GrapeRobot"]

VOID = -1
_ALL = Address(Kind.ROBOT, (1 << 30) - 1)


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

    @property
    def task(self) -> int:
        return self.belief[self.i]

    @property
    def service(self) -> int:
        return 0 if self.task != VOID else VOID

    def on_start(self, ctx: Context) -> None:
        self._decide(ctx)

    def on_message(self, ctx: Context, m: Message) -> None:
        if m.type != "grape_state" or m.src.index == self.i:
            return
        if (m.fields["evolution"], m.fields["stamp"]) <= (self.evolution, self.stamp):
            return
        self.evolution, self.stamp = m.fields["evolution"], m.fields["stamp"]
        self.belief = [t for (t,) in m.items]
        counts = [0] * len(self.tasks)
        for t in self.belief:
            if t != VOID:
                counts[t] += 1
        self.counts = counts
        self._decide(ctx)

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
        self.evolution += 1
        self.stamp = self.rng.random()
        self.moves += 1
        ctx.broadcast(
            Message(
                "grape_state",
                self.address,
                _ALL,
                0,
                {"evolution": self.evolution, "stamp": self.stamp},
                [(t,) for t in self.belief],
            )
        )

    def report(self) -> dict[str, Any]:
        return {"robot": self.i, "task": self.task, "service": self.service}
