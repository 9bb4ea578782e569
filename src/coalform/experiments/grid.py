"""Experiment grids: a TOML file (or a built-in profile) expanded into a list of trials.

A grid names its algorithms (with parameters), the collective sizes, percent tasks and
compositions ``(service_types, services_per_robot)``, the instances per combination, a base
seed, per-trial time and memory limits, the network topologies, and *applicability rules*
written as data. :func:`load_grid` validates everything and reports every problem with the
file, the field and the reason (:class:`~coalform.errors.InvalidGridError`).

File format (every key but ``name``, ``robots``, ``percent_tasks``, a composition, ``time_limit``
and ``[[algorithms]]`` is optional)::

    name = "mine"
    description = "free text"
    base_seed = 1
    instances = 25
    robots = [25, 50, 100]
    percent_tasks = [10, 50]
    compositions = [[1, 1], [5, 1]]      # (S, k) pairs; or the cross product of
    # service_types = [1, 5, 10]          #   these two lists, filtered by k <= S
    # services_per_robot = [1, 5]
    topology = "complete"                # or a list of topology specs
    time_limit = "10min"                 # seconds, or "90s", "10min", "12h"
    memory_limit = "8GB"                 # bytes or "512MiB", "8GB"; optional
    optimum_time_limit = 60              # the MILP's limit for unachievable missions
    plugins = ["my_algorithms.py"]       # modules or files (relative to the grid) that
                                         # register extra algorithms
    [[algorithms]]
    name = "rachna"                      # a registered algorithm
    label = "rachna-eps2"                # the name in results (default: name); unique
    params = { eps_inc = 2 }
    time_limit = "1h"                    # per-algorithm overrides of the limits
    optional = false                     # true: skipped with a warning if not registered
    [[rules]]                            # a trial runs only if every rule that applies holds
    algorithms = ["grape"]               # applies to these names or labels (default: all)
    when = { percent_tasks = 1 }         # ... and to trials matching this (default: all)
    require = { service_types = 1 }      # what such a trial must satisfy
    reason = "GRAPE has no services model"

Conditions map a trial field (``robots``, ``percent_tasks``, ``service_types``,
``services_per_robot``, ``tasks``, ``homogeneous``, ``instance``) to a value (equality), a list
(membership) or a table of bounds ``{min, max, gt, lt}`` (``min``/``max`` inclusive).

Seeds: an instance's problem seed is ``derive_seed(base_seed, robots, percent_tasks,
service_types, services_per_robot, instance)``, so every algorithm sees the same problems; an
algorithm's run seed appends the algorithm's *registry name* (variants of one algorithm with
different parameters share their random streams: a paired comparison); a random topology's seed
appends ``"topology"`` and its spec, so every algorithm sees the same network. Nothing depends
on the order in which trials are scheduled.
"""

from __future__ import annotations

import dataclasses
import hashlib
import importlib
import importlib.resources
import importlib.util
import itertools
import json
import logging
import math
import re
import sys
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from coalform.errors import CoalformError, InvalidGridError, Issue
from coalform.limits import parse_memory
from coalform.seeding import derive_seed

__all__ = [
    "PROFILES",
    "AlgorithmSpec",
    "Grid",
    "Rule",
    "Trial",
    "load_grid",
    "load_plugins",
    "parse_duration",
    "profile_path",
]

log = logging.getLogger(__name__)

PROFILES: tuple[str, ...] = ("paper", "viability", "quick")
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

_TOPOLOGIES = ("complete", "geometric", "grid", "ring", "small-world")
_TOP_KEYS = {
    "name",
    "description",
    "base_seed",
    "instances",
    "robots",
    "percent_tasks",
    "compositions",
    "service_types",
    "services_per_robot",
    "topology",
    "time_limit",
    "memory_limit",
    "optimum_time_limit",
    "plugins",
    "algorithms",
    "rules",
}
_ALGO_KEYS = {"name", "label", "params", "time_limit", "memory_limit", "optional"}
_RULE_KEYS = {"algorithms", "when", "require", "reason"}
_BOUND_KEYS = {"min", "max", "gt", "lt"}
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
        seconds = float(value)
    else:
        match = re.fullmatch(r"\s*([0-9]*\.?[0-9]+)\s*([A-Za-z]*)\s*", value)
        if not match or match.group(2).lower() not in _DURATION_UNITS:
            raise ValueError(f"{value!r}: use seconds or a number with s, min, h or d")
        seconds = float(match.group(1)) * _DURATION_UNITS[match.group(2).lower()]
    if not math.isfinite(seconds) or seconds <= 0:
        raise ValueError(f"{value!r} must be a positive duration")
    return seconds


def _plain_number(x: float | int) -> int | float:
    """Integral floats become ints, so ``10`` and ``10.0`` derive the same seed."""
    if isinstance(x, float) and x.is_integer():
        return int(x)
    return x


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

    @property
    def key(self) -> str:
        """The unique, human-readable trial key."""
        return (
            f"{self.algorithm}|n={self.robots}|p={self.percent_tasks}|S={self.service_types}"
            f"|k={self.services_per_robot}|{self.topology}|i={self.instance}"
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
        text = json.dumps(doc, sort_keys=True).encode()
        return hashlib.sha256(text).hexdigest()[:16]

    @property
    def tasks(self) -> int:
        """``floor(robots * percent_tasks / 100)``."""
        from fractions import Fraction

        return int(Fraction(self.robots) * Fraction(str(self.percent_tasks)) // 100)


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

    def combinations(self) -> list[dict[str, Any]]:
        """Every (robots, percent_tasks, service_types, services_per_robot) combination."""
        return [
            {"robots": n, "percent_tasks": p, "service_types": s, "services_per_robot": k}
            for n, p, (s, k) in itertools.product(
                self.robots, self.percent_tasks, self.compositions
            )
        ]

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
        instance run close together. (The order never changes a result.)

        Examples
        --------
        >>> g = load_grid("quick")
        >>> ts = g.trials()
        >>> len(ts) == len({t.key for t in ts})
        True
        """
        out: list[Trial] = []
        for combo in self.combinations():
            n, p = combo["robots"], combo["percent_tasks"]
            s, k = combo["service_types"], combo["services_per_robot"]
            per_instance = any(
                name == "instance" for r in self.rules for name, _ in (*r.when, *r.require)
            )
            first = self._values(combo, 0)
            runs = {spec.label: self.exclusion(spec, first) is None for spec in self.algorithms}
            for i in range(self.instances):
                values = self._values(combo, i)
                seed = derive_seed(self.base_seed, n, p, s, k, i)
                for spec in self.algorithms:
                    if per_instance:
                        runs[spec.label] = self.exclusion(spec, values) is None
                    if not runs[spec.label]:
                        continue
                    for topo in self.topologies:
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
                                run_seed=derive_seed(self.base_seed, n, p, s, k, i, spec.name),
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
                            )
                        )
        return out


def profile_path(name: str) -> Path:
    """The TOML file of a built-in profile."""
    ref = importlib.resources.files("coalform.experiments") / "profiles" / f"{name}.toml"
    return Path(str(ref))


_PLUGINS_LOADED: dict[str, object] = {}


def load_plugins(plugins: Sequence[str]) -> None:
    """Import plugin modules (dotted names) or files (paths ending in ``.py``), once each.

    Importing a plugin registers its algorithms (``coalform.algorithms.register``).
    """
    for plugin in plugins:
        if plugin in _PLUGINS_LOADED:
            continue
        if plugin.endswith(".py"):
            path = Path(plugin)
            mod_name = "coalform_plugin_" + hashlib.sha256(str(path).encode()).hexdigest()[:12]
            spec = importlib.util.spec_from_file_location(mod_name, path)
            if spec is None or spec.loader is None:
                raise ImportError(f"cannot load plugin file {path}")
            module = importlib.util.module_from_spec(spec)
            sys.modules[mod_name] = module
            try:
                spec.loader.exec_module(module)
            except BaseException:
                del sys.modules[mod_name]
                raise
        else:
            module = importlib.import_module(plugin)
        _PLUGINS_LOADED[plugin] = module


def load_grid(name_or_path: str | Path) -> Grid:
    """Load and validate a grid: a built-in profile name (see :data:`PROFILES`) or a TOML path.

    Every problem found is reported at once, each with the file, the field and the reason.

    Examples
    --------
    >>> g = load_grid("quick")
    >>> g.name, g.time_limit_s, "optimal" in [a.label for a in g.algorithms]
    ('quick', 5.0, True)
    >>> load_grid("no-such-profile")
    Traceback (most recent call last):
    ...
    coalform.errors.InvalidGridError: no-such-profile: 1 problem(s) found
      $: not a file and not a built-in profile (paper, viability, quick)
    """
    text_name = str(name_or_path)
    path = Path(name_or_path)
    if isinstance(name_or_path, str) and name_or_path in PROFILES and not path.is_file():
        path = profile_path(name_or_path)
        source = str(path)
    elif path.is_file():
        source = str(path)
    else:
        raise InvalidGridError(
            [Issue("$", f"not a file and not a built-in profile ({', '.join(PROFILES)})")],
            source=text_name,
        )
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise InvalidGridError([Issue("$", f"cannot read: {exc}")], source=source) from exc
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise InvalidGridError([Issue("$", f"not TOML: {exc}")], source=source) from exc
    return _parse(doc, text=text, source=source, base_dir=path.resolve().parent)


def _parse(doc: dict[str, Any], *, text: str, source: str, base_dir: Path) -> Grid:
    issues: list[Issue] = []

    def bad(where: str, why: str) -> None:
        issues.append(Issue(where, why))

    for key in sorted(set(doc) - _TOP_KEYS):
        bad(key, f"unknown field; valid fields: {', '.join(sorted(_TOP_KEYS))}")

    name = doc.get("name")
    if not isinstance(name, str) or not re.fullmatch(r"[A-Za-z0-9_.\-]+", name or ""):
        bad("name", "required: a string of letters, digits, '.', '_' or '-'")
        name = "invalid"
    description = doc.get("description", "")
    if not isinstance(description, str):
        bad("description", "must be a string")
        description = ""

    def integer(key: str, default: int | None, minimum: int) -> int:
        value = doc.get(key, default)
        if value is None:
            bad(key, "required")
            return minimum
        if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
            bad(key, f"must be an integer >= {minimum}, got {value!r}")
            return minimum
        return value

    base_seed = integer("base_seed", 0, 0)
    instances = integer("instances", 1, 1)

    def number_list(
        key: str, *, integral: bool, minimum: float, exclusive: bool, maximum: float = math.inf
    ) -> list[Any]:
        value = doc.get(key)
        if value is None:
            return []
        if not isinstance(value, list) or not value:
            bad(key, "must be a non-empty list of numbers")
            return []
        out: list[Any] = []
        for i, x in enumerate(value):
            ok_type = isinstance(x, int) if integral else isinstance(x, int | float)
            if isinstance(x, bool) or not ok_type:
                kind = "an integer" if integral else "a number"
                bad(f"{key}[{i}]", f"must be {kind}, got {x!r}")
            elif (x <= minimum) if exclusive else (x < minimum):
                bad(f"{key}[{i}]", f"must be {'>' if exclusive else '>='} {minimum:g}, got {x!r}")
            elif x > maximum:
                bad(f"{key}[{i}]", f"must be <= {maximum:g}, got {x!r}")
            elif _plain_number(x) in out:
                bad(f"{key}[{i}]", f"duplicate value {x!r}")
            else:
                out.append(_plain_number(x))
        return out

    robots = number_list("robots", integral=True, minimum=1, exclusive=False)
    if "robots" not in doc:
        bad("robots", "required: a list of collective sizes")
    percent = number_list("percent_tasks", integral=False, minimum=0, exclusive=True, maximum=100)
    if "percent_tasks" not in doc:
        bad("percent_tasks", "required: a list of percentages of the collective size")

    compositions: list[tuple[int, int]] = []
    if "compositions" in doc:
        if "service_types" in doc or "services_per_robot" in doc:
            bad("compositions", "give either compositions or service_types/services_per_robot")
        comps = doc["compositions"]
        if not isinstance(comps, list) or not comps:
            bad("compositions", "must be a non-empty list of [service_types, services_per_robot]")
            comps = []
        for i, pair in enumerate(comps):
            if (
                not isinstance(pair, list)
                or len(pair) != 2
                or any(isinstance(v, bool) or not isinstance(v, int) for v in pair)
            ):
                bad(
                    f"compositions[{i}]",
                    f"must be [service_types, services_per_robot], got {pair!r}",
                )
                continue
            s, k = pair
            if s < 1 or not 1 <= k <= s:
                bad(
                    f"compositions[{i}]",
                    f"need 1 <= services_per_robot <= service_types, got {pair}",
                )
            elif (s, k) in compositions:
                bad(f"compositions[{i}]", f"duplicate composition {pair}")
            else:
                compositions.append((s, k))
    else:
        s_list = number_list("service_types", integral=True, minimum=1, exclusive=False)
        k_list = number_list("services_per_robot", integral=True, minimum=1, exclusive=False)
        if "service_types" not in doc or "services_per_robot" not in doc:
            bad("compositions", "required: compositions, or service_types and services_per_robot")
        compositions = [(s, k) for s in s_list for k in k_list if k <= s]
        if s_list and k_list and not compositions:
            bad("services_per_robot", "no value is <= any service_types value")

    topo_raw = doc.get("topology", "complete")
    topo_list = [topo_raw] if isinstance(topo_raw, str) else topo_raw
    topologies: list[str] = []
    if not isinstance(topo_list, list) or not topo_list:
        bad("topology", "must be a topology spec or a non-empty list of them")
        topo_list = []
    for i, t in enumerate(topo_list):
        where = "topology" if isinstance(topo_raw, str) else f"topology[{i}]"
        if not isinstance(t, str) or t.partition(":")[0].strip().lower() not in _TOPOLOGIES:
            bad(where, f"unknown topology {t!r}; use {', '.join(_TOPOLOGIES)} (with :ARGS)")
        elif t in topologies:
            bad(where, f"duplicate topology {t!r}")
        else:
            topologies.append(t)

    def duration(where: str, value: Any) -> float | None:
        try:
            return parse_duration(value)
        except (ValueError, TypeError) as exc:
            bad(where, str(exc))
            return None

    def memory(where: str, value: Any) -> int | None:
        if isinstance(value, bool) or not isinstance(value, str | int | float):
            bad(where, f"must be bytes or a size like '8GB', got {value!r}")
            return None
        try:
            return parse_memory(value)
        except ValueError as exc:
            bad(where, str(exc))
            return None

    time_limit = 1.0
    if "time_limit" not in doc:
        bad("time_limit", "required: every trial runs under a wall-clock limit (e.g. '10min')")
    else:
        time_limit = duration("time_limit", doc["time_limit"]) or 1.0
    memory_limit = memory("memory_limit", doc["memory_limit"]) if "memory_limit" in doc else None
    optimum_limit = duration("optimum_time_limit", doc.get("optimum_time_limit", 60)) or 60.0

    plugins: list[str] = []
    raw_plugins = doc.get("plugins", [])
    if not isinstance(raw_plugins, list):
        bad("plugins", "must be a list of module names or .py files")
        raw_plugins = []
    for i, plugin in enumerate(raw_plugins):
        if not isinstance(plugin, str) or not plugin:
            bad(f"plugins[{i}]", "must be a module name or a .py file path")
            continue
        if plugin.endswith(".py"):
            p = Path(plugin)
            p = p if p.is_absolute() else base_dir / p
            if not p.is_file():
                bad(f"plugins[{i}]", f"file {p} not found")
                continue
            plugin = str(p.resolve())
        try:
            load_plugins([plugin])
        except Exception as exc:
            bad(f"plugins[{i}]", f"cannot import {plugin}: {type(exc).__name__}: {exc}")
            continue
        plugins.append(plugin)

    algorithms, skipped = _parse_algorithms(doc.get("algorithms"), bad, duration, memory)
    rules = _parse_rules(doc.get("rules", []), bad)

    if issues:
        raise InvalidGridError(issues, source=source)
    assert isinstance(name, str)
    grid = Grid(
        name=name,
        description=description,
        base_seed=base_seed,
        instances=instances,
        robots=tuple(robots),
        percent_tasks=tuple(percent),
        compositions=tuple(compositions),
        topologies=tuple(topologies),
        time_limit_s=time_limit,
        memory_limit_bytes=memory_limit,
        optimum_time_limit_s=optimum_limit,
        algorithms=tuple(algorithms),
        rules=tuple(rules),
        plugins=tuple(plugins),
        source=source,
        toml_text=text,
        skipped_algorithms=tuple(skipped),
    )
    for combo in grid.combinations():
        values = grid._values(combo, 0)
        if values["tasks"] < 1 and any(grid.exclusion(a, values) is None for a in algorithms):
            bad(
                "percent_tasks",
                f"{combo['percent_tasks']} % of {combo['robots']} robots is less than one task;"
                " remove the value or exclude the combination with a rule",
            )
    if issues:
        raise InvalidGridError(issues, source=source)
    return grid


def _parse_algorithms(
    raw: Any, bad: Any, duration: Any, memory: Any
) -> tuple[list[AlgorithmSpec], list[str]]:
    from coalform.algorithms.registry import get

    if not isinstance(raw, list) or not raw:
        bad("algorithms", "required: at least one [[algorithms]] table with a name")
        return [], []
    specs: list[AlgorithmSpec] = []
    skipped: list[str] = []
    for i, entry in enumerate(raw):
        where = f"algorithms[{i}]"
        if not isinstance(entry, dict):
            bad(where, "must be a table with at least a name")
            continue
        for key in sorted(set(entry) - _ALGO_KEYS):
            bad(f"{where}.{key}", f"unknown field; valid fields: {', '.join(sorted(_ALGO_KEYS))}")
        name = entry.get("name")
        if not isinstance(name, str):
            bad(f"{where}.name", "required: a registered algorithm name")
            continue
        optional = entry.get("optional", False)
        if not isinstance(optional, bool):
            bad(f"{where}.optional", "must be true or false")
        try:
            cls = get(name)
        except CoalformError as exc:
            if optional is True:
                log.warning("grid algorithm %r is not registered: skipped (optional)", name)
                skipped.append(name)
            else:
                bad(f"{where}.name", str(exc))
            continue
        label = entry.get("label", name)
        if not isinstance(label, str) or not re.fullmatch(r"[A-Za-z0-9_.\-+=]+", label):
            bad(f"{where}.label", "must be a string of letters, digits and . _ - + =")
            continue
        if any(s.label == label for s in specs):
            bad(f"{where}.label", f"duplicate label {label!r}: give each variant its own label")
            continue
        params = entry.get("params", {})
        if not isinstance(params, dict):
            bad(f"{where}.params", "must be a table of parameter values")
            params = {}
        try:
            parsed = cls.parse_params(params)
        except CoalformError as exc:
            bad(f"{where}.params", str(exc))
            continue
        # store the typed values: the run sees exactly what was validated here
        typed = tuple(
            sorted(
                (f.name, getattr(parsed, f.name))
                for f in dataclasses.fields(parsed)
                if f.name in params
            )
        )
        t = duration(f"{where}.time_limit", entry["time_limit"]) if "time_limit" in entry else None
        m = (
            memory(f"{where}.memory_limit", entry["memory_limit"])
            if "memory_limit" in entry
            else None
        )
        specs.append(AlgorithmSpec(name, label, typed, t, m))
    return specs, skipped


def _parse_condition(where: str, field_name: str, cond: Any, bad: Any) -> Any:
    if field_name not in TRIAL_FIELDS:
        bad(where, f"unknown trial field {field_name!r}; use {', '.join(TRIAL_FIELDS)}")
        return None
    if isinstance(cond, dict):
        unknown = set(cond) - _BOUND_KEYS
        if unknown or not cond:
            bad(where, f"a bounds table takes {', '.join(sorted(_BOUND_KEYS))}")
            return None
        for k, v in cond.items():
            if isinstance(v, bool) or not isinstance(v, int | float):
                bad(f"{where}.{k}", f"must be a number, got {v!r}")
                return None
        return ("bounds", tuple(sorted(cond.items())))
    if isinstance(cond, list):
        return ("in", tuple(_plain_number(v) if isinstance(v, int | float) else v for v in cond))
    if isinstance(cond, bool | int | float | str):
        return (
            _plain_number(cond)
            if isinstance(cond, int | float) and not isinstance(cond, bool)
            else cond
        )
    bad(where, f"must be a value, a list of values or a bounds table, got {cond!r}")
    return None


def _parse_rules(raw: Any, bad: Any) -> list[Rule]:
    if not isinstance(raw, list):
        bad("rules", "must be a list of [[rules]] tables")
        return []
    rules: list[Rule] = []
    for i, entry in enumerate(raw):
        where = f"rules[{i}]"
        if not isinstance(entry, dict):
            bad(where, "must be a table")
            continue
        for key in sorted(set(entry) - _RULE_KEYS):
            bad(f"{where}.{key}", f"unknown field; valid fields: {', '.join(sorted(_RULE_KEYS))}")
        algos = entry.get("algorithms", [])
        if isinstance(algos, str):
            algos = [algos]
        if not isinstance(algos, list) or not all(isinstance(a, str) for a in algos):
            bad(f"{where}.algorithms", "must be a list of algorithm names or labels")
            algos = []
        parts: dict[str, list[tuple[str, Any]]] = {"when": [], "require": []}
        for part in parts:
            table = entry.get(part, {})
            if not isinstance(table, dict):
                bad(f"{where}.{part}", "must be a table of trial field conditions")
                continue
            for fname, cond in table.items():
                parsed = _parse_condition(f"{where}.{part}.{fname}", fname, cond, bad)
                if parsed is not None:
                    parts[part].append((fname, parsed))
        if not parts["require"]:
            bad(f"{where}.require", "required: the conditions a trial must satisfy")
        reason = entry.get("reason", "")
        if not isinstance(reason, str):
            bad(f"{where}.reason", "must be a string")
            reason = ""
        # a rule naming an algorithm absent from this grid (or optional and missing) is
        # harmless: it simply never applies
        rules.append(Rule(tuple(algos), tuple(parts["when"]), tuple(parts["require"]), reason))
    return rules
