"""The Runtime, communication and utility section: median (minimum, maximum) of each metric
per cell, one table per metric."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd

from coalform.analysis.report.base import Part, ReportData, Section
from coalform.analysis.report.html import (
    Table,
    _cell_order,
    _keys_display,
    _table,
)
from coalform.analysis.report.overview import MEASURES
from coalform.analysis.stats import (
    METRICS,
)
from coalform.analysis.tables import (
    display_table,
    fmt_number,
    metric_cells,
    timing_cells,
)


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


def _na_class(_: str, value: Any) -> str:
    text = str(value)
    return "na" if text == "n/a" or text.startswith("–") else ""


_METRIC_TEXT = {
    "runtime_s": MEASURES["runtime_s"],
    "communication_mb": MEASURES["communication"],
    "percent_utility": MEASURES["percent utility"],
}


@dataclass(frozen=True)
class _MetricSection:
    key: str
    title: str
    explanation: str
    table: Table


def build(data: ReportData) -> Part:
    """One table per metric (``tables/<metric>``), the cells and the timing tables."""
    cells, df = data.cells, data.df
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
    tables: dict[str, tuple[pd.DataFrame, pd.DataFrame, Mapping[str, Any] | None]] = {
        m: (metric_cells(cells, m), display_table(cells, m), None) for m in METRICS
    }
    tables["cells"] = (cells, cells, None)
    tables["timing"] = (timing_cells(df), timing_cells(df), None)
    return Part({"metric_tables": metric_sections}, tables)


SECTION = Section("metrics", "Runtime, communication, utility", build)
