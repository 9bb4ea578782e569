"""The ``coalform generate-timeline`` and ``coalform mission`` commands (registered on the main
typer app by :func:`register`; the work is in :mod:`coalform.dynamics`)."""

from __future__ import annotations

import contextlib
import math
import os
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Annotated, Any

import typer

from coalform.console import EXIT_ERROR, EXIT_OK, err, fail, out, plural
from coalform.errors import CoalformError

__all__ = ["register"]


def _finite_or_inf(value: float, option: str, *, zero: bool) -> float:
    if math.isnan(value) or value < 0 or (value == 0 and not zero):
        fail(f"{option}: must be {'>= 0' if zero else '> 0'}, got {value}")
    return value


@contextlib.contextmanager
def _native_output_to_stderr() -> Iterator[None]:
    """Send what native code writes to file descriptor 1 to stderr meanwhile: HiGHS can print
    solver diagnostics there, which would corrupt ``--json`` on stdout."""
    sys.stdout.flush()
    try:
        saved = os.dup(1)
        os.dup2(2, 1)
    except OSError:  # no real descriptors (embedded use): nothing to redirect
        yield
        return
    try:
        yield
    finally:
        os.dup2(saved, 1)
        os.close(saved)


def _check_seed(seed: int) -> None:
    if not 0 <= seed < 2**63:
        fail(f"--seed: must be an integer >= 0 and < 2**63, got {seed}")


def _load(path: Path) -> Any:
    from coalform.problem.io import load_problem

    try:
        return load_problem(path)
    except CoalformError as exc:
        fail(str(exc))


def generate_timeline_command(
    problem_file: Annotated[
        Path, typer.Argument(metavar="PROBLEM", help="Problem file (the mission at time 0).")
    ],
    arrival_rate: Annotated[
        float, typer.Option("--arrival-rate", metavar="LAMBDA", help="Tasks arriving per second.")
    ],
    lifetime: Annotated[
        float,
        typer.Option(
            "--lifetime", metavar="L", help="Mean seconds a task stays ('inf': never leaves)."
        ),
    ],
    horizon: Annotated[float, typer.Option("--horizon", metavar="H", help="Mission seconds.")],
    fail_rate: Annotated[
        float, typer.Option("--fail-rate", metavar="F", help="Failures per robot per second.")
    ] = 0.0,
    rejoin_after: Annotated[
        float,
        typer.Option("--rejoin-after", metavar="T", help="Seconds until a failed robot rejoins."),
    ] = math.inf,
    seed: Annotated[int, typer.Option(metavar="SEED", help="Random seed, 0..2**63-1.")] = 0,
    output: Annotated[
        str, typer.Option("--output", "-o", metavar="FILE", help="Timeline (JSON or .parquet).")
    ] = "timeline.json",
) -> None:
    """Generate a mission timeline: Poisson task arrivals, exponential lifetimes, failures."""
    import numpy as np

    from coalform.dynamics.generate import generate_timeline
    from coalform.dynamics.timeline import save_timeline

    _check_seed(seed)
    _finite_or_inf(arrival_rate, "--arrival-rate", zero=True)
    _finite_or_inf(lifetime, "--lifetime", zero=False)
    _finite_or_inf(fail_rate, "--fail-rate", zero=True)
    _finite_or_inf(rejoin_after, "--rejoin-after", zero=False)
    if not math.isfinite(horizon) or horizon <= 0:
        fail(f"--horizon: must be a finite number of seconds > 0, got {horizon}")
    if not output:
        fail("--output: the path is empty; give a file name")
    path = output
    problem = _load(problem_file)
    try:
        timeline = generate_timeline(
            problem,
            arrival_rate=arrival_rate,
            lifetime=lifetime,
            fail_rate=fail_rate,
            rejoin_after=rejoin_after,
            horizon=horizon,
            rng=np.random.default_rng(seed),
        )
        save_timeline(timeline, path)
    except CoalformError as exc:
        fail(str(exc))
    err.print(f"wrote {output}: {plural(len(timeline.events), 'event')}", markup=False)


def mission_command(
    problem_file: Annotated[Path, typer.Argument(metavar="PROBLEM", help="Problem file.")],
    timeline_file: Annotated[
        Path, typer.Option("--timeline", "-t", metavar="FILE", help="Timeline file.")
    ],
    algorithm: Annotated[
        str, typer.Option("--algorithm", "-a", metavar="NAME", help="Registered algorithm.")
    ] = "service-flow",
    strategy: Annotated[
        str, typer.Option(metavar="warm|restart", help="Re-form from scratch or warm.")
    ] = "restart",
    during: Annotated[
        str,
        typer.Option(
            metavar="queue|restart", help="Events during a re-formation: queue them, or restart it."
        ),
    ] = "queue",
    seed: Annotated[int, typer.Option(metavar="SEED", help="Seed of the run, 0..2**63-1.")] = 0,
    param: Annotated[
        list[str] | None, typer.Option("--param", metavar="KEY=VALUE", help="Algorithm parameter.")
    ] = None,
    topology: Annotated[str, typer.Option(metavar="SPEC", help="Network topology.")] = "complete",
    channel: Annotated[
        str | None,
        typer.Option(metavar="SPEC", help="Channel: loss=P,burst=L,delay=A-B,rate=BYTES."),
    ] = None,
    failures: Annotated[
        str | None,
        typer.Option(metavar="SPEC", help="Crashes within each re-formation: crash=F,at=A-B."),
    ] = None,
    mobility: Annotated[
        str | None, typer.Option(metavar="SPEC", help="waypoint:V (needs geometric:R).")
    ] = None,
    radio: Annotated[
        str | None, typer.Option(metavar="SPEC", help="Radio: latency=2ms,rate=250kbps (defaults).")
    ] = None,
    as_json: Annotated[bool, typer.Option("--json", help="Print the run as JSON.")] = False,
    allocation_format: Annotated[
        str, typer.Option("--allocation-format", metavar="FORM", help="records or columns.")
    ] = "records",
) -> None:
    """Play a timeline against an algorithm, re-forming after every event; compare the
    integrated utility with the integrated optimum."""
    from rich.progress import Progress

    from coalform.algorithms.base import parse_param_pairs
    from coalform.allocation import FORMS
    from coalform.dynamics.mission import MissionNetwork, run_mission
    from coalform.dynamics.timeline import load_timeline

    _check_seed(seed)
    if strategy not in ("warm", "restart"):
        fail(f"--strategy: expected warm or restart, got {strategy!r}")
    if during not in ("queue", "restart"):
        fail(f"--during: expected queue or restart, got {during!r}")
    if allocation_format not in FORMS or allocation_format == "parquet":
        fail(f"--allocation-format: expected records or columns, got {allocation_format!r}")
    try:
        params = parse_param_pairs(param or [])
    except CoalformError as exc:
        fail(str(exc))
    problem = _load(problem_file)
    try:
        timeline = load_timeline(timeline_file, problem=problem)
    except CoalformError as exc:
        fail(str(exc))
    network = MissionNetwork(topology, channel, failures, mobility, radio)
    try:
        with (
            _native_output_to_stderr(),
            Progress(console=err, transient=True, disable=not err.is_terminal) as bar,
        ):
            job = bar.add_task("mission", total=len(timeline.events))
            result = run_mission(
                problem,
                timeline,
                algorithm,
                strategy=strategy,  # type: ignore[arg-type]
                params=params,
                network=network,
                seed=seed,
                during=during,  # type: ignore[arg-type]
                progress=lambda done, total: bar.update(job, completed=done),
            )
    except CoalformError as exc:
        fail(str(exc))
    if as_json:
        import orjson

        doc = result.to_json(allocation_format)
        sys.stdout.buffer.write(orjson.dumps(doc, option=orjson.OPT_SERIALIZE_NUMPY) + b"\n")
        sys.stdout.flush()
    else:
        _print(result.summary())
    raise typer.Exit(EXIT_OK if result.all_valid else EXIT_ERROR)


def _print(summary: dict[str, Any]) -> None:
    from rich.table import Table

    table = Table(title=f"mission: {summary['algorithm']} ({summary['strategy']})")
    table.add_column("metric")
    table.add_column("value", justify="right")
    for key, value in summary.items():
        if key in ("algorithm", "strategy"):
            continue
        text = f"{value:.4g}" if isinstance(value, float) else str(value)
        table.add_row(key, text)
    out.print(table, markup=False)


def register(app: typer.Typer) -> None:
    """Add ``generate-timeline`` and ``mission`` to the ``coalform`` app (grids of missions
    run through ``coalform experiment run``)."""
    app.command("generate-timeline")(generate_timeline_command)
    app.command("mission")(mission_command)
