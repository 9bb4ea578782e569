"""The Networks section (only for trials on imperfect networks): viability at each loss and
crash level, raw against reliable transport, medians and figures (see
:mod:`coalform.analysis.networks`)."""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import pandas as pd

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
    network_files,
)
from coalform.analysis.report.base import Part, ReportData, Section
from coalform.analysis.report.html import (
    _figure,
    _table,
    _verdict_class,
)
from coalform.analysis.viability import Thresholds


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


def build(data: ReportData) -> Part | None:
    """The network tables (``tables/network_*``) and figures; None when every trial ran on
    the perfect network."""
    if not has_networks(data.df):
        return None
    net = _Networks.build(data.df, data.th)
    net_figs = network_files(net.cells, NETWORK_METRICS) if data.with_figures else []
    tables: dict[str, tuple[pd.DataFrame, pd.DataFrame, Mapping[str, Any] | None]] = {
        "network_cells": (net.cells, _network_cells_display(net.cells), None),
        "network_viability": (net.viability, net.by_level_display, None),
        "network_viability_cells": (net.viability, net.detail, None),
    }
    if len(net.transport):
        tables["network_transport"] = (net.transport, transport_display(net.transport), None)
    return Part({"networks": _network_context(net, net_figs, data.th)}, tables, tuple(net_figs))


SECTION = Section("networks", "Networks", build)
