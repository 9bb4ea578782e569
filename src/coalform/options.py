"""The command line's scenario options, shared by every command that runs an algorithm.

A command declares the flags with the ``*Option`` annotations below (the same names, metavars
and help everywhere) and turns them into one :class:`~coalform.scenario.Scenario` with
:func:`scenario_from_cli_options`, which exits with status 2 and the reason on bad input.
Importing this module costs typer only; the scenario's modules load when a command runs.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Annotated

import typer

from coalform.console import fail
from coalform.limits import MAX_TIME_LIMIT_S

if TYPE_CHECKING:
    from coalform.scenario import Scenario

__all__ = [
    "DEFAULT_TIME_LIMIT",
    "MAX_SEED",
    "ChannelOption",
    "FailuresOption",
    "MemoryLimitOption",
    "MobilityOption",
    "NetworkSeedOption",
    "RadioOption",
    "SeedOption",
    "TimeLimitOption",
    "TopologyOption",
    "check_seed_option",
    "parse_memory_limit",
    "parse_time_limit",
    "scenario_from_cli_options",
]

MAX_SEED = 2**63 - 1
"""Seeds are integers in ``0..MAX_SEED`` (they are stored as SQLite integers)."""
DEFAULT_TIME_LIMIT = "3600"
"""``solve``'s default time limit (seconds): no run goes on for ever by accident."""

TOPOLOGY_HELP = (
    "Network: complete, geometric:RADIUS (0 < RADIUS <= 1.414), grid, ring, path, "
    "small-world:K,P (even K >= 2, 0 <= P <= 1)."
)

SeedOption = Annotated[int, typer.Option(metavar="SEED", help="Seed of the run, 0..2**63-1.")]
NetworkSeedOption = Annotated[
    int | None,
    typer.Option(
        "--network-seed",
        metavar="SEED",
        help="Seed of the network's draws (who crashes when, how robots move), "
        "0..2**63-1; default: --seed.",
    ),
]
TopologyOption = Annotated[str, typer.Option(metavar="SPEC", help=TOPOLOGY_HELP)]
ChannelOption = Annotated[
    str | None,
    typer.Option(
        metavar="SPEC", help="Channel: loss=P,burst=L,delay=A-B,rate=BYTES (default: perfect)."
    ),
]
FailuresOption = Annotated[
    str | None,
    typer.Option(metavar="SPEC", help="Robot failures: crash=F,at=A-B,rejoin=T (default: none)."),
]
MobilityOption = Annotated[
    str | None,
    typer.Option(
        metavar="SPEC", help="waypoint:V (speed per round; needs --topology geometric:R)."
    ),
]
RadioOption = Annotated[
    str | None,
    typer.Option(
        metavar="SPEC",
        help="Radio for network_time_s: latency=2ms,rate=250kbps (the defaults).",
    ),
]
TimeLimitOption = Annotated[
    str,
    typer.Option(
        "--time-limit",
        metavar="SECONDS",
        help="Wall-clock limit, at most a year; 'none' lifts it.",
    ),
]
MemoryLimitOption = Annotated[
    str | None,
    typer.Option(
        "--memory-limit", metavar="SIZE", help="Memory limit, e.g. 4GB or 512MiB (<= 1 EiB)."
    ),
]


def check_seed_option(seed: int, option: str = "--seed") -> int:
    """A seed in ``0..MAX_SEED``, or exit 2."""
    if not 0 <= seed <= MAX_SEED:
        fail(f"{option}: must be an integer >= 0 and < 2**63, got {seed}")
    return seed


def parse_time_limit(text: str, option: str = "--time-limit") -> float | None:
    """Seconds in ``(0, MAX_TIME_LIMIT_S]``, or None for ``none``; else exit 2."""
    if text.strip().lower() in ("none", "off"):
        return None
    try:
        value = float(text)
    except ValueError:
        fail(f"{option}: {text!r} is not a number of seconds (or 'none')")
    if not math.isfinite(value) or not 0 < value <= MAX_TIME_LIMIT_S:
        fail(
            f"{option}: must be > 0 seconds and at most {MAX_TIME_LIMIT_S:.0f} (a year), "
            f"got {text!r}; 'none' lifts the limit"
        )
    return value


def parse_memory_limit(text: str | None, option: str = "--memory-limit") -> int | None:
    """Bytes from ``4GB``, ``512MiB`` (at most 1 EiB), or None for ``none``; else exit 2."""
    from coalform.limits import parse_memory

    if text is None or text.strip().lower() in ("none", "off"):
        return None
    try:
        return parse_memory(text)
    except ValueError as exc:
        fail(f"{option}: {exc}")


def scenario_from_cli_options(
    *,
    topology: str = "complete",
    channel: str | None = None,
    failures: str | None = None,
    mobility: str | None = None,
    radio: str | None = None,
    seed: int = 0,
    network_seed: int | None = None,
    time_limit: str = DEFAULT_TIME_LIMIT,
    memory_limit: str | None = None,
) -> Scenario:
    """The :class:`~coalform.scenario.Scenario` of the scenario flags, or exit 2 naming the
    flag or spec and the reason (seeds, then limits, then the topology and the network
    conditions).

    Examples
    --------
    >>> s = scenario_from_cli_options(topology="ring", channel="loss=0.1", seed=3)
    >>> s.topology, str(s.network.channel), s.seed, s.time_limit
    ('ring', 'loss=0.1', 3, 3600.0)
    """
    from coalform.errors import CoalformError
    from coalform.scenario import Scenario

    check_seed_option(seed)
    if network_seed is not None:
        check_seed_option(network_seed, "--network-seed")
    limit_s = parse_time_limit(time_limit)
    memory = parse_memory_limit(memory_limit)
    try:
        return Scenario.parse(
            topology=topology,
            seed=seed,
            network_seed=network_seed,
            time_limit=limit_s,
            memory_limit=memory,
            channel=channel,
            failures=failures,
            mobility=mobility,
            radio=radio,
        )
    except CoalformError as exc:
        fail(str(exc))
