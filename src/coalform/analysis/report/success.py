"""The Success section: success rates per algorithm and composition, per cell, and their
figures."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import pandas as pd

from coalform.analysis.plots import (
    success_files,
)
from coalform.analysis.report.base import Part, ReportData, Section
from coalform.analysis.report.html import (
    _cell_order,
    _figure,
    _keys_display,
    _table,
)
from coalform.analysis.tables import (
    display_table,
    fmt_number,
    success_cells,
)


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


def _rate_class(column: str, value: Any) -> str:
    text = str(value)
    if text.startswith("100 %"):
        return "met"
    if text.startswith("0 %"):
        return "not-met"
    if " % (" in text:
        return "close"
    return "na" if text in ("n/a", "–", "") else ""


def _rate_value_class(column: str, value: Any) -> str:
    if column != "success rate":
        return ""
    v = float(value)
    return "met" if v >= 100 else "not-met" if v <= 0 else "close"


def build(data: ReportData) -> Part:
    """The success tables (``tables/success``, ``tables/success_cells``) and figures."""
    cells = data.cells
    success_wide = _success_wide(data.success)
    rate_figs = success_files(cells) if data.with_figures else []
    context = {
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
    }
    tables = {
        "success": (data.success, success_wide, None),
        "success_cells": (success_cells(cells), display_table(cells, None), None),
    }
    return Part(context, tables, tuple(rate_figs))


SECTION = Section("success", "Success", build)
