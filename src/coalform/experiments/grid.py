"""Experiment grids: the data model of a grid and its expansion into a list of trials.

A :class:`Grid` names its algorithms (:class:`AlgorithmSpec`, with parameters), the collective
sizes, percent tasks and compositions ``(service_types, services_per_robot)``, the instances
per combination, a base seed, per-trial time and memory limits, the network topologies, and
*applicability rules* written as data (:class:`Rule`); :meth:`Grid.trials` expands it into
:class:`Trial` records. The model knows no file: :mod:`coalform.experiments.grid_toml` reads
a grid (a built-in profile or a TOML file, :func:`~coalform.experiments.grid_toml.load_grid`)
and validates it into a :class:`Grid` (the file format is documented there); every problem is
reported with the file, the field and the reason (:class:`~coalform.errors.InvalidGridError`).

Seeds: an instance's problem seed is ``derive_seed(base_seed, robots, percent_tasks,
service_types, services_per_robot, instance)``, so every algorithm sees the same problems; an
algorithm's run seed appends the algorithm's *registry name* (variants of one algorithm with
different parameters share their random streams: a paired comparison); a random topology's seed
appends ``"topology"`` and its spec, so every algorithm sees the same network. Nothing depends
on the order in which trials are scheduled.

Network conditions (``channel``, ``failures``, ``mobility``, ``radio``; see docs/network.md)
are dimensions too. A trial on a condition other than the default adds it to its key and to its
run seed (the defaults add nothing to keys, seeds and spec hashes); its *network
seed* (who crashes when, how robots move) is ``derive_seed(network_base_seed, robots,
percent_tasks, service_types, services_per_robot, instance, "network", topology)``
(``network_base_seed`` defaults to ``base_seed``), shared by every algorithm
and every condition of an instance: a paired comparison, and nested crash sets across crash
fractions. The default crash window (the first half of the algorithm's lossless run) comes from
the algorithm's *lossless trial* on the instance, topology and radio (:meth:`Trial.reference`,
run seed :attr:`Trial.lossless_seed`), not from a lossless run with the crash trial's own seed:
one window per algorithm, instance and topology, so every loss level of an algorithm faces the
same crash rounds, and the harness runs that reference once, not once per crash trial.
Mobility applies to geometric topologies only; other topologies run without it.

A grid with *mission axes* (:class:`MissionAxes`: the strategies and the timeline parameters)
plays dynamic missions instead (:class:`MissionTrial`, :meth:`Grid.missions`): each instance's
problem is the start of a mission whose timeline is generated from the axes, replayed by every
algorithm and strategy. Its timeline seed is ``derive_seed(problem seed, "timeline",
arrival_rate, lifetime, fail_rate, rejoin_after, horizon)``; its run seed is the problem seed
(every algorithm and strategy plays the same missions: a paired comparison). A grid plays
missions or runs static trials, never both; one database may hold both kinds (two grids).
"""

from __future__ import annotations

import dataclasses
import hashlib
import importlib.resources
import itertools
import json
import math
import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from coalform.limits import MAX_TIME_LIMIT_S
from coalform.seeding import derive_seed

if TYPE_CHECKING:
    from coalform.scenario import Scenario

DEFAULT_RADIO = "latency=2ms,rate=250kbps"
"""The canonical radio spec of the defaults (:class:`coalform.network.radio.RadioSpec`)."""
_NETWORK_DEFAULTS = {
    "channel": "none",
    "failures": "none",
    "mobility": "none",
    "radio": DEFAULT_RADIO,
}

__all__ = [
    "DEFAULT_RADIO",
    "MAX_ROBOTS",
    "MAX_TRIALS",
    "PROFILES",
    "STRATEGIES",
    "TRIAL_FIELDS",
    "AlgorithmSpec",
    "AnyTrial",
    "Grid",
    "MissionAxes",
    "MissionTrial",
    "Rule",
    "Trial",
    "parse_duration",
    "profile_path",
]

MAX_TRIALS = 100_000
"""The most trials a grid may expand to unless the caller lifts the limit (``--max-trials``):
beyond it, a typo (``instances = 1000000000``) would fill the memory before the first trial."""
MAX_ROBOTS = 10**9
"""The largest collective size a grid may name (as ``coalform generate --robots``)."""
MAX_INT = 2**63 - 1
"""The largest base seed or instance count (SQLite's integers)."""

PROFILES: tuple[str, ...] = (
    "paper",
    "viability",
    "quick",
    "reproduction",
    "robustness",
    "dynamic",
)
"""The built-in profiles (``src/coalform/experiments/profiles/NAME.toml``)."""

TRIAL_FIELDS: tuple[str, ...] = (
    "robots",
    "percent_tasks",
    "service_types",
    "services_per_robot",
    "tasks",
    "homogeneous",
    "instance",
)
"""Fields a rule's ``when`` / ``require`` may test."""

_DURATION_UNITS = {"": 1.0, "s": 1.0, "sec": 1.0, "m": 60.0, "min": 60.0, "h": 3600.0, "d": 86400.0}


def parse_duration(value: str | int | float) -> float:
    """Seconds from a number or ``"90s"``, ``"10min"``, ``"12h"``, ``"1.5h"``, ``"2d"``.

    Examples
    --------
    >>> parse_duration("12h"), parse_duration("10min"), parse_duration(2.5)
    (43200.0, 600.0, 2.5)
    """
    if isinstance(value, bool):
        raise ValueError("must be a number of seconds or a string like '10min'")
    if isinstance(value, int | float):
        try:
            seconds = float(value)
        except OverflowError:  # an int past a double's range
            seconds = math.inf if value > 0 else -math.inf
    else:
        match = re.fullmatch(r"\s*([0-9]*\.?[0-9]+)\s*([A-Za-z]*)\s*", value)
        if not match or match.group(2).lower() not in _DURATION_UNITS:
            raise ValueError(f"{value!r}: use seconds or a number with s, min, h or d")
        seconds = float(match.group(1)) * _DURATION_UNITS[match.group(2).lower()]
    if not math.isfinite(seconds) or seconds <= 0:
        raise ValueError(f"{value!r} must be a positive duration")
    if seconds > MAX_TIME_LIMIT_S:
        raise ValueError(f"{value!r} is longer than a year ({MAX_TIME_LIMIT_S:.0f} s)")
    return seconds


@dataclass(frozen=True)
class AlgorithmSpec:
    """One algorithm entry of a grid."""

    name: str
    """Registry name."""
    label: str
    """Name in the results (unique within the grid)."""
    params: tuple[tuple[str, Any], ...] = ()
    time_limit_s: float | None = None
    memory_limit_bytes: int | None = None

    @property
    def params_dict(self) -> dict[str, Any]:
        """The parameters as a dict."""
        return dict(self.params)


@dataclass(frozen=True)
class Rule:
    """An applicability rule: trials it applies to must satisfy ``require``."""

    algorithms: tuple[str, ...] = ()
    when: tuple[tuple[str, Any], ...] = ()
    require: tuple[tuple[str, Any], ...] = ()
    reason: str = ""

    def applies(self, spec: AlgorithmSpec, values: Mapping[str, Any]) -> bool:
        """Whether this rule concerns ``spec`` on a trial with these field values."""
        if (
            self.algorithms
            and spec.name not in self.algorithms
            and spec.label not in self.algorithms
        ):
            return False
        return all(_holds(values[k], cond) for k, cond in self.when)

    def excludes(self, spec: AlgorithmSpec, values: Mapping[str, Any]) -> bool:
        """Whether this rule removes the trial (it applies and ``require`` fails)."""
        return self.applies(spec, values) and not all(
            _holds(values[k], cond) for k, cond in self.require
        )


def _holds(value: Any, cond: Any) -> bool:
    if isinstance(cond, tuple) and cond and cond[0] == "bounds":
        bounds = dict(cond[1])
        return (
            ("min" not in bounds or value >= bounds["min"])
            and ("max" not in bounds or value <= bounds["max"])
            and ("gt" not in bounds or value > bounds["gt"])
            and ("lt" not in bounds or value < bounds["lt"])
        )
    if isinstance(cond, tuple) and cond and cond[0] == "in":
        return value in cond[1]
    return bool(value == cond)


@dataclass(frozen=True)
class Trial:
    """One trial: an algorithm on one generated instance, under limits.

    ``seed`` is the problem's (instance's) seed, ``run_seed`` the algorithm's. ``key`` is unique
    within any grid and stable; ``spec_hash`` fingerprints every setting that could change the
    trial's outcome (the results store refuses to mix trials of equal key and different hash).
    """

    grid: str
    algorithm: str
    """The label (the ``algorithm`` column of the results)."""
    registry_name: str
    params: tuple[tuple[str, Any], ...]
    robots: int
    percent_tasks: int | float
    service_types: int
    services_per_robot: int
    instance: int
    seed: int
    run_seed: int
    topology: str
    topology_seed: int
    time_limit_s: float
    memory_limit_bytes: int | None
    optimum_time_limit_s: float
    plugins: tuple[str, ...] = field(default=(), compare=False)
    channel: str = "none"
    failures: str = "none"
    mobility: str = "none"
    radio: str = DEFAULT_RADIO
    network_seed: int = 0
    lossless_seed: int = 0
    """The run seed of this algorithm's lossless trial on the instance, topology and radio:
    the seed of the reference run whose rounds give the default crash window."""

    @property
    def needs_reference(self) -> bool:
        """True when the trial's failures draw their crash rounds in the default window (the
        first half of the algorithm's lossless run), which needs that run's rounds."""
        from coalform.network.failures import parse_failures

        spec = parse_failures(self.failures)
        return not spec.none and spec.at is None

    def reference(self) -> Trial | None:
        """The lossless trial whose rounds give this trial's crash window (this algorithm,
        instance, topology and radio, no channel effect, failures or mobility, run seed
        :attr:`lossless_seed`), or None when the trial needs none. It is the very trial the
        grid runs on the perfect network when its conditions include ``none``: one reference
        per algorithm, instance and topology, shared by every loss and crash level.

        Examples
        --------
        >>> from coalform.experiments.grid_toml import load_grid
        >>> t = next(t for t in load_grid("robustness").trials() if t.failures != "none")
        >>> ref = t.reference()
        >>> (ref.channel, ref.failures, ref.run_seed == t.lossless_seed, ref.reference())
        ('none', 'none', True, None)
        """
        if not self.needs_reference:
            return None
        # the one rule of what a reference keeps: NetworkSpecs.lossless
        network: dict[str, Any] = self.scenario().network.lossless().to_columns()
        return dataclasses.replace(self, **network, run_seed=self.lossless_seed)

    def scenario(self) -> Scenario:
        """The trial's :class:`~coalform.scenario.Scenario`: its topology (drawn from
        :attr:`topology_seed`), network conditions, run and network seeds, and limits.

        Examples
        --------
        >>> from coalform.experiments.grid_toml import load_grid
        >>> t = next(t for t in load_grid("robustness").trials() if t.failures != "none")
        >>> s = t.scenario()
        >>> (str(s.network.failures), s.seed == t.run_seed, s.to_columns()["topology_seed"]
        ...  == t.topology_seed)
        ('crash=0.01', True, True)
        """
        from coalform.scenario import Scenario

        return Scenario.parse(
            topology=self.topology,
            seed=self.run_seed,
            topology_seed=self.topology_seed,
            network_seed=self.network_seed,
            time_limit=self.time_limit_s,
            memory_limit=self.memory_limit_bytes,
            channel=self.channel,
            failures=self.failures,
            mobility=self.mobility,
            radio=self.radio,
        )

    def network(self) -> dict[str, str]:
        """The conditions that differ from the perfect network's defaults."""
        out = {}
        for name, value in (
            ("channel", self.channel),
            ("failures", self.failures),
            ("mobility", self.mobility),
            ("radio", self.radio),
        ):
            if value != _NETWORK_DEFAULTS[name]:
                out[name] = value
        return out

    @property
    def key(self) -> str:
        """The unique, human-readable trial key."""
        net = "".join(f"|{k}={v}" for k, v in self.network().items())
        return (
            f"{self.algorithm}|n={self.robots}|p={self.percent_tasks}|S={self.service_types}"
            f"|k={self.services_per_robot}|{self.topology}{net}|i={self.instance}"
        )

    @property
    def params_json(self) -> str:
        """Parameters as canonical JSON text."""
        return json.dumps(dict(self.params), sort_keys=True)

    @property
    def spec_hash(self) -> str:
        """SHA-256 (16 hex digits) of every outcome-relevant setting."""
        doc = {
            "key": self.key,
            "registry_name": self.registry_name,
            "params": dict(self.params),
            "seed": self.seed,
            "run_seed": self.run_seed,
            "topology_seed": self.topology_seed,
            "time_limit_s": self.time_limit_s,
            "memory_limit_bytes": self.memory_limit_bytes,
            "optimum_time_limit_s": self.optimum_time_limit_s,
        }
        if self.network():
            doc["network_seed"] = self.network_seed
        if self.needs_reference:
            doc["lossless_seed"] = self.lossless_seed  # the crash window's reference run
        text = json.dumps(doc, sort_keys=True).encode()
        return hashlib.sha256(text).hexdigest()[:16]

    @property
    def tasks(self) -> int:
        """``floor(robots * percent_tasks / 100)``."""
        from fractions import Fraction

        return int(Fraction(self.robots) * Fraction(str(self.percent_tasks)) // 100)


STRATEGIES: tuple[str, ...] = ("warm", "restart")
"""The re-formation strategies of a mission (:func:`coalform.dynamics.run_mission`)."""


@dataclass(frozen=True)
class MissionAxes:
    """The dimensions of a mission grid beyond a trial grid's: strategies and the timeline
    generator's parameters (:func:`coalform.dynamics.generate_timeline`)."""

    strategies: tuple[str, ...]
    arrival_rates: tuple[float, ...]
    """Tasks arriving per second."""
    lifetimes: tuple[float, ...]
    """Mean seconds a task stays."""
    fail_rates: tuple[float, ...] = (0.0,)
    """Failures per robot per second."""
    rejoin_after: float = 20.0
    """Seconds until a failed robot rejoins."""
    horizon: float = 100.0
    """Mission seconds."""


@dataclass(frozen=True)
class MissionTrial:
    """One dynamic mission of a grid: an algorithm and a strategy playing one instance's
    generated timeline, under limits.

    ``key`` names every dimension (JSON text, sorted keys; the network conditions and the
    parameters only where they differ from the defaults), so a rerun skips what is done;
    ``spec_hash`` fingerprints every setting that could change the outcome.
    """

    grid: str
    algorithm: str
    """The label (the ``algorithm`` column of the missions)."""
    registry_name: str
    params: tuple[tuple[str, Any], ...]
    strategy: str
    robots: int
    percent_tasks: float
    service_types: int
    services_per_robot: int
    instance: int
    arrival_rate: float
    lifetime: float
    fail_rate: float
    rejoin_after: float
    horizon: float
    base_seed: int
    time_limit_s: float
    memory_limit_bytes: int | None
    plugins: tuple[str, ...] = field(default=(), compare=False)
    topology: str = "complete"
    channel: str = "none"
    failures: str = "none"
    mobility: str = "none"
    radio: str = DEFAULT_RADIO

    needs_reference = False
    """A mission's crash windows come from its own re-formations: no lossless reference."""

    def reference(self) -> None:
        """None: a mission needs no lossless reference trial."""
        return None

    def network(self) -> dict[str, str]:
        """The conditions that differ from the perfect network's defaults (``complete``
        topology included)."""
        out = {} if self.topology == "complete" else {"topology": self.topology}
        for name in _NETWORK_DEFAULTS:
            value = getattr(self, name)
            if value != _NETWORK_DEFAULTS[name]:
                out[name] = value
        return out

    @property
    def key(self) -> str:
        """The unique, stable mission key."""
        doc: dict[str, Any] = {
            "algorithm": self.algorithm,
            "strategy": self.strategy,
            "robots": self.robots,
            "percent_tasks": self.percent_tasks,
            "service_types": self.service_types,
            "services_per_robot": self.services_per_robot,
            "instance": self.instance,
            "arrival_rate": self.arrival_rate,
            "lifetime": self.lifetime,
            "fail_rate": self.fail_rate,
            "rejoin_after": self.rejoin_after,
            "horizon": self.horizon,
            "channel": self.channel,
        }
        doc.update({k: v for k, v in self.network().items() if k != "channel"})
        if self.params:
            doc["params"] = dict(self.params)
        return json.dumps(doc, sort_keys=True)

    @property
    def problem_seed(self) -> int:
        """The instance's seed (as a static trial's :attr:`Trial.seed`); also the run seed."""
        return derive_seed(
            self.base_seed,
            self.robots,
            self.percent_tasks,
            self.service_types,
            self.services_per_robot,
            self.instance,
        )

    @property
    def timeline_seed(self) -> int:
        """The seed of the mission's timeline (shared by every algorithm and strategy)."""
        return derive_seed(
            self.problem_seed,
            "timeline",
            self.arrival_rate,
            self.lifetime,
            self.fail_rate,
            self.rejoin_after,
            self.horizon,
        )

    @property
    def spec_hash(self) -> str:
        """SHA-256 (16 hex digits) of every outcome-relevant setting."""
        doc = {
            "key": self.key,
            "registry_name": self.registry_name,
            "seed": self.problem_seed,
            "timeline_seed": self.timeline_seed,
            "time_limit_s": self.time_limit_s,
            "memory_limit_bytes": self.memory_limit_bytes,
        }
        text = json.dumps(doc, sort_keys=True).encode()
        return hashlib.sha256(text).hexdigest()[:16]


AnyTrial = Trial | MissionTrial
"""A static trial or a dynamic mission: what the runner schedules and the store plans."""


@dataclass(frozen=True)
class Grid:
    """A validated experiment grid. :meth:`trials` expands it."""

    name: str
    description: str
    base_seed: int
    instances: int
    robots: tuple[int, ...]
    percent_tasks: tuple[int | float, ...]
    compositions: tuple[tuple[int, int], ...]
    topologies: tuple[str, ...]
    time_limit_s: float
    memory_limit_bytes: int | None
    optimum_time_limit_s: float
    algorithms: tuple[AlgorithmSpec, ...]
    rules: tuple[Rule, ...]
    plugins: tuple[str, ...] = ()
    source: str = ""
    """Where the grid came from (a file path or ``profile:NAME``)."""
    toml_text: str = field(default="", repr=False)
    skipped_algorithms: tuple[str, ...] = ()
    """Optional algorithms left out because they are not registered."""
    channels: tuple[str, ...] = ("none",)
    failures: tuple[str, ...] = ("none",)
    mobilities: tuple[str, ...] = ("none",)
    radios: tuple[str, ...] = (DEFAULT_RADIO,)
    """The network conditions (canonical spec strings), dimensions of the grid."""
    transports: tuple[str, ...] = ("raw",)
    """The ``transport`` key (its variants are already among :attr:`algorithms`)."""
    network_base_seed: int | None = None
    """The base of the network seeds (None: :attr:`base_seed`)."""
    mission: MissionAxes | None = None
    """The mission axes of a grid of dynamic missions (None: a grid of static trials)."""

    def planned(self) -> list[Trial] | list[MissionTrial]:
        """What the grid runs: :meth:`missions` for a mission grid, else :meth:`trials`."""
        return self.missions() if self.mission is not None else self.trials()

    def missions(self) -> list[MissionTrial]:
        """Every mission of a mission grid (empty for a grid of static trials), applicability
        rules applied, in a stable order: by combination, instance, timeline parameters,
        network, algorithm and strategy. (The order never changes a result.)

        Examples
        --------
        >>> from coalform.experiments.grid_toml import load_grid
        >>> ms = load_grid("dynamic").missions()
        >>> len(ms) == len({m.key for m in ms}), sorted({m.strategy for m in ms})
        (True, ['restart', 'warm'])
        """
        axes = self.mission
        if axes is None:
            return []
        out: list[MissionTrial] = []
        for combo in self.combinations():
            for i in range(self.instances):
                values = self._values(combo, i)
                runs = [spec for spec in self.algorithms if self.exclusion(spec, values) is None]
                for lam, life, fail in itertools.product(
                    axes.arrival_rates, axes.lifetimes, axes.fail_rates
                ):
                    for topo, net in ((t, c) for t in self.topologies for c in self.networks(t)):
                        for spec in runs:
                            for strategy in axes.strategies:
                                out.append(
                                    MissionTrial(
                                        grid=self.name,
                                        algorithm=spec.label,
                                        registry_name=spec.name,
                                        params=spec.params,
                                        strategy=strategy,
                                        robots=combo["robots"],
                                        percent_tasks=float(combo["percent_tasks"]),
                                        service_types=combo["service_types"],
                                        services_per_robot=combo["services_per_robot"],
                                        instance=i,
                                        arrival_rate=lam,
                                        lifetime=life,
                                        fail_rate=fail,
                                        rejoin_after=axes.rejoin_after,
                                        horizon=axes.horizon,
                                        base_seed=self.base_seed,
                                        time_limit_s=spec.time_limit_s or self.time_limit_s,
                                        memory_limit_bytes=(
                                            spec.memory_limit_bytes
                                            if spec.memory_limit_bytes is not None
                                            else self.memory_limit_bytes
                                        ),
                                        plugins=self.plugins,
                                        topology=topo,
                                        **net,
                                    )
                                )
        return out

    def networks(self, topology: str) -> list[dict[str, str]]:
        """Every combination of network conditions run on ``topology`` (mobility only on a
        geometric one)."""
        geometric = topology.strip().lower().startswith("geometric:")
        mobilities = [m for m in self.mobilities if geometric or m == "none"]
        return [
            {"channel": c, "failures": f, "mobility": m, "radio": r}
            for c, f, m, r in itertools.product(
                self.channels, self.failures, mobilities, self.radios
            )
        ]

    def combinations(self) -> list[dict[str, Any]]:
        """Every (robots, percent_tasks, service_types, services_per_robot) combination."""
        return [
            {"robots": n, "percent_tasks": p, "service_types": s, "services_per_robot": k}
            for n, p, (s, k) in itertools.product(
                self.robots, self.percent_tasks, self.compositions
            )
        ]

    def count_trials(self, limit: int | None = None) -> tuple[int, bool]:
        """``(count, exact)``: how many trials :meth:`trials` gives, without expanding them.

        The product of the dimensions is the count when no rule excludes anything; past
        ``limit``, the rules are applied per combination (when there are at most ``limit``
        combinations and no rule tests the instance) to give the exact count, and otherwise
        the product is returned as an upper bound (``exact`` False).

        Examples
        --------
        >>> from coalform.experiments.grid_toml import load_grid
        >>> g = load_grid("quick")
        >>> g.count_trials() == (len(g.trials()), True), g.count_trials(10**6)[1]
        (True, False)
        """
        nets = sum(len(self.networks(t)) for t in self.topologies)
        if self.mission is not None:  # each network condition plays every timeline, strategy
            m = self.mission
            nets *= len(m.strategies) * len(m.arrival_rates) * len(m.lifetimes)
            nets *= len(m.fail_rates)
        combos = len(self.robots) * len(self.percent_tasks) * len(self.compositions)
        bound = combos * self.instances * len(self.algorithms) * nets
        if not self.rules:
            return bound, True
        per_instance = any(
            name == "instance" for r in self.rules for name, _ in (*r.when, *r.require)
        )
        if (limit is not None and bound <= limit) or per_instance or combos > (limit or combos):
            return bound, False
        running = 0
        for combo in self.combinations():
            values = self._values(combo, 0)
            running += sum(self.exclusion(spec, values) is None for spec in self.algorithms)
        return running * self.instances * nets, True

    def _values(self, combo: Mapping[str, Any], instance: int) -> dict[str, Any]:
        from fractions import Fraction

        n, p = combo["robots"], combo["percent_tasks"]
        return {
            **combo,
            "tasks": int(Fraction(n) * Fraction(str(p)) // 100),
            "homogeneous": combo["service_types"] == combo["services_per_robot"],
            "instance": instance,
        }

    def exclusion(self, spec: AlgorithmSpec, values: Mapping[str, Any]) -> str | None:
        """The reason of the first rule that removes this trial, or None when it runs."""
        for rule in self.rules:
            if rule.excludes(spec, values):
                return rule.reason or "excluded by an applicability rule"
        return None

    def excluded(self) -> list[tuple[str, dict[str, Any], str]]:
        """``(label, combination, reason)`` for every algorithm x combination left out."""
        out = []
        for combo in self.combinations():
            values = self._values(combo, 0)
            for spec in self.algorithms:
                why = self.exclusion(spec, values)
                if why is not None:
                    out.append((spec.label, combo, why))
        return out

    def trials(self) -> list[Trial]:
        """Every trial of the grid, applicability rules applied, in a stable order.

        Ordered by combination, then instance, then algorithm, so the algorithms of one
        instance run close together. (The order never changes a result.) Empty for a grid of
        dynamic missions (:meth:`missions`; :meth:`planned` gives either).

        Examples
        --------
        >>> from coalform.experiments.grid_toml import load_grid
        >>> g = load_grid("quick")
        >>> ts = g.trials()
        >>> len(ts) == len({t.key for t in ts})
        True
        """
        if self.mission is not None:
            return []  # a mission grid plays missions: :meth:`missions`
        out: list[Trial] = []
        net_base = self.base_seed if self.network_base_seed is None else self.network_base_seed
        for combo in self.combinations():
            n, p = combo["robots"], combo["percent_tasks"]
            s, k = combo["service_types"], combo["services_per_robot"]
            per_instance = any(
                name == "instance" for r in self.rules for name, _ in (*r.when, *r.require)
            )
            first = self._values(combo, 0)
            runs = {spec.label: self.exclusion(spec, first) is None for spec in self.algorithms}
            if not per_instance and not any(runs.values()):
                continue  # nothing runs in any instance: do not walk them (2**53 of them, say)
            for i in range(self.instances):
                values = self._values(combo, i)
                seed = derive_seed(self.base_seed, n, p, s, k, i)
                for spec in self.algorithms:
                    if per_instance:
                        runs[spec.label] = self.exclusion(spec, values) is None
                    if not runs[spec.label]:
                        continue
                    for topo, net in ((t, c) for t in self.topologies for c in self.networks(t)):
                        extra = tuple(v for k, v in net.items() if v != _NETWORK_DEFAULTS[k])
                        radio = tuple(v for v in (net["radio"],) if v != DEFAULT_RADIO)
                        out.append(
                            Trial(
                                grid=self.name,
                                algorithm=spec.label,
                                registry_name=spec.name,
                                params=spec.params,
                                robots=n,
                                percent_tasks=p,
                                service_types=s,
                                services_per_robot=k,
                                instance=i,
                                seed=seed,
                                run_seed=derive_seed(
                                    self.base_seed, n, p, s, k, i, spec.name, *extra
                                ),
                                topology=topo,
                                topology_seed=derive_seed(
                                    self.base_seed, n, p, s, k, i, "topology", topo
                                ),
                                time_limit_s=spec.time_limit_s or self.time_limit_s,
                                memory_limit_bytes=(
                                    spec.memory_limit_bytes
                                    if spec.memory_limit_bytes is not None
                                    else self.memory_limit_bytes
                                ),
                                optimum_time_limit_s=self.optimum_time_limit_s,
                                plugins=self.plugins,
                                network_seed=derive_seed(net_base, n, p, s, k, i, "network", topo),
                                lossless_seed=derive_seed(
                                    self.base_seed, n, p, s, k, i, spec.name, *radio
                                ),
                                **net,
                            )
                        )
        return out


def profile_path(name: str) -> Path:
    """The TOML file of a built-in profile."""
    ref = importlib.resources.files("coalform.experiments") / "profiles" / f"{name}.toml"
    return Path(str(ref))
