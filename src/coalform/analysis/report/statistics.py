"""The Statistics section: the omnibus and the pairwise tests of each metric across each
variable."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import pandas as pd

from coalform.analysis.report.base import Part, ReportData, Section
from coalform.analysis.report.html import (
    _table,
)
from coalform.analysis.stats import (
    CORRECTION,
    METRICS,
    NO_VARIATION,
)
from coalform.analysis.tables import (
    fmt_number,
    variable_label,
)


def _p(x: Any) -> str:
    v = float(x)
    if np.isnan(v):
        return "–"
    return f"{v:.3g}" if v >= 1e-4 else f"{v:.2e}"


_STAT_FORMATS: dict[str, Callable[[Any], str]] = {
    "statistic": lambda v: fmt_number(v, 4),
    "U": lambda v: fmt_number(v, 6),
    "p": _p,
    "p_holm": _p,
}


def _label_stats(table: pd.DataFrame) -> pd.DataFrame:
    out = table.copy()
    out["metric"] = out["metric"].map(lambda m: METRICS.get(m, m))
    out["variable"] = out["variable"].map(variable_label)
    return out


def _no_variation(tests: pd.DataFrame) -> tuple[pd.DataFrame, str]:
    """The tests worth showing, and the no-variation cases said once (algorithm: metrics)."""
    flat = tests["note"] == NO_VARIATION
    said: dict[str, list[str]] = {}
    for rec in tests[flat].to_dict("records"):
        label = METRICS.get(rec["metric"], rec["metric"])
        said.setdefault(rec["algorithm"], [])
        if label not in said[rec["algorithm"]]:
            said[rec["algorithm"]].append(label)
    text = "; ".join(f"{alg}: {', '.join(ms)}" for alg, ms in sorted(said.items()))
    return tests[~flat].reset_index(drop=True), text


def build(data: ReportData) -> Part:
    """The tests (``tables/statistics``, ``tables/posthoc``) and how they were made."""
    tests, pairs = data.tests
    shown_tests, no_var = _no_variation(tests)
    pairs_table = (
        _table(
            _label_stats(pairs),
            id="table-pairs",
            formatters=_STAT_FORMATS,
            numeric=["n_a", "n_b", "U", "p", "p_holm", "combinations"],
        )
        if len(pairs)
        else None
    )
    context = {
        "stats_text": (
            "Successful trials only. Across collective sizes and across percent tasks: "
            "Kruskal-Wallis H test (scipy.stats.kruskal) with pairwise two-sided "
            "Mann-Whitney-Wilcoxon post-hoc tests (scipy.stats.mannwhitneyu); across service "
            "types and across services per robot: two-sided Mann-Whitney-Wilcoxon (every pair "
            f"when there are more than two values). Multiple comparisons: {CORRECTION}'s "
            "step-down correction within each family of pairwise tests (p_holm). Each test uses "
            "only the combinations of the other three variables in which the algorithm had "
            "successful trials for every value of the tested variable (a pairwise Mann-Whitney "
            "test: for both of its values); 'combinations' gives retained / applicable, n the "
            "successful trials per value."
        ),
        "no_variation": no_var,
        "tests": _table(
            _label_stats(shown_tests),
            id="table-tests",
            caption="Omnibus tests (H for Kruskal-Wallis, U for Mann-Whitney)",
            formatters=_STAT_FORMATS,
            numeric=["statistic", "p"],
            wrap=["n", "note"],
        ),
        "pairs": pairs_table,
        "correction": CORRECTION,
    }
    tables = {
        "statistics": (tests, _label_stats(tests), _STAT_FORMATS),
        "posthoc": (pairs, _label_stats(pairs), _STAT_FORMATS),
    }
    return Part(context, tables)


SECTION = Section("statistics", "Statistics", build)
