"""Dynamic missions: tasks that arrive and leave, robots that fail and join, and coalitions
re-formed while the mission runs, measured against the exact optimum over time.

* :mod:`~coalform.dynamics.timeline`: the timeline format ``coalform.timeline/1``;
* :mod:`~coalform.dynamics.generate`: the timeline generator;
* :mod:`~coalform.dynamics.state`: the state between events and the standing assignment;
* :mod:`~coalform.dynamics.churn`: churn and the exact minimum churn;
* :mod:`~coalform.dynamics.mission`: the runner (strategies ``restart`` and ``warm``).
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from coalform.dynamics.churn import churn, effective, min_churn
    from coalform.dynamics.generate import generate_timeline
    from coalform.dynamics.mission import MissionNetwork, MissionResult, churn_ratio, run_mission
    from coalform.dynamics.timeline import (
        EVENT_KINDS,
        FORMAT,
        Event,
        Timeline,
        dump_timeline,
        load_timeline,
        save_timeline,
        timeline_from_dict,
        timeline_to_dict,
    )

_LAZY = {
    **dict.fromkeys(("churn", "effective", "min_churn"), "churn"),
    "generate_timeline": "generate",
    **dict.fromkeys(("MissionNetwork", "MissionResult", "churn_ratio", "run_mission"), "mission"),
    **dict.fromkeys(
        (
            "EVENT_KINDS",
            "FORMAT",
            "Event",
            "Timeline",
            "dump_timeline",
            "load_timeline",
            "save_timeline",
            "timeline_from_dict",
            "timeline_to_dict",
        ),
        "timeline",
    ),
}
"""Public names by module, imported on first use: the ``coalform`` command imports
:mod:`coalform.dynamics.cli` at start-up, which must not load numpy."""


def __getattr__(name: str) -> Any:
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(f"{__name__}.{module}"), name)
    globals()[name] = value
    return value


__all__ = [
    "EVENT_KINDS",
    "FORMAT",
    "Event",
    "MissionNetwork",
    "MissionResult",
    "Timeline",
    "churn",
    "churn_ratio",
    "dump_timeline",
    "effective",
    "generate_timeline",
    "load_timeline",
    "min_churn",
    "run_mission",
    "save_timeline",
    "timeline_from_dict",
    "timeline_to_dict",
]


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
