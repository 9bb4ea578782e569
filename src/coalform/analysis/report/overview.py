"""The Overview section: the trials by algorithm and status, and what each measure means."""

from __future__ import annotations

import pandas as pd

from coalform.analysis.report.base import Part, ReportData, Section
from coalform.analysis.report.html import (
    _table,
)

MEASURES: dict[str, str] = {
    "success": "a trial found a solution of non-zero utility within its time and memory limits;"
    " the success rate is over the applicable trials of a cell",
    "runtime_s": "wall time of the sequential simulation in seconds: every agent's step run one "
    "after another on one core, as the paper measured (with its C++ simulator; ours is Python)",
    "critical_path_s": "an estimate of the wall time of a collective computing in parallel: "
    "each phase's time scaled by the busiest agent's share of the work, summed over rounds",
    "network_time_s": "the time a real collective's radio would need for the run's messages: "
    "per round, the busiest robot's bytes on the air at the link rate (its own messages, resends "
    "and the acknowledgements it sends as a destination) plus the per-transmission latency of "
    "the longest chain of transmissions along a route (every hop, and with custody transfer "
    "every resend and acknowledgement), summed over the rounds (docs/network.md, radio time; "
    "default 2 ms per transmission, 250 kbit/s)",
    "communication": "total size of every transmission in MB (10^6 bytes), the paper's count "
    "(communication_bytes), from one size model: 12-byte header, 4 bytes per integer, 8 per "
    "float, 1 per boolean, lists 4 bytes plus their records; a unicast costs one transmission "
    "per hop and at least one, so a message between two agents on one robot counts once (see "
    "Methods, message-size model, and docs/architecture.md)",
    "radio_bytes": "what goes on the air, in bytes: communication_bytes without the messages "
    "between two agents hosted on one robot, which need no radio (docs/network.md, radio "
    "time)",
    "percent utility": "the solution's utility as a percentage of the exact optimum of the same "
    "problem",
}
"""What each measure means (the page's "What is measured" list)."""


def _status_table(frame: pd.DataFrame) -> pd.DataFrame:
    counts = frame.groupby(["algorithm", "status"]).size().unstack(fill_value=0)
    counts["trials"] = counts.sum(axis=1)
    counts["successful"] = frame.groupby("algorithm")["success"].sum().astype(int)
    ok = frame[frame["success"]]
    counts["median runtime_s"] = ok.groupby("algorithm")["runtime_s"].median()
    if "critical_path_s" in frame.columns:
        cp = pd.to_numeric(ok["critical_path_s"], errors="coerce")
        counts["median critical_path_s"] = cp.groupby(ok["algorithm"]).median()
    if "network_time_s" in frame.columns:
        nt = pd.to_numeric(ok["network_time_s"], errors="coerce")
        counts["median network_time_s"] = nt.groupby(ok["algorithm"]).median()
    return counts.reset_index()


def build(data: ReportData) -> Part:
    """The status table and the measures' meanings."""
    status = _status_table(data.df)
    num_status = [c for c in status.columns if c != "algorithm"]
    return Part(
        {
            "measures": list(MEASURES.items()),
            "status": _table(status, id="table-status", numeric=num_status),
        }
    )


SECTION = Section("overview", "Overview", build)
