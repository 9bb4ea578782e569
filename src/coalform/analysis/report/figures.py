"""The Figures section: box plots of the measures over the successful trials."""

from __future__ import annotations

from coalform.analysis.plots import (
    figures,
    silent_algorithms,
)
from coalform.analysis.report.base import Part, ReportData, Section
from coalform.analysis.report.html import (
    _figure,
)


def build(data: ReportData) -> Part:
    """The box plots, and a note on the algorithms left out of the communication plots."""
    boxes = figures(data.df) if data.with_figures else []
    silent = silent_algorithms(data.df)
    silent_note = (
        f"The communication plots leave out {', '.join(silent)}: it sent no message in any "
        "trial (a centralised computation whose communication is not modelled), and drawing it "
        "at 0 MB would read as free."
        if silent
        else ""
    )
    return Part(
        {
            "figures": [_figure(f, "successful trials only") for f in boxes],
            "silent_note": silent_note,
        },
        figures=tuple(boxes),
    )


SECTION = Section("figures", "Figures", build)
