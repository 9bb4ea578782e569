"""``coalform report`` and ``coalform demo``: results database -> report; quick sweep -> report.

Heavy imports happen inside the commands, so ``coalform --help`` stays fast. Exit status 2 on
bad input (missing or empty database, bad threshold), never a traceback.
"""

from __future__ import annotations

import math
import time
from dataclasses import fields
from typing import Annotated, Any

import typer

from coalform.console import err as _err
from coalform.console import fail as _fail
from coalform.console import out as _out
from coalform.console import plural, workers_option

__all__ = ["demo", "register", "report"]

MAX_THRESHOLD = 1e12
"""The largest runtime (s) or communication (MB) threshold accepted."""


def _threshold_range(name: str) -> tuple[float, float, bool]:
    """``(low, high, low_open)``: percentages in [0, 100], seconds and MB in (0, 1e12]."""
    if "percent" in name:
        return 0.0, 100.0, False
    return 0.0, MAX_THRESHOLD, True


def _thresholds(pairs: list[str]) -> Any:
    from coalform.analysis.viability import Thresholds
    from coalform.errors import CoalformError

    names = {f.name for f in fields(Thresholds) if f.name != "levels"}
    values: dict[str, Any] = {}
    for pair in pairs:
        key, sep, value = pair.partition("=")
        key = key.strip()
        if not sep or key not in names:
            _fail(
                f"--threshold {pair!r}: use NAME=VALUE with NAME one of {', '.join(sorted(names))}"
            )
        if key in values:
            _fail(f"--threshold {key}: given more than once")
        try:
            number = float(value)
        except ValueError:
            _fail(f"--threshold {pair!r}: {value!r} is not a number")
        low, high, low_open = _threshold_range(key)
        above = number > low if low_open else number >= low
        if not (math.isfinite(number) and above and number <= high):
            bracket = "(" if low_open else "["
            _fail(
                f"--threshold {key}: must be a number in {bracket}{low:g}, {high:g}], got {value!r}"
            )
        values[key] = number
    try:
        return Thresholds(**values)
    except CoalformError as exc:
        _fail(str(exc))


def report(
    db: Annotated[
        str,
        typer.Option(
            "--db", metavar="FILE", help="Results database (from `experiment run`); only read."
        ),
    ],
    output: Annotated[
        str, typer.Option("--output", "-o", metavar="DIR", help="Report directory (created).")
    ],
    threshold: Annotated[
        list[str] | None,
        typer.Option(
            "--threshold",
            metavar="NAME=VALUE",
            help=(
                "Viability threshold (repeat for several), e.g. runtime_s=60; percentages in "
                "[0, 100], seconds and MB in (0, 1e12]."
            ),
        ),
    ] = None,
) -> None:
    """Write DIR/index.html (self-contained) plus tables (CSV, Markdown) and figures (PNG, SVG).

    The results database is opened read-only and never changed.
    """
    from coalform.analysis.report import report_from_db
    from coalform.errors import CoalformError
    from coalform.output import output_dir

    if not db:
        _fail("--db: the path is empty; give the results database's file name")
    th = _thresholds(threshold or [])
    try:
        out_dir = output_dir(output, create=False)  # refused before the database is read
        result = report_from_db(db, out_dir, thresholds=th)
    except CoalformError as exc:
        _fail(str(exc))
    except OSError as exc:
        _fail(f"{output}: cannot write the report: {exc.strerror or exc}")
    _err.print(f"report: {plural(len(result.files), 'file')} in {output}", markup=False)
    _out.print(str(result.index.resolve()), soft_wrap=True, markup=False)


def demo(
    out_text: Annotated[
        str,
        typer.Option("--out", metavar="DIR", help="Output directory (results.db and report/)."),
    ] = "coalform-demo",
    workers: Annotated[int | None, workers_option("Worker processes")] = None,
    progress: Annotated[
        bool, typer.Option("--progress/--no-progress", metavar="", help="Progress bar.")
    ] = True,
) -> None:
    """Run the `quick` experiment profile and write its report (rerun to resume)."""
    from coalform.analysis.report import report_from_db
    from coalform.errors import CoalformError
    from coalform.experiments.grid_toml import load_grid
    from coalform.experiments.runner import run_experiment
    from coalform.output import output_dir

    t0 = time.perf_counter()
    try:
        out = output_dir(out_text)
    except CoalformError as exc:
        _fail(str(exc))
    db = out / "results.db"
    try:
        grid = load_grid("quick")
        summary = run_experiment(grid, db, workers=workers, progress=progress)
    except CoalformError as exc:
        _fail(str(exc))
    except KeyboardInterrupt:
        _fail("interrupted: rerun `coalform demo` to resume", code=130)
    statuses = ", ".join(f"{k} {v}" for k, v in sorted(summary.by_status.items())) or "none"
    _err.print(
        f"quick: {plural(summary.completed, 'trial')} run ({statuses}), {summary.skipped} already "
        f"done in {summary.wall_s:.1f} s -> {db}",
        markup=False,
    )
    if summary.failed:
        _err.print(f"[yellow]warning:[/] {plural(summary.failed, 'trial')} could not be recorded")
    try:
        result = report_from_db(db, out / "report")
    except CoalformError as exc:
        _fail(str(exc))
    except OSError as exc:
        _fail(f"{out / 'report'}: cannot write the report: {exc.strerror or exc}")
    _err.print(f"demo finished in {time.perf_counter() - t0:.1f} s; open the report:")
    _out.print(str(result.index.resolve()), soft_wrap=True, markup=False)


def register(app: typer.Typer) -> None:
    """Add ``report`` and ``demo`` to the main ``coalform`` app."""
    app.command("report", epilog="Exit status: 0 written, 2 bad input or usage.")(report)
    app.command("demo")(demo)
