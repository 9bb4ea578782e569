"""The conformance suite every algorithm must pass, shipped for plugin authors.

One call checks an algorithm (a registered name or an :class:`~coalform.algorithms.base.Algorithm`
subclass) the way coalform's own test suite checks the built-in ones, as
``pettingzoo.test.api_test`` and ``optuna.testing`` do for their plugins::

    from coalform.testing import check_algorithm
    check_algorithm("my-algorithm")                     # registered (entry point, register())
    check_algorithm(MyAlgorithm)                        # or the class itself
    check_algorithm("mine", plugins=["my_algos.py"])    # registered by a grid plugin file

It raises :class:`ConformanceError` (an ``AssertionError``) listing every check that failed, with
the case and the reason, and returns a :class:`Report` otherwise. The checks (:data:`CHECKS`):

``params``
    ``Params`` is a frozen dataclass; every field has a default and a ``metadata={"doc": ...}``
    line; its type is one ``--param`` parses; every value survives the string round trip
    ``--param name=value`` (for the defaults and for the parameters checked).
``describe``
    :meth:`~coalform.algorithms.base.Algorithm.describe` lists exactly the ``Params`` fields with
    their defaults and docs, and is JSON-serialisable; ``name``, ``summary`` and ``source``
    are set.
``applies``
    The algorithm applies to at least one case (a case it declares not applicable is skipped by
    the per-case checks, with its reason).
``not-applicable``
    Where it declares a case not applicable, :func:`~coalform.solve.solve` returns an
    unsuccessful ``not_applicable`` outcome carrying that reason.
``valid``
    The allocation passes the independent checker (:func:`coalform.allocation.check`).
``messages``
    The engine's totals agree with each other and with the wire-size model recomputed here from
    every counted batch.
``untouched``
    The input problem is unchanged (a deep fingerprint before and after).
``global-rng``
    The global generators (``random`` and ``numpy.random``) are left untouched: all randomness
    comes from the generator the algorithm is given.
``compute``
    Every agent kind that sends messages declares its computation with
    :meth:`Engine.compute <coalform.network.engine.Engine.compute>` (left out, the run's
    ``critical_path_s`` silently misses that kind's work; with no phase at all it is 0).
``work-per-agent``
    Work is declared per *acting agent*, never per unit the simulation shares (a belief, a
    message, a distinct state): see :func:`check_work_per_agent` for the exact rule.
``extras``
    ``RunResult.extras`` is JSON-serialisable (:func:`coalform.outcome.json_extras`).
``terminates``
    It stops by its own rule (no round cap hit) within :data:`TIME_BUDGET_S`, within its own
    ``max_rounds`` (engine rounds), and :func:`~coalform.solve.solve` reports ``ok`` or
    ``no_assignment``.
``max-rounds``
    Where ``Params`` has ``max_rounds``: run with a cap below the rounds it needs, it stops
    within the cap, says ``round_cap_hit``, and still returns a valid allocation.
``reproducible``
    Two runs from one seed give identical outcome rows (timings aside) and allocations, and
    :func:`~coalform.solve.solve` agrees with a direct observed run.
``spawned``
    The same outcome in a freshly spawned process (the algorithm is re-imported there: from its
    module, or from the plugin file it came from).

Runs are observed through an :class:`~coalform.network.engine.Engine` subclass built by
:func:`coalform.solve.setup_run`, the same set-up :func:`~coalform.solve.solve` uses.
"""

from __future__ import annotations

import dataclasses
import hashlib
import importlib
import importlib.util
import json
import multiprocessing
import pickle
import random
import sys
import time
import typing
from collections.abc import Callable, Iterator, Mapping, Sequence
from concurrent.futures import Executor, ProcessPoolExecutor
from contextlib import contextmanager, nullcontext
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from coalform.algorithms.base import (
    Algorithm,
    RunResult,
    parse_param_pairs,
    parse_param_value,
)
from coalform.allocation import check
from coalform.errors import InvalidParameterError
from coalform.network.engine import CUSTODY_ACK, Batch, CommStats, Engine
from coalform.network.message import (
    HEADER_BYTES,
    INT_BYTES,
    LENGTH_BYTES,
    AgentKind,
    MessageType,
)
from coalform.outcome import Outcome, Status, json_extras
from coalform.problem import generate
from coalform.problem.model import Problem
from coalform.solve import setup_run, solve

__all__ = [
    "CASES",
    "CHECKS",
    "TIME_BUDGET_S",
    "Case",
    "ConformanceError",
    "Report",
    "check_algorithm",
    "check_work_per_agent",
    "deep_fingerprint",
    "outcome_key",
]

TIME_BUDGET_S = 20.0
"""Wall-clock budget of one run on a conformance case (they have 25-40 robots)."""

_KIND_BYTES = {"int": INT_BYTES, "float": 8, "bool": 1}
"""Field sizes recomputed from the documented wire-size model, not read from MessageType."""
_TIMING_COLUMNS = ("runtime_s", "critical_path_s", "optimal_survivors_s")


class ConformanceError(AssertionError):
    """An algorithm failed one or more conformance checks (the message lists them all)."""


@dataclass(frozen=True)
class Case:
    """One conformance problem: generator arguments (or a given problem), seed and topology."""

    name: str
    robots: int = 0
    percent_tasks: float = 0
    service_types: int = 0
    services_per_robot: int = 0
    gen_seed: int = 0
    seed: int = 7
    topology: str = "complete"
    given: Problem | None = field(default=None, compare=False, repr=False)
    """A problem supplied by the caller instead of generator arguments."""

    def problem(self) -> Problem:
        """The case's problem, afresh on every call (a deep copy of a given one)."""
        if self.given is not None:
            return pickle.loads(pickle.dumps(self.given))  # type: ignore[no-any-return]
        return generate(
            self.robots,
            self.percent_tasks,
            self.service_types,
            self.services_per_robot,
            seed=self.gen_seed,
        )

    def _key(self) -> tuple[Any, ...]:
        """Every field, the given problem by identity (problems compare by value, slowly)."""
        return tuple(
            id(self.given) if f.name == "given" else getattr(self, f.name)
            for f in dataclasses.fields(self)
        )

    def __hash__(self) -> int:
        return hash(self._key())

    def __eq__(self, other: object) -> bool:
        return isinstance(other, Case) and self._key() == other._key()


CASES: tuple[Case, ...] = (
    Case("one-service", 30, 40, 1, 1, gen_seed=13),
    Case("one-service-pairs", 26, 50, 1, 1, gen_seed=11, seed=3),
    Case("homogeneous", 30, 40, 3, 3, gen_seed=12),
    Case("heterogeneous", 40, 40, 4, 2, gen_seed=15),
    Case("single-skill", 25, 50, 2, 1, gen_seed=14),
    Case("one-service-ring", 30, 40, 1, 1, gen_seed=22, topology="ring"),
    Case("heterogeneous-grid", 36, 40, 3, 2, gen_seed=16, topology="grid"),
)
"""Small achievable missions of every composition, two on multi-hop topologies. Coalitions
have at most 4 robots, so that even exhaustive coalition enumeration (SDA_SCO) stays fast."""


# -- observing a run -------------------------------------------------------------------------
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


class _ObservedEngine(Engine):
    """An engine that also logs compute phases and posts, in order (for the checks)."""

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
class _Run:
    problem: Problem
    result: RunResult
    stats: CommStats
    elapsed_s: float
    engine: _ObservedEngine
    fingerprint_before: str
    fingerprint_after: str
    global_rng_before: bytes
    global_rng_after: bytes


def deep_fingerprint(problem: Problem) -> str:
    """SHA-256 of everything a problem holds: robots, tasks, generator and the numpy views."""
    doc = {
        "S": problem.service_types,
        "robots": [[r.id, sorted(r.services)] for r in problem.robots],
        "tasks": [[t.id, t.utility, sorted(dict(t.requirements).items())] for t in problem.tasks],
        "generator": dict(problem.generator) if problem.generator else None,
    }
    h = hashlib.sha256(json.dumps(doc, sort_keys=True, default=str).encode())
    for view in (
        problem.capability,
        problem.requirements,
        problem.utilities,
        problem.task_sizes,
        problem.robot_types[1],
    ):
        h.update(np.ascontiguousarray(view).tobytes())
        h.update(b"w" if view.flags.writeable else b"r")
    return h.hexdigest()


def _global_rng_state() -> bytes:
    # the legacy global state is read only to check that nobody draws from it
    return pickle.dumps((random.getstate(), np.random.get_state()))  # noqa: NPY002


def outcome_key(outcome: Outcome) -> tuple[dict[str, Any], list[int], list[int]]:
    """An outcome's row without timings, and its allocation, for exact comparison."""
    row = {k: v for k, v in outcome.to_row().items() if k not in _TIMING_COLUMNS}
    alloc = outcome.allocation
    task = alloc.task.tolist() if alloc is not None else []
    service = alloc.service.tolist() if alloc is not None else []
    return row, task, service


@dataclass(frozen=True, eq=False)
class _Subject:
    """The algorithm under test: its class and parameters (hashable even when the parameters
    are not, which the ``params`` check reports, for the run caches)."""

    cls: type[Algorithm[Any]]
    params: Any

    def _key(self) -> tuple[type[Algorithm[Any]], str]:
        return self.cls, repr(self.params)

    def __hash__(self) -> int:
        return hash(self._key())

    def __eq__(self, other: object) -> bool:
        return isinstance(other, _Subject) and self._key() == other._key()

    def make(self) -> Algorithm[Any]:
        return self.cls(self.params)

    @property
    def name(self) -> str:
        return self.cls.name


_RUNS: dict[tuple[_Subject, Case], _Run] = {}
_SOLVED: dict[tuple[_Subject, Case], Outcome] = {}


def _observed_run(subject: _Subject, case: Case, algo: Algorithm[Any] | None = None) -> _Run:
    """Run as :func:`coalform.solve.solve` does (same engine set-up), observing everything."""
    cached = _RUNS.get((subject, case)) if algo is None else None
    if cached is not None:
        return cached
    problem = case.problem()
    algorithm = algo if algo is not None else subject.make()
    engine, rng = setup_run(
        problem, topology=case.topology, seed=case.seed, engine_type=_ObservedEngine
    )
    assert isinstance(engine, _ObservedEngine)
    before = deep_fingerprint(problem)
    rng_before = _global_rng_state()
    t0 = time.perf_counter()
    result = algorithm.run(problem, engine=engine, rng=rng)
    elapsed = time.perf_counter() - t0
    run = _Run(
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
    if algo is None:
        _RUNS[(subject, case)] = run
    return run


def _solved(subject: _Subject, case: Case) -> Outcome:
    out = _SOLVED.get((subject, case))
    if out is None:
        out = _SOLVED[(subject, case)] = _solve(subject, case)
    return out


def _solve(subject: _Subject, case: Case) -> Outcome:
    return solve(case.problem(), subject.make(), seed=case.seed, topology=case.topology)


# -- the checks ------------------------------------------------------------------------------
def _param_text(value: Any) -> str:
    """How a user writes ``value`` after ``--param name=``."""
    if value is None:
        return "none"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value)
    return str(value)


def _check_params(subject: _Subject) -> None:
    cls, P = subject.cls, subject.cls.Params
    assert dataclasses.is_dataclass(P) and isinstance(P, type), f"{P!r} is not a dataclass"
    assert P.__dataclass_params__.frozen, f"{P.__qualname__} is not frozen"  # type: ignore[attr-defined]
    hints = typing.get_type_hints(P)
    for f in dataclasses.fields(P):
        has_default = (
            f.default is not dataclasses.MISSING or f.default_factory is not dataclasses.MISSING
        )
        assert has_default, f"parameter {f.name} has no default"
        doc = f.metadata.get("doc")
        assert isinstance(doc, str) and doc.strip(), f"parameter {f.name} has no metadata doc"
        try:
            parse_param_value(_param_text(getattr(P(), f.name)), hints[f.name])
        except TypeError as exc:
            raise AssertionError(f"parameter {f.name}: --param cannot parse it: {exc}") from exc
    for params in (P(), subject.params):
        pairs = [f"{f.name}={_param_text(getattr(params, f.name))}" for f in dataclasses.fields(P)]
        back = cls.parse_params(parse_param_pairs(pairs))
        assert back == params, f"--param {' '.join(pairs)} gives {back!r}, not {params!r}"
    try:
        hash(subject.params)
    except TypeError as exc:
        raise AssertionError(f"{P.__qualname__} is not hashable: {exc}") from exc


def _check_describe(subject: _Subject) -> None:
    cls = subject.cls
    for attr in ("name", "summary", "source", "applies_to"):
        value = getattr(cls, attr, None)
        assert isinstance(value, str) and value.strip(), f"class attribute {attr} is not set"
    d = cls.describe()
    json.dumps(d, default=str)
    assert d["name"] == cls.name and d["summary"] == cls.summary and d["source"] == cls.source
    fields = {f.name: f for f in dataclasses.fields(cls.Params)}
    assert set(d["params"]) == set(fields), f"describe() lists {sorted(d['params'])}"
    defaults = cls.Params()
    for name, entry in d["params"].items():
        if fields[name].default is not dataclasses.MISSING:
            assert entry["default"] == getattr(defaults, name), f"describe(): {name} default"
        assert entry["doc"] == fields[name].metadata.get("doc"), f"describe(): {name} doc"
        assert entry["type"], f"describe(): {name} has no type"


_APPLIES: dict[tuple[_Subject, Case], str | None] = {}


def _applies(subject: _Subject, case: Case) -> str | None:
    if (subject, case) not in _APPLIES:
        _APPLIES[(subject, case)] = subject.make().not_applicable(case.problem())
    return _APPLIES[(subject, case)]


def _check_not_applicable(subject: _Subject, case: Case) -> None:
    reason = _applies(subject, case)
    assert reason is not None
    out = solve(case.problem(), subject.make(), seed=case.seed, topology=case.topology)
    assert out.status is Status.NOT_APPLICABLE and not out.success, f"{out.status}"
    assert out.message == reason and reason.strip(), f"message {out.message!r} vs {reason!r}"


def _check_valid(subject: _Subject, case: Case) -> None:
    run = _observed_run(subject, case)
    alloc = run.result.allocation
    assert len(alloc) == run.problem.n_robots, f"allocation length {len(alloc)}"
    verdict = check(run.problem, alloc)
    assert verdict.feasible, "; ".join(verdict.violations[:5])


def _wire_size(mtype: MessageType, records: NDArray[np.int64]) -> NDArray[np.int64]:
    fixed = HEADER_BYTES + sum(_KIND_BYTES[f.kind] for f in mtype.fields)
    if not mtype.items:
        return np.full(len(records), fixed, dtype=np.int64)
    per = sum(_KIND_BYTES[f.kind] for f in mtype.items)
    return fixed + LENGTH_BYTES + records.astype(np.int64) * per


def _check_messages(subject: _Subject, case: Case) -> None:
    run = _observed_run(subject, case)
    s, batches = run.stats, run.engine.batches
    assert s.bytes == sum(s.bytes_by_kind.values()), "bytes != sum(bytes_by_kind)"
    assert s.bytes == sum(s.bytes_by_type.values()), "bytes != sum(bytes_by_type)"
    assert s.messages == sum(s.messages_by_type.values()), "messages != sum by type"
    assert s.bytes >= s.messages * HEADER_BYTES, "fewer bytes than headers"
    assert s.transmissions >= s.messages, "a message without a transmission"
    assert set(s.bytes_by_kind) <= {"robot", "task", "service"}, f"{s.bytes_by_kind}"
    total = sum(int((_wire_size(t, c) * tr).sum()) for t, c, tr in batches)
    assert total == s.bytes, f"recomputed {total} bytes, the engine counted {s.bytes}"
    assert sum(len(c) for _, c, _ in batches) == s.messages
    assert sum(int(tr.sum()) for _, _, tr in batches) == s.transmissions
    if case.topology == "complete":
        assert s.transmissions == s.messages, "a complete network is one hop"
    assert s.rounds >= (1 if s.messages else 0), "messages were never delivered"


def _check_untouched(subject: _Subject, case: Case) -> None:
    run = _observed_run(subject, case)
    assert run.fingerprint_after == run.fingerprint_before, "the algorithm modified its problem"
    assert run.fingerprint_before == deep_fingerprint(case.problem())


def _check_global_rng(subject: _Subject, case: Case) -> None:
    run = _observed_run(subject, case)
    assert run.global_rng_after == run.global_rng_before, (
        "the global generators (random / numpy.random) were used or reseeded; draw only from "
        "the rng argument"
    )


def _check_compute(subject: _Subject, case: Case) -> None:
    run = _observed_run(subject, case)
    sent = {e.kind for e in run.engine.events if isinstance(e, _Send)}
    computed = {e.kind for e in run.engine.events if isinstance(e, _Phase)}
    missing = sorted(str(k) for k in sent - computed)
    assert not missing, (
        f"agents of kind {', '.join(missing)} send messages but never declare their work with "
        "engine.compute: their computation is missing from critical_path_s"
    )
    if sent:
        assert run.stats.critical_path_s > 0, "messages were sent but critical_path_s is 0"


def check_work_per_agent(engine: Engine) -> list[str]:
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

    Returns one line per offending phase (empty when the run conforms).
    """
    if not isinstance(engine, _ObservedEngine):
        raise TypeError("check_work_per_agent needs a run observed by coalform.testing")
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


def _check_work_per_agent(subject: _Subject, case: Case) -> None:
    run = _observed_run(subject, case)
    problems = check_work_per_agent(run.engine)
    more = f" (and {len(problems) - 3} more)" if len(problems) > 3 else ""
    assert not problems, (
        "work declared per shared unit, not per acting agent: " + "; ".join(problems[:3]) + more
    )


def _check_extras(subject: _Subject, case: Case) -> None:
    run = _observed_run(subject, case)
    try:
        plain = json_extras(run.result.extras)
    except TypeError as exc:
        raise AssertionError(f"RunResult.extras: {exc}") from exc
    json.dumps(plain, allow_nan=False)


def _check_terminates(subject: _Subject, case: Case) -> None:
    run = _observed_run(subject, case)
    assert not run.result.round_cap_hit, "round cap hit"
    assert run.elapsed_s < TIME_BUDGET_S, f"{run.elapsed_s:.1f} s > {TIME_BUDGET_S} s"
    cap = getattr(subject.params, "max_rounds", None)
    if isinstance(cap, int):
        assert run.stats.rounds <= cap, f"{run.stats.rounds} engine rounds > max_rounds {cap}"
    out = _solved(subject, case)
    assert out.status in (Status.OK, Status.NO_ASSIGNMENT), f"{out.status}: {out.message}"


def _check_max_rounds(subject: _Subject, case: Case) -> None:
    if not any(f.name == "max_rounds" for f in dataclasses.fields(subject.cls.Params)):
        return
    natural = _observed_run(subject, case).stats.rounds
    for cap in range(max(1, natural // 2), natural):
        try:
            params = dataclasses.replace(subject.params, max_rounds=cap)
            algo = subject.cls(params)
            algo.check_params(case.problem())
        except (InvalidParameterError, ValueError, TypeError):
            continue  # a cap this algorithm refuses up front: try a larger one
        run = _observed_run(subject, case, algo)
        assert run.stats.rounds <= cap, f"max_rounds={cap}: ran {run.stats.rounds} engine rounds"
        assert run.result.round_cap_hit, (
            f"max_rounds={cap} < the {natural} rounds it needs, but round_cap_hit is False"
        )
        verdict = check(run.problem, run.result.allocation)
        assert verdict.feasible, f"max_rounds={cap}: " + "; ".join(verdict.violations[:5])
        return


def _check_reproducible(subject: _Subject, case: Case) -> None:
    first = outcome_key(_solved(subject, case))
    second = outcome_key(_solve(subject, case))
    assert first == second, f"two runs with seed {case.seed} differ"
    run = _observed_run(subject, case)
    assert first[1] == run.result.allocation.task.tolist(), "solve and a direct run differ"
    assert first[0]["communication_bytes"] == run.stats.bytes, "solve and a direct run differ"


_Check = Callable[[_Subject, Case], None]

_PER_CASE: dict[str, _Check] = {
    "valid": _check_valid,
    "messages": _check_messages,
    "untouched": _check_untouched,
    "global-rng": _check_global_rng,
    "compute": _check_compute,
    "work-per-agent": _check_work_per_agent,
    "extras": _check_extras,
    "terminates": _check_terminates,
    "max-rounds": _check_max_rounds,
    "reproducible": _check_reproducible,
}
_PER_ALGORITHM: dict[str, Callable[[_Subject], None]] = {
    "params": _check_params,
    "describe": _check_describe,
}

CHECKS: tuple[str, ...] = (
    "params",
    "describe",
    "applies",
    "not-applicable",
    *_PER_CASE,
    "spawned",
)
"""Every check's name, in the order :func:`check_algorithm` runs them."""


# -- spawned process -------------------------------------------------------------------------
def _locate(cls: type[Algorithm[Any]]) -> tuple[str, str | None, str]:
    """``(module, file, qualname)`` from which a fresh process can import ``cls``."""
    module = sys.modules.get(cls.__module__)
    path = getattr(module, "__file__", None)
    return cls.__module__, path, cls.__qualname__


def _import_located(module_name: str, path: str | None, qualname: str) -> Any:
    try:
        module = importlib.import_module(module_name)
    except ImportError:
        if path is None:
            raise
        spec = importlib.util.spec_from_file_location(module_name, path)
        if spec is None or spec.loader is None:
            raise
        module = importlib.util.module_from_spec(spec)
        sys.modules[module_name] = module
        spec.loader.exec_module(module)
    obj: Any = module
    for part in qualname.split("."):
        obj = getattr(obj, part)
    return obj


def _spawned_solve(
    located: tuple[str, str | None, str],
    plugins: tuple[str, ...],
    options: dict[str, str],
    problem: Problem,
    seed: int,
    topology: str,
) -> tuple[dict[str, Any], list[int], list[int]]:
    """In a fresh process: import the algorithm (and the plugins), solve, return the key."""
    from coalform.experiments.grid import load_plugins

    load_plugins(plugins)
    cls = _import_located(*located)
    algo = cls.from_options(options)
    return outcome_key(solve(problem, algo, seed=seed, topology=topology))


@contextmanager
def _spawn_pool() -> Iterator[ProcessPoolExecutor]:
    from multiprocessing import resource_tracker

    tracker: Any = resource_tracker._resource_tracker  # type: ignore[attr-defined]
    was_running = getattr(tracker, "_pid", None) is not None
    ctx = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(max_workers=1, mp_context=ctx) as pool:
        yield pool
    # spawning started multiprocessing's resource tracker; stop it again so that no child
    # process outlives the check (coalform's own tests check that they leave no children)
    if not was_running and hasattr(tracker, "_stop"):
        tracker._stop()


def _check_spawned(
    subject: _Subject,
    cases: Sequence[Case],
    plugins: tuple[str, ...],
    executor: Executor | None,
) -> None:
    options = {
        f.name: _param_text(getattr(subject.params, f.name))
        for f in dataclasses.fields(subject.cls.Params)
    }
    located = _locate(subject.cls)
    with _spawn_pool() if executor is None else nullcontext(executor) as pool:
        futures = [
            pool.submit(_spawned_solve, located, plugins, options, c.problem(), c.seed, c.topology)
            for c in cases
        ]
        for case, fut in zip(cases, futures, strict=True):
            there = fut.result(timeout=300)
            here = outcome_key(_solved(subject, case))
            assert here == there, f"{case.name}: a spawned process gives a different outcome"


# -- the public call -------------------------------------------------------------------------
@dataclass(frozen=True)
class Report:
    """What :func:`check_algorithm` ran: ``(check, case, result)`` triples, ``result`` being
    ``"ok"``, ``"skipped: <reason>"`` or ``"failed: <reason>"``."""

    algorithm: str
    results: tuple[tuple[str, str, str], ...]

    @property
    def failures(self) -> list[tuple[str, str, str]]:
        """The failed ``(check, case, result)`` triples."""
        return [r for r in self.results if r[2].startswith("failed")]

    def __str__(self) -> str:
        width = max((len(c) for c, _, _ in self.results), default=0)
        lines = [f"{self.algorithm}: {len(self.results)} check(s), {len(self.failures)} failed"]
        lines += [f"  {c:<{width}}  {case:<20}  {r}" for c, case, r in self.results]
        return "\n".join(lines)


def _as_case(item: Case | Problem, i: int) -> Case:
    if isinstance(item, Case):
        return item
    if isinstance(item, Problem):
        return Case(f"problem-{i}", given=item)
    raise TypeError(f"problems[{i}]: expected a Case or a Problem, got {type(item).__name__}")


def check_algorithm(
    algorithm: str | type[Algorithm[Any]],
    *,
    problems: Sequence[Case | Problem] | None = None,
    params: Mapping[str, Any] | None = None,
    checks: Sequence[str] | None = None,
    plugins: Sequence[str] = (),
    spawn_executor: Executor | None = None,
) -> Report:
    """Run the conformance checks on ``algorithm`` and raise if any fails.

    Parameters
    ----------
    algorithm
        A registered name (built-in, entry point, :func:`~coalform.algorithms.register` or a
        grid plugin) or an :class:`~coalform.algorithms.base.Algorithm` subclass.
    problems
        :class:`Case` objects or problems (run with seed 7 on the complete network); default
        :data:`CASES`. A case the algorithm declares not applicable is skipped by the per-case
        checks (it must apply to at least one).
    params
        Parameters by name, as ``--param`` takes them (default: the defaults).
    checks
        A subset of :data:`CHECKS` (default: all of them).
    plugins
        Plugin modules or ``.py`` files to import first, as a grid's ``plugins`` (also in the
        spawned process).
    spawn_executor
        An executor whose workers are *spawned* processes, reused for the ``spawned`` check
        (default: a fresh one-process pool per call, shut down before returning).

    Raises
    ------
    ConformanceError
        Listing every failed check with its case and reason.

    Examples
    --------
    >>> report = check_algorithm("optimal", checks=["params", "describe", "valid"])
    >>> report.failures, len(report.results)
    ([], 9)
    """
    from coalform.algorithms.registry import get
    from coalform.experiments.grid import load_plugins

    plugins = tuple(plugins)
    load_plugins(plugins)
    cls = get(algorithm) if isinstance(algorithm, str) else algorithm
    if not (isinstance(cls, type) and issubclass(cls, Algorithm)):
        raise TypeError(f"{algorithm!r} is neither a registered name nor an Algorithm subclass")
    subject = _Subject(cls, cls.parse_params(dict(params or {})))
    cases = [_as_case(c, i) for i, c in enumerate(CASES if problems is None else problems)]
    wanted = list(CHECKS) if checks is None else list(checks)
    unknown = sorted(set(wanted) - set(CHECKS))
    if unknown:
        raise ValueError(f"unknown check(s) {unknown}; valid: {', '.join(CHECKS)}")
    results: list[tuple[str, str, str]] = []

    def attempt(name: str, case: str, fn: Callable[..., None], *args: Any) -> None:
        try:
            fn(*args)
        except AssertionError as exc:
            results.append((name, case, f"failed: {exc}"))
        except Exception as exc:
            results.append((name, case, f"failed: raised {type(exc).__name__}: {exc}"))
        else:
            results.append((name, case, "ok"))

    reasons = {c: _applies(subject, c) for c in cases}
    applicable = [c for c in cases if reasons[c] is None]
    for name in wanted:
        if name in _PER_ALGORITHM:
            attempt(name, "-", _PER_ALGORITHM[name], subject)
        elif name == "applies":
            attempt(name, "-", _assert, bool(applicable), "applies to none of the cases")
        elif name == "not-applicable":
            for c in cases:
                if reasons[c] is not None:
                    attempt(name, c.name, _check_not_applicable, subject, c)
            if len(applicable) == len(cases):
                results.append((name, "-", "skipped: applies to every case"))
        elif name == "spawned":
            if applicable:
                attempt(name, "-", _check_spawned, subject, applicable, plugins, spawn_executor)
            else:
                results.append((name, "-", "skipped: applies to no case"))
        else:
            for c in cases:
                if reasons[c] is not None:
                    results.append((name, c.name, f"skipped: not applicable: {reasons[c]}"))
                    continue
                attempt(name, c.name, _PER_CASE[name], subject, c)
    report = Report(cls.name, tuple(results))
    if report.failures:
        raise ConformanceError(str(report))
    return report


def _assert(condition: object, message: str) -> None:
    assert condition, message
