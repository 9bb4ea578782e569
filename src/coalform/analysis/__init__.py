"""Analysis of experiment results: the paper's tables, statistics, viability verdicts, box plots
and the self-contained HTML report.

Names are imported lazily (pandas, scipy and matplotlib load on first use), so importing the
command line stays fast.
"""

from __future__ import annotations

import importlib
from typing import Any

__all__ = [
    "InvalidResultsError",
    "Report",
    "Thresholds",
    "Verdict",
    "build_report",
    "cell_table",
    "classify",
    "compare",
    "figures",
    "holm",
    "load_results",
    "prepare",
    "report_from_db",
    "statistics",
    "success_table",
    "summarize",
]

_WHERE = {
    "InvalidResultsError": "stats",
    "compare": "stats",
    "holm": "stats",
    "prepare": "stats",
    "statistics": "stats",
    "Thresholds": "viability",
    "Verdict": "viability",
    "classify": "viability",
    "summarize": "viability",
    "cell_table": "tables",
    "success_table": "tables",
    "figures": "plots",
    "Report": "report",
    "build_report": "report",
    "load_results": "report",
    "report_from_db": "report",
}


def __getattr__(name: str) -> Any:
    if name in _WHERE:
        module = importlib.import_module(f"coalform.analysis.{_WHERE[name]}")
        return getattr(module, name)
    raise AttributeError(f"module 'coalform.analysis' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(__all__)
