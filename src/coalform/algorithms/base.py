"""The template every coalition formation algorithm follows, and typed parameters.

An algorithm is two classes and a dataclass:

* a frozen dataclass of parameters (module level, e.g. ``SdaParams``) deriving from
  :class:`~coalform.algorithms.params.Params`, every field declared with
  :func:`~coalform.algorithms.params.param`: its default, bounds or choices, and doc line,
  checked and documented by the template (:mod:`coalform.algorithms.params`);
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
from abc import ABC, abstractmethod
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, ClassVar, Generic, TypeVar

import numpy as np

from coalform.algorithms.params import (
    Params,
    check_params,
    describe_params,
    param,
    parse_options,
    parse_param_pairs,
    parse_param_value,
)
from coalform.allocation import Allocation
from coalform.errors import InvalidParameterError
from coalform.network.engine import Engine
from coalform.problem.model import Problem

__all__ = [
    "Algorithm",
    "NoParams",
    "Params",
    "RunResult",
    "RunState",
    "WarmStart",
    "param",
    "parse_param_pairs",
    "parse_param_value",
]

P = TypeVar("P")
"""The type of an algorithm's parameters (a frozen dataclass)."""


@dataclass(frozen=True)
class NoParams(Params):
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
    """Frozen dataclass of keyword parameters with defaults (a
    :class:`~coalform.algorithms.params.Params` subclass, or any frozen dataclass whose fields
    carry the same metadata)."""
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
        if not isinstance(self.params, Params):  # a plain dataclass is checked here instead
            check_params(self.params, owner=self.name)

    @classmethod
    def from_options(cls, options: Mapping[str, Any] | None = None) -> Algorithm[Any]:
        """Build from ``{name: value}`` (values may be strings, as on the command line)."""
        return cls(cls.parse_params(options or {}))

    @classmethod
    def parse_params(cls, options: Mapping[str, Any]) -> Any:
        """Validate names, convert values to the ``Params`` field types and check their bounds
        (:func:`~coalform.algorithms.params.parse_options`); errors name the algorithm."""
        return parse_options(cls.Params, options, owner=cls.name)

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
        """``{name, summary, source, applies_to, params}`` for ``coalform algorithms --json``;
        ``params`` maps each parameter to its ``default``, ``type``, ``bounds`` and ``doc``
        (:func:`~coalform.algorithms.params.describe_params`)."""
        return {
            "name": cls.name,
            "summary": cls.summary,
            "source": cls.source,
            "applies_to": cls.applies_to,
            "params": describe_params(cls.Params),
        }
