"""``coalform experiment run | status | export | show``: the harness's command line.

Heavy imports happen inside the commands, so ``coalform --help`` stays fast.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from rich.table import Table

from coalform.console import err as _err
from coalform.console import fail as _fail
from coalform.console import out as _out

__all__ = ["experiment_app"]

experiment_app = typer.Typer(
    help="Run experiment grids into a resumable results database; inspect and export it.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)


def _grid(spec: str):  # type: ignore[no-untyped-def]
    from coalform.errors import CoalformError
    from coalform.experiments.grid import load_grid

    try:
        grid = load_grid(spec)
    except CoalformError as exc:
        _fail(str(exc))
    return grid  # optional algorithms that are not registered were logged as warnings


def _existing_db(db: Path) -> None:
    if not db.is_file():
        _fail(f"{db}: no such results database")


@experiment_app.command("run")
def run(
    grid: Annotated[str, typer.Argument(help="A profile (paper, viability, quick, reproduction, robustness) or GRID.toml.")],
    db: Annotated[Path, typer.Option("--db", help="Results database (SQLite; resumed).")],
    workers: Annotated[
        int | None, typer.Option("--workers", "-w", help="Local worker processes (default: cores).")
    ] = None,
    scheduler: Annotated[
        str | None,
        typer.Option("--scheduler", help="Run on an existing Dask cluster: tcp://HOST:PORT."),
    ] = None,
    retries: Annotated[
        int, typer.Option(help="Retries of a trial whose worker died (not of trial failures).")
    ] = 2,
    progress: Annotated[
        bool, typer.Option("--progress/--no-progress", help="Progress bar.")
    ] = True,
) -> None:
    """Run every trial of a grid not yet in the database (rerun to resume)."""
    from coalform.errors import CoalformError
    from coalform.experiments.runner import run_experiment

    g = _grid(grid)
    if workers is not None and workers < 1:
        _fail("--workers: must be >= 1")
    try:
        summary = run_experiment(
            g, db, workers=workers, scheduler=scheduler, progress=progress, retries=retries
        )
    except CoalformError as exc:
        _fail(str(exc))
    except KeyboardInterrupt:
        _fail("interrupted: rerun the same command to resume", code=130)
    statuses = ", ".join(f"{k} {v}" for k, v in sorted(summary.by_status.items())) or "none"
    where = summary.scheduler or f"{summary.workers} local worker(s)"
    _err.print(
        f"{summary.grid}: {summary.completed} trial(s) run ({statuses}), {summary.skipped} "
        f"already done, {summary.remaining} remaining, in {summary.wall_s:.1f} s on {where}"
        f" -> {summary.db}"
    )
    if summary.failed:
        _fail(
            f"{summary.failed} trial(s) lost to worker failures (not recorded): rerun to retry",
            code=1,
        )


@experiment_app.command("status")
def status(
    db: Annotated[Path, typer.Option("--db", help="Results database.")],
) -> None:
    """Summarise what is done and what remains, by algorithm and status."""
    from coalform.errors import CoalformError
    from coalform.experiments.store import ResultStore

    _existing_db(db)
    try:
        with ResultStore(db) as store:
            summary = store.summary()
            meta = store.metadata()
    except CoalformError as exc:
        _fail(str(exc))
    runs = meta["runs"]
    last = runs[-1] if runs else {}
    if last.get("state") == "running" and not _locked(db):
        last["state"] = "killed (no runner holds the database)"
    _out.print(
        f"[bold]{db}[/]: grid {meta['grid']!r}, {meta['finished']} of {meta['planned']} trials "
        f"done; {len(runs)} run(s), last {last.get('state', '-')} "
        f"(started {last.get('started_at', '-')}, finished {last.get('finished_at') or '-'}), "
        f"coalform {meta['version']} commit {str(meta['commit'])[:10]}",
        markup=True,
    )
    table = Table()
    for col in ["algorithm", *summary.columns]:
        table.add_column(str(col), justify="left" if col == "algorithm" else "right")
    for algo, row in summary.iterrows():
        table.add_row(str(algo), *(str(int(v)) for v in row))
    if len(summary):
        totals = summary.sum()
        table.add_row("[bold]total[/]", *(f"[bold]{int(v)}[/]" for v in totals))
    _out.print(table)


def _locked(db: Path) -> bool:
    """Whether a runner currently holds the database's lock."""
    from coalform.errors import CoalformError
    from coalform.experiments.runner import _Lock

    try:
        _Lock(db).release()
    except CoalformError:
        return True
    except OSError:
        return False
    return False


@experiment_app.command("export")
def export(
    db: Annotated[Path, typer.Option("--db", help="Results database.")],
    output: Annotated[Path, typer.Option("--output", "-o", help="results.csv or .parquet")],
) -> None:
    """Export every trial row to CSV or Parquet (the issue's columns first)."""
    from coalform.errors import CoalformError
    from coalform.experiments.store import ResultStore

    _existing_db(db)
    if output.suffix.lower() not in (".csv", ".parquet", ".pq"):
        _fail(f"{output}: the output must end in .csv or .parquet")
    try:
        with ResultStore(db) as store:
            store.export(output)
            n = store.count()
    except CoalformError as exc:
        _fail(str(exc))
    except OSError as exc:
        _fail(f"{output}: cannot write: {exc.strerror or exc}")
    _err.print(f"wrote {n} rows to {output}")


@experiment_app.command("show")
def show(
    grid: Annotated[str, typer.Argument(help="A profile (paper, viability, quick, reproduction, robustness) or GRID.toml.")],
) -> None:
    """Show a grid's size: trials by algorithm, and the combinations its rules exclude."""
    from collections import Counter

    g = _grid(grid)
    trials = g.trials()
    by_algo = Counter(t.algorithm for t in trials)
    _out.print(
        f"[bold]{g.name}[/] ({g.source}): {len(trials)} trials, "
        f"{len(g.combinations())} combinations x {g.instances} instances, "
        f"time limit {g.time_limit_s:g} s, memory limit "
        f"{g.memory_limit_bytes if g.memory_limit_bytes is not None else 'none'}",
        markup=True,
    )
    table = Table()
    table.add_column("algorithm")
    table.add_column("trials", justify="right")
    table.add_column("excluded combinations", justify="right")
    excluded = Counter(label for label, _, _ in g.excluded())
    for spec in g.algorithms:
        table.add_row(spec.label, str(by_algo[spec.label]), str(excluded[spec.label]))
    _out.print(table)
