"""The Methods section: the problem generator and the message-size model (their docstrings),
the limits, the run, the machine, the versions, the thresholds and the grid."""

from __future__ import annotations

import platform
from collections.abc import Mapping
from dataclasses import asdict
from typing import Any

import numpy as np
import pandas as pd

from coalform.analysis.networks import NETWORK_COLUMNS
from coalform.analysis.report.base import Part, ReportData, Section
from coalform.analysis.report.html import (
    _doc,
    _fmt_bytes,
    _unique,
    rst_to_html,
)
from coalform.analysis.tables import (
    fmt_number,
)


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


def _limits(frame: pd.DataFrame) -> list[tuple[str, str]]:
    out: list[tuple[str, str]] = []
    tl = _unique(frame, "time_limit_s")
    ml = _unique(frame, "memory_limit_bytes")
    out.append(("time limit per trial", ", ".join(f"{float(v):g} s" for v in tl) or "none"))
    out.append(("memory limit per trial", ", ".join(_fmt_bytes(v) for v in ml) or "none"))
    topo = _unique(frame, "topology")
    if topo:
        out.append(("network topology", ", ".join(map(str, topo))))
    for name in NETWORK_COLUMNS:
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


def build(data: ReportData) -> Part:
    """The methods: docstrings, limits, provenance and settings."""
    df, meta, th = data.df, data.meta, data.th
    versions: list[tuple[str, str]] = []
    trial_versions = _unique(df, "version")
    if trial_versions:
        versions.append(("coalform (the trials)", ", ".join(map(str, trial_versions))))
    versions.extend(_versions().items())
    commits = _unique(df, "commit") or ([meta["commit"]] if meta.get("commit") else [])
    run_info: list[tuple[str, str]] = [
        ("grid", data.grid),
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
    return Part(
        {
            "generator_doc": rst_to_html(_doc("coalform.problem.generate")),
            "message_doc": rst_to_html(_doc("coalform.network.message")),
            "limits": _limits(df),
            "run_info": run_info,
            "machine": _machine(meta.get("machine")),
            "versions": versions,
            "thresholds": [(k.replace("_", " "), str(v)) for k, v in asdict(th).items()],
            "grid_toml": meta.get("toml") or meta.get("grid_toml") or "",
        }
    )


SECTION = Section("methods", "Methods", build)
