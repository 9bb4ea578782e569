"""A run's scenario as one value: the topology, the network conditions, the seeds and the limits.

A :class:`Scenario` is parsed and validated once, where it enters (the command line's
``scenario_from_cli_options``, a grid's :meth:`~coalform.experiments.grid.Trial.scenario`, the
keywords of :func:`coalform.pipeline.solve`), and travels whole through the pipeline.
:meth:`Scenario.to_columns` is its one flat form, the columns of :data:`SCENARIO_COLUMNS` (the
results table, the runner's row and the report read them); :meth:`Scenario.from_columns` reads
them back, and :meth:`Scenario.parse` / :meth:`Scenario.format` convert from and to the string
forms (``"geometric:0.3"``, ``"loss=0.1"``, ``"waypoint:0.01"``).

A network condition is one field of :class:`NetworkSpecs` with its parser in
:data:`NETWORK_PARSERS`; its column, default and string form follow from that table. (The
outcome, a layer below, keeps a field per condition: :data:`coalform.outcome.IDENTITY_COLUMNS`.)
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from coalform.errors import InvalidParameterError
from coalform.network.channel import ChannelSpec, parse_channel
from coalform.network.failures import FailureSpec, parse_failures
from coalform.network.mobility import MobilitySpec, parse_mobility
from coalform.network.radio import RadioSpec, parse_radio
from coalform.network.topology import check_topology_spec

__all__ = [
    "NETWORK_COLUMNS",
    "NETWORK_PARSERS",
    "SCENARIO_COLUMNS",
    "NetworkSpecs",
    "Scenario",
]

NETWORK_PARSERS: Mapping[str, Callable[[Any], Any]] = {
    "channel": parse_channel,
    "failures": parse_failures,
    "mobility": parse_mobility,
    "radio": parse_radio,
}
"""Each network condition's parser (a spec string, a spec or None: the default), by field of
:class:`NetworkSpecs`; ``str`` of a parsed spec is its canonical string form."""

NETWORK_COLUMNS: tuple[str, ...] = tuple(NETWORK_PARSERS)
"""The network conditions' columns (canonical spec strings)."""

_KEPT_BY_REFERENCE = frozenset({"radio"})
"""The conditions a lossless reference run keeps: those that change no delivery (the radio only
times the rounds)."""

MAX_SEED = 2**63 - 1
"""Seeds are integers in ``0..MAX_SEED`` (they are stored as SQLite integers)."""


@dataclass(frozen=True)
class NetworkSpecs:
    """The network conditions of a run, parsed (see :mod:`coalform.network`).

    Examples
    --------
    >>> specs = NetworkSpecs.parse(channel="loss=0.1", radio="rate=1Mbps")
    >>> specs.to_columns()["channel"], specs.off, NetworkSpecs().off
    ('loss=0.1', False, True)
    """

    channel: ChannelSpec = field(default_factory=ChannelSpec)
    failures: FailureSpec = field(default_factory=FailureSpec)
    mobility: MobilitySpec = field(default_factory=MobilitySpec)
    radio: RadioSpec = field(default_factory=RadioSpec)

    @classmethod
    def parse(cls, **specs: Any) -> NetworkSpecs:
        """Parse the conditions by name (strings, specs or None for the default;
        :class:`InvalidParameterError` naming the bad one)."""
        unknown = sorted(set(specs) - set(NETWORK_PARSERS))
        if unknown:
            raise TypeError(f"unknown network conditions: {', '.join(unknown)}")
        return cls(**{name: parse(specs.get(name)) for name, parse in NETWORK_PARSERS.items()})

    @property
    def off(self) -> bool:
        """True on the perfect network (no channel effect, no failures, no mobility): the engine
        then runs exactly as it does without a network model."""
        return self.channel.perfect and self.failures.none and self.mobility.static

    def lossless(self) -> NetworkSpecs:
        """The perfect network with this radio: the network of the lossless reference run."""
        kept = {name: getattr(self, name) for name in _KEPT_BY_REFERENCE}
        return dataclasses.replace(NetworkSpecs(), **kept)

    def to_columns(self) -> dict[str, str]:
        """The canonical spec strings, by :data:`NETWORK_COLUMNS` (``none`` when off)."""
        return {name: str(getattr(self, name)) for name in NETWORK_COLUMNS}


SCENARIO_COLUMNS: tuple[tuple[str, str], ...] = (
    ("topology", "text"),
    ("run_seed", "int"),
    ("topology_seed", "int"),
    *((name, "text") for name in NETWORK_COLUMNS),
    ("network_seed", "int"),
    ("time_limit_s", "real"),
    ("memory_limit_bytes", "int"),
)
"""The columns of :meth:`Scenario.to_columns` (name, kind as in
:data:`coalform.outcome.RESULT_COLUMNS`)."""


def _missing(value: Any) -> bool:
    """None, or a missing value of a table (NaN)."""
    return value is None or (isinstance(value, float) and math.isnan(value))


def _seed(value: Any, name: str) -> int | None:
    if _missing(value):
        return None
    if isinstance(value, bool) or (not isinstance(value, int) and not _integral(value)):
        raise InvalidParameterError(f"{name}: must be an integer in 0..2**63-1, got {value!r}")
    if isinstance(value, float | np.floating) and abs(float(value)) > 2**53:
        raise InvalidParameterError(
            f"{name}: {value!r} is a float past 2**53, which need not be the seed it was"
            " (read the column as integers)"
        )
    seed = int(value)
    if not 0 <= seed <= MAX_SEED:
        raise InvalidParameterError(f"{name}: must be an integer in 0..2**63-1, got {value!r}")
    return seed


def _integral(value: Any) -> bool:
    """A numpy integer, or a float of a table column holding an integer."""
    if isinstance(value, np.integer):
        return True
    return isinstance(value, float | np.floating) and float(value).is_integer()


@dataclass(frozen=True)
class Scenario:
    """Where and how one run happens: everything about it but the problem and the algorithm.

    Build one with :meth:`parse` (strings, validated) or from :meth:`from_columns`. Equal
    scenarios run identically.

    Parameters
    ----------
    topology
        The topology spec (``complete``, ``geometric:R``, ``grid``, ``ring``, ``path``,
        ``small-world:K,P``; :func:`coalform.network.topology.check_topology_spec`).
    network
        The network conditions.
    seed
        The run's seed, split into independent streams (:func:`coalform.seeding.run_generators`).
    topology_seed
        The seed a random topology is drawn from (None: the run seed's ``topology`` stream).
        The experiment harness gives one per instance and topology, so every algorithm of an
        instance runs on the same network.
    network_seed
        The seed of the failure and mobility draws (None: ``seed``).
    time_limit, memory_limit
        Wall-clock seconds and bytes of address space for the algorithm's run (None: no
        limit; either one runs it in a child process, :mod:`coalform.limits`).

    Examples
    --------
    >>> s = Scenario.parse(topology="geometric:0.3", channel="loss=0.1", mobility="waypoint:0.01")
    >>> s.to_columns()["mobility"], Scenario.from_columns(s.to_columns()) == s
    ('waypoint:0.01', True)
    >>> Scenario.parse(topology="ring", mobility="waypoint:0.01")
    Traceback (most recent call last):
    ...
    coalform.errors.InvalidParameterError: mobility waypoint:0.01 needs a geometric topology ...
    """

    topology: str = "complete"
    network: NetworkSpecs = field(default_factory=NetworkSpecs)
    seed: int | None = 0
    topology_seed: int | None = None
    network_seed: int | None = None
    time_limit: float | None = None
    memory_limit: int | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.topology, str):
            raise InvalidParameterError(f"topology: must be a spec string, got {self.topology!r}")
        if not isinstance(self.network, NetworkSpecs):
            raise InvalidParameterError(f"network: must be NetworkSpecs, got {self.network!r}")
        for name in ("seed", "topology_seed", "network_seed"):
            object.__setattr__(self, name, _seed(getattr(self, name), name))
        limit = self.time_limit
        if limit is not None:
            if isinstance(limit, bool) or not isinstance(limit, int | float) or not limit > 0:
                raise InvalidParameterError(f"time_limit: must be > 0 seconds, got {limit!r}")
            object.__setattr__(self, "time_limit", float(limit))
        memory = self.memory_limit
        if memory is not None:
            if isinstance(memory, bool) or not (isinstance(memory, int) or _integral(memory)):
                raise InvalidParameterError(f"memory_limit: must be bytes, got {memory!r}")
            if int(memory) <= 0:
                raise InvalidParameterError(f"memory_limit: must be > 0 bytes, got {memory!r}")
            object.__setattr__(self, "memory_limit", int(memory))

    @classmethod
    def parse(
        cls,
        *,
        topology: str = "complete",
        seed: int | None = 0,
        topology_seed: int | None = None,
        network_seed: int | None = None,
        time_limit: float | None = None,
        memory_limit: int | None = None,
        **network: Any,
    ) -> Scenario:
        """The one parser of the string forms: the topology spec, the network conditions by
        name (:data:`NETWORK_PARSERS`: strings, specs or None), seeds and limits.

        Raises :class:`~coalform.errors.TopologyError` for a bad topology spec and
        :class:`~coalform.errors.InvalidParameterError` for a bad condition, seed or limit, or
        for mobility on a topology without positions, each naming the field and the reason.
        """
        check_topology_spec(topology)
        specs = NetworkSpecs.parse(**network)
        if not specs.mobility.static and not topology.strip().lower().startswith("geometric:"):
            raise InvalidParameterError(
                f"mobility {specs.mobility} needs a geometric topology (geometric:R), got"
                f" {topology!r}"
            )
        return cls(
            topology=topology,
            network=specs,
            seed=seed,
            topology_seed=topology_seed,
            network_seed=network_seed,
            time_limit=time_limit,
            memory_limit=memory_limit,
        )

    def format(self) -> dict[str, Any]:
        """The keywords of :meth:`parse` that give this scenario back (specs as strings)."""
        return {
            "topology": self.topology,
            "seed": self.seed,
            "topology_seed": self.topology_seed,
            "network_seed": self.network_seed,
            "time_limit": self.time_limit,
            "memory_limit": self.memory_limit,
            **self.network.to_columns(),
        }

    def to_columns(self) -> dict[str, Any]:
        """The scenario as the :data:`SCENARIO_COLUMNS` of a row (specs as canonical strings)."""
        return {
            "topology": self.topology,
            "run_seed": self.seed,
            "topology_seed": self.topology_seed,
            **self.network.to_columns(),
            "network_seed": self.network_seed,
            "time_limit_s": self.time_limit,
            "memory_limit_bytes": self.memory_limit,
        }

    @classmethod
    def from_columns(cls, row: Mapping[str, Any]) -> Scenario:
        """The scenario of a row of :data:`SCENARIO_COLUMNS` (a missing column or value, NaN
        included, is the default: an older database's rows read as the perfect network)."""

        def get(name: str, default: Any = None) -> Any:
            value = row.get(name, default)
            return default if _missing(value) else value

        limit = get("time_limit_s")
        return cls.parse(
            topology=str(get("topology", "complete")),
            seed=get("run_seed"),
            topology_seed=get("topology_seed"),
            network_seed=get("network_seed"),
            time_limit=None if limit is None else float(limit),
            memory_limit=get("memory_limit_bytes"),
            **{name: get(name) for name in NETWORK_COLUMNS},
        )

    @property
    def limited(self) -> bool:
        """True when the run happens in a child process under limits."""
        return self.time_limit is not None or self.memory_limit is not None

    def lossless(self, seed: int | None = None) -> Scenario:
        """The scenario of the lossless reference run: the perfect network with this radio,
        run seed ``seed`` (default: this one), the same topology, topology seed and limits."""
        return dataclasses.replace(
            self, network=self.network.lossless(), seed=self.seed if seed is None else seed
        )
