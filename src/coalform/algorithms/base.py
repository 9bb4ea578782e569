"""The template every coalition formation algorithm follows, and typed parameters.

An algorithm is two classes and a dataclass:

* a frozen dataclass of parameters (module level, e.g. ``SdaParams``), every field with a
  default and a ``metadata={"doc": ...}`` line;
* a :class:`RunState` subclass: the state of *one* run (the agents' arrays, the auction's
  price, ...), built from the problem, the parameters, the engine and the generator, with one
  method per agent kind or phase and :meth:`RunState.run` returning a :class:`RunResult`;
* an :class:`Algorithm` subclass, generic in its parameters (``class Sda(Algorithm[SdaParams])``
  so mypy checks every parameter access), naming ``Params`` and ``State``; it holds no run
  state, so one instance may run many problems.

Naming inside a run state: ``self.problem`` is the problem, ``self.params`` the parameters;
per-agent arrays are prefixed by their agent kind: ``r_`` robots, ``s_`` service agents,
``t_`` task agents. ``max_rounds`` always counts *engine* rounds; an algorithm-level cap (an
auction's rounds) is named for its own unit, e.g. ``max_auction_rounds``.

An algorithm runs on a problem through the message engine, with an explicit
``numpy.random.Generator``; it never creates generators, never touches global state, and
never talks to other agents except through the engine. It declares the work its agents do
with :meth:`Engine.compute <coalform.network.engine.Engine.compute>`. It does not check its
own allocation: :func:`coalform.pipeline.solve` does, independently.

``not_applicable`` (the problem is outside what the algorithm can express, e.g. GRAPE with
several service types) is the algorithm's own rule and holds wherever it runs; a grid's
``[[rules]]`` entry is the *experiment's* choice of where to run it (e.g. SDA_SCO only up to
50 robots because it is too slow beyond), and never replaces ``not_applicable``.
"""

from __future__ import annotations

import dataclasses
import importlib
import math
import types
import typing
from abc import ABC, abstractmethod
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, ClassVar, Generic, TypeVar

import numpy as np

from coalform.allocation import Allocation
from coalform.errors import InvalidParameterError
from coalform.network.engine import Engine
from coalform.problem.model import Problem

__all__ = [
    "Algorithm",
    "NoParams",
    "RunResult",
    "RunState",
    "WarmStart",
    "parse_param_pairs",
    "parse_param_value",
]

P = TypeVar("P")
"""The type of an algorithm's parameters (a frozen dataclass)."""


@dataclass(frozen=True)
class NoParams:
    """Parameters of an algorithm that takes none."""


@dataclass(frozen=True)
class RunResult:
    """What an algorithm returns: its allocation and how it stopped.

    ``round_cap_hit`` is True when the algorithm stopped at its safety round cap rather than by
    its own termination rule; ``extras`` carries algorithm-specific, JSON-serialisable values
    (plain int/float/str/bool/None, lists and string-keyed dicts; documented per algorithm in
    its docstring): :func:`coalform.pipeline.solve` copies them into
    :attr:`Outcome.extras <coalform.outcome.Outcome.extras>`, hence into the results database
    and its exports. ``optimal_proven`` is for exact algorithms only: ``False`` says the
    algorithm could not prove its own allocation optimal (e.g. its MILP stopped at a time
    limit), which makes the outcome's ``optimal_proven`` False as well; ``None`` (heuristics)
    says nothing about the optimum.
    """

    allocation: Allocation
    round_cap_hit: bool = False
    message: str = ""
    extras: Mapping[str, Any] = field(default_factory=dict)
    optimal_proven: bool | None = None
    memory: Any = field(default=None, repr=False, compare=False)
    """What the agents remember after the run, for a later :meth:`Algorithm.warm_start`
    (algorithm-specific, keyed by robot and task *ids*; never serialised). ``None``: nothing."""


@dataclass(frozen=True)
class WarmStart:
    """What a warm re-formation starts from (dynamic missions, :mod:`coalform.dynamics`).

    ``memory`` is :attr:`RunResult.memory` of the algorithm's previous run, on the mission's
    previous state. The id arrays say what changed since: tasks that arrived and left, robots
    that joined and failed. The agents of the new problem know only their own part of this
    (a new task knows it is new, a service agent knows which of its robots failed): an
    implementation must still learn everything else through the engine.
    """

    memory: Any
    arrived_tasks: Sequence[int] = ()
    left_tasks: Sequence[int] = ()
    joined_robots: Sequence[int] = ()
    failed_robots: Sequence[int] = ()


class RunState(ABC, Generic[P]):
    """The state of one run of an algorithm: built per run, never shared between runs.

    Subclasses add their agents' arrays in ``__init__`` (after calling this one) and implement
    :meth:`run`. ``problem``, ``params``, ``engine`` and ``rng`` are the only ways in.
    """

    def __init__(
        self, problem: Problem, params: P, *, engine: Engine, rng: np.random.Generator
    ) -> None:
        self.problem = problem
        self.params = params
        self.engine = engine
        self.rng = rng

    @abstractmethod
    def run(self) -> RunResult:
        """Run to the algorithm's own end (or its round cap) and return the result."""


class Algorithm(ABC, Generic[P]):
    """Base class of every algorithm (a plugin, looked up through the registry).

    Subclasses set the class attributes, including ``Params`` and ``State``; the default
    :meth:`run` builds one ``State`` per run and runs it. :meth:`not_applicable` returns a
    reason when the algorithm does not apply to a problem; :meth:`check_params` refuses
    parameters that cannot work on a given problem (e.g. needing more rounds than the cap).
    """

    name: ClassVar[str]
    """Stable registry name, e.g. ``"sda-m"``."""
    summary: ClassVar[str]
    """One line for ``coalform algorithms``."""
    source: ClassVar[str]
    """Citation of the published algorithm, or ``"coalform"`` for our own."""
    applies_to: ClassVar[str] = "any services-model problem"
    """Where it applies, in words."""
    distributed: ClassVar[bool] = True
    """False for a centralised oracle that exchanges no messages (``optimal``): it sees no
    network, so it cannot learn of robot failures, and :func:`coalform.pipeline.solve` reports it
    not applicable under ``failures`` (the reference there is the survivors' optimum)."""
    Params: ClassVar[type[Any]] = NoParams
    """Frozen dataclass of keyword parameters with defaults."""
    lazy_imports: ClassVar[tuple[str, ...]] = ()
    """Modules a run imports lazily (so that listing algorithms stays cheap), imported by
    :meth:`prepare` before the clock starts, e.g. ``("scipy.optimize",)``."""
    State: ClassVar[type[RunState[Any]]]
    """The :class:`RunState` subclass one run is made of."""

    params: P

    def __init__(self, params: P | None = None) -> None:
        self.params = params if params is not None else self.Params()
        if not isinstance(self.params, self.Params):
            raise InvalidParameterError(
                f"{self.name}: params must be {self.Params.__name__}, got {type(params).__name__}"
            )

    @classmethod
    def from_options(cls, options: Mapping[str, Any] | None = None) -> Algorithm[Any]:
        """Build from ``{name: value}`` (values may be strings, as on the command line)."""
        return cls(cls.parse_params(options or {}))

    @classmethod
    def parse_params(cls, options: Mapping[str, Any]) -> Any:
        """Validate names and convert values to the ``Params`` field types."""
        fields = {f.name: f for f in dataclasses.fields(cls.Params)}
        hints = typing.get_type_hints(cls.Params)
        values: dict[str, Any] = {}
        for key, raw in options.items():
            if key not in fields:
                valid = ", ".join(sorted(fields)) or "none"
                raise InvalidParameterError(
                    f"{cls.name}: unknown parameter {key!r}; valid parameters: {valid}"
                )
            try:
                values[key] = parse_param_value(raw, hints[key])
            except (TypeError, ValueError) as exc:
                raise InvalidParameterError(f"{cls.name}: parameter {key}: {exc}") from exc
        try:
            return cls.Params(**values)
        except (TypeError, ValueError) as exc:
            raise InvalidParameterError(f"{cls.name}: {exc}") from exc

    def param_dict(self) -> dict[str, Any]:
        """The parameters as a flat dict (for outcome rows)."""
        return dict(dataclasses.asdict(self.params))  # type: ignore[call-overload]

    def not_applicable(self, problem: Problem) -> str | None:
        """A reason why the algorithm does not apply to ``problem``, or None."""
        return None

    def check_params(self, problem: Problem) -> None:
        """Raise :class:`InvalidParameterError` when the parameters cannot work on ``problem``.

        Called before any work (e.g. an epsilon so small that the auction would need more
        rounds than its cap allows). The default accepts everything.
        """

    @classmethod
    def prepare(cls) -> None:
        """Do this algorithm's one-time setup in this process: import :attr:`lazy_imports`.

        :func:`coalform.pipeline.solve` and the experiment harness call it before the clock of a
        run starts, so that ``runtime_s`` measures the algorithm, not the imports of the first
        run in a process. It must be idempotent and cheap once done; a subclass with more
        one-time setup (tables, compilation) overrides it and calls ``super().prepare()``.

        Examples
        --------
        >>> import sys
        >>> from coalform.algorithms.registry import get
        >>> get("sda-m").prepare()
        >>> "scipy.optimize" in sys.modules
        True
        """
        for module in cls.lazy_imports:
            importlib.import_module(module)

    def run(self, problem: Problem, *, engine: Engine, rng: np.random.Generator) -> RunResult:
        """Form coalitions for ``problem``, communicating only through ``engine``."""
        return self.State(problem, self.params, engine=engine, rng=rng).run()

    supports_warm: ClassVar[bool] = False
    """True when :meth:`warm_start` can re-form from a standing assignment."""

    def warm_start(
        self, problem: Problem, warm: WarmStart, *, engine: Engine, rng: np.random.Generator
    ) -> RunResult | None:
        """Re-form coalitions for ``problem`` from the agents' state after their last run.

        A warm re-formation is a run of the distributed protocol through ``engine`` (every
        message counted), resuming from :attr:`WarmStart.memory` instead of from nothing. It
        returns ``None`` when it cannot resume here (no memory, or a deployment it does not
        handle warm): the caller then runs :meth:`run` from scratch and records that it did.
        The default (``supports_warm`` False) always returns ``None``.
        """
        return None

    @classmethod
    def describe(cls) -> dict[str, Any]:
        """``{name, summary, source, applies_to, params}`` for ``coalform algorithms --json``."""
        params = {}
        for f in dataclasses.fields(cls.Params):
            default = f.default if f.default is not dataclasses.MISSING else None
            params[f.name] = {
                "default": default,
                "type": _type_name(typing.get_type_hints(cls.Params)[f.name]),
                "doc": f.metadata.get("doc", ""),
            }
        return {
            "name": cls.name,
            "summary": cls.summary,
            "source": cls.source,
            "applies_to": cls.applies_to,
            "params": params,
        }


def _type_name(hint: Any) -> str:
    """``int``, ``float | None``, ``one of any|open``: a parameter's type for humans."""
    origin = typing.get_origin(hint)
    if origin is typing.Literal:
        return "one of " + "|".join(str(a) for a in typing.get_args(hint))
    if origin in (typing.Union, types.UnionType):
        return " | ".join(_type_name(a) for a in typing.get_args(hint))
    if hint is type(None):
        return "None"
    return str(getattr(hint, "__name__", hint))


def parse_param_pairs(pairs: Sequence[str]) -> dict[str, str]:
    """``["key=value", ...]`` (the CLI's repeated ``--param``) as ``{key: value}``, stripped.

    Examples
    --------
    >>> parse_param_pairs(["eps_inc = 2", "trace=true"])
    {'eps_inc': '2', 'trace': 'true'}
    >>> parse_param_pairs(["oops"])
    Traceback (most recent call last):
    ...
    coalform.errors.InvalidParameterError: --param 'oops': use KEY=VALUE
    >>> parse_param_pairs(["a=1", "a=2"])
    Traceback (most recent call last):
    ...
    coalform.errors.InvalidParameterError: --param a: given more than once ('1' and '2')
    """
    params: dict[str, str] = {}
    for pair in pairs:
        key, sep, value = pair.partition("=")
        key = key.strip()
        if not sep or not key:
            raise InvalidParameterError(f"--param {pair!r}: use KEY=VALUE")
        if key in params:  # silently keeping the last one hides a typo
            raise InvalidParameterError(
                f"--param {key}: given more than once ({params[key]!r} and {value.strip()!r})"
            )
        params[key] = value.strip()
    return params


def parse_param_value(raw: Any, hint: Any) -> Any:
    """Convert ``raw`` (often a string) to the annotated type ``hint``.

    Supports ``int`` (within int64: ``|x| < 2**63``), ``float`` (finite: ``nan`` and ``inf``
    are refused, as is a decimal that overflows, like ``1e400``), ``bool``, ``str``,
    ``Literal[...]`` and ``X | None`` (``none``, ``null`` or empty for None). Ranges beyond
    these are each parameter's own rule (its dataclass's ``__post_init__``).

    Examples
    --------
    >>> parse_param_value("2.5", float), parse_param_value("none", int | None)
    (2.5, None)
    >>> parse_param_value("inf", float)
    Traceback (most recent call last):
    ...
    ValueError: must be a finite number, got 'inf'
    """
    origin = typing.get_origin(hint)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(hint) if a is not type(None)]
        if raw is None or (isinstance(raw, str) and raw.lower() in ("none", "null", "")):
            return None
        return parse_param_value(raw, args[0])
    if origin is typing.Literal:
        allowed = typing.get_args(hint)
        if raw not in allowed:
            raise ValueError(f"must be one of {', '.join(map(str, allowed))}, got {raw!r}")
        return raw
    if hint is bool:
        if isinstance(raw, bool):
            return raw
        text = str(raw).strip().lower()
        if text in ("1", "true", "yes", "on"):
            return True
        if text in ("0", "false", "no", "off"):
            return False
        raise ValueError(f"must be true or false, got {raw!r}")
    if hint is int:
        if isinstance(raw, bool) or isinstance(raw, float):
            raise ValueError(f"must be an integer, got {raw!r}")
        if isinstance(raw, int):
            value = raw
        else:
            text = str(raw).strip()
            if len(text.lstrip("+-")) > 19:  # beyond int64 (and no huge int parsing)
                raise ValueError(f"must be an integer with |x| < 2**63, got {text[:24]!r}...")
            try:
                value = int(text)
            except ValueError:
                raise ValueError(f"must be an integer, got {raw!r}") from None
        if not -(2**63) < value < 2**63:
            raise ValueError(f"must be an integer with |x| < 2**63, got {value}")
        return value
    if hint is float:
        if isinstance(raw, bool):
            raise ValueError(f"must be a number, got {raw!r}")
        if isinstance(raw, int | float):
            try:
                number = float(raw)
            except OverflowError:
                raise ValueError(f"must be a finite number, got {raw!r}") from None
        else:
            try:
                number = float(str(raw).strip())
            except ValueError:
                raise ValueError(f"must be a number, got {raw!r}") from None
        if not math.isfinite(number):
            raise ValueError(f"must be a finite number, got {raw!r}")
        return number
    if hint is str:
        return str(raw)
    raise TypeError(f"unsupported parameter type {hint!r}")
