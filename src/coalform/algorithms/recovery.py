"""Recovery from an imperfect network, shared by the auctions (``rachna*``, ``sda*``): the named
policy ``recovery=none|timeout|retransmit``, phases that wait for late replies, and the final
roll call that keeps crashed robots out of an allocation.

The published auctions are lockstep protocols on a perfect network: a message that is lost, or
arrives after the phase that reads it, is simply missing (``recovery="none"``). The two other
policies add the least each auction needs to end by its own rule and return an allocation of
robots that are up (see each algorithm's docstring for its own timeouts):

``timeout``
    every phase waits for its replies while messages are still in flight, at most
    ``timeout`` more engine rounds (:func:`gather`); silent partners are presumed failed
    after ``timeout`` unanswered attempts; on an unreliable deployment
    (:attr:`Engine.reliable <coalform.network.engine.Engine.reliable>` False) the run ends
    with one roll call (:func:`roll_call`): every task agent polls its members and keeps those
    that answer.
``retransmit``
    as ``timeout``, and what was lost is sent again: the roll call polls silent members up to
    ``roll_call_tries`` times (and each algorithm re-sends the state its partners need).

The three knobs are one parameters class, :class:`RecoveryParams`, that the auctions' own
parameters derive from. ``roll_call_tries`` counts the roll call's polls; it is not the
reliable layer's ``retries`` (resends of one message, e.g. ``service-flow``'s), and a user who
asks an auction for ``retries`` is pointed to it.

On the perfect network no phase waits (the engine is idle after every delivery), no partner is
ever silent and the roll call is skipped, so every policy gives exactly the published result.
A robot that crashes after answering the roll call cannot be detected by any protocol. With
``schedule="sequential"`` the tries follow one another, so a member that answered the first
can crash during the next ones and stay (it happens: a run that ends early, e.g. because a
service agent's host crashed, makes its roll call inside the harness's crash window, the first
half of the lossless run); ``schedule="at-once"`` sends the tries' polls and answers as copies
in a single exchange that ends the run, so every member kept was up in the run's last round
(exactly, on a channel without delay; with ``delay=A-B`` a member can crash while its answer
is in flight, at most ``B`` rounds).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar, Literal, get_args

import numpy as np
from numpy.typing import NDArray

from coalform.algorithms.params import Params, param
from coalform.allocation import UNASSIGNED
from coalform.network.batch import Inbox, concat_batches
from coalform.network.engine import Batch, Engine
from coalform.network.message import AgentKind, MessageType

__all__ = [
    "RECOVERIES",
    "ROLL_CALL_SCHEDULES",
    "Recovery",
    "RecoveryParams",
    "RollCall",
    "RollCallSchedule",
    "gather",
    "roll_call",
]

Recovery = Literal["none", "timeout", "retransmit"]
"""What an algorithm does about lost, late and silent messages (see the module docstring)."""
RECOVERIES: tuple[str, ...] = get_args(Recovery)
RollCallSchedule = Literal["sequential", "at-once"]
"""How :func:`roll_call` spends its tries: one exchange after another, re-polling the silent
members, or all in one exchange (copies), so that every answer comes from the run's end."""
ROLL_CALL_SCHEDULES: tuple[str, ...] = get_args(RollCallSchedule)

_I64 = np.int64


@dataclass(frozen=True)
class RecoveryParams(Params):
    """The auctions' recovery knobs (``sda*``, ``rachna*``): the policy, how long a phase
    waits, and the roll call's polls; each algorithm's docstring says what its phases do."""

    suggest: ClassVar[dict[str, str]] = {"retries": "roll_call_tries"}

    recovery: Recovery = param(
        "retransmit",
        doc="what the auction does about lost, late and silent messages: retransmit (default: "
        "phases wait up to `timeout` rounds for late replies, a partner silent to `timeout` "
        "attempts in a row is presumed gone, and on an unreliable network the run ends with a "
        "roll call of up to `roll_call_tries` polls per member), timeout (the same "
        "with a single poll), none (the published auction: nothing; a crashed robot stays in "
        "the allocation)",
    )
    timeout: int = param(
        3,
        ge=1,
        doc="engine rounds a phase waits for late replies, and unanswered attempts (bids, "
        "offers, quiet auction rounds) before a silent partner is presumed gone",
    )
    roll_call_tries: int = param(
        3,
        ge=1,
        doc="recovery=retransmit: tries of the final roll call, each a poll of every member "
        "still silent (sda, one after another) or a copy of every poll (rachna, all at once); "
        "timeout: one",
    )

    def tries(self) -> int:
        """The ``tries`` of the final :func:`roll_call` under ``recovery``: ``roll_call_tries``
        when lost polls are sent again (``retransmit``), else one.

        Examples
        --------
        >>> RecoveryParams().tries(), RecoveryParams(recovery="timeout").tries()
        (3, 1)
        """
        return self.roll_call_tries if self.recovery == "retransmit" else 1


def gather(engine: Engine, wait: int) -> Inbox:
    """End the round (:meth:`Engine.deliver`); then, while messages are still in flight, keep
    delivering for at most ``wait`` more rounds, and return everything delivered as one inbox.

    With ``wait=0``, or when nothing is in flight (always on the perfect network), this is
    exactly ``engine.deliver()``. Messages that arrive later still are the next phase's (they
    are stale there and ignored, like lost ones).

    Examples
    --------
    >>> from coalform.network.message import message_type
    >>> hi = message_type("hi", AgentKind.ROBOT, AgentKind.ROBOT, fields={"x": "int"})
    >>> eng = Engine(n_robots=2, n_tasks=0, n_services=0)
    >>> eng.send(hi, src=0, dst=1, fields={"x": [7]})
    >>> gather(eng, 3).get(hi).fields["x"].tolist(), eng.round
    ([7], 1)
    """
    inbox = engine.deliver()
    if wait <= 0 or engine.idle:
        return inbox
    parts: dict[str, list[Batch]] = {name: [b] for name, b in inbox.batches.items()}
    last = inbox
    for _ in range(wait):
        if engine.idle:
            break
        last = engine.deliver()
        for name, b in last.batches.items():
            parts.setdefault(name, []).append(b)
    merged = {name: concat_batches(bs) for name, bs in parts.items()}
    return Inbox(last.round, merged, last.topology, last.sizes)


@dataclass(frozen=True)
class RollCall:
    """The outcome of :func:`roll_call`.

    ``confirmed[k]``: member ``k`` answered its task agent. ``robot_task``/``robot_service``:
    each robot's assignment as it knows it after the roll call (a robot that missed its
    confirmation learns it from the poll). ``polled[r]``: robot ``r`` heard a poll from the
    task it believes it serves.
    """

    confirmed: NDArray[np.bool_]
    robot_task: NDArray[np.int64]
    robot_service: NDArray[np.int64]
    polled: NDArray[np.bool_]
    tries: int
    """Exchanges made (polls and answers; one with ``schedule="at-once"``)."""


def roll_call(
    engine: Engine,
    poll: MessageType,
    ready: MessageType,
    *,
    task: NDArray[np.int64],
    robot: NDArray[np.int64],
    service: NDArray[np.int64],
    robot_task: NDArray[np.int64],
    robot_service: NDArray[np.int64],
    tries: int,
    wait: int,
    cap: int | None = None,
    schedule: RollCallSchedule = "sequential",
) -> RollCall:
    """Every task agent polls its members ``(task[k], robot[k])``; a robot answers the task it
    serves (or, if it believes it serves none, the first task that polls it, whose service it
    takes from the poll); a task agent confirms the members that answer.

    ``schedule="sequential"``: up to ``tries`` polls of the members still silent, each followed
    by :func:`gather` for the polls and for the answers (so at least 2 engine rounds per try).
    ``schedule="at-once"``: one exchange in which each member gets ``tries`` copies of its poll
    and answers each task that polled it with ``tries`` copies (copies are lost independently,
    as separate messages), so the roll call is the run's last exchange and no member can crash
    between its answer and the end (on a channel without delay). ``cap`` (an engine-round cap)
    is never exceeded: an exchange starts only when its 2 rounds fit, and waits less. ``poll``
    (task -> robot) carries a ``service`` field, ``ready`` (robot -> task) none. Agents that
    are down send and hear nothing: their members stay unconfirmed.

    Examples
    --------
    >>> from coalform.network.message import message_type
    >>> T, R = AgentKind.TASK, AgentKind.ROBOT
    >>> poll = message_type("ex.poll", T, R, fields={"service": "int"})
    >>> ready = message_type("ex.ready", R, T)
    >>> eng = Engine(n_robots=3, n_tasks=1, n_services=1)
    >>> none = np.full(3, UNASSIGNED, dtype=np.int64)
    >>> rc = roll_call(eng, poll, ready, task=np.array([0, 0]), robot=np.array([1, 2]),
    ...                service=np.array([0, 0]), robot_task=np.array([-1, 0, 0]),
    ...                robot_service=np.array([-1, 0, 0]), tries=3, wait=0,
    ...                schedule="at-once")
    >>> rc.confirmed.tolist(), rc.tries, eng.round, eng.stats().messages
    ([True, True], 1, 2, 12)
    """
    n = len(robot_task)
    r_task = robot_task.copy()
    r_service = robot_service.copy()
    polled = np.zeros(n, dtype=bool)
    confirmed = np.zeros(len(task), dtype=bool)
    at_once = schedule == "at-once"
    copies = max(tries, 1) if at_once else 1
    done = 0
    for _ in range(1 if at_once else tries):
        if not (~confirmed).any() or (cap is not None and engine.round + 2 > cap):
            break
        done += 1
        room = wait if cap is None else min(wait, cap - engine.round - 2)
        ask = np.repeat(np.flatnonzero(~confirmed), copies)
        with engine.compute(AgentKind.TASK):
            engine.send(poll, src=task[ask], dst=robot[ask], fields={"service": service[ask]})
        got = gather(engine, room).get(poll)
        with engine.compute(AgentKind.ROBOT, work=np.ones(len(got))):
            # each robot answers once per poll it heard from the task it serves (at once:
            # `copies` times per task that polled it); one that believes it serves none takes
            # the first poll (lowest task) it heard
            order = np.lexsort((got.src, got.dst))
            src, dst = got.src[order], got.dst[order]
            svc = got.fields["service"][order]
            if at_once and len(dst):
                pair = np.concatenate([[True], (dst[1:] != dst[:-1]) | (src[1:] != src[:-1])])
                src, dst, svc = src[pair], dst[pair], svc[pair]
            free = r_task[dst] == UNASSIGNED
            first = np.concatenate([[True], dst[1:] != dst[:-1]]) if len(dst) else free
            take = free & first
            r_task[dst[take]] = src[take]
            r_service[dst[take]] = svc[take]
            mine = r_task[dst] == src
            polled[dst[mine]] = True
            answer = np.repeat(np.flatnonzero(mine), copies)
            engine.send(ready, src=dst[answer], dst=src[answer])
        room = wait if cap is None else min(wait, cap - engine.round - 1)
        answers = gather(engine, room).get(ready)
        with engine.compute(AgentKind.TASK):
            confirmed |= np.isin(task * n + robot, answers.dst * n + answers.src)
    return RollCall(confirmed, r_task, r_service, polled, done)
