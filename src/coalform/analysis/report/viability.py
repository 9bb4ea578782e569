"""The Viability section: the paper's four criteria per algorithm and combination, their
summary scores and the verdict grid figures."""

from __future__ import annotations

from typing import Any

import pandas as pd

from coalform.analysis.plots import (
    viability_files,
)
from coalform.analysis.report.base import Part, ReportData, Section
from coalform.analysis.report.html import (
    _figure,
    _table,
    _verdict_class,
)
from coalform.analysis.tables import (
    fmt_number,
)
from coalform.analysis.viability import CRITERIA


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


def _level_class(_: str, value: Any) -> str:
    text = str(value)
    if text.startswith("n/a"):
        return "na"
    if text.startswith("<="):
        return "lv-lo"
    if text.startswith(">"):
        return "lv-hi" if text.startswith("> 9") else "lv-mid"
    return ""


def build(data: ReportData) -> Part:
    """The viability tables (``tables/viability_summary``, ``tables/viability_cells``) and
    figures."""
    th = data.th
    vcells, vsummary = data.viability_cells, data.viability_summary
    viability_wide = _viability_wide(vcells)
    summary_wide = _summary_wide(vsummary)
    grid_figs = viability_files(vcells) if data.with_figures else []
    rules = th.describe()
    hi, lo = th.levels
    context = {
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
    }
    tables = {
        "viability_summary": (vsummary, summary_wide, None),
        "viability_cells": (vcells, viability_wide, None),
    }
    return Part(context, tables, tuple(grid_figs))


SECTION = Section("viability", "Viability", build)
