"""The TOML form of an experiment grid: finding the file, parsing and validation into a
:class:`~coalform.experiments.grid.Grid` (the data model lives in
:mod:`coalform.experiments.grid`; :func:`load_grid` is the entry point). Every problem found
is reported at once, each with the file, the field and the reason
(:class:`~coalform.errors.InvalidGridError`).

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
    channel = "none"                     # or a list: "loss=0.1,delay=1-3", ... (network specs,
    failures = "none"                    #   docs/network.md; each list is a dimension of the
    mobility = "none"                    #   grid; mobility applies to geometric topologies,
    radio = "latency=2ms,rate=250kbps"   #   other topologies run with mobility "none" only)
    transport = ["raw", "reliable"]      # the algorithms' transport (default "raw"); see below
    network_base_seed = 7                # seeds the network draws (default: base_seed)
    time_limit = "10min"                 # seconds, or "90s", "10min", "12h"
    memory_limit = "8GB"                 # bytes or "512MiB", "8GB"; optional
    optimum_time_limit = 60              # the MILP's limit (optimum, survivors' optimum)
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

``transport`` (a name or a list of ``raw``, ``reliable``) is a dimension for the algorithms
whose parameters take ``transport=raw|reliable`` (``grape``, ``grape-paper``, ``rachna``,
``rachna-dt``, ``sda-sco``, ``sda-m``; :mod:`coalform.algorithms.transport`) and do not set it
in their ``params``: each such entry runs once per value, ``raw`` as the entry itself (label,
parameters, keys and seeds unchanged) and ``reliable`` as a variant labelled
``<label>+reliable`` with ``transport = "reliable"`` added to its parameters (same run seeds:
a paired comparison; rules naming the entry's name apply to both, rules naming the variant's
label to it alone). Other algorithms run once, as given.

**Dynamic missions.** A grid with any of these keys plays missions
(:class:`~coalform.experiments.grid.MissionTrial`) instead of static trials; ``strategy``,
``arrival_rate``, ``lifetime`` and ``horizon`` are then required, and ``optimum_time_limit``
and ``network_base_seed`` refused (a mission has no use for them)::

    strategy = ["warm", "restart"]       # or one name
    arrival_rate = [0.05, 0.1]           # tasks per second: a number or a list
    lifetime = 100.0                     # mean seconds a task stays (> 0): a number or a list
    fail_rate = [0.0, 0.0005]            # failures per robot per second (default 0)
    rejoin_after = 20.0                  # seconds until a failed robot rejoins (default 20)
    horizon = 100.0                      # mission seconds

``network_base_seed`` replaces ``base_seed`` in the network seeds (who crashes when, how
robots move): another draw of the failures on the same problems and run seeds.

Conditions map a trial field (``robots``, ``percent_tasks``, ``service_types``,
``services_per_robot``, ``tasks``, ``homogeneous``, ``instance``) to a value (equality), a list
(membership) or a table of bounds ``{min, max, gt, lt}`` (``min``/``max`` inclusive).
"""

from __future__ import annotations

import dataclasses
import logging
import math
import re
import tomllib
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from coalform.algorithms.registry import load_plugins
from coalform.errors import CoalformError, InvalidGridError, Issue, TopologyError
from coalform.experiments.grid import (
    DEFAULT_RADIO,
    MAX_INT,
    MAX_ROBOTS,
    MAX_TRIALS,
    PROFILES,
    STRATEGIES,
    TRIAL_FIELDS,
    AlgorithmSpec,
    Grid,
    MissionAxes,
    Rule,
    parse_duration,
    profile_path,
)
from coalform.limits import parse_memory
from coalform.network.topology import check_topology_size, check_topology_spec
from coalform.problem.format import MAX_ISSUES
from coalform.problem.model import MAX_SERVICE_TYPES
from coalform.scenario import NETWORK_PARSERS

__all__ = ["load_grid", "parse_grid"]

log = logging.getLogger(__name__)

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
    *NETWORK_PARSERS,  # channel, failures, mobility, radio: one key per network condition
    "transport",
    "network_base_seed",
    "time_limit",
    "memory_limit",
    "optimum_time_limit",
    "plugins",
    "algorithms",
    "rules",
}
_MISSION_KEYS = ("strategy", "arrival_rate", "lifetime", "fail_rate", "rejoin_after", "horizon")
"""The keys that make a grid a grid of dynamic missions."""
_NOT_FOR_MISSIONS = ("optimum_time_limit", "network_base_seed")
"""Trial-grid keys a mission grid has no use for (refused rather than ignored)."""
_TOP_KEYS |= set(_MISSION_KEYS)
_ALGO_KEYS = {"name", "label", "params", "time_limit", "memory_limit", "optional"}
_RULE_KEYS = {"algorithms", "when", "require", "reason"}
_BOUND_KEYS = {"min", "max", "gt", "lt"}


def _show(value: Any) -> str:
    """A value as the report shows it: its repr, at most 60 characters (a grid may hold a
    huge or deeply nested value, and the report stays bounded)."""
    try:
        text = repr(value)
    except RecursionError:
        return f"<a {type(value).__name__} nested too deeply>"
    return text if len(text) <= 60 else text[:57] + "..."


def _plain_number(x: float | int) -> int | float:
    """Integral floats become ints, so ``10`` and ``10.0`` derive the same seed."""
    if isinstance(x, float) and x.is_integer():
        return int(x)
    return x


def load_grid(name_or_path: str | Path, *, max_trials: int | None = MAX_TRIALS) -> Grid:
    """Load and validate a grid: a built-in profile name
    (see :data:`~coalform.experiments.grid.PROFILES`) or a TOML path.

    Every problem found is reported at once, each with the file, the field and the reason;
    every trial's parameters are checked before any trial runs. A grid of more than
    ``max_trials`` trials (None: no limit) is refused at once, with its size.

    Examples
    --------
    >>> g = load_grid("quick")
    >>> g.name, g.time_limit_s, "optimal" in [a.label for a in g.algorithms]
    ('quick', 5.0, True)
    >>> load_grid("no-such-profile")
    Traceback (most recent call last):
    ...
    coalform.errors.InvalidGridError: no-such-profile: 1 problem(s) found
      $: not a file and not a built-in profile (paper, viability, quick, reproduction, robustness,
      dynamic)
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
    return parse_grid(text, source=source, base_dir=path.resolve().parent, max_trials=max_trials)


def parse_grid(
    text: str, *, source: str, base_dir: Path, max_trials: int | None = MAX_TRIALS
) -> Grid:
    """Parse and validate a grid's TOML ``text`` (from ``source``; relative plugin paths are
    resolved against ``base_dir``). A grid of more than ``max_trials`` trials (None: no
    limit) is refused before anything is expanded.

    Raises :class:`~coalform.errors.InvalidGridError` listing every problem found (at most
    :data:`~coalform.problem.format.MAX_ISSUES`, the rest counted).

    Examples
    --------
    >>> lines = ['name = "g"', "robots = [4]", "percent_tasks = [50]", "compositions = [[1, 1]]"]
    >>> lines += ['time_limit = "1min"', "[[algorithms]]", 'name = "optimal"']
    >>> g = parse_grid("\\n".join(lines), source="inline", base_dir=Path("."))
    >>> g.name, g.time_limit_s, [t.key for t in g.trials()]
    ('g', 60.0, ['optimal|n=4|p=50|S=1|k=1|complete|i=0'])
    """
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise InvalidGridError([Issue("$", f"not TOML: {exc}")], source=source) from exc
    except RecursionError:
        raise InvalidGridError(
            [Issue("$", "not TOML this program accepts: nested too deeply")], source=source
        ) from None
    except ValueError as exc:  # an integer of more digits than Python converts
        raise InvalidGridError(
            [Issue("$", f"not TOML this program accepts: {str(exc).split(';')[0]}")],
            source=source,
        ) from None
    try:
        return _parse(doc, text=text, source=source, base_dir=base_dir, max_trials=max_trials)
    except RecursionError:  # a value nested deeper than any check can walk
        raise InvalidGridError(
            [Issue("$", "a value is nested too deeply")], source=source
        ) from None


def _parse(
    doc: dict[str, Any], *, text: str, source: str, base_dir: Path, max_trials: int | None
) -> Grid:
    issues: list[Issue] = []

    def bad(where: str, why: str) -> None:
        issues.append(Issue(where, why))

    _unknown_fields("", doc, _TOP_KEYS, bad)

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
        if isinstance(value, bool) or not isinstance(value, int) or not minimum <= value <= MAX_INT:
            bad(key, f"must be an integer in {minimum}..2**63-1, got {_show(value)}")
            return minimum
        return value

    base_seed = integer("base_seed", 0, 0)
    network_base_seed = integer("network_base_seed", base_seed, 0)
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
        seen: set[Any] = set()
        for i, x in enumerate(value):
            ok_type = isinstance(x, int) if integral else isinstance(x, int | float)
            if isinstance(x, bool) or not ok_type:
                kind = "an integer" if integral else "a number"
                bad(f"{key}[{i}]", f"must be {kind}, got {_show(x)}")
            elif isinstance(x, float) and not math.isfinite(x):
                bad(f"{key}[{i}]", f"must be a finite number, got {x}")
            elif (x <= minimum) if exclusive else (x < minimum):
                bad(
                    f"{key}[{i}]",
                    f"must be {'>' if exclusive else '>='} {minimum:g}, got {_show(x)}",
                )
            elif x > maximum:
                top = f"{int(maximum):,}" if integral else f"{maximum:g}"
                bad(f"{key}[{i}]", f"must be <= {top}, got {_show(x)}")
            elif _plain_number(x) in seen:
                bad(f"{key}[{i}]", f"duplicate value {_show(x)}")
            else:
                out.append(_plain_number(x))
                seen.add(_plain_number(x))
        return out

    robots = number_list("robots", integral=True, minimum=1, exclusive=False, maximum=MAX_ROBOTS)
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
                    f"must be [service_types, services_per_robot], got {_show(pair)}",
                )
                continue
            s, k = pair
            if not 1 <= s <= MAX_SERVICE_TYPES:
                bad(
                    f"compositions[{i}]",
                    f"service_types must be in 1..{MAX_SERVICE_TYPES}, got {s}",
                )
            elif not 1 <= k <= s:
                bad(
                    f"compositions[{i}]",
                    f"need 1 <= services_per_robot <= service_types, got {pair}",
                )
            elif (s, k) in compositions:
                bad(f"compositions[{i}]", f"duplicate composition {pair}")
            else:
                compositions.append((s, k))
    else:
        s_list = number_list(
            "service_types", integral=True, minimum=1, exclusive=False, maximum=MAX_SERVICE_TYPES
        )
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
        try:  # the one topology parser (and its list of names) that solve uses
            check_topology_spec(t)
        except TopologyError as exc:
            bad(where, str(exc))
            continue
        if t in topologies:
            bad(where, f"duplicate topology {_show(t)}")
        else:
            topologies.append(t)

    networks: dict[str, tuple[str, ...]] = {}
    for key, parser in NETWORK_PARSERS.items():
        raw = doc.get(key, None)
        if raw is None:
            networks[key] = (str(parser(None)),)
            continue
        values = [raw] if isinstance(raw, str) else raw
        if not isinstance(values, list) or not values:
            bad(key, f"must be a {key} spec or a non-empty list of them")
            continue
        canon: list[str] = []
        for i, v in enumerate(values):
            where = key if isinstance(raw, str) else f"{key}[{i}]"
            if not isinstance(v, str):
                bad(where, f"must be a {key} spec string, got {_show(v)}")
                continue
            try:
                c = str(parser(v))
            except CoalformError as exc:
                bad(where, str(exc))
                continue
            if c in canon:
                bad(where, f"duplicate {key} {_show(c)}")
            else:
                canon.append(c)
        networks[key] = tuple(canon)

    def duration(where: str, value: Any) -> float | None:
        try:
            return parse_duration(value)
        except (ValueError, TypeError) as exc:
            bad(where, str(exc))
            return None

    def memory(where: str, value: Any) -> int | None:
        if isinstance(value, bool) or not isinstance(value, str | int | float):
            bad(where, f"must be bytes or a size like '8GB', got {_show(value)}")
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

    mission = _parse_mission(doc, bad)
    algorithms, skipped = _parse_algorithms(doc.get("algorithms"), bad, duration, memory)
    transports = _parse_transports(doc.get("transport", "raw"), bad)
    algorithms = _transport_variants(algorithms, transports, bad)
    rules = _parse_rules(doc.get("rules", []), bad)

    if issues:
        raise _capped(issues, source)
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
        channels=networks.get("channel", ("none",)),
        failures=networks.get("failures", ("none",)),
        mobilities=networks.get("mobility", ("none",)),
        radios=networks.get("radio", (DEFAULT_RADIO,)),
        time_limit_s=time_limit,
        memory_limit_bytes=memory_limit,
        optimum_time_limit_s=optimum_limit,
        algorithms=tuple(algorithms),
        rules=tuple(rules),
        plugins=tuple(plugins),
        source=source,
        toml_text=text,
        skipped_algorithms=tuple(skipped),
        transports=transports,
        network_base_seed=network_base_seed,
        mission=mission,
    )
    if max_trials is not None:  # before anything walks the trials
        count, exact = grid.count_trials(max_trials)
        if count > max_trials:
            raise InvalidGridError(
                [Issue("$", _too_many(grid, count, exact, max_trials))], source=source
            )
    _check_trials(grid, bad)
    if issues:
        raise _capped(issues, source)
    return grid


def _finite(x: int | float) -> bool:
    """Whether ``x`` is a finite double (an integer past a double's range is not)."""
    try:
        return math.isfinite(float(x))
    except OverflowError:
        return False


def _parse_mission(doc: dict[str, Any], bad: Any) -> MissionAxes | None:
    """The mission axes when the grid has a mission key (None: a grid of static trials).

    ``strategy``, ``arrival_rate`` and ``lifetime`` (a value or a list) and ``horizon`` are
    required then; ``fail_rate`` (a value or a list) defaults to 0, ``rejoin_after`` to 20 s.
    """
    if not any(k in doc for k in _MISSION_KEYS):
        return None
    for key in _NOT_FOR_MISSIONS:
        if key in doc:
            bad(key, "not used by a grid of dynamic missions (it has mission keys: "
                     f"{', '.join(k for k in _MISSION_KEYS if k in doc)}); remove it")  # fmt: skip
    for key in ("strategy", "arrival_rate", "lifetime", "horizon"):
        if key not in doc:
            bad(key, "required in a grid of dynamic missions (it has mission keys: "
                     f"{', '.join(k for k in _MISSION_KEYS if k in doc)})")  # fmt: skip

    def axis(key: str, default: Any, *, positive: bool) -> tuple[float, ...]:
        raw = doc.get(key, default)
        values = raw if isinstance(raw, list) else [raw]
        if not values:
            bad(key, "must be a number or a non-empty list of numbers")
        out: list[float] = []
        for i, x in enumerate(values):
            where = f"{key}[{i}]" if isinstance(raw, list) else key
            if isinstance(x, bool) or not isinstance(x, int | float):
                bad(where, f"must be a number, got {_show(x)}")
            elif not _finite(x) or (x <= 0 if positive else x < 0):
                bad(where, f"must be a finite number {'>' if positive else '>='} 0, got {_show(x)}")
            elif float(x) in out:
                bad(where, f"duplicate value {_show(x)}")
            else:
                out.append(float(x))
        return tuple(out)

    def scalar(key: str, default: float) -> float:
        x = doc.get(key, default)
        if isinstance(x, bool) or not isinstance(x, int | float) or not _finite(x) or x <= 0:
            bad(key, f"must be a finite number of seconds > 0, got {_show(x)}")
            return default
        return float(x)

    raw = doc.get("strategy", "restart")
    names = raw if isinstance(raw, list) else [raw]
    strategies: list[str] = []
    if not names:
        bad("strategy", f"must be one of {', '.join(STRATEGIES)} or a non-empty list of them")
    for i, v in enumerate(names):
        where = f"strategy[{i}]" if isinstance(raw, list) else "strategy"
        if v not in STRATEGIES:
            bad(where, f"must be one of {', '.join(STRATEGIES)}, got {_show(v)}")
        elif v in strategies:
            bad(where, f"duplicate strategy {v!r}")
        else:
            strategies.append(v)
    return MissionAxes(
        strategies=tuple(strategies),
        arrival_rates=axis("arrival_rate", 0.0, positive=False),
        lifetimes=axis("lifetime", 1.0, positive=True),
        fail_rates=axis("fail_rate", 0.0, positive=False),
        rejoin_after=scalar("rejoin_after", 20.0),
        horizon=scalar("horizon", 100.0),
    )


def _capped(issues: list[Issue], source: str) -> InvalidGridError:
    """The error listing the first :data:`MAX_ISSUES` issues and counting the rest."""
    if len(issues) <= MAX_ISSUES:
        return InvalidGridError(issues, source=source)
    return InvalidGridError(
        issues[:MAX_ISSUES], source=source, more=f"... and {len(issues) - MAX_ISSUES} more"
    )


def _plural(count: int, noun: str, nouns: str | None = None) -> str:
    return f"{count:,} {noun if count == 1 else nouns or noun + 's'}"


def _too_many(grid: Grid, count: int, exact: bool, limit: int) -> str:
    nets = sum(len(grid.networks(t)) for t in grid.topologies)
    dims = [
        _plural(len(grid.robots), "robot size"),
        _plural(len(grid.percent_tasks), "percent value"),
        _plural(len(grid.compositions), "composition"),
        _plural(grid.instances, "instance"),
        _plural(len(grid.algorithms), "algorithm"),
        _plural(nets, "topology and network condition", "topologies and network conditions"),
    ]
    size = f"{count:,} trials" if exact else f"up to {count:,} trials"
    return (
        f"the grid has {size} ({' x '.join(dims)}), more than the limit of {limit:,}: "
        "make it smaller, or raise the limit (--max-trials N or none)"
    )


def _check_trials(grid: Grid, bad: Any) -> None:
    """Report every trial parameter that would only fail when the trial runs: a combination
    of less than one task, a topology the collective size cannot have. Each (robots,
    percent) pair and each topology is reported once. (Each value was checked on its own
    already: sizes, service types and compositions are within the generator's ranges.)"""
    from fractions import Fraction

    comps = grid.compositions

    def runs(n: int, p: int | float, s: int, k: int) -> bool:
        combo = {"robots": n, "percent_tasks": p, "service_types": s, "services_per_robot": k}
        values = grid._values(combo, 0)
        return any(grid.exclusion(a, values) is None for a in grid.algorithms)

    sizes = set(grid.robots)
    if grid.rules:  # the sizes some trial runs with
        sizes = {n for n in grid.robots for p in grid.percent_tasks for s, k in comps
                 if runs(n, p, s, k)}  # fmt: skip
    for p in grid.percent_tasks:
        f = Fraction(str(p))
        for n in grid.robots:
            # floor(n * p / 100) < 1, in integers (the grid may have a million such pairs)
            if n * f.numerator < 100 * f.denominator and (
                not grid.rules or any(runs(n, p, s, k) for s, k in comps)
            ):
                bad(
                    "percent_tasks",
                    f"{p} % of {n} robots is less than one task;"
                    " remove the value or exclude the combination with a rule",
                )
    for i, spec in enumerate(grid.topologies):
        where = "topology" if len(grid.topologies) == 1 else f"topology[{i}]"
        for n in sorted(sizes):
            try:
                check_topology_size(spec, n)
            except TopologyError as exc:
                bad(where, f"{exc} (robots = {n}); remove the size or the topology")
                break


def _unknown_fields(prefix: str, table: dict[str, Any], valid: set[str], bad: Any) -> None:
    """Report each key of ``table`` outside ``valid``, at ``prefix.key`` (``key`` if no prefix)."""
    for key in sorted(set(table) - valid):
        where = f"{prefix}.{key}" if prefix else key
        bad(where, f"unknown field; valid fields: {', '.join(sorted(valid))}")


def _tables(
    raw: list[Any], section: str, valid: set[str], bad: Any, shape: str
) -> Iterator[tuple[str, dict[str, Any]]]:
    """``(where, entry)`` for each table of the array ``section``, after reporting its unknown
    fields; an entry that is not a table is reported (``must be <shape>``) and skipped."""
    for i, entry in enumerate(raw):
        where = f"{section}[{i}]"
        if not isinstance(entry, dict):
            bad(where, f"must be {shape}")
            continue
        _unknown_fields(where, entry, valid, bad)
        yield where, entry


def _parse_algorithms(
    raw: Any, bad: Any, duration: Any, memory: Any
) -> tuple[list[AlgorithmSpec], list[str]]:
    from coalform.algorithms.registry import get

    if not isinstance(raw, list) or not raw:
        bad("algorithms", "required: at least one [[algorithms]] table with a name")
        return [], []
    specs: list[AlgorithmSpec] = []
    skipped: list[str] = []
    for where, entry in _tables(raw, "algorithms", _ALGO_KEYS, bad, "a table with at least a name"):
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


def _parse_transports(raw: Any, bad: Any) -> tuple[str, ...]:
    """The ``transport`` key: a name or a non-empty list of distinct names."""
    from coalform.algorithms.transport import TRANSPORTS

    values = [raw] if isinstance(raw, str) else raw
    if not isinstance(values, list) or not values:
        bad("transport", f"must be one of {', '.join(TRANSPORTS)} or a non-empty list of them")
        return ("raw",)
    out: list[str] = []
    for i, v in enumerate(values):
        where = "transport" if isinstance(raw, str) else f"transport[{i}]"
        if v not in TRANSPORTS:
            bad(where, f"must be one of {', '.join(TRANSPORTS)}, got {v!r}")
        elif v in out:
            bad(where, f"duplicate transport {v!r}")
        else:
            out.append(v)
    return tuple(out) or ("raw",)


def _transport_variants(
    specs: list[AlgorithmSpec], transports: tuple[str, ...], bad: Any
) -> list[AlgorithmSpec]:
    """Each entry whose algorithm takes ``transport=raw|reliable`` (and does not set it) once
    per transport: ``raw`` as given, the others as ``<label>+<transport>`` variants."""
    from coalform.algorithms.registry import get

    if transports == ("raw",):
        return specs
    out: list[AlgorithmSpec] = []
    labels = {s.label for s in specs}
    for spec in specs:
        given = spec.params_dict
        try:
            takes = "transport" not in given and all(
                get(spec.name).parse_params({**given, "transport": t}).transport == t
                for t in transports
            )
        except CoalformError:
            takes = False
        if not takes:
            out.append(spec)
            continue
        for t in transports:
            if t == "raw":
                out.append(spec)
                continue
            label = f"{spec.label}+{t}"
            if label in labels:
                bad("transport", f"the variant label {label!r} is already an entry's label")
                continue
            params = tuple(sorted((*spec.params, ("transport", t))))
            out.append(dataclasses.replace(spec, label=label, params=params))
    return out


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
                bad(f"{where}.{k}", f"must be a number, got {_show(v)}")
                return None
            if isinstance(v, float) and not math.isfinite(v):
                bad(f"{where}.{k}", f"must be a finite number, got {v}")
                return None
        return ("bounds", tuple(sorted(cond.items())))
    values = cond if isinstance(cond, list) else [cond]
    if any(isinstance(v, float) and not math.isfinite(v) for v in values):
        bad(where, f"must hold finite numbers only, got {_show(cond)}")
        return None
    if isinstance(cond, list):
        return ("in", tuple(_plain_number(v) if isinstance(v, int | float) else v for v in cond))
    if isinstance(cond, bool | int | float | str):
        return (
            _plain_number(cond)
            if isinstance(cond, int | float) and not isinstance(cond, bool)
            else cond
        )
    bad(where, f"must be a value, a list of values or a bounds table, got {_show(cond)}")
    return None


def _parse_rules(raw: Any, bad: Any) -> list[Rule]:
    if not isinstance(raw, list):
        bad("rules", "must be a list of [[rules]] tables")
        return []
    rules: list[Rule] = []
    for where, entry in _tables(raw, "rules", _RULE_KEYS, bad, "a table"):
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
