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
from matplotlib.colors import ListedColormap
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Patch

from coalform.analysis.stats import METRICS
from coalform.analysis.tables import variable_label

__all__ = [
    "GROUPINGS",
    "VERDICT_COLOURS",
    "FigureFiles",
    "box_figure",
    "figures",
    "network_figure",
    "network_files",
    "render",
    "silent_algorithms",
    "success_figure",
    "success_files",
    "viability_figure",
    "viability_files",
]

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
    note: str = ""
    """What the reader must know that the figure does not show (e.g. who was left out)."""


VERDICT_COLOURS: dict[str, str] = {
    "met": "#2e7d32",
    "close": "#f9a825",
    "not met": "#c62828",
    "invalid": "#c9ced6",
}
"""Viability verdict colours: green met, amber close, red not met, grey invalid."""


def silent_algorithms(frame: pd.DataFrame) -> list[str]:
    """Algorithms that sent no byte in any trial: their communication is not modelled.

    A centralised oracle (the exact optimum) has no messages; drawing it at 0 MB would read as
    "free", so the communication plots leave such algorithms out and say so.

    Examples
    --------
    >>> silent_algorithms(pd.DataFrame({"algorithm": ["a", "a", "b"],
    ...     "communication_bytes": [0, 0, 12]}))
    ['a']
    """
    sent = pd.to_numeric(frame["communication_bytes"], errors="coerce").fillna(0)
    totals = sent.groupby(frame["algorithm"]).sum()
    return sorted(str(a) for a, total in totals.items() if total == 0)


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


def box_figure(
    frame: pd.DataFrame,
    metric: str,
    variable: str,
    *,
    algorithms: Sequence[str] | None = None,
) -> Figure | None:
    """The box plot of ``metric`` across ``variable``, one colour per algorithm.

    ``frame`` must have been through :func:`coalform.analysis.stats.prepare`; returns None when
    no successful trial has a finite value of ``metric``. ``algorithms`` (default: all in
    ``frame``) are drawn; colours follow the position in the sorted list of every algorithm of
    ``frame``, so one algorithm has one colour in every figure.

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
    every = sorted(frame["algorithm"].unique().tolist())
    colour_of = {a: i for i, a in enumerate(every)}
    algorithms = every if algorithms is None else [a for a in every if a in set(algorithms)]
    ok = frame[frame["success"] & np.isfinite(frame[metric]) & frame["algorithm"].isin(algorithms)]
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
            colour = colours(colour_of[alg] % 10)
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
    silent = silent_algorithms(frame)
    for metric in metrics:
        drawn: list[str] | None = None
        note = ""
        if metric == "communication_mb" and silent:
            drawn = [a for a in sorted(frame["algorithm"].unique()) if a not in silent]
            note = (
                f"not drawn: {', '.join(silent)} (no message in any trial: a centralised "
                "computation whose communication is not modelled, not a free one)"
            )
        for variable in groupings:
            fig = box_figure(frame, metric, variable, algorithms=drawn)
            if fig is None:
                continue
            png, svg = render(fig)
            title = f"{METRICS.get(metric, metric)} by {variable_label(variable)}"
            out.append(FigureFiles(f"{metric}_by_{variable}", title, png, svg, note))
    return out


def _compositions(frame: pd.DataFrame) -> list[tuple[int, int]]:
    combos = frame[["service_types", "services_per_robot"]].drop_duplicates()
    return sorted((int(s), int(k)) for s, k in combos.itertuples(index=False, name=None))


def success_figure(cells: pd.DataFrame) -> Figure | None:
    """Success rate against collective size: one panel per percent tasks x composition.

    ``cells`` is :func:`coalform.analysis.tables.cell_table`'s output; one line per algorithm
    (colours as in the box plots), cells without applicable trials left out. None when no cell
    has an applicable trial.

    Examples
    --------
    >>> cells = pd.DataFrame({"algorithm": ["a", "a", "b", "b"], "service_types": 1,
    ...     "services_per_robot": 1, "robots": [10, 20] * 2, "percent_tasks": 10,
    ...     "trials": 3, "success_rate": [100.0, 66.7, 0.0, 33.3]})
    >>> fig = success_figure(cells)
    >>> len(fig.axes), fig.axes[0].get_xlabel()
    (1, 'collective size (robots)')
    """
    valid = cells[cells["trials"] > 0]
    if valid.empty:
        return None
    every = sorted(cells["algorithm"].unique().tolist())
    colours = mpl.colormaps["tab10"]
    comps = _compositions(valid)
    pcts = sorted(valid["percent_tasks"].unique().tolist())
    sizes = sorted(valid["robots"].unique().tolist())
    ncols = len(comps)
    nrows = len(pcts)
    with mpl.rc_context(_STYLE):  # type: ignore[arg-type]
        width = 10.0
        fig = Figure(figsize=(width, 0.9 + 2.1 * nrows), dpi=110)
        FigureCanvasAgg(fig)
        axes = fig.subplots(nrows, ncols, sharex=True, sharey=True, squeeze=False)
        for r, pct in enumerate(pcts):
            for c, (s, k) in enumerate(comps):
                ax = axes[r][c]
                here = valid[
                    (valid["percent_tasks"] == pct)
                    & (valid["service_types"] == s)
                    & (valid["services_per_robot"] == k)
                ]
                for i, alg in enumerate(every):
                    mine = here[here["algorithm"] == alg].sort_values("robots")
                    if mine.empty:
                        continue
                    # small offsets keep overlapping lines (often all at 100 %) apart
                    shift = (i - (len(every) - 1) / 2) * 0.04
                    x = [sizes.index(n) + shift for n in mine["robots"]]
                    ax.plot(
                        x,
                        mine["success_rate"],
                        marker="o",
                        markersize=3.5,
                        linewidth=1.2,
                        color=colours(i % 10),
                        label=alg,
                    )
                ax.set_ylim(-5, 105)
                ax.set_xticks(range(len(sizes)), [str(n) for n in sizes])
                ax.grid(alpha=0.3)
                tag = "hom." if s == k else "het."
                if r == 0:
                    ax.set_title(f"S={s}, k={k} ({tag})", fontsize=10)
                if c == 0:
                    ax.set_ylabel(f"{pct:g} % tasks\nsuccess (%)", fontsize=9)
                if r == nrows - 1:
                    ax.set_xlabel(variable_label("robots"), fontsize=9)
                ax.tick_params(labelsize=8)
        handles = [
            Line2D([], [], color=colours(i % 10), marker="o", label=a) for i, a in enumerate(every)
        ]
        fig.legend(
            handles=handles,
            title="algorithm",
            loc="upper left",
            bbox_to_anchor=(1 - 1.35 / width, 0.98),
            frameon=False,
        )
        fig.subplots_adjust(
            left=0.75 / width,
            right=1 - 1.5 / width,
            bottom=0.62 / fig.get_figheight(),
            top=1 - 0.45 / fig.get_figheight(),
            wspace=0.08,
            hspace=0.12,
        )
    return fig


def success_files(cells: pd.DataFrame) -> list[FigureFiles]:
    """:func:`success_figure`, rendered (an empty list when there is nothing to draw)."""
    fig = success_figure(cells)
    if fig is None:
        return []
    png, svg = render(fig)
    return [FigureFiles("success_rate", "Success rate by collective size (robots)", png, svg)]


_CRITERIA_ORDER: tuple[tuple[str, str], ...] = (
    ("success", "success"),
    ("runtime", "runtime"),
    ("communication", "comm."),
    ("utility", "utility"),
)


def viability_figure(vcells: pd.DataFrame) -> Figure | None:
    """The viability summary grid: algorithm x combination, one mark per criterion.

    ``vcells`` is :func:`coalform.analysis.viability.classify`'s output. Every algorithm has
    four rows (success, runtime, communication, percent utility); every combination a column,
    grouped by composition, within it by collective size and percent tasks; each mark is
    coloured by its verdict (:data:`VERDICT_COLOURS`).

    Examples
    --------
    >>> vc = pd.DataFrame({"algorithm": "a", "robots": 10, "percent_tasks": 10,
    ...     "service_types": 1, "services_per_robot": 1,
    ...     "criterion": ["success", "runtime", "communication", "utility", "all"],
    ...     "verdict": ["met", "close", "not met", "met", "not met"]})
    >>> fig = viability_figure(vc)
    >>> [t.get_text() for t in fig.axes[0].get_yticklabels()][:2]
    ['a: success', 'a: runtime']
    """
    if vcells.empty:
        return None
    algorithms = sorted(vcells["algorithm"].unique().tolist())
    combos = sorted(
        {
            (int(s), int(k), int(n), float(p))
            for s, k, n, p in vcells[
                ["service_types", "services_per_robot", "robots", "percent_tasks"]
            ].itertuples(index=False, name=None)
        }
    )
    col = {c: i for i, c in enumerate(combos)}
    verdicts = list(VERDICT_COLOURS)
    code = {v: i for i, v in enumerate(verdicts)}
    rows = [(a, c) for a in algorithms for c, _ in _CRITERIA_ORDER]
    row = {r: i for i, r in enumerate(rows)}
    grid = np.full((len(rows), len(combos)), code["invalid"], dtype=float)
    for rec in vcells.itertuples(index=False):
        key = (rec.algorithm, rec.criterion)
        if key not in row:
            continue
        combo = (
            int(rec.service_types),
            int(rec.services_per_robot),
            int(rec.robots),
            float(rec.percent_tasks),
        )
        grid[row[key], col[combo]] = code.get(str(rec.verdict), code["invalid"])
    cmap = ListedColormap([VERDICT_COLOURS[v] for v in verdicts])
    with mpl.rc_context(_STYLE):  # type: ignore[arg-type]
        width = 10.0
        height = 1.9 + 0.17 * len(rows)
        fig = Figure(figsize=(width, height), dpi=110)
        FigureCanvasAgg(fig)
        ax = fig.add_subplot()
        ax.pcolormesh(
            grid,
            cmap=cmap,
            vmin=-0.5,
            vmax=len(verdicts) - 0.5,
            edgecolors="white",
            linewidth=0.6,
        )
        ax.set_ylim(len(rows), 0)
        ax.set_xlim(0, len(combos))
        ax.set_yticks(
            [i + 0.5 for i in range(len(rows))],
            [f"{a}: {label}" for a in algorithms for _, label in _CRITERIA_ORDER],
            fontsize=7.5,
        )
        for i in range(1, len(algorithms)):
            ax.axhline(4 * i, color="black", linewidth=1.2)
        labels = [f"{n} · {p:g}%" for _, _, n, p in combos]
        ax.set_xticks([i + 0.5 for i in range(len(combos))], labels, rotation=90, fontsize=7)
        start = 0
        for i in range(1, len(combos) + 1):
            if i == len(combos) or combos[i][:2] != combos[start][:2]:
                s, k = combos[start][:2]
                tag = "hom." if s == k else "het."
                ax.text(
                    (start + i) / 2,
                    -0.4,
                    f"S={s}, k={k} ({tag})",
                    ha="center",
                    va="bottom",
                    fontsize=8,
                )
                if i < len(combos):
                    ax.axvline(i, color="black", linewidth=1.2)
                start = i
        ax.set_xlabel("combination: collective size (robots) · percent tasks, by composition")
        ax.tick_params(length=0)
        handles = [
            Patch(facecolor=VERDICT_COLOURS[v], edgecolor="black", label=v) for v in verdicts
        ]
        ax.legend(
            handles=handles,
            title="verdict",
            loc="upper left",
            bbox_to_anchor=(1.01, 1.0),
            frameon=False,
        )
        fig.subplots_adjust(
            left=1.45 / width,
            right=1 - 1.1 / width,
            top=1 - 0.45 / height,
            bottom=1.15 / height,
        )
    return fig


def viability_files(vcells: pd.DataFrame) -> list[FigureFiles]:
    """:func:`viability_figure`, rendered (an empty list when there is nothing to draw)."""
    fig = viability_figure(vcells)
    if fig is None:
        return []
    png, svg = render(fig)
    title = "Viability summary: algorithm x combination, one mark per criterion"
    return [FigureFiles("viability_grid", title, png, svg)]


_LEVEL_AXES = {"loss": "loss rate per hop (%)", "crash": "robots crashed (%)"}


def network_figure(ncells: pd.DataFrame, metric: str, x: str, label: str) -> Figure | None:
    """``metric`` against the loss rate (``x="loss"``) or the crash fraction (``x="crash"``).

    ``ncells`` is :func:`coalform.analysis.networks.network_cells`'s output. One row of panels
    per network panel (composition x topology x other conditions), one column per level of the
    other variable (crash levels when ``x`` is the loss rate, loss levels when it is the crash
    fraction); one line per algorithm (colours as in the box plots), the median over the
    successful trials; a point without a successful trial is left out. A logarithmic y axis is
    used where the values span two decades or more. None when nothing can be drawn.

    Examples
    --------
    >>> nc = pd.DataFrame({"algorithm": ["a", "a", "b", "b"], "panel": "P", "loss": [0, 0.1] * 2,
    ...     "crash": 0.0, "successes": 1, "network_time_s_median": [1.0, 2.0, 1.5, 3.0]})
    >>> fig = network_figure(nc, "network_time_s", "loss", "network time (s)")
    >>> len(fig.axes), fig.axes[0].get_title(), len(fig.axes[0].get_lines())
    (1, 'crash 0 %', 2)
    """
    other = "crash" if x == "loss" else "loss"
    column = f"{metric}_median"
    ok = ncells[(ncells["successes"] > 0) & np.isfinite(ncells[column].astype(float))]
    if ok.empty or ncells[x].nunique() < 2:
        return None
    every = sorted(ncells["algorithm"].unique().tolist())
    colours = mpl.colormaps["tab10"]
    panels = sorted(ncells["panel"].unique().tolist())
    levels = sorted(ncells[other].unique().tolist())
    xs = sorted(ncells[x].unique().tolist())
    values = ok[column].to_numpy(float)
    positive = values[values > 0]
    log = bool(positive.size and positive.max() / positive.min() >= LOG_SPAN)
    with mpl.rc_context(_STYLE):  # type: ignore[arg-type]
        width = 10.0
        height = 1.2 + 1.55 * len(panels)
        fig = Figure(figsize=(width, height), dpi=110)
        FigureCanvasAgg(fig)
        axes = fig.subplots(len(panels), len(levels), sharex=True, sharey=True, squeeze=False)
        for r, panel in enumerate(panels):
            for c, level in enumerate(levels):
                ax = axes[r][c]
                here = ok[(ok["panel"] == panel) & (ok[other] == level)]
                for i, alg in enumerate(every):
                    mine = here[here["algorithm"] == alg].sort_values(x)
                    if mine.empty:
                        continue
                    ax.plot(
                        100 * mine[x].to_numpy(float),
                        mine[column].to_numpy(float),
                        marker="o",
                        markersize=3.5,
                        linewidth=1.2,
                        color=colours(i % 10),
                        label=alg,
                    )
                if log:
                    if (values <= 0).any():
                        floor = 10.0 ** math.floor(math.log10(positive.min()))
                        ax.set_yscale("symlog", linthresh=floor)
                    else:
                        ax.set_yscale("log")
                ax.set_xticks([100 * v for v in xs], [f"{100 * v:g}" for v in xs])
                ax.grid(alpha=0.3)
                ax.tick_params(labelsize=8)
                if r == 0:
                    ax.set_title(f"{other} {100 * level:g} %", fontsize=9)
                if c == 0:
                    ax.set_ylabel(panel.replace(" · ", "\n"), fontsize=8)
        handles = [
            Line2D([], [], color=colours(i % 10), marker="o", label=a) for i, a in enumerate(every)
        ]
        fig.legend(
            handles=handles,
            title="algorithm",
            loc="upper left",
            bbox_to_anchor=(1 - 1.35 / width, 1 - 0.45 / height),
            frameon=False,
        )
        fig.suptitle(f"{label}, median over the successful trials", fontsize=11)
        fig.supxlabel(_LEVEL_AXES[x], fontsize=10)
        fig.subplots_adjust(
            left=1.25 / width,
            right=1 - 1.5 / width,
            bottom=0.7 / height,
            top=1 - 0.7 / height,
            wspace=0.08,
            hspace=0.12,
        )
    return fig


def network_files(ncells: pd.DataFrame, metrics: dict[str, str]) -> list[FigureFiles]:
    """Every :func:`network_figure` (each metric against loss, then against crash), rendered."""
    out: list[FigureFiles] = []
    for x, what in (("loss", "loss rate"), ("crash", "crash rate")):
        for metric, label in metrics.items():
            fig = network_figure(ncells, metric, x, label)
            if fig is None:
                continue
            png, svg = render(fig)
            title = f"{label} against {what}"
            out.append(FigureFiles(f"network_{metric}_by_{x}", title, png, svg))
    return out
