"""``coalform experiment run | status | export | show``: the harness's command line.

Heavy imports happen inside the commands, so ``coalform --help`` stays fast. ``status`` and
``export`` open the database read-only (it is never changed, and may be on read-only storage).
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer

from coalform.console import EXIT_INTERRUPTED, plural, workers_option
from coalform.console import err as _err
from coalform.console import fail as _fail
from coalform.console import out as _out

MAX_RETRIES = 100
"""The most retries ``--retries`` accepts."""
_DEFAULT_MAX_TRIALS = 100_000
"""``--max-trials``'s default: :data:`coalform.experiments.grid.MAX_TRIALS` (not imported
here, to keep ``coalform --help`` light; a test keeps the two equal)."""

_CONTEXT = {"help_option_names": ["-h", "--help"], "max_content_width": 100}

__all__ = ["experiment_app"]

experiment_app = typer.Typer(
    help="Run experiment grids into a resumable results database; inspect and export it.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    rich_markup_mode=None,
    context_settings=_CONTEXT,
)


def _grid(spec: str, max_trials: str):  # type: ignore[no-untyped-def]
    from coalform.errors import CoalformError
    from coalform.experiments.grid_toml import load_grid

    try:
        grid = load_grid(spec, max_trials=_max_trials(max_trials))
    except CoalformError as exc:
        _fail(str(exc))
    return grid  # optional algorithms that are not registered were logged as warnings


def _max_trials(text: str) -> int | None:
    """``--max-trials``: a whole number >= 1, or ``none`` (no limit); else exit 2."""
    if text.strip().lower() in ("none", "off"):
        return None
    digits = text.strip().replace("_", "")
    if not digits.isdecimal() or not digits.isascii() or len(digits) > 19 or int(digits) < 1:
        _fail(f"--max-trials: must be a whole number >= 1 or 'none', got {text!r}")
    return int(digits)


def _max_trials_option() -> Any:
    return typer.Option(
        "--max-trials",
        metavar="N",
        help=f"Refuse a grid of more than N trials (default {_DEFAULT_MAX_TRIALS:,}); "
        "'none' lifts it.",
    )


def _db_path(text: str) -> Path:
    if not text:
        _fail("--db: the path is empty; give the results database's file name")
    return Path(text)


_GRID_HELP = (
    "A profile (paper, viability, quick, reproduction, robustness; dynamic: missions) "
    "or a GRID.toml file."
)


@experiment_app.command("run")
def run(
    grid: Annotated[str, typer.Argument(metavar="GRID", help=_GRID_HELP)],
    db: Annotated[
        str, typer.Option("--db", metavar="FILE", help="Results database (SQLite; resumed).")
    ],
    workers: Annotated[int | None, workers_option("Local worker processes")] = None,
    scheduler: Annotated[
        str | None,
        typer.Option(
            "--scheduler",
            metavar="ADDRESS",
            help="Run on an existing Dask cluster: tcp://HOST:PORT.",
        ),
    ] = None,
    retries: Annotated[
        int,
        typer.Option(
            metavar="N",
            min=0,
            max=MAX_RETRIES,
            help="Retries of a trial whose worker died (not of a failed trial).",
        ),
    ] = 2,
    progress: Annotated[
        bool, typer.Option("--progress/--no-progress", metavar="", help="Progress bar.")
    ] = True,
    max_trials: Annotated[str, _max_trials_option()] = str(_DEFAULT_MAX_TRIALS),
) -> None:
    """Run every trial of a grid not yet in the database (rerun to resume). A grid with
    mission keys (strategy, arrival_rate, lifetime, horizon, ...) plays dynamic missions."""
    from coalform.errors import CoalformError
    from coalform.experiments.runner import run_experiment

    path = _db_path(db)
    if path.exists() and not path.is_file():  # a directory, FIFO, device: never a database
        kind = "a directory" if path.is_dir() else "not a regular file"
        _fail(f"{path}: is {kind}, not a results database")
    g = _grid(grid, max_trials)
    try:
        summary = run_experiment(
            g, path, workers=workers, scheduler=scheduler, progress=progress, retries=retries
        )
    except CoalformError as exc:
        _fail(str(exc))
    except KeyboardInterrupt:
        _fail("interrupted: rerun the same command to resume", code=EXIT_INTERRUPTED)
    statuses = ", ".join(f"{k} {v}" for k, v in sorted(summary.by_status.items())) or "none"
    noun = "trial" if g.mission is None else "mission"
    where = summary.scheduler or plural(summary.workers or 0, "local worker")
    _err.print(
        f"{summary.grid}: {plural(summary.completed, noun)} run ({statuses}), "
        f"{summary.skipped} already done, {summary.remaining} remaining, in "
        f"{summary.wall_s:.1f} s on {where} -> {summary.db}",
        markup=False,
        soft_wrap=True,
    )
    if summary.failed:
        _fail(
            f"{plural(summary.failed, noun)} lost to worker failures (not recorded): "
            "rerun to retry",
            code=1,
        )


@experiment_app.command("status")
def status(
    db_text: Annotated[str, typer.Option("--db", metavar="FILE", help="Results database.")],
) -> None:
    """Summarise what is done and what remains, by algorithm and status (read-only)."""
    import sqlite3

    from rich.markup import escape
    from rich.table import Table

    from coalform.errors import CoalformError
    from coalform.experiments.store import ResultStore

    db = _db_path(db_text)
    try:
        with ResultStore.open_readonly(db) as store:
            summary = store.summary()
            meta = store.metadata()
            kinds = (store.count() > 0, store.count_missions() > 0)
    except CoalformError as exc:
        _fail(str(exc))
    except sqlite3.Error as exc:
        _fail(f"{db}: not a readable results database: {exc}")
    runs = meta["runs"]
    last = runs[-1] if runs else {}
    if last.get("state") == "running" and not _locked(db):
        last["state"] = "killed (no runner holds the database)"
    _out.print(
        f"[bold]{escape(str(db))}[/]: grid {escape(repr(meta['grid']))}, {meta['finished']} of "
        f"{plural(meta['planned'], *_noun(*kinds))} done; {plural(len(runs), 'run')}, last "
        f"{last.get('state', '-')} "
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


def _noun(trials: bool, missions: bool) -> tuple[str, str]:
    """What a database's rows are, singular and plural: trials, missions, or both."""
    if trials and missions:
        return "trial or mission", "trials and missions"
    return ("mission", "missions") if missions else ("trial", "trials")


def _axes(m: Any) -> str:
    """A mission grid's axes, as ``show`` prints them."""

    def values(xs: Any) -> str:
        return ", ".join(f"{x:g}" for x in xs)

    return (
        f"strategies {', '.join(m.strategies)}; arrival rates {values(m.arrival_rates)} /s; "
        f"lifetimes {values(m.lifetimes)} s; fail rates {values(m.fail_rates)} /robot/s; "
        f"rejoin after {m.rejoin_after:g} s; horizon {m.horizon:g} s"
    )


def _locked(db: Path) -> bool:
    """Whether a runner currently holds the database's lock (creates nothing)."""
    import fcntl
    import os

    try:
        fd = os.open(db.with_name(db.name + ".lock"), os.O_RDONLY)
    except OSError:
        return False  # no lock file: no runner ever held it here
    try:
        fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
    except BlockingIOError:
        return True
    except OSError:
        return False
    finally:
        os.close(fd)
    return False


@experiment_app.command("export")
def export(
    db_text: Annotated[str, typer.Option("--db", metavar="FILE", help="Results database.")],
    output_text: Annotated[
        str,
        typer.Option(
            "--output", "-o", metavar="FILE", help="The table to write: FILE.csv or FILE.parquet."
        ),
    ],
    table: Annotated[
        str,
        typer.Option(
            "--table",
            metavar="trials|missions",
            help="What to export (default: the trials; the missions when there is no trial).",
        ),
    ] = "auto",
) -> None:
    """Export every trial row (or every dynamic mission's) to CSV or Parquet: the cell, status
    and measurements first, then settings and provenance. The database is only read."""
    import sqlite3

    from coalform.errors import CoalformError
    from coalform.experiments.store import ResultStore

    db = _db_path(db_text)
    if not output_text:
        _fail("--output: the path is empty; give a FILE.csv or FILE.parquet")
    output = Path(output_text)
    if output.suffix.lower() not in (".csv", ".parquet", ".pq"):
        _fail(f"{output}: the output must end in .csv or .parquet")
    if table not in ("auto", "trials", "missions"):
        _fail(f"--table: expected trials or missions, got {table!r}")
    try:
        with ResultStore.open_readonly(db) as store:
            trials, missions = store.count(), store.count_missions()
            chosen = (
                table if table != "auto" else "missions" if missions and not trials else "trials"
            )
            store.export(output, table=chosen)
    except CoalformError as exc:
        _fail(str(exc))
    except sqlite3.Error as exc:
        _fail(f"{db}: not a readable results database: {exc}")
    n, noun = (missions, "mission") if chosen == "missions" else (trials, "trial")
    other = ""
    if table == "auto" and chosen == "trials" and missions:
        other = f" (the database also holds {plural(missions, 'mission')}: --table missions)"
    _err.print(f"wrote {plural(n, noun)} to {output}{other}", markup=False, soft_wrap=True)


@experiment_app.command("show")
def show(
    grid: Annotated[str, typer.Argument(metavar="GRID", help=_GRID_HELP)],
    max_trials: Annotated[str, _max_trials_option()] = str(_DEFAULT_MAX_TRIALS),
) -> None:
    """Show a grid's size: trials by algorithm, and the combinations its rules exclude."""
    from collections import Counter

    from rich.markup import escape
    from rich.table import Table

    g = _grid(grid, max_trials)
    trials = g.planned()
    by_algo = Counter(t.algorithm for t in trials)
    _out.print(
        f"[bold]{escape(g.name)}[/] ({escape(str(g.source))}): "
        f"{plural(len(trials), 'trial' if g.mission is None else 'mission')}, "
        f"{plural(len(g.combinations()), 'combination')} x {plural(g.instances, 'instance')}, "
        f"time limit {g.time_limit_s:g} s, memory limit "
        f"{g.memory_limit_bytes if g.memory_limit_bytes is not None else 'none'}"
        + ("" if g.mission is None else f"; {_axes(g.mission)}"),
        markup=True,
    )
    table = Table()
    table.add_column("algorithm")
    table.add_column("trials" if g.mission is None else "missions", justify="right")
    table.add_column("excluded combinations", justify="right")
    excluded = Counter(label for label, _, _ in g.excluded())
    for spec in g.algorithms:
        table.add_row(spec.label, str(by_algo[spec.label]), str(excluded[spec.label]))
    _out.print(table)
