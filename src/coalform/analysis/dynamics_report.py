"""The report's Dynamics section: dynamic missions (the ``missions`` table of a results
database, :mod:`coalform.dynamics.sweep`), written as ``dynamics.html`` beside the report's
``index.html``, with its figures and tables.

It shows the integrated utility against the arrival rate, each re-formation's latency
(``network_time_s``) and bytes, the churn ratio, and for one mission a timeline of the utility
against the optimum over time with the events marked.
"""

from __future__ import annotations

import base64
import io
import json
import os
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["dynamics_figures", "has_missions", "missions_only", "write_dynamics_page"]


def has_missions(db: str | os.PathLike[str]) -> bool:
    """Whether ``db`` holds a non-empty ``missions`` table."""
    import sqlite3

    from coalform.dynamics.sweep import load_missions
    from coalform.errors import DatabaseError

    try:
        return bool(len(load_missions(db)))
    except (sqlite3.Error, DatabaseError):  # not a database: the report's own loader says so
        return False


def missions_only(db: str | os.PathLike[str]) -> bool:
    """Whether ``db`` holds dynamic missions and no trial of the experiment store."""

    if not has_missions(db):
        return False
    from coalform.errors import DatabaseError
    from coalform.readonly import close_readonly, open_readonly

    con = open_readonly(Path(db), error=DatabaseError)
    try:
        named = con.execute("SELECT name FROM sqlite_master WHERE name='trials'").fetchone()
        return named is None or con.execute("SELECT COUNT(*) FROM trials").fetchone()[0] == 0
    finally:
        close_readonly(con)


def _save(fig: Any) -> tuple[bytes, str]:
    png, svg = io.BytesIO(), io.StringIO()
    fig.savefig(png, format="png", metadata={"Software": None})
    fig.savefig(svg, format="svg", metadata={"Date": None})
    return png.getvalue(), svg.getvalue()


def _label(row: Any) -> str:
    return f"{row['algorithm']} ({row['strategy']})"


def dynamics_figures(frame: Any) -> list[tuple[str, str, bytes, str]]:
    """The section's figures as ``(name, title, png, svg)`` from the ok rows of ``frame``."""
    from matplotlib.figure import Figure

    ok = frame[frame["status"] == "ok"].copy()
    ok["label"] = ok.apply(_label, axis=1)
    out = []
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
    out.append(("dynamics_utility", "Integrated utility against the arrival rate", *_save(fig)))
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
    out.append(("dynamics_events", "Per-event latency and bytes", *_save(fig)))
    # 3. churn ratio
    fig = Figure(figsize=(9.0, 3.8), dpi=110)
    ax = fig.add_subplot(1, 1, 1)
    med = [float(np.median(ratios[lab])) if ratios[lab] else np.nan for lab in labels]
    ax.bar(range(len(labels)), med)
    ax.set_xticks(range(len(labels)), labels, rotation=30, ha="right", fontsize=8)
    ax.set_yscale("log")
    ax.axhline(1.0, color="k", lw=0.8)
    ax.set_ylabel("median churn ratio (churn / min churn)")
    ax.grid(alpha=0.3, axis="y")
    fig.tight_layout()
    out.append(("dynamics_churn", "Churn ratio (median over events)", *_save(fig)))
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
        ("dynamics_timeline", "Utility over time against the optimum, events marked", *_save(fig))
    )
    return out


def _table(frame: Any) -> Any:
    import pandas as pd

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
    table = pd.DataFrame(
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
    return table


def write_dynamics_page(db: str | os.PathLike[str], out_dir: str | os.PathLike[str]) -> Path | None:
    """Write ``out_dir/dynamics.html`` (and its figures and tables) from ``db``'s missions;
    ``None`` (nothing written) when the database holds none."""
    import jinja2

    from coalform.analysis.tables import to_markdown
    from coalform.dynamics.sweep import load_missions
    from coalform.output import write_output

    frame = load_missions(db)
    if not len(frame) or not (frame["status"] == "ok").any():
        return None
    out = Path(out_dir)
    figs = []
    for name, title, png, svg in dynamics_figures(frame):
        write_output(out / "figures" / f"{name}.png", png)
        write_output(out / "figures" / f"{name}.svg", svg)
        uri = "data:image/png;base64," + base64.b64encode(png).decode("ascii")
        figs.append({"name": name, "title": title, "uri": uri})
    table = _table(frame)
    write_output(out / "tables" / "dynamics.csv", table.to_csv(index=False))
    write_output(out / "tables" / "dynamics.md", to_markdown(table) + "\n")
    env = jinja2.Environment(
        loader=jinja2.PackageLoader("coalform.analysis", "templates"),
        autoescape=True,
        undefined=jinja2.StrictUndefined,
    )
    rows = [[_cell(v) for v in r] for r in table.itertuples(index=False)]
    html = env.get_template("dynamics.html.j2").render(
        figures=figs,
        columns=list(table.columns),
        rows=rows,
        missions=len(frame),
        not_applicable=int((frame["status"] != "ok").sum()),
        database=str(Path(db).resolve()),
    )
    page = out / "dynamics.html"
    write_output(page, html)
    return page


def _cell(value: Any) -> str:
    if isinstance(value, float):
        return "" if value != value else f"{value:.4g}"
    return str(value)
