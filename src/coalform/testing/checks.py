"""The conformance checks, one function each.

Every check takes a :class:`~coalform.testing.Session` (and a case, or the cases it compares),
returns ``None`` when the algorithm conforms and raises
:class:`~coalform.errors.ConformanceError` naming the reason otherwise. The checks raise
explicitly, never by ``assert``, so they hold under ``python -O``. The exact statement of every
check is in :mod:`coalform.testing`.
"""

from __future__ import annotations

import dataclasses
import json
import typing
from collections.abc import Callable, Sequence
from contextlib import nullcontext
from typing import Any

import numpy as np
from numpy.typing import NDArray

from coalform.algorithms.base import parse_param_pairs, parse_param_value
from coalform.allocation import check
from coalform.errors import ConformanceError, InvalidParameterError
from coalform.network.message import HEADER_BYTES, INT_BYTES, LENGTH_BYTES, MessageType
from coalform.outcome import Status, json_extras
from coalform.testing.cases import Case, deep_fingerprint, outcome_key
from coalform.testing.observe import _Phase, _Send, observe_run, work_per_agent_violations
from coalform.testing.session import Session
from coalform.testing.spawn import locate, spawn_pool, spawned_solve

__all__ = [
    "CHECKS",
    "TIME_BUDGET_S",
    "check_applies",
    "check_compute",
    "check_describe",
    "check_extras",
    "check_global_rng",
    "check_max_rounds",
    "check_messages",
    "check_not_applicable",
    "check_params",
    "check_reproducible",
    "check_spawned",
    "check_terminates",
    "check_untouched",
    "check_valid",
    "check_work_per_agent",
]

TIME_BUDGET_S = 20.0
"""Wall-clock budget of one run on a conformance case (they have 25-40 robots)."""

_KIND_BYTES = {"int": INT_BYTES, "float": 8, "bool": 1}
"""Field sizes recomputed from the documented wire-size model, not read from MessageType."""


def _require(condition: object, message: str) -> None:
    if not condition:
        raise ConformanceError(message)


def param_text(value: Any) -> str:
    """How a user writes ``value`` after ``--param name=``."""
    if value is None:
        return "none"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value)
    return str(value)


# -- per algorithm ---------------------------------------------------------------------------
def check_params(session: Session) -> None:
    """``params``: ``Params`` is a frozen, hashable dataclass whose fields all have a default,
    a ``metadata={"doc": ...}`` line and a type ``--param`` parses, and whose values survive the
    ``--param name=value`` round trip (the defaults and the session's parameters).

    Raises
    ------
    ConformanceError
        Naming the first rule broken.
    """
    cls, P = session.algorithm, session.algorithm.Params
    _require(dataclasses.is_dataclass(P) and isinstance(P, type), f"{P!r} is not a dataclass")
    _require(P.__dataclass_params__.frozen, f"{P.__qualname__} is not frozen")  # type: ignore[attr-defined]
    hints = typing.get_type_hints(P)
    for f in dataclasses.fields(P):
        has_default = (
            f.default is not dataclasses.MISSING or f.default_factory is not dataclasses.MISSING
        )
        _require(has_default, f"parameter {f.name} has no default")
        doc = f.metadata.get("doc")
        _require(isinstance(doc, str) and doc.strip(), f"parameter {f.name} has no metadata doc")
        try:
            parse_param_value(param_text(getattr(P(), f.name)), hints[f.name])
        except TypeError as exc:
            raise ConformanceError(f"parameter {f.name}: --param cannot parse it: {exc}") from exc
    for params in (P(), session.params):
        pairs = [f"{f.name}={param_text(getattr(params, f.name))}" for f in dataclasses.fields(P)]
        back = cls.parse_params(parse_param_pairs(pairs))
        _require(back == params, f"--param {' '.join(pairs)} gives {back!r}, not {params!r}")
    try:
        hash(session.params)
    except TypeError as exc:
        raise ConformanceError(f"{P.__qualname__} is not hashable: {exc}") from exc


def check_describe(session: Session) -> None:
    """``describe``: ``name``, ``summary``, ``source`` and ``applies_to`` are set, and
    :meth:`~coalform.algorithms.base.Algorithm.describe` is JSON-serialisable and lists exactly
    the ``Params`` fields with their defaults, docs and types.

    Raises
    ------
    ConformanceError
        Naming the first attribute or entry that is wrong.
    """
    cls = session.algorithm
    for attr in ("name", "summary", "source", "applies_to"):
        value = getattr(cls, attr, None)
        _require(isinstance(value, str) and value.strip(), f"class attribute {attr} is not set")
    d = cls.describe()
    json.dumps(d, default=str)
    _require(
        d["name"] == cls.name and d["summary"] == cls.summary and d["source"] == cls.source,
        "describe(): name, summary or source differs from the class attributes",
    )
    fields = {f.name: f for f in dataclasses.fields(cls.Params)}
    _require(set(d["params"]) == set(fields), f"describe() lists {sorted(d['params'])}")
    defaults = cls.Params()
    for name, entry in d["params"].items():
        if fields[name].default is not dataclasses.MISSING:
            _require(entry["default"] == getattr(defaults, name), f"describe(): {name} default")
        _require(entry["doc"] == fields[name].metadata.get("doc"), f"describe(): {name} doc")
        _require(entry["type"], f"describe(): {name} has no type")


def check_applies(session: Session, cases: Sequence[Case]) -> None:
    """``applies``: the algorithm applies to at least one of ``cases``.

    Raises
    ------
    ConformanceError
        When it declares every case not applicable.
    """
    _require(any(session.not_applicable(c) is None for c in cases), "applies to none of the cases")


def check_not_applicable(session: Session, case: Case) -> None:
    """``not-applicable``: on a case the algorithm declares not applicable,
    :func:`~coalform.pipeline.solve` returns an unsuccessful ``not_applicable`` outcome whose
    message is that (non-empty) reason.

    Raises
    ------
    ConformanceError
        When the outcome's status or message differ.
    ValueError
        When the algorithm applies to ``case`` (nothing to check).
    """
    reason = session.not_applicable(case)
    if reason is None:
        raise ValueError(f"{session.name} applies to case {case.name}: nothing to check")
    out = session.solve(case)
    _require(out.status is Status.NOT_APPLICABLE and not out.success, f"{out.status}")
    _require(out.message == reason and reason.strip(), f"message {out.message!r} vs {reason!r}")


# -- per case --------------------------------------------------------------------------------
def check_valid(session: Session, case: Case) -> None:
    """``valid``: the allocation covers every robot and passes the independent checker
    (:func:`coalform.allocation.check`).

    Raises
    ------
    ConformanceError
        With the checker's first violations.
    """
    run = session.observed(case)
    alloc = run.result.allocation
    _require(len(alloc) == run.problem.n_robots, f"allocation length {len(alloc)}")
    verdict = check(run.problem, alloc)
    _require(verdict.feasible, "; ".join(verdict.violations[:5]))


def _wire_size(mtype: MessageType, records: NDArray[np.int64]) -> NDArray[np.int64]:
    fixed = HEADER_BYTES + sum(_KIND_BYTES[f.kind] for f in mtype.fields)
    if not mtype.items:
        return np.full(len(records), fixed, dtype=np.int64)
    per = sum(_KIND_BYTES[f.kind] for f in mtype.items)
    return fixed + LENGTH_BYTES + records.astype(np.int64) * per


def check_messages(session: Session, case: Case) -> None:
    """``messages``: the engine's totals agree with each other and with the wire-size model
    recomputed from every counted batch; on the complete network every message is one
    transmission; messages sent were delivered.

    Raises
    ------
    ConformanceError
        Naming the first total that disagrees.
    """
    run = session.observed(case)
    s, batches = run.stats, run.engine.batches
    _require(s.bytes == sum(s.bytes_by_kind.values()), "bytes != sum(bytes_by_kind)")
    _require(s.bytes == sum(s.bytes_by_type.values()), "bytes != sum(bytes_by_type)")
    _require(s.messages == sum(s.messages_by_type.values()), "messages != sum by type")
    _require(s.bytes >= s.messages * HEADER_BYTES, "fewer bytes than headers")
    _require(s.transmissions >= s.messages, "a message without a transmission")
    _require(set(s.bytes_by_kind) <= {"robot", "task", "service"}, f"{s.bytes_by_kind}")
    total = sum(int((_wire_size(t, c) * tr).sum()) for t, c, tr in batches)
    _require(total == s.bytes, f"recomputed {total} bytes, the engine counted {s.bytes}")
    counted = sum(len(c) for _, c, _ in batches)
    _require(counted == s.messages, f"{counted} messages observed, {s.messages} counted")
    sent = sum(int(tr.sum()) for _, _, tr in batches)
    _require(sent == s.transmissions, f"{sent} transmissions observed, {s.transmissions} counted")
    if case.topology == "complete":
        _require(s.transmissions == s.messages, "a complete network is one hop")
    _require(s.rounds >= (1 if s.messages else 0), "messages were never delivered")


def check_untouched(session: Session, case: Case) -> None:
    """``untouched``: the input problem is unchanged (a deep fingerprint before and after,
    and against a fresh copy of the case's problem).

    Raises
    ------
    ConformanceError
        When the algorithm modified its problem.
    """
    run = session.observed(case)
    _require(run.fingerprint_after == run.fingerprint_before, "the algorithm modified its problem")
    _require(
        run.fingerprint_before == deep_fingerprint(case.problem()),
        "the observed problem differs from the case's problem",
    )


def check_global_rng(session: Session, case: Case) -> None:
    """``global-rng``: the global generators (``random`` and ``numpy.random``) are left
    untouched: all randomness comes from the generator the algorithm is given.

    Raises
    ------
    ConformanceError
        When either global state changed during the run.
    """
    run = session.observed(case)
    _require(
        run.global_rng_after == run.global_rng_before,
        "the global generators (random / numpy.random) were used or reseeded; draw only from "
        "the rng argument",
    )


def check_compute(session: Session, case: Case) -> None:
    """``compute``: every agent kind that sends messages declares its computation with
    :meth:`Engine.compute <coalform.network.engine.Engine.compute>`, and a run that sends has
    a positive ``critical_path_s``.

    Raises
    ------
    ConformanceError
        Naming the kinds that send without declaring their work.
    """
    run = session.observed(case)
    sent = {e.kind for e in run.engine.events if isinstance(e, _Send)}
    computed = {e.kind for e in run.engine.events if isinstance(e, _Phase)}
    missing = sorted(str(k) for k in sent - computed)
    _require(
        not missing,
        f"agents of kind {', '.join(missing)} send messages but never declare their work with "
        "engine.compute: their computation is missing from critical_path_s",
    )
    if sent:
        _require(run.stats.critical_path_s > 0, "messages were sent but critical_path_s is 0")


def check_work_per_agent(session: Session, case: Case) -> None:
    """``work-per-agent``: work is declared per acting agent, never per unit the simulation
    shares (the window rule of :func:`~coalform.testing.work_per_agent_violations`).

    Raises
    ------
    ConformanceError
        With the first offending phases.
    """
    problems = work_per_agent_violations(session.observed(case).engine)
    more = f" (and {len(problems) - 3} more)" if len(problems) > 3 else ""
    _require(
        not problems,
        "work declared per shared unit, not per acting agent: " + "; ".join(problems[:3]) + more,
    )


def check_extras(session: Session, case: Case) -> None:
    """``extras``: ``RunResult.extras`` converts to plain JSON
    (:func:`coalform.outcome.json_extras`), without NaN or infinities.

    Raises
    ------
    ConformanceError
        Naming the value that does not convert.
    """
    run = session.observed(case)
    try:
        plain = json_extras(run.result.extras)
        json.dumps(plain, allow_nan=False)
    except (TypeError, ValueError) as exc:
        raise ConformanceError(f"RunResult.extras: {exc}") from exc


def check_terminates(session: Session, case: Case) -> None:
    """``terminates``: the run stops by its own rule (no round cap hit) within
    :data:`TIME_BUDGET_S` and within its own ``max_rounds`` (engine rounds), and
    :func:`~coalform.pipeline.solve` reports ``ok`` or ``no_assignment``.

    Raises
    ------
    ConformanceError
        Naming the limit crossed or the status.
    """
    run = session.observed(case)
    _require(not run.result.round_cap_hit, "round cap hit")
    _require(run.elapsed_s < TIME_BUDGET_S, f"{run.elapsed_s:.1f} s > {TIME_BUDGET_S} s")
    cap = getattr(session.params, "max_rounds", None)
    if isinstance(cap, int):
        _require(run.stats.rounds <= cap, f"{run.stats.rounds} engine rounds > max_rounds {cap}")
    out = session.solved(case)
    _require(out.status in (Status.OK, Status.NO_ASSIGNMENT), f"{out.status}: {out.message}")


def check_max_rounds(session: Session, case: Case) -> None:
    """``max-rounds``: where ``Params`` has ``max_rounds``, a run capped below the rounds it
    needs stops within the cap, says ``round_cap_hit`` and returns a valid allocation. The cap
    is the smallest from half the natural rounds up that the algorithm accepts for the case;
    without ``max_rounds`` the check passes.

    Raises
    ------
    ConformanceError
        Naming the cap and what the capped run did.
    """
    if not any(f.name == "max_rounds" for f in dataclasses.fields(session.algorithm.Params)):
        return
    natural = session.observed(case).stats.rounds
    for cap in range(max(1, natural // 2), natural):
        try:
            params = dataclasses.replace(session.params, max_rounds=cap)
            algo = session.algorithm(params)
            algo.check_params(case.problem())
        except (InvalidParameterError, ValueError, TypeError):
            continue  # a cap this algorithm refuses up front: try a larger one
        run = observe_run(algo, case)
        _require(run.stats.rounds <= cap, f"max_rounds={cap}: ran {run.stats.rounds} engine rounds")
        _require(
            run.result.round_cap_hit,
            f"max_rounds={cap} < the {natural} rounds it needs, but round_cap_hit is False",
        )
        verdict = check(run.problem, run.result.allocation)
        _require(verdict.feasible, f"max_rounds={cap}: " + "; ".join(verdict.violations[:5]))
        return


def check_reproducible(session: Session, case: Case) -> None:
    """``reproducible``: two :func:`~coalform.pipeline.solve` runs from one seed give identical
    outcome rows (timings aside) and allocations, which a direct observed run matches.

    Raises
    ------
    ConformanceError
        Naming which two runs differ.
    """
    first = outcome_key(session.solved(case))
    second = outcome_key(session.solve(case))
    _require(first == second, f"two runs with seed {case.seed} differ")
    run = session.observed(case)
    _require(first[1] == run.result.allocation.task.tolist(), "solve and a direct run differ")
    _require(first[0]["communication_bytes"] == run.stats.bytes, "solve and a direct run differ")


# -- across cases ----------------------------------------------------------------------------
def check_spawned(session: Session, cases: Sequence[Case]) -> None:
    """``spawned``: in a freshly spawned process (which re-imports the algorithm, from its
    module or from the plugin file it came from) every case gives the outcome it gives here.

    Runs in the session's ``spawn_executor``, or in a one-process pool shut down before
    returning.

    Raises
    ------
    ConformanceError
        Naming the first case whose outcome differs.
    """
    options = {
        f.name: param_text(getattr(session.params, f.name))
        for f in dataclasses.fields(session.algorithm.Params)
    }
    located = locate(session.algorithm)
    executor = session.spawn_executor
    with spawn_pool() if executor is None else nullcontext(executor) as pool:
        futures = [
            pool.submit(
                spawned_solve, located, session.plugins, options, c.problem(), c.seed, c.topology
            )
            for c in cases
        ]
        for case, fut in zip(cases, futures, strict=True):
            there = fut.result(timeout=300)
            here = outcome_key(session.solved(case))
            _require(here == there, f"{case.name}: a spawned process gives a different outcome")


PER_ALGORITHM: dict[str, Callable[[Session], None]] = {
    "params": check_params,
    "describe": check_describe,
}
"""The checks of the algorithm itself, by name."""

PER_CASE: dict[str, Callable[[Session, Case], None]] = {
    "valid": check_valid,
    "messages": check_messages,
    "untouched": check_untouched,
    "global-rng": check_global_rng,
    "compute": check_compute,
    "work-per-agent": check_work_per_agent,
    "extras": check_extras,
    "terminates": check_terminates,
    "max-rounds": check_max_rounds,
    "reproducible": check_reproducible,
}
"""The checks of one run, by name (run on every case the algorithm applies to)."""

CHECKS: tuple[str, ...] = (
    "params",
    "describe",
    "applies",
    "not-applicable",
    *PER_CASE,
    "spawned",
)
"""Every check's name, in the order :func:`~coalform.testing.check_algorithm` runs them."""
