"""The report: one self-contained HTML page plus the tables (CSV, Markdown) and figures (PNG, SVG).

``index.html`` embeds its figures as ``data:`` URIs and its CSS inline, so it needs nothing but
itself. Every file is written atomically (a temporary file in the same folder, then a rename);
``index.html`` is written last, so a complete page always refers to complete tables.
"""

from __future__ import annotations

import base64
import html
import importlib
import inspect
import json
import logging
import os
import platform
import sqlite3
from collections.abc import Callable, Iterable, Mapping
from dataclasses import asdict, dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from coalform.analysis.plots import FigureFiles, figures
from coalform.analysis.stats import (
    CORRECTION,
    METRICS,
    VARIABLES,
    InvalidResultsError,
    prepare,
    statistics,
)
from coalform.analysis.tables import (
    cell_table,
    display_table,
    fmt_number,
    success_table,
    to_html,
    to_markdown,
    variable_label,
)
from coalform.analysis.viability import CRITERIA, Thresholds, Verdict, classify, summarize
from coalform.errors import CoalformError

__all__ = ["Report", "build_report", "load_results", "report_from_db"]

log = logging.getLogger(__name__)

_CSS = """
body{font-family:system-ui,-apple-system,"Segoe UI",Roboto,Helvetica,Arial,sans-serif;
margin:0 auto;max-width:1200px;padding:1.5rem 2rem 4rem;color:#1d232b;background:#fff;
line-height:1.45}
h1{font-size:1.8rem;margin-bottom:.2rem}h2{border-bottom:2px solid #d0d7de;padding-bottom:.2rem;
margin-top:2.4rem}h3{margin-top:1.6rem}
nav a{margin-right:1rem}p.lead{color:#57606a;margin-top:0}
.wrap{overflow-x:auto;margin:.6rem 0 1.2rem}
table{border-collapse:collapse;font-size:.86rem}caption{text-align:left;font-weight:600;
padding:.3rem 0}
th,td{border:1px solid #d0d7de;padding:.25rem .55rem;text-align:left;vertical-align:top}
td{white-space:nowrap}
th{background:#f3f5f7;position:sticky;top:0}tbody tr:nth-child(even){background:#fafbfc}
td.num{text-align:right;font-variant-numeric:tabular-nums}
td.met,td.lv-hi{background:#d8f3dc}td.close,td.lv-mid{background:#fff3bf}
td.not-met,td.lv-lo{background:#ffd6d6}td.invalid,td.na{background:#eceff1;color:#6b7785}
figure{margin:1.2rem 0;border:1px solid #d0d7de;padding:.6rem;border-radius:4px}
figure img{max-width:100%;height:auto;display:block}figcaption{color:#57606a;font-size:.9rem}
pre{background:#f6f8fa;padding:.8rem;overflow-x:auto;font-size:.82rem;border-radius:4px}
dl{display:grid;grid-template-columns:max-content auto;gap:.2rem 1rem}dt{font-weight:600}
dd{margin:0}
"""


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
    frame, metadata = load_results(db)
    metadata.setdefault("database", str(Path(db).resolve()))
    return build_report(frame, out_dir, metadata=metadata, thresholds=thresholds)


def _doc(module: str) -> str:
    return inspect.cleandoc(importlib.import_module(module).__doc__ or "")


def _versions() -> dict[str, str]:
    import matplotlib
    import scipy

    import coalform

    return {
        "coalform (report)": coalform.__version__,
        "python": platform.python_version(),
        "numpy": np.__version__,
        "scipy": scipy.__version__,
        "pandas": pd.__version__,
        "matplotlib": matplotlib.__version__,
    }


def _unique(frame: pd.DataFrame, column: str) -> list[Any]:
    if column not in frame.columns:
        return []
    return sorted({v for v in frame[column].dropna().tolist() if v != ""}, key=str)


def _fmt_bytes(n: Any) -> str:
    v = float(n)
    for unit, size in (("GB", 1e9), ("MB", 1e6), ("kB", 1e3)):
        if v >= size:
            return f"{v / size:g} {unit}"
    return f"{v:g} B"


def _status_table(frame: pd.DataFrame) -> pd.DataFrame:
    counts = frame.groupby(["algorithm", "status"]).size().unstack(fill_value=0)
    counts["trials"] = counts.sum(axis=1)
    counts["successful"] = frame.groupby("algorithm")["success"].sum().astype(int)
    return counts.reset_index()


def _success_wide(success: pd.DataFrame) -> pd.DataFrame:
    def text(r: Mapping[str, Any]) -> str:
        if not r["trials"]:
            return "n/a"
        return f"{fmt_number(r['success_rate'])} % ({r['successes']}/{r['trials']})"

    success = success.assign(text=[text(r) for r in success.to_dict("records")])
    wide = success.pivot(index="algorithm", columns="composition", values="text").fillna("n/a")
    order = (
        success[["composition", "service_types", "services_per_robot"]]
        .drop_duplicates()
        .sort_values(["service_types", "services_per_robot"])
    )
    cols = [c for c in order["composition"] if c in wide.columns]
    labels = {
        c: f"{c} ({'hom.' if s == k else 'het.'})"
        for c, s, k in order.itertuples(index=False, name=None)
    }
    return wide[cols].rename(columns=labels).reset_index()


def _viability_wide(cells: pd.DataFrame) -> pd.DataFrame:
    df = cells.assign(
        composition="S="
        + cells.service_types.astype(str)
        + ", k="
        + cells.services_per_robot.astype(str)
    )
    keys = ["algorithm", "service_types", "services_per_robot", "composition", "robots"]
    wide = df.pivot_table(
        index=[*keys, "percent_tasks"], columns="criterion", values="verdict", aggfunc="first"
    )
    wide = wide[[c for c in CRITERIA if c in wide.columns]].rename(columns=CRITERIA)
    wide = wide.reset_index().drop(columns=["service_types", "services_per_robot"])
    wide["percent_tasks"] = [f"{p:g} %" for p in wide["percent_tasks"]]
    return wide.rename(columns={"percent_tasks": "percent tasks"})


def _summary_wide(summary: pd.DataFrame) -> pd.DataFrame:
    df = summary.assign(
        text=[
            "n/a" if r["level"] == "n/a" else f"{r['level']} ({fmt_number(r['score'])} %)"
            for r in summary.to_dict("records")
        ]
    )
    wide = df.pivot_table(
        index=["algorithm", "collective"], columns="criterion", values="text", aggfunc="first"
    )
    wide = wide[[c for c in CRITERIA if c in wide.columns]].rename(columns=CRITERIA)
    wide = wide.reset_index()
    wide["_order"] = wide["collective"].map({"homogeneous": 0, "heterogeneous": 1}).fillna(2)
    wide = wide.sort_values(["algorithm", "_order"]).drop(columns="_order")
    return wide.reset_index(drop=True)


def _verdict_class(_: str, value: Any) -> str:
    return {
        Verdict.MET.value: "met",
        Verdict.CLOSE.value: "close",
        Verdict.NOT_MET.value: "not-met",
        Verdict.INVALID.value: "invalid",
    }.get(str(value), "")


def _level_class(_: str, value: Any) -> str:
    text = str(value)
    if text.startswith("n/a"):
        return "na"
    if text.startswith("<="):
        return "lv-lo"
    if text.startswith(">"):
        return "lv-hi" if text.startswith("> 9") else "lv-mid"
    return ""


def _na_class(_: str, value: Any) -> str:
    return "na" if str(value) in ("n/a", "–", "") else ""


def _rate_class(column: str, value: Any) -> str:
    text = str(value)
    if text.startswith("100 %"):
        return "met"
    if text.startswith("0 %"):
        return "not-met"
    if " % (" in text:
        return "close"
    return _na_class(column, value)


def _p(x: Any) -> str:
    v = float(x)
    if np.isnan(v):
        return "–"
    return f"{v:.3g}" if v >= 1e-4 else f"{v:.2e}"


_STAT_FORMATS: dict[str, Callable[[Any], str]] = {
    "statistic": lambda v: fmt_number(v, 4),
    "U": lambda v: fmt_number(v, 6),
    "p": _p,
    "p_holm": _p,
}


def _label_stats(table: pd.DataFrame) -> pd.DataFrame:
    out = table.copy()
    out["metric"] = out["metric"].map(lambda m: METRICS.get(m, m))
    out["variable"] = out["variable"].map(variable_label)
    return out


def _section(anchor: str, title: str, body: Iterable[str]) -> str:
    return f'<section id="{anchor}"><h2>{html.escape(title)}</h2>{"".join(body)}</section>'


def _wrap(table_html: str) -> str:
    return f'<div class="wrap">{table_html}</div>'


def _para(text: str) -> str:
    return f"<p>{html.escape(text)}</p>"


def _dl(items: Mapping[str, Any]) -> str:
    rows = "".join(
        f"<dt>{html.escape(str(k))}</dt><dd>{html.escape(str(v))}</dd>" for k, v in items.items()
    )
    return f"<dl>{rows}</dl>"


def _img(fig: FigureFiles) -> str:
    data = base64.b64encode(fig.png).decode("ascii")
    return (
        f'<figure id="fig-{fig.name}"><img alt="{html.escape(fig.title)}" '
        f'src="data:image/png;base64,{data}"><figcaption>{html.escape(fig.title)}; successful '
        f"trials only; boxes: quartiles, whiskers: 1.5 IQR, dots: outliers "
        f"(files: figures/{fig.name}.png, .svg)</figcaption></figure>"
    )


def _limits(frame: pd.DataFrame, metadata: Mapping[str, Any]) -> dict[str, str]:
    out: dict[str, str] = {}
    tl = _unique(frame, "time_limit_s")
    ml = _unique(frame, "memory_limit_bytes")
    out["time limit per trial"] = ", ".join(f"{float(v):g} s" for v in tl) or "none recorded"
    out["memory limit per trial"] = ", ".join(_fmt_bytes(v) for v in ml) or "none recorded"
    topo = _unique(frame, "topology")
    if topo:
        out["network topology"] = ", ".join(map(str, topo))
    if "round_cap_hit" in frame.columns:
        hit = int(
            pd.to_numeric(frame["round_cap_hit"], errors="coerce").fillna(0).astype(bool).sum()
        )
        out["trials that hit their round cap"] = str(hit)
    return out


def build_report(
    frame: pd.DataFrame,
    out_dir: str | os.PathLike[str],
    *,
    metadata: Mapping[str, Any] | None = None,
    thresholds: Thresholds | None = None,
    combinations: Iterable[tuple[Any, ...]] | None = None,
    with_figures: bool = True,
) -> Report:
    """Write ``out_dir/index.html``, ``out_dir/tables/*.{csv,md}`` and ``out_dir/figures/*``.

    Parameters
    ----------
    frame
        One row per trial with the experiment store's columns (see
        :data:`coalform.analysis.stats.REQUIRED_COLUMNS`; ``version``, ``commit``,
        ``time_limit_s``, ``memory_limit_bytes`` and ``topology`` are shown when present).
    out_dir
        Created if needed; files of a previous report are replaced one by one, atomically.
    metadata
        The store's metadata (grid name and TOML, version, commit, times, machine).
    thresholds
        Viability thresholds (default: the paper's).
    combinations
        The grid's combinations for the viability tables (default: those in ``frame``).
    with_figures
        Draw the box plots (the slow part); False writes tables and page only.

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
    ('index.html', ['communication_mb.csv', 'communication_mb.md'])
    """
    th = thresholds or Thresholds()
    meta = dict(metadata or {})
    df = prepare(frame)
    out = Path(out_dir)
    tables_dir, figures_dir = out / "tables", out / "figures"
    written: list[Path] = []

    cells = cell_table(df)
    success = success_table(df)
    tests, pairs = statistics(df)
    vcells = classify(df, th, combinations=combinations)
    vsummary = summarize(vcells, th)
    success_wide = _success_wide(success)
    metric_tables = {m: display_table(cells, m) for m in METRICS}
    success_cells = display_table(cells, None)
    viability_wide = _viability_wide(vcells)
    summary_wide = _summary_wide(vsummary)

    named: dict[str, tuple[pd.DataFrame, pd.DataFrame]] = {
        # name: (machine-readable CSV form, display form for Markdown)
        "success": (success, success_wide),
        "success_cells": (cells, success_cells),
        **{m: (cells, t) for m, t in metric_tables.items()},
        "statistics": (tests, _label_stats(tests)),
        "posthoc": (pairs, _label_stats(pairs)),
        "viability_summary": (vsummary, summary_wide),
        "viability_cells": (vcells, viability_wide),
    }
    for name, (csv_form, md_form) in named.items():
        path = tables_dir / f"{name}.csv"
        _write_text(path, csv_form.to_csv(index=False))
        written.append(path)
        path = tables_dir / f"{name}.md"
        formats = _STAT_FORMATS if name in ("statistics", "posthoc") else None
        _write_text(path, to_markdown(md_form, formatters=formats) + "\n")
        written.append(path)

    figs = figures(df) if with_figures else []
    for fig in figs:
        for suffix, data in (("png", fig.png), ("svg", fig.svg.encode("utf-8"))):
            path = figures_dir / f"{fig.name}.{suffix}"
            _write_bytes(path, data)
            written.append(path)

    page = _page(
        df,
        meta,
        th,
        status=_status_table(df),
        success_wide=success_wide,
        success_cells=success_cells,
        metric_tables=metric_tables,
        tests=tests,
        pairs=pairs,
        summary_wide=summary_wide,
        viability_wide=viability_wide,
        figs=figs,
    )
    index = out / "index.html"
    _write_text(index, page)
    written.append(index)
    log.info("report written to %s (%d files)", index, len(written))
    return Report(index=index, files=tuple(written))


def _page(
    df: pd.DataFrame,
    meta: Mapping[str, Any],
    th: Thresholds,
    *,
    status: pd.DataFrame,
    success_wide: pd.DataFrame,
    success_cells: pd.DataFrame,
    metric_tables: Mapping[str, pd.DataFrame],
    tests: pd.DataFrame,
    pairs: pd.DataFrame,
    summary_wide: pd.DataFrame,
    viability_wide: pd.DataFrame,
    figs: list[FigureFiles],
) -> str:
    grid = str(meta.get("grid") or (_unique(df, "grid") or ["(unnamed)"])[0])
    algorithms = sorted(df["algorithm"].unique())
    esc = html.escape
    now = datetime.now(UTC).strftime("%Y-%m-%d %H:%M UTC")
    header = (
        f"<header><h1>coalform report: {esc(grid)}</h1>"
        f'<p class="lead">{len(df)} trials of {len(algorithms)} algorithm(s) '
        f"({esc(', '.join(algorithms))}) over "
        f"{df[list(VARIABLES)].drop_duplicates().shape[0]} combinations; generated {esc(now)}.</p>"
        '<nav><a href="#overview">Overview</a><a href="#success">Success</a>'
        '<a href="#figures">Figures</a><a href="#metrics">Runtime, communication, utility</a>'
        '<a href="#statistics">Statistics</a><a href="#viability">Viability</a>'
        '<a href="#methods">Methods</a></nav></header>'
    )
    overview = _section(
        "overview",
        "Overview",
        [
            _para(
                "Trials by algorithm and status. A trial is successful when it found a solution "
                "of non-zero utility within its limits (the paper's definition); not_applicable "
                "trials (an algorithm outside its domain) count as invalid combinations, not as "
                "failures, in every table below."
            ),
            _wrap(to_html(status, numeric=[c for c in status.columns if c != "algorithm"])),
        ],
    )
    success_sec = _section(
        "success",
        "Success rate",
        [
            _wrap(
                to_html(
                    success_wide,
                    classes=_rate_class,
                    caption="Success rate per algorithm and composition (S service types, "
                    "k services per robot; homogeneous iff S = k)",
                )
            ),
            _wrap(
                to_html(
                    success_cells,
                    classes=_rate_class,
                    caption="Success rate per cell (successes / applicable trials)",
                )
            ),
        ],
    )
    metric_parts = [
        _para(
            "Median (minimum, maximum) over the successful trials of each cell; – marks a cell "
            "without a successful trial, n/a one where the algorithm does not apply. "
            "Communication is the total size of every transmission in MB (10^6 bytes)."
        )
    ]
    for m, table in metric_tables.items():
        metric_parts.append(
            _wrap(to_html(table, classes=_na_class, caption=f"{METRICS[m]}: median (min, max)"))
        )
    metrics_sec = _section("metrics", "Runtime, communication and percent utility", metric_parts)
    stats_sec = _section(
        "statistics",
        "Statistics",
        [
            _para(
                "Successful trials only. Across collective sizes and across percent tasks: "
                "Kruskal-Wallis H test (scipy.stats.kruskal) with pairwise two-sided "
                "Mann-Whitney-Wilcoxon post-hoc tests (scipy.stats.mannwhitneyu); across service "
                "types and across services per robot: two-sided Mann-Whitney-Wilcoxon (every "
                f"pair when there are more than two values). Multiple comparisons: {CORRECTION}'s "
                "step-down correction within each family of pairwise tests (p_holm). Each test "
                "uses only the combinations of the other three variables in which the algorithm "
                "had successful trials for every value of the tested variable (a pairwise "
                "Mann-Whitney test: for both of its values); 'combinations' gives retained / "
                "applicable, n the successful trials per value."
            ),
            _wrap(
                to_html(
                    _label_stats(tests),
                    formatters=_STAT_FORMATS,
                    numeric=["statistic", "p"],
                    caption="Omnibus tests (H for Kruskal-Wallis, U for Mann-Whitney)",
                )
            ),
            _wrap(
                to_html(
                    _label_stats(pairs),
                    formatters=_STAT_FORMATS,
                    numeric=["n_a", "n_b", "U", "p", "p_holm", "combinations"],
                    caption=f"Pairwise Mann-Whitney-Wilcoxon tests ({CORRECTION}-corrected)",
                )
            )
            if len(pairs)
            else _para("No pairwise test could be run."),
        ],
    )
    rules = th.describe()
    viability_sec = _section(
        "viability",
        "Viability",
        [
            _para(
                "Criteria per algorithm and combination (met for all trials / close: only the "
                "relaxed threshold holds / not met / invalid: the algorithm does not apply there "
                "or was not run there). Runtime, communication and utility are judged on the "
                "successful trials; a combination without any successful trial does not meet them."
            ),
            _dl({CRITERIA[k]: v for k, v in rules.items()}),
            _para(
                "Summary: the share of valid combinations meeting each criterion, close "
                "combinations counting one half, homogeneous and heterogeneous collectives "
                f"separately: > {th.levels[0]:g} %, > {th.levels[1]:g} % or <= {th.levels[1]:g} %."
            ),
            _wrap(to_html(summary_wide, classes=_level_class, caption="Viability summary (score)")),
            _wrap(
                to_html(
                    viability_wide,
                    classes=_verdict_class,
                    caption="Viability per algorithm, combination and criterion",
                )
            ),
        ],
    )
    figures_sec = _section(
        "figures",
        "Figures",
        [_img(f) for f in figs] or [_para("No successful trial to plot.")],
    )
    versions = {f"coalform (trials) {i + 1}": v for i, v in enumerate(_unique(df, "version"))}
    versions.update(_versions())
    commits = _unique(df, "commit") or ([meta["commit"]] if meta.get("commit") else [])
    run_info: dict[str, Any] = {
        "grid": grid,
        "commit": ", ".join(map(str, commits)) or "unknown",
    }
    labels = {
        "grid_source": "grid source",
        "version": "coalform version (last run)",
        "started_at": "started",
        "finished_at": "finished",
        "planned": "trials planned",
        "finished": "trials finished",
        "database": "database",
    }
    for key, label in labels.items():
        if meta.get(key) not in (None, ""):
            run_info[label] = meta[key]
    runs = meta.get("runs")
    if isinstance(runs, list) and runs:
        run_info["runs (invocations)"] = len(runs)
    machine = meta.get("machine")
    if machine:
        run_info["machine"] = (
            json.dumps(machine, sort_keys=True, default=str)
            if isinstance(machine, Mapping)
            else machine
        )
    grid_toml = meta.get("toml") or meta.get("grid_toml")
    methods_sec = _section(
        "methods",
        "Methods",
        [
            "<h3>Problem generator</h3>",
            _para("coalform.problem.generate (module docstring, verbatim):"),
            f"<pre>{esc(_doc('coalform.problem.generate'))}</pre>",
            "<h3>Message-size model</h3>",
            _para("coalform.network.message (module docstring, verbatim):"),
            f"<pre>{esc(_doc('coalform.network.message'))}</pre>",
            "<h3>Limits</h3>",
            _dl(_limits(df, meta)),
            "<h3>Run</h3>",
            _dl(run_info),
            "<h3>Versions</h3>",
            _dl(versions),
            "<h3>Viability thresholds</h3>",
            f"<pre>{esc(json.dumps(asdict(th), indent=1))}</pre>",
            *(["<h3>Grid</h3>", f"<pre>{esc(str(grid_toml))}</pre>"] if grid_toml else []),
        ],
    )
    body = "".join(
        [
            header,
            overview,
            success_sec,
            figures_sec,
            metrics_sec,
            stats_sec,
            viability_sec,
            methods_sec,
        ]
    )
    return (
        '<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8">'
        '<meta name="viewport" content="width=device-width, initial-scale=1">'
        f"<title>coalform report: {esc(grid)}</title><style>{_CSS}</style></head>"
        f"<body>{body}</body></html>\n"
    )
