"""The Dynamics section (only for a results database with dynamic missions: its ``missions``
table, :data:`coalform.experiments.store.MISSION_COLUMNS`, written by ``coalform experiment
run`` on a mission grid): the integrated utility against the arrival rate,
each re-formation's latency (``network_time_s``) and bytes, the churn ratio, and for one
mission a timeline of the utility against the optimum over time with the events marked.
"""

from __future__ import annotations

import io
import json
import os
import sqlite3
from typing import Any

import numpy as np
import pandas as pd

from coalform.analysis.plots import FigureFiles
from coalform.analysis.report.base import Part, ReportData, Section
from coalform.analysis.report.html import _figure, _fmt_bytes, _table

__all__ = ["SECTION", "build", "dynamics_figures", "dynamics_table", "missions_frame"]


def missions_frame(db: str | os.PathLike[str]) -> pd.DataFrame | None:
    """The ``missions`` table of ``db`` (opened read-only), or None when it has none."""
    from coalform.errors import DatabaseError
    from coalform.experiments.store import load_missions

    try:
        frame = load_missions(db)
    except (sqlite3.Error, DatabaseError):  # not a database: the report's own loader says so
        return None
    return frame if len(frame) else None


def _save(fig: Any) -> tuple[bytes, str]:
    png, svg = io.BytesIO(), io.StringIO()
    fig.savefig(png, format="png", metadata={"Software": None})
    fig.savefig(svg, format="svg", metadata={"Date": None})
    return png.getvalue(), svg.getvalue()


def _label(row: Any) -> str:
    return f"{row['algorithm']} ({row['strategy']})"


def dynamics_figures(frame: pd.DataFrame) -> list[FigureFiles]:
    """The section's figures, from the ok rows of ``frame`` (the missions table)."""
    from matplotlib.figure import Figure
    from matplotlib.ticker import NullFormatter, ScalarFormatter

    ok = frame[frame["status"] == "ok"].copy()
    ok["label"] = ok.apply(_label, axis=1)
    out: list[FigureFiles] = []
    # 1. integrated utility against the arrival rate
    fig = Figure(figsize=(9.0, 4.0), dpi=110)
    ax = fig.add_subplot(1, 1, 1)
    for label, g in sorted(ok.groupby("label"), key=lambda x: str(x[0])):
        med = g.groupby("arrival_rate")["percent_integrated_utility"].median()
        ax.plot(med.index, med.values, marker="o", label=label)
    ax.set_xlabel("arrival rate (tasks per second)")
    ax.set_ylabel("% of the integrated optimum (median)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="best")
    fig.tight_layout()
    out.append(
        FigureFiles("dynamics_utility", "Integrated utility against the arrival rate", *_save(fig))
    )
    # 2. per-event latency and bytes
    per: dict[str, tuple[list[float], list[float]]] = {}
    ratios: dict[str, list[float]] = {}
    for _, row in ok.iterrows():
        recs = [r for r in json.loads(row["records"])[1:] if "rounds" in r]
        lat, byt = per.setdefault(row["label"], ([], []))
        lat += [r["network_time_s"] for r in recs]
        byt += [r["communication_bytes"] for r in recs]
        ratios.setdefault(row["label"], []).extend(r["churn_ratio"] for r in recs)
    labels = sorted(per)
    fig = Figure(figsize=(10.0, 4.2), dpi=110)
    for k, (title, idx) in enumerate((("latency per event (s)", 0), ("bytes per event", 1))):
        ax = fig.add_subplot(1, 2, k + 1)
        data = [np.asarray(per[lab][idx], float) for lab in labels]
        ax.boxplot([d if len(d) else [np.nan] for d in data], showfliers=False)
        ax.set_xticks(range(1, len(labels) + 1), labels, rotation=30, ha="right", fontsize=8)
        ax.set_yscale("log")
        ax.set_title(title)
        ax.grid(alpha=0.3, axis="y")
    fig.tight_layout()
    out.append(FigureFiles("dynamics_events", "Per-event latency and bytes", *_save(fig)))
    # 3. churn ratio
    fig = Figure(figsize=(9.0, 3.8), dpi=110)
    ax = fig.add_subplot(1, 1, 1)
    med = [float(np.median(ratios[lab])) if ratios[lab] else np.nan for lab in labels]
    bars = ax.bar(range(len(labels)), med)
    ax.bar_label(bars, labels=[f"{v:.3g}" for v in med], fontsize=8, padding=2)
    ax.set_xticks(range(len(labels)), labels, rotation=30, ha="right", fontsize=8)
    ax.set_yscale("log")
    finite = [v for v in med if np.isfinite(v) and v > 0]
    if finite:  # headroom for the labels; the floor 1 (no needless move) always shown
        lo, hi = min(0.9, min(finite) / 1.2), max(1.1, max(finite)) * 1.6
        ax.set_ylim(lo, hi)
        steps = (1, 1.5, 2, 3, 5, 10, 20, 50, 100, 200, 500, 1000, 2000, 5000, 10000)
        ax.set_yticks([t for t in steps if lo <= t <= hi])
    ax.yaxis.set_major_formatter(ScalarFormatter())
    ax.yaxis.set_minor_formatter(NullFormatter())
    ax.axhline(1.0, color="k", lw=0.8)
    ax.set_ylabel("median churn ratio (churn / min churn)")
    ax.grid(alpha=0.3, axis="y")
    fig.tight_layout()
    out.append(FigureFiles("dynamics_churn", "Churn ratio (median over events)", *_save(fig)))
    # 4. one mission's timeline: the warm service-flow run of the busiest mission, else any
    pick = ok.sort_values(["arrival_rate", "key"], ascending=[False, True])
    warm = pick[pick["strategy"] == "warm"]
    row = (warm if len(warm) else pick).iloc[0]
    series = np.asarray(json.loads(row["series"]), float)
    recs = json.loads(row["records"])[1:]
    fig = Figure(figsize=(10.0, 4.6), dpi=110)
    ax = fig.add_subplot(1, 1, 1)
    horizon = float(row["horizon"])
    t = np.append(series[:, 0], horizon)
    ax.step(
        t,
        np.append(series[:, 2], series[-1, 2]),
        where="post",
        label="optimum",
        lw=2.4,
        color="tab:blue",
        alpha=0.45,
    )
    ax.step(
        t,
        np.append(series[:, 1], series[-1, 1]),
        where="post",
        label="utility",
        lw=1.0,
        color="tab:orange",
    )
    colours = {
        "task-arrive": "tab:green",
        "task-leave": "tab:grey",
        "robot-fail": "tab:red",
        "robot-join": "tab:blue",
    }
    low = float(series[:, 1:].min())
    for kind, colour in colours.items():
        times = [r["time"] for r in recs if r["kind"] == kind]
        ax.plot(times, [low] * len(times), "|", color=colour, ms=12, label=kind)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("utility per second")
    ax.set_title(
        f"{_label(row)}: {row['robots']} robots, arrival rate {row['arrival_rate']}/s", fontsize=9
    )
    ax.legend(fontsize=8, ncol=6, loc="upper center", bbox_to_anchor=(0.5, -0.16))
    ax.grid(alpha=0.3)
    fig.tight_layout()
    out.append(
        FigureFiles(
            "dynamics_timeline", "Utility over time against the optimum, events marked", *_save(fig)
        )
    )
    return out


def dynamics_table(frame: pd.DataFrame) -> pd.DataFrame:
    """Medians per algorithm, strategy, composition, arrival and failure rate (ok rows)."""
    ok = frame[frame["status"] == "ok"]
    keys = [
        "algorithm",
        "strategy",
        "service_types",
        "services_per_robot",
        "arrival_rate",
        "fail_rate",
    ]
    g = ok.groupby(keys, dropna=False)
    return pd.DataFrame(
        {
            "missions": g.size(),
            "% integrated optimum": g["percent_integrated_utility"].median(),
            "availability": g["availability"].median(),
            "median churn ratio": g["median_churn_ratio"].median(),
            "bytes per event": g["mean_event_bytes"].median(),
            "latency per event (s)": g["median_event_network_time_s"].median(),
            "valid": g["all_valid"].sum(),
        }
    ).reset_index()


def _fmt(value: Any) -> str:
    if isinstance(value, float):
        return "" if value != value else f"{value:.4g}"
    return str(value)


def _display(table: pd.DataFrame) -> pd.DataFrame:
    """The medians as shown: the composition in one column, short headers, bytes with units."""
    return pd.DataFrame(
        {
            "algorithm": table["algorithm"].to_numpy(),
            "strategy": table["strategy"].to_numpy(),
            "composition": [
                f"S={s}, k={k}"
                for s, k in zip(table["service_types"], table["services_per_robot"], strict=True)
            ],
            "arrival rate (/s)": table["arrival_rate"].to_numpy(float),
            "fail rate (/robot/s)": table["fail_rate"].to_numpy(float),
            "missions": table["missions"].to_numpy(),
            "% integrated optimum": table["% integrated optimum"].to_numpy(float),
            "availability": table["availability"].to_numpy(float),
            "median churn ratio": table["median churn ratio"].to_numpy(float),
            "bytes per event": [
                "" if v != v else _fmt_bytes(round(v)) for v in table["bytes per event"]
            ],
            "latency per event (s)": table["latency per event (s)"].to_numpy(float),
            "valid": table["valid"].to_numpy(),
        }
    )


def build(data: ReportData) -> Part | None:
    """The section, when the database holds dynamic missions that ran (None otherwise)."""
    frame = data.missions
    if frame is None or not len(frame) or not (frame["status"] == "ok").any():
        return None
    table = dynamics_table(frame)
    shown = _display(table)
    figs = dynamics_figures(frame) if data.with_figures else []
    numeric = [c for c in shown.columns if c not in ("algorithm", "strategy", "composition")]
    return Part(
        {
            "dynamics": {
                "missions": len(frame),
                "not_applicable": int((frame["status"] != "ok").sum()),
                "table": _table(
                    shown,
                    id="dynamics-table",
                    formatters={c: _fmt for c in shown.columns},
                    numeric=numeric,
                    filters=("algorithm", "strategy", "composition"),
                ),
                "figures": [_figure(f) for f in figs],
            }
        },
        tables={"dynamics": (table, shown, None)},
        figures=tuple(figs),
    )


SECTION = Section("dynamics", "Dynamics", build, trials=False)
