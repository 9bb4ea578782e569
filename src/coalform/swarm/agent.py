"""The per-agent protocol API: an agent owns its state and reacts to its start, to messages and
to timers; it acts only through its :class:`Context` (send, broadcast, timers, its own clock).

There is no global clock, no barrier and no memory shared between agents: a context gives an
agent its host's monotonic clock and a way to send, nothing else. Agents live on *hosts*
(robots, addressed by the robot's position in the problem); a task or service agent is hosted
on a robot, as in the simulator.
"""

from __future__ import annotations

import enum
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Any, Protocol

__all__ = ["Address", "Agent", "Context", "Kind", "Message"]


class Kind(enum.IntEnum):
    """The kinds of agent (the top two bits of an address on the wire)."""

    ROBOT = 0
    TASK = 1
    SERVICE = 2


@dataclass(frozen=True, slots=True, order=True)
class Address:
    """An agent: its kind and its index among the agents of that kind."""

    kind: Kind
    index: int

    def __str__(self) -> str:
        return f"{self.kind.name.lower()}/{self.index}"


@dataclass(slots=True)
class Message:
    """One protocol message: its type name (a key of the wire catalogue), sender, receiver, the
    epoch it belongs to, its fixed fields and its records (tuples in the type's item order)."""

    type: str
    src: Address
    dst: Address
    epoch: int = 0
    fields: dict[str, Any] = field(default_factory=dict)
    items: list[tuple[Any, ...]] = field(default_factory=list)
    via: int = -1
    """The robot the message came from (set on arrival)."""


class Context(Protocol):
    """What an agent may do. ``host`` is the robot it runs on."""

    host: int

    def now(self) -> float:
        """Seconds on the host's own monotonic clock."""
        ...

    def send(self, host: int, message: Message) -> None:
        """Send ``message`` to its receiver, which runs on robot ``host``."""
        ...

    def broadcast(self, message: Message) -> None:
        """Send ``message`` to every robot agent (one transmission)."""
        ...

    def multicast(self, message: Message, receivers: Iterable[int] | None = None) -> None:
        """Send ``message`` to every service agent (one transmission). ``receivers``, the
        robots that host them, makes it reliable over the reliable layer: each of those
        robots acknowledges it, and a robot that never does is given up like a unicast's."""
        ...

    def set_timer(self, delay: float, key: str) -> None:
        """Call :meth:`Agent.on_timer` with ``key`` after ``delay`` seconds."""
        ...


class Agent:
    """Base class of an agent: override the reactions it needs.

    ``on_peer_down`` reports that the host's reliable layer gave up on robot ``host`` (its
    messages went unacknowledged past every retry): silence, the only failure signal.
    """

    address: Address

    def on_start(self, ctx: Context) -> None:
        """The agent starts (once)."""

    def on_message(self, ctx: Context, message: Message) -> None:
        """A message addressed to this agent (or a broadcast) arrived."""

    def on_timer(self, ctx: Context, key: str) -> None:
        """A timer set with :meth:`Context.set_timer` fired."""

    def on_peer_down(self, ctx: Context, host: int) -> None:
        """The reliable layer gave up on robot ``host``."""

    def report(self) -> dict[str, Any]:
        """What the launcher collects at the end (robots: their task and service)."""
        return {}
