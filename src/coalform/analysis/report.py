"""The report: one self-contained HTML page plus the tables (CSV, Markdown) and figures (PNG, SVG).

The page is a Jinja2 template (``templates/report.html.j2``, autoescaped); this module prepares
the data it lays out. ``index.html`` embeds its figures as ``data:`` URIs, its CSS and its small
table script (sorting, filtering) inline, so it needs nothing but itself: no network. Every
file is written atomically (a temporary file in the same folder, then a rename); ``index.html``
is written last, so a complete page always refers to complete tables.
"""

from __future__ import annotations

import base64
import importlib
import inspect
import logging
import os
import platform
import re
import sqlite3
import struct
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import asdict, dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from markupsafe import Markup

from coalform.analysis.networks import (
    NETWORK_METRICS,
    has_networks,
    network_cells,
    network_frame,
    network_viability,
    transport_comparison,
    transport_display,
    viability_by_level,
    viability_detail,
)
from coalform.analysis.plots import (
    FigureFiles,
    figures,
    network_files,
    silent_algorithms,
    success_files,
    viability_files,
)
from coalform.analysis.reproduction import (
    Evaluation,
    Status,
    describe,
    evaluate,
    load_findings,
)
from coalform.analysis.stats import (
    CORRECTION,
    METRICS,
    NO_VARIATION,
    VARIABLES,
    InvalidResultsError,
    prepare,
    statistics,
)
from coalform.analysis.tables import (
    cell_table,
    display_table,
    fmt_number,
    metric_cells,
    success_cells,
    success_table,
    timing_cells,
    to_markdown,
    variable_label,
)
from coalform.analysis.viability import CRITERIA, Thresholds, Verdict, classify, summarize
from coalform.errors import CoalformError

__all__ = ["Report", "build_report", "load_results", "render_page", "report_from_db"]

log = logging.getLogger(__name__)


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
    from coalform.analysis.dynamics_report import missions_only, write_dynamics_page

    if missions_only(db):  # a database of dynamic missions: the Dynamics section alone
        page = write_dynamics_page(db, out_dir)
        return Report(index=page, files=(page,))  # type: ignore[arg-type]
    frame, metadata = load_results(db)
    metadata.setdefault("database", str(Path(db).resolve()))
    report = build_report(frame, out_dir, metadata=metadata, thresholds=thresholds)
    write_dynamics_page(db, out_dir)  # the Dynamics section, beside index.html, when any
    return report


def _doc(module: str) -> str:
    return inspect.cleandoc(importlib.import_module(module).__doc__ or "")


_ROLE = re.compile(r":(?:py:)?[a-z]+:`~?([^`]+)`")


def rst_to_html(text: str) -> Markup:
    """reStructuredText (a docstring) as an HTML fragment, rendered by docutils.

    Sphinx roles (``:func:`x```), which plain docutils does not know, become literals; docutils
    escapes the text itself, and its messages are suppressed (a docstring is not a document).

    Examples
    --------
    >>> print(rst_to_html("Uses ``rng`` and :data:`HEADER_BYTES` <b>."))
    <p>Uses <span class="docutils literal">rng</span> and
    <span class="docutils literal">HEADER_BYTES</span> &lt;b&gt;.</p>
    """
    from docutils.core import publish_parts
    from docutils.writers.html5_polyglot import Writer

    source = _ROLE.sub(lambda m: f"``{m.group(1)}``", text)
    # a Writer instance works on every supported docutils; writer_name= is deprecated (0.22)
    parts = publish_parts(
        source,
        writer=Writer(),
        settings_overrides={
            "report_level": 5,
            "halt_level": 5,
            "raw_enabled": False,
            "file_insertion_enabled": False,
            "syntax_highlight": "none",
            "math_output": "HTML",
            "embed_stylesheet": False,
        },
    )
    return Markup(parts["body"])  # docutils escaped the text; raw HTML is disabled


def _versions() -> dict[str, str]:
    import matplotlib
    import scipy

    import coalform

    return {
        "coalform (this report)": coalform.__version__,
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


# -- the page's data model: tables of pre-formatted cells ------------------------------------
@dataclass(frozen=True)
class Cell:
    """One table cell: its text, an optional sort key (``data-sort``) and CSS class."""

    text: str
    sort: str | None = None
    css: str = ""
    href: str = ""
    """An in-page link (``#anchor``) around the text."""


@dataclass(frozen=True)
class Column:
    name: str
    numeric: bool = False


@dataclass(frozen=True)
class Filter:
    """A select above a table: rows whose cell in column ``index`` has the chosen text."""

    label: str
    index: int
    values: tuple[str, ...]


@dataclass(frozen=True)
class Table:
    id: str
    caption: str
    columns: tuple[Column, ...]
    rows: tuple[tuple[Cell, ...], ...]
    filters: tuple[Filter, ...] = ()


_FILTERABLE = ("algorithm", "composition", "robots", "percent tasks", "metric", "variable")


def _sort_key(value: Any) -> str | None:
    if isinstance(value, bool):
        return None
    if isinstance(value, int | float | np.integer | np.floating):
        v = float(value)
        return None if np.isnan(v) else repr(v)
    return None


def _text(value: Any, fmt: Callable[[Any], str] | None) -> str:
    if fmt is not None:
        return fmt(value)
    if isinstance(value, float | np.floating):
        return fmt_number(value, 4)
    if value is None or (isinstance(value, float) and np.isnan(value)):
        return "–"
    return str(value)


def _table(
    frame: pd.DataFrame,
    *,
    id: str,
    caption: str = "",
    formatters: Mapping[str, Callable[[Any], str]] | None = None,
    classes: Callable[[str, Any], str] | None = None,
    numeric: Iterable[str] = (),
    wrap: Iterable[str] = (),
    sort_by: Mapping[str, str] | None = None,
    filters: Iterable[str] = _FILTERABLE,
) -> Table:
    """A :class:`Table` from a frame: numbers keep their value as sort key, text is formatted.

    ``sort_by`` maps a shown column to a hidden column of ``frame`` holding its sort key.
    """
    formatters = formatters or {}
    sort_by = sort_by or {}
    numeric, wrap = set(numeric), set(wrap)
    shown = [c for c in frame.columns if c not in set(sort_by.values())]
    rows = []
    for rec in frame.to_dict("records"):
        cells = []
        for c in shown:
            v = rec[c]
            css = [classes(c, v)] if classes else []
            if c in numeric:
                css.append("num")
            if c in wrap:
                css.append("wrap")
            key = _sort_key(rec[sort_by[c]]) if c in sort_by else _sort_key(v)
            cells.append(Cell(_text(v, formatters.get(c)), key, " ".join(x for x in css if x)))
        rows.append(tuple(cells))
    wanted = set(filters)
    flt = []
    for i, c in enumerate(shown):
        if c in wanted:
            values = sorted({r[i].text for r in rows}, key=_natural)
            if len(values) > 1:
                flt.append(Filter(c, i, tuple(values)))
    cols = tuple(Column(str(c), c in numeric) for c in shown)
    return Table(id, caption, cols, tuple(rows), tuple(flt))


def _natural(text: str) -> tuple[Any, ...]:
    return tuple(int(t) if t.isdigit() else t for t in re.split(r"(\d+)", text))


# -- display forms ---------------------------------------------------------------------------
def _keys_display(cells: pd.DataFrame) -> pd.DataFrame:
    return pd.DataFrame(
        {
            "algorithm": cells["algorithm"].to_numpy(),
            "composition": [
                f"S={s}, k={k}"
                for s, k in zip(cells["service_types"], cells["services_per_robot"], strict=True)
            ],
            "robots": cells["robots"].to_numpy(),
            "percent tasks": [f"{p:g} %" for p in cells["percent_tasks"]],
            "_pct": cells["percent_tasks"].to_numpy(float),
        }
    )


def _cell_order(cells: pd.DataFrame) -> pd.DataFrame:
    return cells.sort_values(
        ["algorithm", "service_types", "services_per_robot", "robots", "percent_tasks"]
    ).reset_index(drop=True)


def _metric_long(cells: pd.DataFrame, metric: str) -> pd.DataFrame:
    """One row per algorithm and cell: successful / applicable trials, median, min, max."""
    cells = _cell_order(cells[cells["trials"] > 0])
    out = _keys_display(cells)
    out["successful"] = [f"{s}/{t}" for s, t in zip(cells.successes, cells.trials, strict=True)]
    out["_ok"] = cells["successes"].to_numpy(float)
    for stat in ("median", "min", "max"):
        out[stat] = cells[f"{metric}_{stat}"].to_numpy(float)
    return out


WIDE_PERCENT_TASKS = 4
"""Up to this many percent-tasks values get a column each in the metric tables (else a row)."""


def _metric_wide(cells: pd.DataFrame, metric: str) -> tuple[pd.DataFrame, dict[str, str]]:
    """One row per algorithm, composition and size; a ``median (min, max)`` column per percent
    tasks, sorted by the median (the hidden ``_`` columns). Returns the frame and its sort map.
    """
    cells = _cell_order(cells[cells["trials"] > 0])
    keys = ["algorithm", "service_types", "services_per_robot", "robots"]
    pcts = sorted(cells["percent_tasks"].unique().tolist())
    rows: list[dict[str, Any]] = []
    for key, grp in cells.groupby(keys, sort=True):
        alg, s, k, n = key
        row: dict[str, Any] = {"algorithm": alg, "composition": f"S={s}, k={k}", "robots": n}
        by_pct = {r["percent_tasks"]: r for r in grp.to_dict("records")}
        for p in pcts:
            label = f"{p:g} % tasks"
            r = by_pct.get(p)
            if r is None:
                row[label], row[f"_{label}"] = "n/a", np.nan
            elif r["successes"] == 0 or np.isnan(r[f"{metric}_median"]):
                row[label], row[f"_{label}"] = f"– (0/{r['trials']})", np.nan
            else:
                med, lo, hi = (fmt_number(r[f"{metric}_{x}"]) for x in ("median", "min", "max"))
                row[label] = f"{med} ({lo}, {hi})"
                row[f"_{label}"] = float(r[f"{metric}_median"])
        rows.append(row)
    sort = {f"{p:g} % tasks": f"_{p:g} % tasks" for p in pcts}
    return pd.DataFrame(rows), sort


def _success_long(cells: pd.DataFrame) -> pd.DataFrame:
    cells = _cell_order(cells[cells["trials"] > 0])
    out = _keys_display(cells)
    out["trials"] = cells["trials"].to_numpy()
    out["successes"] = cells["successes"].to_numpy()
    out["success rate"] = cells["success_rate"].to_numpy(float)
    return out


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


def _status_table(frame: pd.DataFrame) -> pd.DataFrame:
    counts = frame.groupby(["algorithm", "status"]).size().unstack(fill_value=0)
    counts["trials"] = counts.sum(axis=1)
    counts["successful"] = frame.groupby("algorithm")["success"].sum().astype(int)
    ok = frame[frame["success"]]
    counts["median runtime_s"] = ok.groupby("algorithm")["runtime_s"].median()
    if "critical_path_s" in frame.columns:
        cp = pd.to_numeric(ok["critical_path_s"], errors="coerce")
        counts["median critical_path_s"] = cp.groupby(ok["algorithm"]).median()
    if "network_time_s" in frame.columns:
        nt = pd.to_numeric(ok["network_time_s"], errors="coerce")
        counts["median network_time_s"] = nt.groupby(ok["algorithm"]).median()
    return counts.reset_index()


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


def _rate_class(column: str, value: Any) -> str:
    text = str(value)
    if text.startswith("100 %"):
        return "met"
    if text.startswith("0 %"):
        return "not-met"
    if " % (" in text:
        return "close"
    return "na" if text in ("n/a", "–", "") else ""


def _na_class(_: str, value: Any) -> str:
    text = str(value)
    return "na" if text == "n/a" or text.startswith("–") else ""


def _rate_value_class(column: str, value: Any) -> str:
    if column != "success rate":
        return ""
    v = float(value)
    return "met" if v >= 100 else "not-met" if v <= 0 else "close"


_STATUS_CLASS = {
    Status.REPRODUCED: "st-reproduced",
    Status.DIFFERS: "st-differs",
    Status.NOT_REPRODUCED: "st-not-reproduced",
    Status.NOT_COVERED: "st-not-covered",
}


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


def _no_variation(tests: pd.DataFrame) -> tuple[pd.DataFrame, str]:
    """The tests worth showing, and the no-variation cases said once (algorithm: metrics)."""
    flat = tests["note"] == NO_VARIATION
    said: dict[str, list[str]] = {}
    for rec in tests[flat].to_dict("records"):
        label = METRICS.get(rec["metric"], rec["metric"])
        said.setdefault(rec["algorithm"], [])
        if label not in said[rec["algorithm"]]:
            said[rec["algorithm"]].append(label)
    text = "; ".join(f"{alg}: {', '.join(ms)}" for alg, ms in sorted(said.items()))
    return tests[~flat].reset_index(drop=True), text


def _limits(frame: pd.DataFrame) -> list[tuple[str, str]]:
    out: list[tuple[str, str]] = []
    tl = _unique(frame, "time_limit_s")
    ml = _unique(frame, "memory_limit_bytes")
    out.append(("time limit per trial", ", ".join(f"{float(v):g} s" for v in tl) or "none"))
    out.append(("memory limit per trial", ", ".join(_fmt_bytes(v) for v in ml) or "none"))
    topo = _unique(frame, "topology")
    if topo:
        out.append(("network topology", ", ".join(map(str, topo))))
    for name in ("channel", "failures", "mobility", "radio"):
        values = _unique(frame, name)
        if values and values != ["none"]:
            out.append((f"network {name}", ", ".join(map(str, values))))
    if "round_cap_hit" in frame.columns:
        hit = pd.to_numeric(frame["round_cap_hit"], errors="coerce").fillna(0).astype(bool)
        out.append(("trials that hit their round cap", str(int(hit.sum()))))
    return out


_MACHINE_LABELS = {
    "host": "host",
    "platform": "platform",
    "python": "Python",
    "cpu_count": "CPUs",
    "cpu_affinity": "CPUs this process could use",
    "memory_bytes": "memory",
    "load_average": "load average (1, 5, 15 min) at the start",
    "pid": "process id",
}


def _machine(machine: Any) -> list[tuple[str, str]]:
    if not machine:
        return []
    if not isinstance(machine, Mapping):
        return [("machine", str(machine))]
    out = []
    known = [k for k in _MACHINE_LABELS if k in machine]
    for key in known + sorted(k for k in machine if k not in _MACHINE_LABELS):
        value = machine[key]
        if value is None:
            continue
        if key == "memory_bytes":
            text = _fmt_bytes(value)
        elif isinstance(value, list | tuple):
            text = ", ".join(fmt_number(v) if isinstance(v, float) else str(v) for v in value)
        else:
            text = str(value)
        out.append((_MACHINE_LABELS.get(key, key.replace("_", " ")), text))
    return out


MEASURES: dict[str, str] = {
    "success": "a trial found a solution of non-zero utility within its time and memory limits;"
    " the success rate is over the applicable trials of a cell",
    "runtime_s": "wall time of the sequential simulation in seconds: every agent's step run one "
    "after another on one core, as the paper measured (with its C++ simulator; ours is Python)",
    "critical_path_s": "an estimate of the wall time of a collective computing in parallel: "
    "each phase's time scaled by the busiest agent's share of the work, summed over rounds",
    "network_time_s": "the time a real collective's radio would need for the run's messages: "
    "per round, the busiest robot's bytes on the air at the link rate (its own messages, resends "
    "and the acknowledgements it sends as a destination) plus the per-transmission latency of "
    "the longest chain of transmissions along a route (every hop, and with custody transfer "
    "every resend and acknowledgement), summed over the rounds (docs/network.md, radio time; "
    "default 2 ms per transmission, 250 kbit/s)",
    "communication": "total size of every transmission in MB (10^6 bytes), the paper's count "
    "(communication_bytes), from one size model: 12-byte header, 4 bytes per integer, 8 per "
    "float, 1 per boolean, lists 4 bytes plus their records; a unicast costs one transmission "
    "per hop and at least one, so a message between two agents on one robot counts once (see "
    "Methods, message-size model, and docs/architecture.md)",
    "radio_bytes": "what goes on the air, in bytes: communication_bytes without the messages "
    "between two agents hosted on one robot, which need no radio (docs/network.md, radio "
    "time)",
    "percent utility": "the solution's utility as a percentage of the exact optimum of the same "
    "problem",
}
"""What each measure means (the page's "What is measured" list)."""

_METRIC_TEXT = {
    "runtime_s": MEASURES["runtime_s"],
    "communication_mb": MEASURES["communication"],
    "percent_utility": MEASURES["percent utility"],
}


@dataclass(frozen=True)
class _Figure:
    name: str
    title: str
    uri: str
    width: int
    height: int
    caption: str = ""
    note: str = ""


def _png_size(png: bytes) -> tuple[int, int]:
    width, height = struct.unpack(">II", png[16:24])
    return int(width), int(height)


def _figure(fig: FigureFiles, caption: str = "") -> _Figure:
    w, h = _png_size(fig.png)
    uri = "data:image/png;base64," + base64.b64encode(fig.png).decode("ascii")
    return _Figure(fig.name, fig.title, uri, w, h, caption, fig.note)


@dataclass(frozen=True)
class _MetricSection:
    key: str
    title: str
    explanation: str
    table: Table


def _reproduction_table(evals: Sequence[Evaluation]) -> tuple[Table, str]:
    rows = []
    for e in evals:
        f = e.finding
        status = Cell(e.status.value, None, f"{_STATUS_CLASS[e.status]} wrap")
        link = f"#diff-{e.difference.id}" if e.difference else ""
        rows.append(
            (
                Cell(f.topic),
                Cell(f.claim, None, "wrap"),
                Cell(describe(f), None, "wrap"),
                Cell(e.ours, None, "wrap"),
                status,
                Cell(e.difference.title if e.difference else "", None, "wrap", link),
            )
        )
    cols = tuple(
        Column(c)
        for c in ("topic", "the paper's claim", "check", "this database", "status", "explanation")
    )
    topics = tuple(sorted({r[0].text for r in rows}))
    statuses = tuple(s.value for s in Status if any(r[4].text == s.value for r in rows))
    filters = (Filter("topic", 0, topics), Filter("status", 4, statuses))
    counts = ", ".join(
        f"{sum(e.status is s for e in evals)} {s.value}"
        for s in Status
        if any(e.status is s for e in evals)
    )
    return Table("reproduction-table", "", cols, tuple(rows), filters), (
        f"This database: {counts} (of {len(evals)} findings)."
    )


def _inline_code(text: str) -> Markup:
    """Plain text with ``code`` spans in single backquotes, as escaped HTML.

    Examples
    --------
    >>> str(_inline_code("`grape` <b>"))
    '<code>grape</code> &lt;b&gt;'
    """
    parts = str(Markup.escape(text)).split("`")
    out = "".join(f"<code>{p}</code>" if i % 2 else p for i, p in enumerate(parts))
    return Markup(out)  # every part was escaped above


@dataclass(frozen=True)
class _Networks:
    """The Networks section's tables (see :mod:`coalform.analysis.networks`)."""

    cells: pd.DataFrame
    viability: pd.DataFrame
    by_level: pd.DataFrame
    """With the hidden ``_<algorithm>`` share columns."""
    detail: pd.DataFrame
    algorithms: tuple[str, ...]
    transport: pd.DataFrame
    """Raw against reliable transport (:func:`transport_comparison`; empty without pairs)."""

    @property
    def by_level_display(self) -> pd.DataFrame:
        return self.by_level[[c for c in self.by_level.columns if not str(c).startswith("_")]]

    @classmethod
    def build(cls, df: pd.DataFrame, th: Thresholds) -> _Networks:
        nframe = network_frame(df)
        ncells = network_cells(nframe)
        nviab = network_viability(nframe, th)
        algorithms = tuple(sorted(nviab["algorithm"].unique()))
        return cls(
            ncells,
            nviab,
            viability_by_level(nviab, algorithms),
            viability_detail(nviab),
            algorithms,
            transport_comparison(nframe),
        )


def _network_cells_display(ncells: pd.DataFrame) -> pd.DataFrame:
    """The network cells for people: medians over the successful trials, the three times side
    by side."""
    if ncells.empty:
        return pd.DataFrame()
    return pd.DataFrame(
        {
            "algorithm": ncells["algorithm"],
            "panel": ncells["panel"],
            "loss": [f"{100 * v:g} %" for v in ncells["loss"]],
            "crash": [f"{100 * v:g} %" for v in ncells["crash"]],
            "successful": [
                f"{s}/{t}" for s, t in zip(ncells["successes"], ncells["trials"], strict=True)
            ],
            "_ok": ncells["success_rate"].to_numpy(float),
            "% utility": ncells["percent_utility_survivors_median"],
            "min % utility": ncells["percent_utility_survivors_min"],
            "MB": ncells["communication_mb_median"],
            "runtime_s": ncells["runtime_s_median"],
            "critical_path_s": ncells["critical_path_s_median"],
            "network_time_s": ncells["network_time_s_median"],
            "lost": ncells["messages_lost_median"],
            "failed": ncells["robots_failed_median"],
        }
    )


def _share_class(shares: Mapping[str, str]) -> Callable[[str, Any], str]:
    def css(column: str, value: Any) -> str:
        text = str(value)
        if text == "n/a":
            return "na"
        if column not in shares:
            return ""
        if text.startswith("met "):
            k, n = text.split()[1].split("/")
            return "met" if k == n else "not-met" if k == "0" else "close"
        return ""

    return css


def _network_context(net: _Networks, figs: Sequence[FigureFiles], th: Thresholds) -> dict[str, Any]:
    panels = sorted(net.cells["panel"].unique()) if len(net.cells) else []
    by_level = net.by_level
    sort = {a: f"_{a}" for a in net.algorithms if f"_{a}" in by_level.columns}
    level_table = _table(
        by_level,
        id="table-network-levels",
        caption="Meets all four viability criteria (utility against the survivors' optimum): "
        "panels met / panels run, then the criteria not met in some panel",
        classes=_share_class({a: a for a in net.algorithms}),
        wrap=net.algorithms,
        sort_by=sort,
        filters=("loss", "crash"),
    )
    display = _network_cells_display(net.cells)
    numeric = [
        c for c in display.columns if c not in ("algorithm", "panel", "loss", "crash", "_ok")
    ]
    cells_table = _table(
        display,
        id="table-network-cells",
        caption="Median over the successful trials per algorithm, panel, loss and crash level:"
        " % utility of the survivors' optimum (and its minimum), communication in MB, the three "
        "times in s, messages lost, robots failed",
        numeric=numeric,
        sort_by={"successful": "_ok"},
        wrap=["panel"],
        filters=("algorithm", "panel", "loss", "crash"),
    )
    detail_table = _table(
        net.detail,
        id="table-network-viability",
        caption="Viability per algorithm, panel, loss and crash level (deciding value)",
        classes=lambda _c, v: _verdict_class(_c, str(v).split(" (")[0]),
        wrap=["panel"],
        filters=("algorithm", "panel", "loss", "crash"),
    )
    transport = None
    if len(net.transport):
        shown = transport_display(net.transport)
        transport = _table(
            shown,
            id="table-network-transport",
            caption="Raw -> reliable transport: mean percent of the survivors' optimum over the "
            "applicable trials of the level (an unsuccessful trial counts 0), and under loss the "
            "share of the raw protocol's drop from loss 0 (same crash level) that the reliable "
            "transport wins back",
            wrap=[c for c in shown.columns if c not in ("loss", "crash")],
            filters=("loss", "crash"),
        )
    return {
        "panels": panels,
        "transport": transport,
        "levels": level_table,
        "cells": cells_table,
        "detail": detail_table,
        "figures": [
            _figure(
                f,
                "one row per composition and topology, one column per level of the other "
                "condition, one line per algorithm",
            )
            for f in figs
        ],
        "utility_rule": f"every successful trial > {th.percent_utility:g} % of the survivors' "
        "optimum",
    }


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
        ``time_limit_s``, ``memory_limit_bytes``, ``topology``, ``rounds`` and
        ``critical_path_s`` are used when present).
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
    evals = evaluate(df)
    success_wide = _success_wide(success)
    viability_wide = _viability_wide(vcells)
    summary_wide = _summary_wide(vsummary)
    reproduction = pd.DataFrame(
        [
            {
                "id": e.finding.id,
                "topic": e.finding.topic,
                "algorithms": ", ".join(e.finding.algorithms),
                "claim": e.finding.claim,
                "check": describe(e.finding),
                "ours": e.ours,
                "status": e.status.value,
                "difference": e.difference.id if e.difference else "",
            }
            for e in evals
        ]
    )

    named: dict[str, tuple[pd.DataFrame, pd.DataFrame]] = {
        # name: (machine-readable CSV form, display form for Markdown); each file holds its own
        # measure, the per-cell keys first
        "success": (success, success_wide),
        "success_cells": (success_cells(cells), display_table(cells, None)),
        **{m: (metric_cells(cells, m), display_table(cells, m)) for m in METRICS},
        "cells": (cells, cells),
        "timing": (timing_cells(df), timing_cells(df)),
        "statistics": (tests, _label_stats(tests)),
        "posthoc": (pairs, _label_stats(pairs)),
        "viability_summary": (vsummary, summary_wide),
        "viability_cells": (vcells, viability_wide),
        "reproduction": (reproduction, reproduction.drop(columns=["id"])),
    }
    net = _Networks.build(df, th) if has_networks(df) else None
    if net is not None:
        named["network_cells"] = (net.cells, _network_cells_display(net.cells))
        named["network_viability"] = (net.viability, net.by_level_display)
        named["network_viability_cells"] = (net.viability, net.detail)
        if len(net.transport):
            named["network_transport"] = (net.transport, transport_display(net.transport))
    for name, (csv_form, md_form) in named.items():
        path = tables_dir / f"{name}.csv"
        _write_text(path, csv_form.to_csv(index=False))
        written.append(path)
        path = tables_dir / f"{name}.md"
        formats = _STAT_FORMATS if name in ("statistics", "posthoc") else None
        _write_text(path, to_markdown(md_form, formatters=formats) + "\n")
        written.append(path)

    boxes = figures(df) if with_figures else []
    rate_figs = success_files(cells) if with_figures else []
    grid_figs = viability_files(vcells) if with_figures else []
    net_figs = network_files(net.cells, NETWORK_METRICS) if with_figures and net else []
    for fig in [*rate_figs, *boxes, *grid_figs, *net_figs]:
        for suffix, data in (("png", fig.png), ("svg", fig.svg.encode("utf-8"))):
            path = figures_dir / f"{fig.name}.{suffix}"
            _write_bytes(path, data)
            written.append(path)

    context = _context(
        df,
        meta,
        th,
        cells=cells,
        success_wide=success_wide,
        tests=tests,
        pairs=pairs,
        summary_wide=summary_wide,
        viability_wide=viability_wide,
        evals=evals,
        boxes=boxes,
        rate_figs=rate_figs,
        grid_figs=grid_figs,
        networks=net,
        net_figs=net_figs,
    )
    index = out / "index.html"
    _write_text(index, render_page(context))
    written.append(index)
    log.info("report written to %s (%d files)", index, len(written))
    return Report(index=index, files=tuple(written))


def _context(
    df: pd.DataFrame,
    meta: Mapping[str, Any],
    th: Thresholds,
    *,
    cells: pd.DataFrame,
    success_wide: pd.DataFrame,
    tests: pd.DataFrame,
    pairs: pd.DataFrame,
    summary_wide: pd.DataFrame,
    viability_wide: pd.DataFrame,
    evals: Sequence[Evaluation],
    boxes: Sequence[FigureFiles],
    rate_figs: Sequence[FigureFiles],
    grid_figs: Sequence[FigureFiles],
    networks: _Networks | None = None,
    net_figs: Sequence[FigureFiles] = (),
) -> dict[str, Any]:
    grid = str(meta.get("grid") or (_unique(df, "grid") or ["(unnamed)"])[0])
    algorithms = sorted(df["algorithm"].unique())
    combos = df[list(VARIABLES)].drop_duplicates().shape[0]
    now = datetime.now(UTC).strftime("%Y-%m-%d %H:%M UTC")
    lead = (
        f"{len(df)} trials of {len(algorithms)} algorithms ({', '.join(algorithms)}) over "
        f"{combos} combinations; generated {now}."
    )
    status = _status_table(df)
    num_status = [c for c in status.columns if c != "algorithm"]
    metric_sections = []
    wide_ok = cells["percent_tasks"].nunique() <= WIDE_PERCENT_TASKS
    for m, label in METRICS.items():
        if wide_ok:
            wide, sort = _metric_wide(cells, m)
            table = _table(
                wide,
                id=f"table-{m}",
                caption=f"{label}: median (minimum, maximum) over the successful trials, "
                "per percent tasks",
                numeric=["robots", *sort],
                sort_by=sort,
                classes=_na_class,
            )
        else:
            table = _table(
                _metric_long(cells, m),
                id=f"table-{m}",
                caption=f"{label}: median, minimum and maximum over successful trials",
                numeric=["robots", "successful", "median", "min", "max"],
                sort_by={"percent tasks": "_pct", "successful": "_ok"},
            )
        metric_sections.append(_MetricSection(m, label, _METRIC_TEXT[m], table))
    shown_tests, no_var = _no_variation(tests)
    pairs_table = (
        _table(
            _label_stats(pairs),
            id="table-pairs",
            formatters=_STAT_FORMATS,
            numeric=["n_a", "n_b", "U", "p", "p_holm", "combinations"],
        )
        if len(pairs)
        else None
    )
    repro_table, repro_counts = _reproduction_table(evals)
    _, known = load_findings()
    differences = [
        {"id": d.id, "title": d.title, "text": _inline_code(d.text), "docs": d.docs}
        for d in known.values()
    ]
    silent = silent_algorithms(df)
    silent_note = (
        f"The communication plots leave out {', '.join(silent)}: it sent no message in any "
        "trial (a centralised computation whose communication is not modelled), and drawing it "
        "at 0 MB would read as free."
        if silent
        else ""
    )
    versions: list[tuple[str, str]] = []
    trial_versions = _unique(df, "version")
    if trial_versions:
        versions.append(("coalform (the trials)", ", ".join(map(str, trial_versions))))
    versions.extend(_versions().items())
    commits = _unique(df, "commit") or ([meta["commit"]] if meta.get("commit") else [])
    run_info: list[tuple[str, str]] = [
        ("grid", grid),
        ("commit", ", ".join(map(str, commits)) or "unknown"),
    ]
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
            run_info.append((label, str(meta[key])))
    runs = meta.get("runs")
    if isinstance(runs, list) and runs:
        run_info.append(("runs (invocations)", str(len(runs))))
    rules = th.describe()
    hi, lo = th.levels
    return {
        "grid": grid,
        "lead": lead,
        "nav": [
            ("overview", "Overview"),
            ("reproduction", "Reproduction"),
            ("success", "Success"),
            ("figures", "Figures"),
            ("metrics", "Runtime, communication, utility"),
            ("statistics", "Statistics"),
            ("viability", "Viability"),
            *([("networks", "Networks")] if networks is not None else []),
            ("methods", "Methods"),
        ],
        "measures": list(MEASURES.items()),
        "status": _table(status, id="table-status", numeric=num_status),
        "reproduction": repro_table,
        "reproduction_counts": repro_counts,
        "differences": differences,
        "success_figures": [
            _figure(f, "one panel per percent tasks and composition, one line per algorithm")
            for f in rate_figs
        ],
        "success_summary": _table(
            success_wide,
            id="table-success",
            caption="Success rate per algorithm and composition (S service types, k services "
            "per robot; homogeneous iff S = k)",
            classes=_rate_class,
        ),
        "success_cells": _table(
            _success_long(cells),
            id="table-success-cells",
            caption="Success rate per cell (successes / applicable trials)",
            classes=_rate_value_class,
            numeric=["robots", "trials", "successes", "success rate"],
            sort_by={"percent tasks": "_pct"},
        ),
        "figures": [_figure(f, "successful trials only") for f in boxes],
        "silent_note": silent_note,
        "metric_tables": metric_sections,
        "stats_text": (
            "Successful trials only. Across collective sizes and across percent tasks: "
            "Kruskal-Wallis H test (scipy.stats.kruskal) with pairwise two-sided "
            "Mann-Whitney-Wilcoxon post-hoc tests (scipy.stats.mannwhitneyu); across service "
            "types and across services per robot: two-sided Mann-Whitney-Wilcoxon (every pair "
            f"when there are more than two values). Multiple comparisons: {CORRECTION}'s "
            "step-down correction within each family of pairwise tests (p_holm). Each test uses "
            "only the combinations of the other three variables in which the algorithm had "
            "successful trials for every value of the tested variable (a pairwise Mann-Whitney "
            "test: for both of its values); 'combinations' gives retained / applicable, n the "
            "successful trials per value."
        ),
        "no_variation": no_var,
        "tests": _table(
            _label_stats(shown_tests),
            id="table-tests",
            caption="Omnibus tests (H for Kruskal-Wallis, U for Mann-Whitney)",
            formatters=_STAT_FORMATS,
            numeric=["statistic", "p"],
            wrap=["n", "note"],
        ),
        "pairs": pairs_table,
        "correction": CORRECTION,
        "rules": [(CRITERIA[k], v) for k, v in rules.items()],
        "viability_figures": [
            _figure(
                f,
                "rows: each algorithm's four criteria; columns: every combination, grouped by "
                "composition (green met, amber close, red not met, grey invalid)",
            )
            for f in grid_figs
        ],
        "summary_text": (
            "Summary: the share of valid combinations meeting each criterion, close "
            "combinations counting one half, homogeneous and heterogeneous collectives "
            f"separately: > {hi:g} %, > {lo:g} % or <= {lo:g} %."
        ),
        "viability_summary": _table(
            summary_wide,
            id="table-viability-summary",
            caption="Viability summary (score)",
            classes=_level_class,
        ),
        "viability_cells": _table(
            viability_wide,
            id="table-viability-cells",
            caption="Viability per algorithm, combination and criterion",
            classes=_verdict_class,
            numeric=["robots"],
        ),
        "networks": _network_context(networks, net_figs, th) if networks is not None else None,
        "generator_doc": rst_to_html(_doc("coalform.problem.generate")),
        "message_doc": rst_to_html(_doc("coalform.network.message")),
        "limits": _limits(df),
        "run_info": run_info,
        "machine": _machine(meta.get("machine")),
        "versions": versions,
        "thresholds": [(k.replace("_", " "), str(v)) for k, v in asdict(th).items()],
        "grid_toml": meta.get("toml") or meta.get("grid_toml") or "",
    }
