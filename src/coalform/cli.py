"""The ``coalform`` command line (typer; human output through rich, machine output as JSON).

Exit status: 0 on success, 2 on bad input (file, field and reason printed on stderr, never a
traceback), 1 when a check finds an infeasible allocation.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.markup import escape
from rich.table import Table

from coalform.console import err, fail, out
from coalform.errors import CoalformError

app = typer.Typer(
    name="coalform",
    help="Coalition formation for robotic collectives: generate, solve, check, experiment, report.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)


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


@app.command()
def generate(
    robots: Annotated[int, typer.Option("--robots", "-n", help="Collective size n.")],
    percent_tasks: Annotated[float, typer.Option("--percent-tasks", "-p", help="Tasks as % of n.")],
    service_types: Annotated[int, typer.Option("--service-types", "-S", help="Service types S.")],
    services_per_robot: Annotated[
        int, typer.Option("--services-per-robot", "-k", help="Services per robot k (1..S).")
    ],
    seed: Annotated[int, typer.Option(help="Random seed.")] = 0,
    output: Annotated[Path, typer.Option("--output", "-o", help="Problem file to write.")] = Path(
        "problem.json"
    ),
) -> None:
    """Generate a random achievable mission (the paper's procedure) as a JSON problem file."""
    from coalform.problem.generate import generate as gen
    from coalform.problem.io import save_problem

    try:
        problem = gen(robots, percent_tasks, service_types, services_per_robot, seed)
        save_problem(problem, output)
    except CoalformError as exc:
        fail(str(exc))
    except OSError as exc:
        fail(f"{output}: cannot write: {exc.strerror or exc}")
    err.print(
        f"wrote {output}: {problem.n_robots} robots, {problem.n_tasks} tasks, "
        f"{problem.service_types} service types"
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


@app.command()
def solve(
    problem_file: Annotated[Path, typer.Argument(help="Problem JSON file.")],
    algorithm: Annotated[str, typer.Option("--algorithm", "-a", help="Registered name.")] = (
        "optimal"
    ),
    seed: Annotated[int, typer.Option(help="Seed of the run.")] = 0,
    param: Annotated[
        list[str] | None, typer.Option("--param", help="Algorithm parameter key=value (repeat).")
    ] = None,
    topology: Annotated[
        str,
        typer.Option(help="complete | geometric:RADIUS | grid | ring | small-world:K,P"),
    ] = "complete",
    channel: Annotated[
        str | None,
        typer.Option(help="Channel: loss=P,burst=L,delay=A-B,rate=BYTES (default: perfect)."),
    ] = None,
    failures: Annotated[
        str | None,
        typer.Option(help="Robot failures: crash=F,at=A-B,rejoin=T (default: none)."),
    ] = None,
    mobility: Annotated[
        str | None,
        typer.Option(help="waypoint:V (speed per round; needs --topology geometric:R)."),
    ] = None,
    radio: Annotated[
        str | None,
        typer.Option(help="Radio for network_time_s: latency=2ms,rate=250kbps (the defaults)."),
    ] = None,
    time_limit: Annotated[
        float | None, typer.Option("--time-limit", help="Wall-clock limit in seconds.")
    ] = None,
    memory_limit: Annotated[
        str | None, typer.Option("--memory-limit", help="Memory limit, e.g. 4GB or 512MiB.")
    ] = None,
    as_json: Annotated[bool, typer.Option("--json", help="Print the outcome as JSON.")] = False,
    allocation_out: Annotated[
        Path | None, typer.Option("--allocation-out", help="Also write the allocation JSON.")
    ] = None,
    allocation_format: Annotated[
        str, typer.Option("--allocation-format", help=_ALLOCATION_FORMAT_HELP)
    ] = "records",
    max_input_bytes: Annotated[
        int | None, typer.Option("--max-input-bytes", help=_MAX_INPUT_HELP)
    ] = None,
) -> None:
    """Run an algorithm on a problem file; the allocation is checked independently."""
    from coalform.allocation import FORMS
    from coalform.limits import parse_memory
    from coalform.problem.io import write_atomic
    from coalform.seeding import check_seed
    from coalform.solve import solve as run

    if allocation_format not in FORMS:
        fail(f"--allocation-format: expected one of {', '.join(FORMS)}, got {allocation_format!r}")
    problem = _load(problem_file, max_input_bytes)
    params = _parse_params(param or [])
    try:
        check_seed(seed, name="--seed")
    except CoalformError as exc:
        fail(str(exc))
    try:
        mem = parse_memory(memory_limit) if memory_limit is not None else None
    except ValueError as exc:
        fail(f"--memory-limit: {exc}")
    if time_limit is not None and time_limit <= 0:
        fail("--time-limit: must be > 0 seconds")
    try:
        outcome = run(
            problem,
            algorithm,
            params=params,
            seed=seed,
            topology=topology,
            channel=channel,
            failures=failures,
            mobility=mobility,
            radio=radio,
            time_limit=time_limit,
            memory_limit=mem,
        )
    except CoalformError as exc:
        fail(str(exc))
    if outcome.status.value == "error" and outcome.message.startswith("TopologyError: "):
        fail(outcome.message.removeprefix("TopologyError: "))  # --topology is input, too
    if allocation_out is not None:
        from coalform.allocation import Allocation, dump_allocation

        parquet = allocation_out.suffix.lower() == ".parquet"
        alloc = outcome.allocation or Allocation.empty(problem.n_robots)
        try:
            write_atomic(
                allocation_out,
                dump_allocation(problem, alloc, "parquet" if parquet else allocation_format),  # type: ignore[arg-type]
            )
        except OSError as exc:
            fail(f"{allocation_out}: cannot write: {exc.strerror or exc}")
    if as_json:
        _print_outcome_json(outcome, problem, allocation_format)
    else:
        _print_outcome(outcome)
    if outcome.status.value == "error":
        raise typer.Exit(1)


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


def _print_outcome(outcome: Any) -> None:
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
        ("communication", f"{outcome.communication_mb:.3f} MB in {outcome.messages} messages"),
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


@app.command()
def check(
    problem_file: Annotated[Path, typer.Argument(help="Problem JSON file.")],
    allocation_file: Annotated[
        Path, typer.Argument(help="Allocation file: any form solve writes (JSON or Parquet).")
    ],
    as_json: Annotated[bool, typer.Option("--json", help="Print the result as JSON.")] = False,
    max_input_bytes: Annotated[
        int | None, typer.Option("--max-input-bytes", help=_MAX_INPUT_HELP)
    ] = None,
) -> None:
    """Check an allocation independently: feasibility, complete tasks, utility."""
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
            f"utility {result.utility}, {result.robots_assigned} robots assigned"
        )
    else:
        err.print(f"[bold red]infeasible:[/] {escape(str(allocation_file))}", markup=True)
        for v in result.violations:
            err.print(f"  {v}", markup=False, soft_wrap=True)
    if not result.feasible:
        raise typer.Exit(1)


@app.command()
def convert(
    source: Annotated[Path, typer.Argument(help="Problem file to read (.json or .parquet).")],
    target: Annotated[Path, typer.Argument(help="Problem file to write (.json or .parquet).")],
    max_input_bytes: Annotated[
        int | None, typer.Option("--max-input-bytes", help=_MAX_INPUT_HELP)
    ] = None,
) -> None:
    """Convert a problem between its encodings (chosen by suffix: .parquet, else JSON)."""
    from coalform.problem.io import save_problem

    problem = _load(source, max_input_bytes)
    try:
        save_problem(problem, target)
    except OSError as exc:
        fail(f"{target}: cannot write: {exc.strerror or exc}")
    err.print(f"wrote {target}: {problem.n_robots} robots, {problem.n_tasks} tasks")


@app.command("algorithms")
def list_algorithms(
    as_json: Annotated[bool, typer.Option("--json", help="Print as JSON.")] = False,
) -> None:
    """List the registered algorithms."""
    from coalform.algorithms.registry import available, get

    described = [get(name).describe() for name in available()]
    if as_json:
        _print_json(described)
        return
    table = Table(title="coalform algorithms")
    for col in ("name", "summary", "applies to", "source"):
        table.add_column(col)
    for d in described:
        table.add_row(d["name"], d["summary"], d["applies_to"], d["source"])
    out.print(table)


from coalform.experiments.cli import experiment_app  # noqa: E402 - cheap: typer and rich only

app.add_typer(experiment_app, name="experiment")
__import__("coalform.analysis.cli", fromlist=["register"]).register(app)  # report, demo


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
        err.print(
            f"[bold red]internal error:[/] {escape(f'{type(exc).__name__}: {exc}')} "
            "(set COALFORM_DEBUG=1 for the traceback)",
            markup=True,
            soft_wrap=True,
        )
        sys.exit(1)


if __name__ == "__main__":
    main()
