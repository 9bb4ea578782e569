"""The paper's tables from a prepared results frame, and their CSV / Markdown / HTML forms.

Success rate counts every applicable trial; runtime, communication and percent utility are
summarised as median (minimum, maximum) over successful trials only, as the paper does.
"""

from __future__ import annotations

import html
import math
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import pandas as pd

from coalform.analysis.stats import METRICS

__all__ = [
    "cell_table",
    "display_table",
    "fmt_number",
    "metric_cells",
    "success_cells",
    "success_table",
    "timing_cells",
    "to_html",
    "to_markdown",
    "variable_label",
]

CELL_KEYS: tuple[str, ...] = ("algorithm", "service_types", "services_per_robot", "robots")
"""Row keys of a cell (with ``percent_tasks`` as the columns of the display tables)."""


def fmt_number(x: Any, digits: int = 3) -> str:
    """A compact number: ``digits`` significant digits, no exponent for ordinary magnitudes.

    Examples
    --------
    >>> fmt_number(0.012345), fmt_number(1234.4), fmt_number(100.0), fmt_number(float("nan"))
    ('0.0123', '1234', '100', '–')
    """
    if x is None:
        return "–"
    try:
        v = float(x)
    except (TypeError, ValueError):
        return str(x)
    if math.isnan(v):
        return "–"
    if abs(v) >= 10**digits:
        return f"{v:.0f}"
    return f"{v:.{digits}g}"


def _py(value: Any) -> Any:
    return value.item() if isinstance(value, np.generic) else value


def cell_table(frame: pd.DataFrame) -> pd.DataFrame:
    """One row per algorithm x combination: counts, success rate and metric summaries.

    Columns: the keys, ``homogeneous``, ``trials`` (applicable), ``not_applicable``,
    ``successes``, ``success_rate`` (%), and ``<metric>_median``, ``_min``, ``_max`` for each
    metric over successful trials (NaN without one). ``frame`` must have been through
    :func:`coalform.analysis.stats.prepare`.

    Examples
    --------
    >>> from coalform.analysis.stats import prepare
    >>> df = prepare(pd.DataFrame({"algorithm": "a", "robots": 10, "percent_tasks": 10,
    ...     "service_types": 1, "services_per_robot": 1, "status": ["ok", "ok", "timeout"],
    ...     "success": [True, True, False], "percent_utility": [90.0, 100.0, None],
    ...     "runtime_s": [1.0, 3.0, 60.0], "communication_bytes": [0, 2e6, 0]}))
    >>> row = cell_table(df).iloc[0]
    >>> int(row.trials), round(float(row.success_rate), 2), float(row.runtime_s_median)
    (3, 66.67, 2.0)
    >>> float(row.runtime_s_max), float(row.communication_mb_max)
    (3.0, 2.0)
    """
    keys = [*CELL_KEYS, "percent_tasks"]
    rows: list[dict[str, Any]] = []
    for key, grp in frame.groupby(keys, sort=True):
        applicable = grp[grp["status"] != "not_applicable"]
        ok = applicable[applicable["success"]]
        row: dict[str, Any] = {k: _py(v) for k, v in zip(keys, key, strict=True)}
        row["homogeneous"] = row["service_types"] == row["services_per_robot"]
        row["trials"] = len(applicable)
        row["not_applicable"] = len(grp) - len(applicable)
        row["successes"] = len(ok)
        row["success_rate"] = 100.0 * len(ok) / len(applicable) if len(applicable) else np.nan
        for metric in METRICS:
            values = ok[metric].dropna()
            empty = values.empty
            row[f"{metric}_median"] = np.nan if empty else float(values.median())
            row[f"{metric}_min"] = np.nan if empty else float(values.min())
            row[f"{metric}_max"] = np.nan if empty else float(values.max())
        rows.append(row)
    return pd.DataFrame(rows)


CELL_COLUMNS: tuple[str, ...] = (*CELL_KEYS, "percent_tasks", "homogeneous", "trials")
"""The columns every per-cell CSV starts with."""


def success_cells(cells: pd.DataFrame) -> pd.DataFrame:
    """The success columns of :func:`cell_table`: counts and success rate per cell.

    Examples
    --------
    >>> cells = pd.DataFrame({"algorithm": ["a"], "service_types": 1, "services_per_robot": 1,
    ...     "robots": 10, "percent_tasks": 10, "homogeneous": True, "trials": 4,
    ...     "not_applicable": 0, "successes": 3, "success_rate": 75.0, "runtime_s_median": 1.0})
    >>> list(success_cells(cells).columns)[-3:]
    ['not_applicable', 'successes', 'success_rate']
    """
    return cells[[*CELL_COLUMNS, "not_applicable", "successes", "success_rate"]].copy()


def metric_cells(cells: pd.DataFrame, metric: str) -> pd.DataFrame:
    """One metric's columns of :func:`cell_table`: median, minimum and maximum per cell.

    ``successes`` says how many trials the summary is over (successful trials only).

    Examples
    --------
    >>> cells = pd.DataFrame({"algorithm": ["a"], "service_types": 1, "services_per_robot": 1,
    ...     "robots": 10, "percent_tasks": 10, "homogeneous": True, "trials": 4,
    ...     "successes": 3, "runtime_s_median": 1.0, "runtime_s_min": 0.5,
    ...     "runtime_s_max": 2.0, "percent_utility_median": 99.0})
    >>> list(metric_cells(cells, "runtime_s").columns)[-4:]
    ['successes', 'runtime_s_median', 'runtime_s_min', 'runtime_s_max']
    """
    if metric not in METRICS:
        raise ValueError(f"unknown metric {metric!r}; expected one of {', '.join(METRICS)}")
    stats = [f"{metric}_{s}" for s in ("median", "min", "max")]
    return cells[[*CELL_COLUMNS, "successes", *stats]].copy()


TIMINGS: tuple[str, ...] = ("runtime_s", "critical_path_s", "network_time_s")
"""The three times of a run, reported side by side: the sequential simulation's wall time, the
parallel collective's estimate and the radio model's time (docs/network.md)."""


def timing_cells(frame: pd.DataFrame) -> pd.DataFrame:
    """Per cell, the median, minimum and maximum of each of :data:`TIMINGS` (successful trials).

    A time the database lacks (an older store) is NaN.

    Examples
    --------
    >>> from coalform.analysis.stats import prepare
    >>> df = prepare(pd.DataFrame({"algorithm": "a", "robots": 10, "percent_tasks": 10,
    ...     "service_types": 1, "services_per_robot": 1, "status": "ok", "success": True,
    ...     "percent_utility": 100.0, "runtime_s": [1.0, 3.0], "critical_path_s": 0.5,
    ...     "communication_bytes": 0, "network_time_s": [2.0, 4.0]}))
    >>> row = timing_cells(df).iloc[0]
    >>> float(row.runtime_s_median), float(row.critical_path_s_max), float(row.network_time_s_min)
    (2.0, 0.5, 2.0)
    """
    keys = [*CELL_KEYS, "percent_tasks"]
    rows: list[dict[str, Any]] = []
    for key, grp in frame.groupby(keys, sort=True):
        ok = grp[(grp["status"] != "not_applicable") & grp["success"]]
        row: dict[str, Any] = {k: _py(v) for k, v in zip(keys, key, strict=True)}
        row["homogeneous"] = row["service_types"] == row["services_per_robot"]
        row["successes"] = len(ok)
        for name in TIMINGS:
            col = ok[name] if name in ok.columns else pd.Series(dtype=float)
            values = pd.to_numeric(col, errors="coerce").dropna()
            for stat in ("median", "min", "max"):
                row[f"{name}_{stat}"] = (
                    float(getattr(values, stat)()) if not values.empty else np.nan
                )
        rows.append(row)
    return pd.DataFrame(rows)


def success_table(frame: pd.DataFrame) -> pd.DataFrame:
    """Success rate per algorithm and composition (service types, services per robot).

    Examples
    --------
    >>> from coalform.analysis.stats import prepare
    >>> df = prepare(pd.DataFrame({"algorithm": "a", "robots": [10, 20], "percent_tasks": 10,
    ...     "service_types": 5, "services_per_robot": 1, "status": ["ok", "memory"],
    ...     "success": [True, False], "percent_utility": 100.0, "runtime_s": 1.0,
    ...     "communication_bytes": 0}))
    >>> success_table(df)[["composition", "collective", "trials", "successes", "success_rate"]]
      composition     collective  trials  successes  success_rate
    0    S=5, k=1  heterogeneous       2          1          50.0
    """
    rows: list[dict[str, Any]] = []
    keys = ["algorithm", "service_types", "services_per_robot"]
    for (alg, s, k), grp in frame.groupby(keys, sort=True):
        applicable = grp[grp["status"] != "not_applicable"]
        n = len(applicable)
        wins = int(applicable["success"].sum())
        rows.append(
            {
                "algorithm": alg,
                "service_types": _py(s),
                "services_per_robot": _py(k),
                "composition": f"S={s}, k={k}",
                "collective": "homogeneous" if s == k else "heterogeneous",
                "trials": n,
                "successes": wins,
                "not_applicable": len(grp) - n,
                "success_rate": 100.0 * wins / n if n else np.nan,
            }
        )
    return pd.DataFrame(rows)


def display_table(cells: pd.DataFrame, metric: str | None) -> pd.DataFrame:
    """A paper-style wide table: rows composition x robots x percent tasks, columns algorithms.

    ``metric=None`` shows the success rate (``"96 % (24/25)"``); a metric shows
    ``"median (min, max)"`` over successful trials, ``"–"`` without one and ``"n/a"`` where the
    algorithm does not apply or was not run.

    Examples
    --------
    >>> cells = pd.DataFrame({"algorithm": "a", "service_types": 1, "services_per_robot": 1,
    ...     "robots": 10, "percent_tasks": [10, 50], "trials": 2, "not_applicable": 0,
    ...     "successes": [2, 1], "success_rate": [100.0, 50.0], "runtime_s_median": [1.5, 2.0],
    ...     "runtime_s_min": [1.0, 2.0], "runtime_s_max": [2.0, 2.0]})
    >>> display_table(cells, "runtime_s").to_dict("records")[0]
    {'composition': 'S=1, k=1', 'robots': 10, 'percent tasks': '10 %', 'a': '1.5 (1, 2)'}
    >>> display_table(cells, None)["a"].tolist()
    ['100 % (2/2)', '50 % (1/2)']
    """
    algorithms = sorted(cells["algorithm"].unique().tolist())
    by_key = {
        (
            r["service_types"],
            r["services_per_robot"],
            r["robots"],
            r["percent_tasks"],
            r["algorithm"],
        ): r
        for r in cells.to_dict("records")
    }
    keys = sorted({k[:4] for k in by_key})
    rows: list[dict[str, Any]] = []
    for s, k, n, p in keys:
        row: dict[str, Any] = {
            "composition": f"S={s}, k={k}",
            "robots": _py(n),
            "percent tasks": f"{p:g} %",
        }
        for alg in algorithms:
            r = by_key.get((s, k, n, p, alg))
            if r is None or r["trials"] == 0:
                row[alg] = "n/a"
            elif metric is None:
                rate = fmt_number(r["success_rate"])
                row[alg] = f"{rate} % ({r['successes']}/{r['trials']})"
            elif r["successes"] == 0 or math.isnan(r[f"{metric}_median"]):
                row[alg] = "–"
            else:
                med, lo, hi = (fmt_number(r[f"{metric}_{s_}"]) for s_ in ("median", "min", "max"))
                row[alg] = f"{med} ({lo}, {hi})"
        rows.append(row)
    return pd.DataFrame(rows)


def _cell_text(value: Any, fmt: Callable[[Any], str] | None) -> str:
    if fmt is not None:
        return fmt(value)
    if isinstance(value, float | np.floating):
        return fmt_number(value, 4)
    return str(value)


def to_markdown(
    table: pd.DataFrame, *, formatters: dict[str, Callable[[Any], str]] | None = None
) -> str:
    """A GitHub-flavoured Markdown table (pipes escaped; floats to 4 significant digits).

    Examples
    --------
    >>> print(to_markdown(pd.DataFrame({"a": ["x|y"], "p": [0.012345]})))
    | a | p |
    |---|---|
    | x\\|y | 0.01235 |
    """
    formatters = formatters or {}

    def esc(text: str) -> str:
        return text.replace("|", "\\|").replace("\n", " ")

    cols = [str(c) for c in table.columns]
    lines = ["| " + " | ".join(esc(c) for c in cols) + " |", "|" + "---|" * len(cols)]
    for rec in table.itertuples(index=False):
        cells = [esc(_cell_text(v, formatters.get(c))) for c, v in zip(cols, rec, strict=True)]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def to_html(
    table: pd.DataFrame,
    *,
    formatters: dict[str, Callable[[Any], str]] | None = None,
    classes: Callable[[str, Any], str] | None = None,
    numeric: Sequence[str] = (),
    caption: str | None = None,
) -> str:
    """An escaped HTML ``<table>``; ``classes(column, value)`` may add a CSS class per cell.

    Examples
    --------
    >>> to_html(pd.DataFrame({"a": ["<b>"]}), caption="t")
    '<table><caption>t</caption><thead><tr><th>a</th></tr></thead><tbody><tr><td>&lt;b&gt;</td></tr></tbody></table>'
    """
    formatters = formatters or {}
    cols = [str(c) for c in table.columns]
    parts = ["<table>"]
    if caption:
        parts.append(f"<caption>{html.escape(caption)}</caption>")
    parts.append("<thead><tr>" + "".join(f"<th>{html.escape(c)}</th>" for c in cols))
    parts.append("</tr></thead><tbody>")
    for rec in table.itertuples(index=False):
        parts.append("<tr>")
        for c, v in zip(cols, rec, strict=True):
            css = [classes(c, v)] if classes is not None else []
            if c in numeric:
                css.append("num")
            attr = f' class="{" ".join(x for x in css if x)}"' if any(css) else ""
            parts.append(f"<td{attr}>{html.escape(_cell_text(v, formatters.get(c)))}</td>")
        parts.append("</tr>")
    parts.append("</tbody></table>")
    return "".join(parts)


def variable_label(variable: str) -> str:
    """A display name for an independent variable.

    Examples
    --------
    >>> variable_label("percent_tasks"), variable_label("robots")
    ('percent tasks', 'collective size (robots)')
    """
    return {
        "robots": "collective size (robots)",
        "percent_tasks": "percent tasks",
        "service_types": "service types",
        "services_per_robot": "services per robot",
        "composition": "composition",
    }.get(variable, variable)
