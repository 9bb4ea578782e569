"""The Reproduction section: each of the paper's findings checked on the database, and the
documented differences between coalform and the paper."""

from __future__ import annotations

from collections.abc import Sequence

import pandas as pd

from coalform.analysis.report.base import Part, ReportData, Section
from coalform.analysis.report.html import (
    Cell,
    Column,
    Filter,
    Table,
    _inline_code,
)
from coalform.analysis.reproduction import (
    Evaluation,
    Status,
    describe,
    load_findings,
)

_STATUS_CLASS = {
    Status.REPRODUCED: "st-reproduced",
    Status.DIFFERS: "st-differs",
    Status.NOT_REPRODUCED: "st-not-reproduced",
    Status.NOT_COVERED: "st-not-covered",
}


def _reproduction_table(evals: Sequence[Evaluation]) -> tuple[Table, str]:
    rows = []
    for e in evals:
        f = e.finding
        status = Cell(e.status.value, None, f"{_STATUS_CLASS[e.status]} wrap")
        link = f"#diff-{e.difference.id}" if e.difference else ""
        rows.append(
            (
                Cell(f.topic),
                Cell(f.claim, None, "wrap"),
                Cell(describe(f), None, "wrap"),
                Cell(e.ours, None, "wrap"),
                status,
                Cell(e.difference.title if e.difference else "", None, "wrap", link),
            )
        )
    cols = tuple(
        Column(c)
        for c in ("topic", "the paper's claim", "check", "this database", "status", "explanation")
    )
    topics = tuple(sorted({r[0].text for r in rows}))
    statuses = tuple(s.value for s in Status if any(r[4].text == s.value for r in rows))
    filters = (Filter("topic", 0, topics), Filter("status", 4, statuses))
    counts = ", ".join(
        f"{sum(e.status is s for e in evals)} {s.value}"
        for s in Status
        if any(e.status is s for e in evals)
    )
    return Table("reproduction-table", "", cols, tuple(rows), filters), (
        f"This database: {counts} (of {len(evals)} findings)."
    )


def build(data: ReportData) -> Part:
    """The findings table (``tables/reproduction``) and the documented differences."""
    evals = data.evaluations
    reproduction = pd.DataFrame(
        [
            {
                "id": e.finding.id,
                "topic": e.finding.topic,
                "algorithms": ", ".join(e.finding.algorithms),
                "claim": e.finding.claim,
                "check": describe(e.finding),
                "ours": e.ours,
                "status": e.status.value,
                "difference": e.difference.id if e.difference else "",
            }
            for e in evals
        ]
    )
    repro_table, repro_counts = _reproduction_table(evals)
    _, known = load_findings()
    differences = [
        {"id": d.id, "title": d.title, "text": _inline_code(d.text), "docs": d.docs}
        for d in known.values()
    ]
    return Part(
        {
            "reproduction": repro_table,
            "reproduction_counts": repro_counts,
            "differences": differences,
        },
        tables={"reproduction": (reproduction, reproduction.drop(columns=["id"]), None)},
    )


SECTION = Section("reproduction", "Reproduction", build)
