"""Box plots of the dependent variables (matplotlib, Agg backend; no pyplot global state).

One figure per metric and grouping variable (collective size, percent tasks, composition): the
values of the variable along x, one box per algorithm within each group, successful trials only.
A logarithmic y axis is used where the values span two decades or more.
"""

from __future__ import annotations

import io
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import matplotlib as mpl
import numpy as np
import pandas as pd
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.patches import Patch

from coalform.analysis.stats import METRICS
from coalform.analysis.tables import variable_label

__all__ = ["GROUPINGS", "FigureFiles", "box_figure", "figures", "render"]

GROUPINGS: tuple[str, ...] = ("robots", "percent_tasks", "composition")
"""The x-axis variables of the box plots."""

LOG_SPAN = 100.0
"""Use a log axis when the largest positive value is at least this many times the smallest."""

_STYLE: dict[str, Any] = {
    "font.size": 10,
    "axes.titlesize": 12,
    "axes.labelsize": 11,
    "legend.fontsize": 9,
    "svg.hashsalt": "coalform",
    "svg.fonttype": "none",
}


@dataclass(frozen=True)
class FigureFiles:
    """A rendered figure: its file stem, title, PNG bytes and SVG text."""

    name: str
    title: str
    png: bytes
    svg: str


def _group_order(frame: pd.DataFrame, variable: str) -> list[tuple[Any, str]]:
    if variable == "composition":
        combos = frame[["service_types", "services_per_robot"]].drop_duplicates()
        out = []
        for s, k in sorted(combos.itertuples(index=False, name=None)):
            tag = "hom." if s == k else "het."
            out.append((f"S={s}, k={k}", f"S={s}, k={k}\n{tag}"))
        return out
    values = sorted(frame[variable].unique().tolist())
    if variable == "percent_tasks":
        return [(v, f"{v:g} %") for v in values]
    return [(v, str(v)) for v in values]


def box_figure(frame: pd.DataFrame, metric: str, variable: str) -> Figure | None:
    """The box plot of ``metric`` across ``variable``, one colour per algorithm.

    ``frame`` must have been through :func:`coalform.analysis.stats.prepare`; returns None when
    no successful trial has a finite value of ``metric``.

    Examples
    --------
    >>> from coalform.analysis.stats import prepare
    >>> df = prepare(pd.DataFrame({"algorithm": ["a", "a", "b", "b"], "robots": [10, 20] * 2,
    ...     "percent_tasks": 10, "service_types": 1, "services_per_robot": 1, "status": "ok",
    ...     "success": True, "percent_utility": 100.0, "runtime_s": [0.01, 0.02, 5.0, 9.0],
    ...     "communication_bytes": 0}))
    >>> fig = box_figure(df, "runtime_s", "robots")
    >>> fig.axes[0].get_yscale(), [t.get_text() for t in fig.axes[0].get_xticklabels()]
    ('log', ['10', '20'])
    """
    algorithms = sorted(frame["algorithm"].unique().tolist())
    ok = frame[frame["success"] & np.isfinite(frame[metric])]
    if ok.empty:
        return None
    groups = _group_order(ok, variable)
    colours = mpl.colormaps["tab10"]
    n_alg = len(algorithms)
    width = 0.8 / n_alg
    with mpl.rc_context(_STYLE):  # type: ignore[arg-type]
        # one size for every figure, so that fonts look the same on the page
        fig = Figure(figsize=(10.0, 4.2), dpi=110)
        FigureCanvasAgg(fig)
        ax = fig.add_subplot()
        handles = []
        for i, alg in enumerate(algorithms):
            mine = ok[ok["algorithm"] == alg]
            data, positions = [], []
            for g, (value, _) in enumerate(groups):
                vals = mine.loc[mine[variable] == value, metric].to_numpy(float)
                if vals.size:
                    data.append(vals)
                    positions.append(g + (i - (n_alg - 1) / 2) * width)
            colour = colours(i % 10)
            handles.append(Patch(facecolor=colour, edgecolor="black", label=alg))
            if not data:
                continue
            ax.boxplot(
                data,
                positions=positions,
                widths=width * 0.85,
                patch_artist=True,
                manage_ticks=False,
                boxprops={"facecolor": colour, "edgecolor": "black", "linewidth": 0.8},
                medianprops={"color": "black", "linewidth": 1.4},
                whiskerprops={"linewidth": 0.8},
                capprops={"linewidth": 0.8},
                flierprops={"marker": ".", "markersize": 4, "markeredgecolor": colour},
            )
        values = ok[metric].to_numpy(float)
        positive = values[values > 0]
        if positive.size and positive.max() / positive.min() >= LOG_SPAN:
            if (values <= 0).any():
                floor = 10.0 ** math.floor(math.log10(positive.min()))
                ax.set_yscale("symlog", linthresh=floor)
            else:
                ax.set_yscale("log")
        ax.set_xticks(range(len(groups)), [label for _, label in groups])
        ax.set_xlim(-0.6, len(groups) - 0.4)
        ax.set_xlabel(variable_label(variable))
        ax.set_ylabel(METRICS.get(metric, metric))
        ax.set_title(f"{METRICS.get(metric, metric)} by {variable_label(variable)}")
        ax.grid(axis="y", alpha=0.3)
        ax.set_axisbelow(True)
        ax.legend(
            handles=handles,
            title="algorithm",
            loc="upper left",
            bbox_to_anchor=(1.01, 1.0),
            frameon=False,
        )
        # fixed margins (legend on the right) instead of tight_layout: one draw, not three
        width = fig.get_figwidth()
        fig.subplots_adjust(left=0.75 / width, right=1 - 1.45 / width, bottom=0.2, top=0.9)
    return fig


def render(fig: Figure) -> tuple[bytes, str]:
    """PNG bytes and SVG text of a figure (SVG without a date, so it is reproducible).

    Examples
    --------
    >>> fig = Figure(figsize=(2, 1)); _ = fig.add_subplot().plot([0, 1])
    >>> png, svg = render(fig)
    >>> png[:8] == b"\\x89PNG\\r\\n\\x1a\\n", svg.lstrip().startswith("<?xml")
    (True, True)
    """
    FigureCanvasAgg(fig)
    with mpl.rc_context(_STYLE):  # type: ignore[arg-type]
        buf = io.BytesIO()
        fig.savefig(buf, format="png", metadata={"Software": None})
        text = io.StringIO()
        fig.savefig(text, format="svg", metadata={"Date": None})
    return buf.getvalue(), text.getvalue()


def figures(
    frame: pd.DataFrame,
    *,
    metrics: Sequence[str] = tuple(METRICS),
    groupings: Sequence[str] = GROUPINGS,
) -> list[FigureFiles]:
    """Every box plot (metric x grouping) of a prepared frame, rendered.

    Examples
    --------
    >>> from coalform.analysis.stats import prepare
    >>> df = prepare(pd.DataFrame({"algorithm": "a", "robots": [10, 20], "percent_tasks": 10,
    ...     "service_types": 1, "services_per_robot": 1, "status": "ok", "success": True,
    ...     "percent_utility": 100.0, "runtime_s": [0.1, 0.2], "communication_bytes": 0}))
    >>> [f.name for f in figures(df, metrics=["runtime_s"], groupings=["robots", "composition"])]
    ['runtime_s_by_robots', 'runtime_s_by_composition']
    """
    out: list[FigureFiles] = []
    for metric in metrics:
        for variable in groupings:
            fig = box_figure(frame, metric, variable)
            if fig is None:
                continue
            png, svg = render(fig)
            title = f"{METRICS.get(metric, metric)} by {variable_label(variable)}"
            out.append(FigureFiles(f"{metric}_by_{variable}", title, png, svg))
    return out
