"""The report: one self-contained HTML page plus the tables (CSV, Markdown) and figures (PNG, SVG).

The page is a Jinja2 template (``templates/report.html.j2``, autoescaped) that includes one
partial per section (``templates/report/<section>.html.j2``, with the shared macros of
``templates/report/macros.html.j2``); this package prepares the data they lay out, one module
per section. ``index.html`` embeds its figures as ``data:`` URIs, its CSS and its small table
script (sorting, filtering) inline, so it needs nothing but itself: no network. Every file is
written atomically (a temporary file in the same folder, then a rename); ``index.html`` is
written last, so a complete page always refers to complete tables.

Adding a section takes three things:

1. a module here, ``<name>.py``, with ``build(data: ReportData) -> Part | None`` (the
   variables its partial reads, its tables and figures; None leaves the section out of a
   report that has nothing for it) and ``SECTION = Section("<name>", "<title>", build)``;
2. its partial, ``templates/report/<name>.html.j2``, starting with
   ``{%- from "report/macros.html.j2" import table, figure, kv %}`` on its own line, then its
   ``<section id="<name>">`` ... ``</section>``;
3. its line in :data:`SECTIONS`, in page order (the navigation follows it).
"""

from __future__ import annotations

import logging
import os
import sqlite3
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import pandas as pd

from coalform.analysis.report import (
    dynamics,
    figures,
    methods,
    metrics,
    networks,
    overview,
    reproduction,
    statistics,
    success,
    viability,
)
from coalform.analysis.report.base import Part, ReportData, Section
from coalform.analysis.stats import VARIABLES, InvalidResultsError, prepare
from coalform.analysis.tables import to_markdown
from coalform.analysis.viability import Thresholds
from coalform.errors import CoalformError

__all__ = ["SECTIONS", "Report", "build_report", "load_results", "render_page", "report_from_db"]

log = logging.getLogger(__name__)

SECTIONS: tuple[Section, ...] = (
    overview.SECTION,
    reproduction.SECTION,
    success.SECTION,
    figures.SECTION,
    metrics.SECTION,
    statistics.SECTION,
    viability.SECTION,
    networks.SECTION,
    dynamics.SECTION,
    methods.SECTION,
)
"""The page's sections, in order (see the module docstring to add one)."""


@dataclass(frozen=True)
class Report:
    """What :func:`build_report` wrote."""

    index: Path
    files: tuple[Path, ...]


def _write_bytes(path: Path, data: bytes) -> None:
    from coalform.output import write_output

    write_output(path, data)


def _write_text(path: Path, text: str) -> None:
    _write_bytes(path, text.encode("utf-8"))


def load_results(db: str | os.PathLike[str]) -> tuple[pd.DataFrame, dict[str, Any]]:
    """Read the trials and metadata of a results database (the experiment store).

    Raises
    ------
    InvalidResultsError
        When the file does not exist, is not a results database, or holds no trial.

    Examples
    --------
    >>> load_results("no-such-results.db")
    Traceback (most recent call last):
    ...
    coalform.analysis.stats.InvalidResultsError: no-such-results.db: results database not found
    """
    path = Path(db)
    try:
        from coalform.experiments.store import ResultStore
    except ImportError as exc:  # the harness is an optional part of a partial checkout
        raise InvalidResultsError(f"{path}: the experiment store is not available: {exc}") from exc
    try:
        with ResultStore.open_readonly(path) as store:  # never changes the file
            frame = store.frame()
            metadata = dict(store.metadata() or {})
    except CoalformError as exc:  # its message names the file and the reason
        raise InvalidResultsError(str(exc)) from exc
    except (sqlite3.Error, KeyError, ValueError) as exc:
        raise InvalidResultsError(f"{path}: not a readable results database: {exc}") from exc
    if len(frame) == 0:
        raise InvalidResultsError(f"{path}: the database holds no trials")
    return frame, metadata


def report_from_db(
    db: str | os.PathLike[str],
    out_dir: str | os.PathLike[str],
    *,
    thresholds: Thresholds | None = None,
) -> Report:
    """Build the report of a results database into ``out_dir`` (see :func:`build_report`).

    Examples
    --------
    >>> report_from_db("no-such-results.db", "report")
    Traceback (most recent call last):
    ...
    coalform.analysis.stats.InvalidResultsError: no-such-results.db: results database not found
    """
    missions = dynamics.missions_frame(db)
    try:
        frame, metadata = load_results(db)
    except InvalidResultsError:
        if missions is None or not _no_trials(db):
            raise
        # a database of dynamic missions only: a page with the sections that need no trial
        frame, metadata = None, _mission_metadata(db)
    metadata.setdefault("database", str(Path(db).resolve()))
    return build_report(frame, out_dir, metadata=metadata, thresholds=thresholds, missions=missions)


def _mission_metadata(db: str | os.PathLike[str]) -> dict[str, Any]:
    """The store's metadata of a results database holding missions only (its grid, version,
    commit, runs); the file's stem as the grid's name when it is no results database."""
    from coalform.experiments.store import ResultStore

    try:
        with ResultStore.open_readonly(Path(db)) as store:
            return dict(store.metadata())
    except (CoalformError, sqlite3.Error):
        return {"grid": Path(db).stem}


def _no_trials(db: str | os.PathLike[str]) -> bool:
    """Whether ``db`` (a readable SQLite file) has no trial: no trials table, or an empty one."""
    from coalform.errors import DatabaseError
    from coalform.readonly import close_readonly, open_readonly

    con = open_readonly(Path(db), error=DatabaseError)
    try:
        named = con.execute("SELECT name FROM sqlite_master WHERE name='trials'").fetchone()
        return named is None or con.execute("SELECT COUNT(*) FROM trials").fetchone()[0] == 0
    finally:
        close_readonly(con)


def render_page(context: Mapping[str, Any]) -> str:
    """Render the page template with ``context`` (autoescaped; see ``templates/``)."""
    import jinja2

    env = jinja2.Environment(
        loader=jinja2.PackageLoader("coalform.analysis", "templates"),
        autoescape=True,
        undefined=jinja2.StrictUndefined,
        trim_blocks=False,
        lstrip_blocks=False,
        keep_trailing_newline=True,
    )
    return env.get_template("report.html.j2").render(**context)


def build_report(
    frame: pd.DataFrame | None,
    out_dir: str | os.PathLike[str],
    *,
    metadata: Mapping[str, Any] | None = None,
    thresholds: Thresholds | None = None,
    combinations: Iterable[tuple[Any, ...]] | None = None,
    with_figures: bool = True,
    missions: pd.DataFrame | None = None,
) -> Report:
    """Write ``out_dir/index.html``, ``out_dir/tables/*.{csv,md}`` and ``out_dir/figures/*``.

    Parameters
    ----------
    frame
        One row per trial with the experiment store's columns (see
        :data:`coalform.analysis.stats.REQUIRED_COLUMNS`; ``version``, ``commit``,
        ``time_limit_s``, ``memory_limit_bytes``, ``topology``, ``rounds`` and
        ``critical_path_s`` are used when present); None for a report of dynamic missions
        only (``missions``), which has the sections that read no trial.
    out_dir
        Created if needed; files of a previous report are replaced one by one, atomically.
    metadata
        The store's metadata (grid name and TOML, version, commit, times, machine).
    thresholds
        Viability thresholds (default: the paper's).
    combinations
        The grid's combinations for the viability tables (default: those in ``frame``).
    with_figures
        Draw the figures (the slow part); False writes tables and page only.
    missions
        The database's dynamic missions (:func:`coalform.experiments.store.load_missions`), for
        the Dynamics section; None: no such section.

    Raises
    ------
    InvalidResultsError
        When the frame lacks a required column or has no rows.

    Examples
    --------
    >>> import tempfile
    >>> from coalform import generate, solve
    >>> rows = []
    >>> for n in (6, 12):
    ...     row = solve(generate(n, 50, 2, 1, seed=n), "optimal").to_row()
    ...     rows.append({**row, "percent_tasks": 50, "service_types": 2,
    ...                  "services_per_robot": 1})
    >>> out = build_report(pd.DataFrame(rows), tempfile.mkdtemp(), with_figures=False)
    >>> out.index.name, sorted(p.name for p in out.files)[:2]
    ('index.html', ['cells.csv', 'cells.md'])
    """
    if frame is None and missions is None:
        raise InvalidResultsError("the report needs trials or dynamic missions")
    data = ReportData(
        prepare(frame) if frame is not None else pd.DataFrame(),
        dict(metadata or {}),
        thresholds or Thresholds(),
        combinations=combinations,
        with_figures=with_figures,
        missions=missions,
    )
    sections = SECTIONS if frame is not None else tuple(s for s in SECTIONS if not s.trials)
    out = Path(out_dir)
    tables_dir, figures_dir = out / "tables", out / "figures"
    written: list[Path] = []
    built = [(section, section.build(data)) for section in sections]
    parts = [(section, part) for section, part in built if part is not None]
    for _, part in parts:
        # each file holds its own measure, the per-cell keys first
        for name, (csv_form, md_form, formats) in part.tables.items():
            path = tables_dir / f"{name}.csv"
            _write_text(path, csv_form.to_csv(index=False))
            written.append(path)
            path = tables_dir / f"{name}.md"
            _write_text(path, to_markdown(md_form, formatters=dict(formats or {}) or None) + "\n")
            written.append(path)
    for _, part in parts:
        for fig in part.figures:
            for suffix, payload in (("png", fig.png), ("svg", fig.svg.encode("utf-8"))):
                path = figures_dir / f"{fig.name}.{suffix}"
                _write_bytes(path, payload)
                written.append(path)
    index = out / "index.html"
    _write_text(index, render_page(_page_context(data, parts)))
    written.append(index)
    log.info("report written to %s (%d files)", index, len(written))
    return Report(index=index, files=tuple(written))


def _page_context(data: ReportData, parts: Sequence[tuple[Section, Part]]) -> dict[str, Any]:
    """The page's own variables (title, lead, navigation, the sections to include) and every
    section's."""
    df = data.df
    now = datetime.now(UTC).strftime("%Y-%m-%d %H:%M UTC")
    if len(df):
        algorithms = sorted(df["algorithm"].unique())
        combos = df[list(VARIABLES)].drop_duplicates().shape[0]
        missions = data.missions if data.missions is not None else pd.DataFrame()
        also = f" and {len(missions)} dynamic missions (Dynamics)" if len(missions) else ""
        lead = (
            f"{len(df)} trials of {len(algorithms)} algorithms ({', '.join(algorithms)}) over "
            f"{combos} combinations{also}; generated {now}."
        )
    else:
        missions = data.missions if data.missions is not None else pd.DataFrame()
        algorithms = sorted(missions["algorithm"].dropna().unique()) if len(missions) else []
        lead = (
            f"{len(missions)} dynamic missions of {len(algorithms)} algorithms"
            f" ({', '.join(algorithms)}); generated {now}."
        )
    context: dict[str, Any] = {
        "grid": data.grid,
        "lead": lead,
        "nav": [(section.name, section.title) for section, _ in parts],
        "sections": [section.name for section, _ in parts],
    }
    for section, part in parts:
        clash = sorted(set(part.context) & set(context))
        if clash:
            raise ValueError(f"report section {section.name}: variables taken: {clash}")
        context.update(part.context)
    return context
