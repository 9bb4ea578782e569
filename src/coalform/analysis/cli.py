"""``coalform report`` and ``coalform demo``: results database -> report; quick sweep -> report.

Heavy imports happen inside the commands, so ``coalform --help`` stays fast. Exit status 2 on
bad input (missing or empty database, bad threshold), never a traceback.
"""

from __future__ import annotations

import time
from dataclasses import fields
from pathlib import Path
from typing import Annotated, Any

import typer

from coalform.console import err as _err
from coalform.console import fail as _fail
from coalform.console import out as _out

__all__ = ["demo", "register", "report"]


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
        try:
            values[key] = float(value)
        except ValueError:
            _fail(f"--threshold {pair!r}: {value!r} is not a number")
    try:
        return Thresholds(**values)
    except CoalformError as exc:
        _fail(str(exc))


def report(
    db: Annotated[Path, typer.Option("--db", help="Results database (from `experiment run`).")],
    output: Annotated[Path, typer.Option("--output", "-o", help="Report directory.")],
    threshold: Annotated[
        list[str] | None,
        typer.Option(
            "--threshold",
            help="Viability threshold NAME=VALUE (repeat), e.g. runtime_s=60.",
        ),
    ] = None,
) -> None:
    """Write DIR/index.html (self-contained) plus tables (CSV, Markdown) and figures (PNG, SVG)."""
    from coalform.analysis.report import report_from_db
    from coalform.errors import CoalformError

    th = _thresholds(threshold or [])
    try:
        result = report_from_db(db, output, thresholds=th)
    except CoalformError as exc:
        _fail(str(exc))
    except OSError as exc:
        _fail(f"{output}: cannot write the report: {exc.strerror or exc}")
    _err.print(f"report: {len(result.files)} files in {output}", markup=False)
    _out.print(str(result.index.resolve()), soft_wrap=True, markup=False)


def demo(
    out: Annotated[
        Path, typer.Option("--out", help="Output directory (results.db and report/).")
    ] = Path("coalform-demo"),
    workers: Annotated[
        int | None, typer.Option("--workers", "-w", help="Worker processes (default: cores).")
    ] = None,
    progress: Annotated[bool, typer.Option("--progress/--no-progress", help="Progress bar.")] = (
        True
    ),
) -> None:
    """Run the `quick` experiment profile and write its report (rerun to resume)."""
    from coalform.analysis.report import report_from_db
    from coalform.errors import CoalformError
    from coalform.experiments.grid import load_grid
    from coalform.experiments.runner import run_experiment

    if workers is not None and workers < 1:
        _fail("--workers: must be >= 1")
    t0 = time.perf_counter()
    db = out / "results.db"
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        _fail(f"{out}: cannot create: {exc.strerror or exc}")
    try:
        grid = load_grid("quick")
        summary = run_experiment(grid, db, workers=workers, progress=progress)
    except CoalformError as exc:
        _fail(str(exc))
    except KeyboardInterrupt:
        _fail("interrupted: rerun `coalform demo` to resume", code=130)
    statuses = ", ".join(f"{k} {v}" for k, v in sorted(summary.by_status.items())) or "none"
    _err.print(
        f"quick: {summary.completed} trial(s) run ({statuses}), {summary.skipped} already done "
        f"in {summary.wall_s:.1f} s -> {db}",
        markup=False,
    )
    if summary.failed:
        _err.print(f"[yellow]warning:[/] {summary.failed} trial(s) could not be recorded")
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
    app.command("report")(report)
    app.command("demo")(demo)
