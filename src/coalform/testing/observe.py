"""Observing one run: an engine that logs compute phases and posts, and what a run leaves.

:class:`ObservedEngine` is built by :func:`coalform.pipeline.setup_run`, the same set-up
:func:`~coalform.pipeline.solve` uses, so an observed run is the run ``solve`` makes.
"""

from __future__ import annotations

import pickle
import random
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from coalform.algorithms.base import Algorithm, RunResult
from coalform.network.engine import CUSTODY_ACK, Batch, CommStats, Engine
from coalform.network.message import AgentKind, MessageType
from coalform.pipeline import setup_run
from coalform.problem.model import Problem
from coalform.testing.cases import Case, deep_fingerprint

__all__ = ["ObservedEngine", "ObservedRun", "observe_run", "work_per_agent_violations"]


@dataclass
class _Phase:
    kind: AgentKind
    round: int
    work: NDArray[np.float64] | None
    """As the engine read it, when the block ended (None: spread over all agents)."""


@dataclass
class _Send:
    kind: AgentKind
    round: int
    senders: NDArray[np.int64]


class ObservedEngine(Engine):
    """An engine that also logs compute phases and posts, in order, and every counted batch.

    ``events`` holds the phases (at their start) and the agents' posts; ``batches`` holds
    ``(type, records per message, transmissions per message)`` of every counted batch.
    """

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.events: list[_Phase | _Send] = []
        self.batches: list[tuple[MessageType, NDArray[np.int64], NDArray[np.int64]]] = []
        self.observe(self._record)

    def _record(self, batch: Batch, transmissions: NDArray[np.int64]) -> None:
        self.batches.append((batch.type, batch.counts.copy(), np.asarray(transmissions).copy()))
        if batch.type is not CUSTODY_ACK:  # the relays' link layer, not an agent's post
            self.events.append(_Send(batch.type.sender, self.round, np.unique(batch.src)))

    @contextmanager
    def compute(self, kind: AgentKind, work: ArrayLike | None = None) -> Iterator[None]:
        phase = _Phase(kind, self.round, None)
        self.events.append(phase)  # at its start: posts inside the block come after it
        with super().compute(kind, work):
            yield
        if work is not None:  # the engine reads ``work`` when the block ends; so do we
            phase.work = np.asarray(work, dtype=float).reshape(-1).copy()


@dataclass
class ObservedRun:
    """One observed run: its problem, result, counters, wall time and engine, the problem's
    fingerprint and the global generators' state before and after."""

    problem: Problem
    result: RunResult
    stats: CommStats
    elapsed_s: float
    engine: ObservedEngine
    fingerprint_before: str
    fingerprint_after: str
    global_rng_before: bytes
    global_rng_after: bytes


def _global_rng_state() -> bytes:
    # the legacy global state is read only to check that nobody draws from it
    return pickle.dumps((random.getstate(), np.random.get_state()))  # noqa: NPY002


def observe_run(algorithm: Algorithm[Any], case: Case) -> ObservedRun:
    """Run ``algorithm`` on ``case`` as :func:`coalform.pipeline.solve` does (same engine set-up,
    same seed and topology), observing everything.

    Examples
    --------
    >>> from coalform.algorithms import create
    >>> from coalform.testing import CASES
    >>> run = observe_run(create("service-flow"), CASES[0])
    >>> run.fingerprint_before == run.fingerprint_after, run.stats.messages > 0
    (True, True)
    """
    problem = case.problem()
    engine, rng = setup_run(
        problem, topology=case.topology, seed=case.seed, engine_type=ObservedEngine
    )
    if not isinstance(engine, ObservedEngine):
        raise TypeError(f"setup_run built a {type(engine).__name__}, not an ObservedEngine")
    before = deep_fingerprint(problem)
    rng_before = _global_rng_state()
    t0 = time.perf_counter()
    result = algorithm.run(problem, engine=engine, rng=rng)
    elapsed = time.perf_counter() - t0
    return ObservedRun(
        problem,
        result,
        engine.stats(),
        elapsed,
        engine,
        before,
        deep_fingerprint(problem),
        rng_before,
        _global_rng_state(),
    )


def work_per_agent_violations(engine: Engine) -> list[str]:
    """Where a run observed by :mod:`coalform.testing` declared work per shared unit.

    The engine's contract: ``work`` holds one number per *acting agent*, as a real collective
    would do the work, whatever the simulation shares. What the engine sees of a run is the
    order of its compute phases and posts, round by round; the rule checked on it:

    * a phase without ``work`` (spread over every agent of its kind) or with an entry for
      every agent of its kind (zeros for those that did not act) always passes;
    * a phase with fewer entries names fewer acting agents. Its *window* runs until the next
      phase of its kind that declares ``work`` (a phase without ``work`` names no actors and
      does not end it) or the end of the round (:meth:`~coalform.network.engine.Engine.deliver`).
      Every agent of its kind that posts a message in the window is taken to have acted in
      it, so the phase must have at least as many entries as such distinct senders.

    The rule never costs a correct declaration anything: where some agents act in a phase and
    others, acting in a later phase, post before the window ends, the later phase declares its
    work explicitly (``np.ones(n)`` gives the same ``critical_path_s`` as no ``work``). One unit
    per distinct belief, message or state, followed by more agents acting on it, fails.

    Parameters
    ----------
    engine
        An :class:`ObservedEngine` after the run.

    Returns
    -------
    list of str
        One line per offending phase (empty when the run conforms).

    Raises
    ------
    TypeError
        When ``engine`` did not observe the run.
    """
    if not isinstance(engine, ObservedEngine):
        raise TypeError("work_per_agent_violations needs a run observed by coalform.testing")
    problems: list[str] = []

    def judge(phase: _Phase, senders: set[int]) -> None:
        if phase.work is None or len(phase.work) >= engine.sizes[phase.kind]:
            return
        if len(phase.work) < len(senders):
            problems.append(
                f"round {phase.round}: a {phase.kind} phase declared work for "
                f"{len(phase.work)} agent(s), then {len(senders)} {phase.kind} agent(s) sent "
                "messages in that round"
            )

    open_phases: list[tuple[_Phase, set[int]]] = []
    current = -1
    for event in engine.events:
        if event.round != current:
            for phase, senders in open_phases:
                judge(phase, senders)
            open_phases, current = [], event.round
        if isinstance(event, _Phase):
            if event.work is not None:  # it names its actors: earlier windows of its kind end
                for phase, senders in [ps for ps in open_phases if ps[0].kind == event.kind]:
                    judge(phase, senders)
                open_phases = [ps for ps in open_phases if ps[0].kind != event.kind]
            open_phases.append((event, set()))
        else:
            for phase, senders in open_phases:
                if phase.kind == event.kind:
                    senders.update(event.senders.tolist())
    for phase, senders in open_phases:
        judge(phase, senders)
    return problems
