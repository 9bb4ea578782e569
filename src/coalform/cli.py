"""The ``coalform`` command line (typer; human output through rich, machine output as JSON).

Exit status: 0 solved (the allocation is valid according to the independent checker), 1 an
infeasible allocation or an algorithm error, 2 bad input or usage (file, field and reason on
stderr, never a traceback), 3 the time or memory limit reached, 4 the algorithm does not apply
to the problem; a signal ends a command with 130 (SIGINT, Ctrl-C) or 143 (SIGTERM).

Every command imports what it needs when it runs, so ``coalform --help`` loads neither numpy
nor scipy. Every file written goes through :mod:`coalform.output`.
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import typer

from coalform import __version__
from coalform.algorithms.registry import available
from coalform.console import (
    EXIT_CODES_HELP,
    EXIT_ERROR,
    EXIT_LIMIT,
    EXIT_NOT_APPLICABLE,
    EXIT_OK,
    err,
    fail,
    out,
    plural,
)
from coalform.errors import CoalformError
from coalform.options import (
    DEFAULT_TIME_LIMIT,
    MAX_SEED,  # noqa: F401 - re-exported: the seed bound of every command
    ChannelOption,
    FailuresOption,
    MemoryLimitOption,
    MobilityOption,
    NetworkSeedOption,
    RadioOption,
    SeedOption,
    TimeLimitOption,
    TopologyOption,
    check_seed_option,
    parse_memory_limit,  # noqa: F401 - re-exported for the other commands
    parse_time_limit,  # noqa: F401 - re-exported for the other commands
    scenario_from_cli_options,
)

if TYPE_CHECKING:
    from coalform.outcome import Outcome

__all__ = ["app", "main"]

CONTEXT = {"help_option_names": ["-h", "--help"], "max_content_width": 100}
"""Every command takes ``-h``; help is wrapped to the terminal, at most 100 columns."""


app = typer.Typer(
    name="coalform",
    help=(
        "Coalition formation for robotic collectives: generate, solve, check, experiment, "
        f"report.\n\n{EXIT_CODES_HELP}"
    ),
    no_args_is_help=True,
    add_completion=True,
    pretty_exceptions_enable=False,
    rich_markup_mode=None,
    context_settings=CONTEXT,
)


def _version(value: bool) -> None:
    if value:
        sys.stdout.write(f"coalform {__version__}\n")
        raise typer.Exit(0)


@app.callback()
def _root(
    version: Annotated[
        bool,
        typer.Option(
            "--version",
            "-V",
            callback=_version,
            is_eager=True,
            metavar="",
            help="Print the version and exit.",
        ),
    ] = False,
) -> None:
    """Coalition formation for robotic collectives."""


# -- option parsing shared by the commands ----------------------------------------------------
def _print_json(doc: Any, *, indent: int | None = 2) -> None:
    # indent=None keeps json's C encoder: 10,000 allocation records print 5x faster.
    sys.stdout.write(json.dumps(doc, indent=indent, default=_json_default) + "\n")


def _json_default(obj: Any) -> Any:
    import numpy as np

    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, np.floating):
        return float(obj)
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")


def _parse_params(pairs: list[str]) -> dict[str, str]:
    from coalform.algorithms.base import parse_param_pairs
    from coalform.errors import InvalidParameterError

    try:
        return parse_param_pairs(pairs)
    except InvalidParameterError as exc:
        fail(str(exc))


def finite(value: float, option: str, *, low: float, high: float, low_open: bool) -> float:
    """``value`` if finite and in ``(low, high]`` (``[low, high]`` when not ``low_open``)."""
    above = value > low if low_open else value >= low
    if not (math.isfinite(value) and above and value <= high):
        bracket = "(" if low_open else "["
        fail(f"{option}: must be a number in {bracket}{low:g}, {high:g}], got {value!r}")
    return value


def _complete_algorithm(incomplete: str) -> list[str]:
    return [name for name in available() if name.startswith(incomplete)]


def _output_path(text: str, option: str) -> str:
    # kept a string: Path("") is "." and Path("dir/") drops the slash the writer checks
    if not text:
        fail(f"{option}: the path is empty; give a file name")
    return text


# -- commands ---------------------------------------------------------------------------------
@app.command()
def generate(
    robots: Annotated[
        int,
        typer.Option("--robots", "-n", metavar="N", min=1, max=10**9, help="Collective size n."),
    ],
    percent_tasks: Annotated[
        float,
        typer.Option("--percent-tasks", "-p", metavar="P", help="Tasks as % of n, in (0, 100]."),
    ],
    service_types: Annotated[
        int,
        typer.Option(
            "--service-types", "-S", metavar="S", min=1, max=1000, help="Service types S."
        ),
    ],
    services_per_robot: Annotated[
        int,
        typer.Option(
            "--services-per-robot", "-k", metavar="K", help="Services per robot k, in 1..S."
        ),
    ],
    seed: Annotated[int, typer.Option(metavar="SEED", help="Random seed, in 0..2**63-1.")] = 0,
    output: Annotated[
        str, typer.Option("--output", "-o", metavar="FILE", help="Problem file to write.")
    ] = "problem.json",
) -> None:
    """Generate a random achievable mission (the paper's procedure) as a JSON problem file."""
    from coalform.problem.generate import generate as gen
    from coalform.problem.io import save_problem

    finite(percent_tasks, "--percent-tasks", low=0, high=100, low_open=True)
    check_seed_option(seed)
    path = _output_path(output, "--output")
    try:
        problem = gen(robots, percent_tasks, service_types, services_per_robot, seed)
        save_problem(problem, path)
    except CoalformError as exc:
        fail(str(exc))
    err.print(
        f"wrote {output}: {plural(problem.n_robots, 'robot')}, "
        f"{plural(problem.n_tasks, 'task')}, {plural(problem.service_types, 'service type')}",
        markup=False,
        soft_wrap=True,
    )


def _load(path: Path, max_input_bytes: int | None = None) -> Any:
    from coalform.problem.io import MAX_INPUT_BYTES, load_problem

    limit = MAX_INPUT_BYTES if max_input_bytes is None else max_input_bytes
    if limit < 1:
        fail("--max-input-bytes: must be >= 1")
    try:
        return load_problem(path, max_bytes=limit)
    except CoalformError as exc:
        fail(str(exc))


_MAX_INPUT_HELP = "Refuse input files larger than this many bytes (default 2 GiB)."
_ALLOCATION_FORMAT_HELP = (
    "Allocation form for --allocation-out and --json: records (a list of objects) or "
    "columns (compact parallel arrays); a .parquet --allocation-out writes Parquet."
)


_ALGORITHM_HELP = "Registered algorithm: " + ", ".join(available()) + "."


@app.command(epilog=EXIT_CODES_HELP)
def solve(
    problem_file: Annotated[
        Path, typer.Argument(metavar="PROBLEM", help="Problem JSON file.", show_default=False)
    ],
    algorithm: Annotated[
        str,
        typer.Option(
            "--algorithm",
            "-a",
            metavar="NAME",
            help=_ALGORITHM_HELP,
            autocompletion=_complete_algorithm,
        ),
    ] = "optimal",
    seed: SeedOption = 0,
    network_seed: NetworkSeedOption = None,
    param: Annotated[
        list[str] | None,
        typer.Option(
            "--param",
            metavar="KEY=VALUE",
            help="Algorithm parameter (repeat for several; `coalform algorithms` lists them).",
        ),
    ] = None,
    topology: TopologyOption = "complete",
    channel: ChannelOption = None,
    failures: FailuresOption = None,
    mobility: MobilityOption = None,
    radio: RadioOption = None,
    time_limit: TimeLimitOption = DEFAULT_TIME_LIMIT,
    memory_limit: MemoryLimitOption = None,
    as_json: Annotated[
        bool, typer.Option("--json", metavar="", help="Print the outcome as JSON.")
    ] = False,
    allocation_out: Annotated[
        str | None,
        typer.Option(
            "--allocation-out",
            metavar="FILE",
            help=(
                "Also write the allocation (JSON; Parquet for FILE.parquet), only when the run "
                "ends ok (exit 0): any other run leaves FILE as it was."
            ),
        ),
    ] = None,
    allocation_format: Annotated[
        str, typer.Option("--allocation-format", metavar="FORM", help=_ALLOCATION_FORMAT_HELP)
    ] = "records",
    max_input_bytes: Annotated[
        int | None, typer.Option("--max-input-bytes", metavar="N", help=_MAX_INPUT_HELP)
    ] = None,
) -> None:
    """Run an algorithm on a problem file; the allocation is checked independently."""
    from coalform.allocation import FORMS
    from coalform.pipeline import solve as run
    from coalform.problem.io import write_atomic

    if allocation_format not in FORMS:
        fail(f"--allocation-format: expected one of {', '.join(FORMS)}, got {allocation_format!r}")
    scenario = scenario_from_cli_options(
        topology=topology,
        channel=channel,
        failures=failures,
        mobility=mobility,
        radio=radio,
        seed=seed,
        network_seed=network_seed,
        time_limit=time_limit,
        memory_limit=memory_limit,
    )
    params = _parse_params(param or [])
    alloc_path = (
        None if allocation_out is None else _output_path(allocation_out, "--allocation-out")
    )
    problem = _load(problem_file, max_input_bytes)
    try:
        outcome = run(problem, algorithm, params=params, scenario=scenario)
    except CoalformError as exc:
        fail(str(exc))
    if outcome.error_type == "TopologyError":
        # --topology is input, too: this collective cannot have it (the child's traceback, if
        # any, is not for the user)
        fail(outcome.message.removeprefix("TopologyError: ").splitlines()[0])
    status = exit_status(outcome)
    if alloc_path is not None and status != EXIT_OK:
        # a run that did not end ok has no allocation to give: an existing file keeps its own
        err.print(
            f"--allocation-out: {alloc_path} not written: the run ended {outcome.status.value}",
            markup=False,
            soft_wrap=True,
        )
    elif alloc_path is not None:
        from coalform.allocation import Allocation, dump_allocation

        form = "parquet" if alloc_path.lower().endswith(".parquet") else allocation_format
        alloc = outcome.allocation or Allocation.empty(problem.n_robots)
        try:
            write_atomic(alloc_path, dump_allocation(problem, alloc, form))  # type: ignore[arg-type]
        except CoalformError as exc:
            fail(str(exc))
    if as_json:
        _print_outcome_json(outcome, problem, allocation_format)
    else:
        _print_outcome(outcome)
    raise typer.Exit(status)


def _print_outcome_json(outcome: Any, problem: Any, form: str) -> None:
    """``solve --json``: the outcome, its allocation in ``form``, encoded by orjson."""
    import orjson

    from coalform.allocation import allocation_document

    doc = outcome.to_json(None)
    if outcome.allocation is not None:
        doc["allocation"] = allocation_document(problem, outcome.allocation, form)
    opts = orjson.OPT_SERIALIZE_NUMPY | orjson.OPT_NON_STR_KEYS
    sys.stdout.buffer.write(orjson.dumps(doc, default=_json_default, option=opts) + b"\n")
    sys.stdout.flush()


def exit_status(outcome: Outcome) -> int:
    """The documented exit status of a run (see the module docstring)."""
    status = outcome.status.value
    if status in ("ok", "no_assignment"):
        return EXIT_OK
    if status in ("timeout", "memory"):
        return EXIT_LIMIT
    if status == "not_applicable":
        return EXIT_NOT_APPLICABLE
    return EXIT_ERROR


def _print_outcome(outcome: Outcome) -> None:
    from rich.markup import escape
    from rich.table import Table

    table = Table(title=f"{outcome.algorithm}: {outcome.status.value}", show_header=False)
    pct = outcome.percent_utility
    rows = [
        ("success", str(outcome.success)),
        (
            "utility",
            f"{outcome.utility:g} / "
            + ("?" if outcome.optimal_utility is None else f"{outcome.optimal_utility:g}")
            + (" optimal" if outcome.optimal_proven else " (upper bound on the optimum)"),
        ),
        ("percent utility", "-" if pct is None else f"{pct:.2f} %"),
        ("tasks complete", f"{outcome.tasks_complete} / {outcome.tasks}"),
        ("runtime", f"{outcome.runtime_s:.3f} s (critical path {outcome.critical_path_s:.3f} s)"),
        (
            "communication",
            f"{outcome.communication_mb:.3f} MB in {plural(outcome.messages, 'message')}",
        ),
        ("rounds", f"{outcome.rounds}{' (round cap hit)' if outcome.round_cap_hit else ''}"),
        ("topology", outcome.topology),
    ]
    if outcome.channel != "none" or outcome.failures != "none" or outcome.mobility != "none":
        surv = outcome.percent_utility_survivors
        opt_s = outcome.optimal_utility_survivors
        rows += [
            (
                "network",
                f"channel {outcome.channel}; failures {outcome.failures};"
                f" mobility {outcome.mobility}",
            ),
            ("messages lost", str(outcome.messages_lost)),
            ("robots failed", str(outcome.robots_failed)),
            (
                "survivors' optimum",
                ("?" if opt_s is None else f"{opt_s:g}")
                + ("" if outcome.optimal_survivors_proven else " (upper bound)")
                + ("" if surv is None else f" ({surv:.2f} % reached)")
                + f" in {outcome.optimal_survivors_s:.3f} s",
            ),
        ]
    rows.append(("network time", f"{outcome.network_time_s:.3f} s ({outcome.radio})"))
    if outcome.message:
        rows.append(("message", outcome.message))
    for k, v in rows:
        table.add_row(k, escape(v))
    out.print(table)


@app.command(epilog="Exit status: 0 feasible, 1 infeasible, 2 bad input or usage.")
def check(
    problem_file: Annotated[Path, typer.Argument(metavar="PROBLEM", help="Problem JSON file.")],
    allocation_file: Annotated[
        Path,
        typer.Argument(
            metavar="ALLOCATION", help="Allocation file: any form solve writes (JSON or Parquet)."
        ),
    ],
    as_json: Annotated[
        bool, typer.Option("--json", metavar="", help="Print the result as JSON.")
    ] = False,
    max_input_bytes: Annotated[
        int | None, typer.Option("--max-input-bytes", metavar="N", help=_MAX_INPUT_HELP)
    ] = None,
) -> None:
    """Check an allocation independently: feasibility, complete tasks, utility."""
    from rich.markup import escape

    from coalform.allocation import check as run_check
    from coalform.allocation import load_allocation

    problem = _load(problem_file, max_input_bytes)
    try:
        allocation = load_allocation(problem, allocation_file, max_bytes=max_input_bytes)
    except CoalformError as exc:
        fail(str(exc))
    result = run_check(problem, allocation)
    if as_json:
        _print_json(
            {
                "feasible": result.feasible,
                "violations": list(result.violations),
                "utility": result.utility,
                "tasks_complete": result.tasks_complete,
                "tasks": problem.n_tasks,
                "robots_assigned": result.robots_assigned,
            }
        )
    elif result.feasible:
        out.print(
            f"feasible: {result.tasks_complete}/{problem.n_tasks} tasks complete, "
            f"utility {result.utility}, {plural(result.robots_assigned, 'robot')} assigned",
            markup=False,
        )
    else:
        err.print(f"[bold red]infeasible:[/] {escape(str(allocation_file))}", markup=True)
        for v in result.violations:
            err.print(f"  {v}", markup=False, soft_wrap=True)
    if not result.feasible:
        raise typer.Exit(EXIT_ERROR)


@app.command(epilog="Exit status: 0 feasible, 1 infeasible or timed out, 2 bad input or usage.")
def swarm(
    problem_file: Annotated[
        Path, typer.Argument(metavar="PROBLEM", help="Problem file.", show_default=False)
    ],
    algorithm: Annotated[
        str,
        typer.Option(
            "--algorithm", "-a", metavar="NAME", help="Protocol: service-flow, or grape (S = 1)."
        ),
    ] = "service-flow",
    transport: Annotated[
        str, typer.Option(metavar="NAME", help="inproc (one process) or zenoh (loopback TCP).")
    ] = "inproc",
    processes: Annotated[
        int, typer.Option(metavar="P", help="OS processes hosting the robots (zenoh).")
    ] = 1,
    kill: Annotated[
        str | None,
        typer.Option(metavar="K@T", help="Kill K host processes T seconds after the start."),
    ] = None,
    loss: Annotated[
        float, typer.Option(metavar="P", help="Drop each frame with probability P (seeded).")
    ] = 0.0,
    seed: Annotated[int, typer.Option(metavar="SEED", help="Seed of the run.")] = 0,
    drop: Annotated[
        str,
        typer.Option(metavar="RULE", help="service-flow's drop rule: exact, cheapest or cover."),
    ] = "exact",
    port: Annotated[
        int | None,
        typer.Option(metavar="PORT", help="First TCP port on 127.0.0.1 (zenoh; default: free)."),
    ] = None,
    timeout: Annotated[
        float, typer.Option(metavar="SECONDS", help="Give up after this long.")
    ] = 300.0,
    as_json: Annotated[
        bool, typer.Option("--json", metavar="", help="Print the result as JSON.")
    ] = False,
) -> None:
    """Run a protocol as independent agents over a real transport; the launcher checks the
    robots' final assignments and sets them beside the simulator's outcome."""
    from coalform.swarm.launcher import format_result, parse_kill, run_swarm

    check_seed_option(seed)
    try:
        kill_at = parse_kill(kill)
        problem = _load(problem_file)
        doc = run_swarm(
            problem,
            algorithm=algorithm,
            transport=transport,
            processes=processes,
            kill=kill_at,
            loss=loss,
            seed=seed,
            port=port,
            timeout=timeout,
            drop=drop,
        )
    except CoalformError as exc:
        fail(str(exc))
    except KeyboardInterrupt:
        err.print("interrupted: the host processes were ended", markup=False)
        raise typer.Exit(130) from None
    if as_json:
        _print_json(doc, indent=None)
    else:
        out.print(format_result(doc), markup=False, soft_wrap=True)
    raise typer.Exit(0 if doc["status"] == "ok" else 1)


def _param_lines(params: dict[str, Any]) -> str:
    if not params:
        return "-"
    lines = []
    for name, spec in params.items():
        default = spec["default"]
        if default is None:
            shown = "none"
        elif isinstance(default, bool):
            shown = str(default).lower()
        else:
            shown = str(default)
        lines.append(f"{name}={shown}")
    return "\n".join(lines)


@app.command()
def convert(
    source: Annotated[
        Path, typer.Argument(metavar="IN", help="Problem file to read (.json or .parquet).")
    ],
    target: Annotated[
        str, typer.Argument(metavar="OUT", help="Problem file to write (.json or .parquet).")
    ],
    max_input_bytes: Annotated[
        int | None, typer.Option("--max-input-bytes", metavar="N", help=_MAX_INPUT_HELP)
    ] = None,
) -> None:
    """Convert a problem between its encodings (chosen by suffix: .parquet, else JSON)."""
    from coalform.problem.io import save_problem

    path = _output_path(target, "OUT")
    problem = _load(source, max_input_bytes)
    try:
        save_problem(problem, path)
    except CoalformError as exc:
        fail(str(exc))
    err.print(f"wrote {target}: {problem.n_robots} robots, {problem.n_tasks} tasks", markup=False)


@app.command("algorithms")
def list_algorithms(
    as_json: Annotated[
        bool,
        typer.Option("--json", metavar="", help="Print as JSON (with each parameter's doc)."),
    ] = False,
    wide: Annotated[
        bool, typer.Option("--wide", metavar="", help="Add the source (citation) column.")
    ] = False,
) -> None:
    """List the registered algorithms with their parameters and defaults."""
    from coalform.algorithms.registry import get

    described = [get(name).describe() for name in available()]
    if as_json:
        _print_json(described)
        return
    from rich.table import Table

    table = Table(title="coalform algorithms", show_lines=True, expand=False)
    table.add_column("name", no_wrap=True, style="bold")
    table.add_column("summary; applies to", ratio=3, overflow="fold")
    table.add_column("parameters=default", ratio=2, overflow="fold")
    if wide:
        table.add_column("source", ratio=2, overflow="fold")
    for d in described:
        summary = f"{d['summary']}\napplies to: {d['applies_to']}"
        cells = [d["name"], summary, _param_lines(d["params"])]
        if wide:
            cells.append(d["source"])
        table.add_row(*cells)
    out.print(table, markup=False)
    if not wide:
        err.print(
            "`coalform algorithms --wide` adds the sources; `--json` each parameter's meaning.",
            markup=False,
        )


from coalform.experiments.cli import experiment_app  # noqa: E402 - cheap: typer only

app.add_typer(experiment_app, name="experiment")
__import__("coalform.analysis.cli", fromlist=["register"]).register(app)  # report, demo
__import__("coalform.dynamics.cli", fromlist=["register"]).register(app)  # missions


def main() -> None:
    """Console-script entry point.

    An unexpected exception (a bug, not bad input) is reported in one line with exit status 1;
    ``COALFORM_DEBUG=1`` shows the traceback.
    """
    import os

    try:
        app()
    except Exception as exc:
        if os.environ.get("COALFORM_DEBUG"):
            raise
        from rich.markup import escape

        err.print(
            f"[bold red]internal error:[/] {escape(f'{type(exc).__name__}: {exc}')} "
            "(set COALFORM_DEBUG=1 for the traceback)",
            markup=True,
            soft_wrap=True,
        )
        sys.exit(EXIT_ERROR)


if __name__ == "__main__":
    main()
