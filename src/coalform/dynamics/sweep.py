"""Mission experiments: a grid of missions (problem, timeline parameters, algorithm, strategy),
run into a results database table ``missions``, one row per mission, resumable.

A mission grid is a TOML file (or the built-in profile ``dynamic``) with the keys of a trial
grid's problem dimensions and the timeline's::

    name = "dynamic"
    base_seed = 1
    instances = 2
    robots = [100]
    percent_tasks = [10]
    compositions = [[10, 5]]
    algorithms = ["service-flow", "sda-m"]
    strategies = ["warm", "restart"]
    arrival_rates = [0.05, 0.1]       # tasks per second
    lifetimes = [100.0]               # mean seconds a task stays
    fail_rates = [0.0]                # failures per robot per second
    rejoin_after = 20.0               # seconds
    horizon = 100.0                   # seconds
    channels = ["none"]               # network channel specs ("none": perfect)

Seeds: an instance's problem seed is ``derive_seed(base_seed, robots, percent_tasks, S, k,
instance)`` (as in trial grids), its timeline's ``derive_seed(problem seed, "timeline",
arrival_rate, lifetime, fail_rate, rejoin_after, horizon)``: every algorithm and strategy
plays the same missions. Keys name every dimension, so a rerun skips what is done.
"""

from __future__ import annotations

import json
import os
import sqlite3
import time
import tomllib
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from coalform.errors import DatabaseError, InvalidGridError, Issue
from coalform.readonly import close_readonly, open_readonly
from coalform.seeding import derive_seed

__all__ = [
    "MISSION_COLUMNS",
    "MissionGrid",
    "MissionTrial",
    "export_missions",
    "load_mission_grid",
    "load_missions",
    "run_mission_grid",
]

PROFILE_DIR = Path(__file__).resolve().parent / "profiles"

MISSION_COLUMNS: tuple[str, ...] = (
    "key",
    "algorithm",
    "strategy",
    "robots",
    "percent_tasks",
    "service_types",
    "services_per_robot",
    "instance",
    "arrival_rate",
    "lifetime",
    "fail_rate",
    "rejoin_after",
    "horizon",
    "channel",
    "events",
    "reformations",
    "warm_reformations",
    "integrated_utility",
    "integrated_optimum",
    "percent_integrated_utility",
    "availability",
    "median_churn_ratio",
    "mean_event_bytes",
    "median_event_network_time_s",
    "all_valid",
    "status",
    "runtime_s",
    "records",
    "series",
)
"""The columns of the ``missions`` table (``records`` and ``series``: JSON text)."""


@dataclass(frozen=True)
class MissionTrial:
    """One mission of a grid."""

    algorithm: str
    strategy: str
    robots: int
    percent_tasks: float
    service_types: int
    services_per_robot: int
    instance: int
    arrival_rate: float
    lifetime: float
    fail_rate: float
    rejoin_after: float
    horizon: float
    channel: str
    base_seed: int

    @property
    def key(self) -> str:
        d = asdict(self)
        d.pop("base_seed")
        return json.dumps(d, sort_keys=True)

    @property
    def problem_seed(self) -> int:
        return derive_seed(
            self.base_seed,
            self.robots,
            self.percent_tasks,
            self.service_types,
            self.services_per_robot,
            self.instance,
        )

    @property
    def timeline_seed(self) -> int:
        return derive_seed(
            self.problem_seed,
            "timeline",
            self.arrival_rate,
            self.lifetime,
            self.fail_rate,
            self.rejoin_after,
            self.horizon,
        )


@dataclass(frozen=True)
class MissionGrid:
    """A validated mission grid (see the module docstring for the keys)."""

    name: str
    description: str
    base_seed: int
    instances: int
    robots: tuple[int, ...]
    percent_tasks: tuple[float, ...]
    compositions: tuple[tuple[int, int], ...]
    algorithms: tuple[str, ...]
    strategies: tuple[str, ...]
    arrival_rates: tuple[float, ...]
    lifetimes: tuple[float, ...]
    fail_rates: tuple[float, ...]
    rejoin_after: float
    horizon: float
    channels: tuple[str, ...]

    def trials(self) -> Iterator[MissionTrial]:
        """Every mission, in a fixed order."""
        for n in self.robots:
            for p in self.percent_tasks:
                for S, k in self.compositions:
                    for i in range(self.instances):
                        for lam in self.arrival_rates:
                            for life in self.lifetimes:
                                for f in self.fail_rates:
                                    for ch in self.channels:
                                        for a in self.algorithms:
                                            for st in self.strategies:
                                                yield MissionTrial(
                                                    a,
                                                    st,
                                                    n,
                                                    p,
                                                    S,
                                                    k,
                                                    i,
                                                    lam,
                                                    life,
                                                    f,
                                                    self.rejoin_after,
                                                    self.horizon,
                                                    ch,
                                                    self.base_seed,
                                                )


_LISTS = {
    "robots": int,
    "percent_tasks": float,
    "algorithms": str,
    "strategies": str,
    "arrival_rates": float,
    "lifetimes": float,
    "fail_rates": float,
    "channels": str,
}


def load_mission_grid(name_or_path: str | os.PathLike[str]) -> MissionGrid:
    """A mission grid from a TOML file or the built-in profile ``dynamic``; every issue is
    reported with the file and the field (:class:`~coalform.errors.InvalidGridError`)."""
    from coalform.algorithms.registry import available

    path = Path(name_or_path)
    if not path.is_file() and (PROFILE_DIR / f"{name_or_path}.toml").is_file():
        path = PROFILE_DIR / f"{name_or_path}.toml"
    source = str(path)
    try:
        doc = tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise InvalidGridError(
            [Issue("$", "not a file and not a built-in mission profile (dynamic)")], source=source
        ) from None
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise InvalidGridError([Issue("$", f"not a TOML file: {exc}")], source=source) from None
    issues: list[Issue] = []
    known = {
        "name", "description", "base_seed", "instances", "compositions", "rejoin_after",
        "horizon", *_LISTS,
    }  # fmt: skip
    for key in doc:
        if key not in known:
            issues.append(Issue(key, "unknown key"))
    values: dict[str, Any] = {}
    for key, kind in _LISTS.items():
        raw = doc.get(key)
        if not isinstance(raw, list) or not raw:
            issues.append(Issue(key, "must be a non-empty list"))
            continue
        ok = []
        for i, v in enumerate(raw):
            if kind is str and not isinstance(v, str):
                issues.append(Issue(f"{key}[{i}]", f"must be a string, got {v!r}"))
            elif kind is not str and (isinstance(v, bool) or not isinstance(v, int | float)):
                issues.append(Issue(f"{key}[{i}]", f"must be a number, got {v!r}"))
            elif kind is not str and not (float(v) >= 0 and float(v) < float("inf")):
                issues.append(Issue(f"{key}[{i}]", f"must be a finite number >= 0, got {v!r}"))
            else:
                ok.append(kind(v))
        values[key] = tuple(ok)
    for i, a in enumerate(values.get("algorithms", ())):
        if a not in available():
            issues.append(Issue(f"algorithms[{i}]", f"unknown algorithm {a!r}"))
    for i, s in enumerate(values.get("strategies", ())):
        if s not in ("warm", "restart"):
            issues.append(Issue(f"strategies[{i}]", f"must be warm or restart, got {s!r}"))
    for i, life in enumerate(values.get("lifetimes", ())):
        if life <= 0:
            issues.append(Issue(f"lifetimes[{i}]", "must be > 0"))
    comps = doc.get("compositions")
    pairs: list[tuple[int, int]] = []
    if not isinstance(comps, list) or not comps:
        issues.append(Issue("compositions", "must be a non-empty list of [S, k] pairs"))
    else:
        for i, c in enumerate(comps):
            if (
                not isinstance(c, list)
                or len(c) != 2
                or not all(isinstance(x, int) and not isinstance(x, bool) for x in c)
                or not 1 <= c[1] <= c[0] <= 1000
            ):
                issues.append(
                    Issue(f"compositions[{i}]", f"must be [S, k] with 1 <= k <= S, got {c!r}")
                )
            else:
                pairs.append((c[0], c[1]))
    scalars: dict[str, Any] = {}
    for key, default in (("base_seed", 0), ("instances", 1)):
        v = doc.get(key, default)
        if isinstance(v, bool) or not isinstance(v, int) or v < 0 or (key == "instances" and v < 1):
            issues.append(Issue(key, f"must be an integer >= {int(key == 'instances')}, got {v!r}"))
        scalars[key] = v
    seconds: tuple[tuple[str, float | None], ...] = (("rejoin_after", 20.0), ("horizon", None))
    for key, fallback in seconds:
        w = doc.get(key, fallback)
        if isinstance(w, bool) or not isinstance(w, int | float) or not 0 < float(w) < float("inf"):
            issues.append(Issue(key, f"must be a finite number of seconds > 0, got {w!r}"))
            w = 1.0
        scalars[key] = float(w)
    if issues:
        raise InvalidGridError(issues, source=source)
    return MissionGrid(
        name=str(doc.get("name", path.stem)),
        description=str(doc.get("description", "")),
        base_seed=scalars["base_seed"],
        instances=scalars["instances"],
        robots=values["robots"],
        percent_tasks=values["percent_tasks"],
        compositions=tuple(pairs),
        algorithms=values["algorithms"],
        strategies=values["strategies"],
        arrival_rates=values["arrival_rates"],
        lifetimes=values["lifetimes"],
        fail_rates=values["fail_rates"],
        rejoin_after=scalars["rejoin_after"],
        horizon=scalars["horizon"],
        channels=values["channels"],
    )


def _connect(db: str | os.PathLike[str]) -> sqlite3.Connection:
    con = sqlite3.connect(str(db))
    cols = ", ".join(f'"{c}"' + (" PRIMARY KEY" if c == "key" else "") for c in MISSION_COLUMNS)
    con.execute(f"CREATE TABLE IF NOT EXISTS missions ({cols})")
    return con


def run_one(trial: MissionTrial) -> dict[str, Any]:
    """Run one mission of a grid and return its ``missions`` row."""
    from coalform.dynamics.generate import generate_timeline
    from coalform.dynamics.mission import MissionNetwork, run_mission
    from coalform.problem.generate import generate

    problem = generate(
        trial.robots, trial.percent_tasks, trial.service_types, trial.services_per_robot,
        trial.problem_seed,
    )  # fmt: skip
    timeline = generate_timeline(
        problem,
        arrival_rate=trial.arrival_rate,
        lifetime=trial.lifetime,
        fail_rate=trial.fail_rate,
        rejoin_after=trial.rejoin_after,
        horizon=trial.horizon,
        rng=np.random.default_rng(trial.timeline_seed),
    )
    channel = None if trial.channel == "none" else trial.channel
    row = {k: v for k, v in asdict(trial).items() if k != "base_seed"}
    row.update({c: None for c in MISSION_COLUMNS if c not in row}, key=trial.key)
    from coalform.algorithms.registry import get

    algo_cls = get(trial.algorithm)
    if algo_cls().not_applicable(problem) is not None or (
        trial.strategy == "warm" and not algo_cls.supports_warm
    ):
        row["status"] = "not-applicable"  # the algorithm's own rule, or no warm start
        return row
    t0 = time.perf_counter()
    result = run_mission(
        problem,
        timeline,
        trial.algorithm,
        strategy=trial.strategy,  # type: ignore[arg-type]
        network=MissionNetwork(channel=channel),
        seed=trial.problem_seed,
    )
    elapsed = time.perf_counter() - t0
    s = result.summary()
    row.update(
        status="ok",
        events=s["event_count"],
        reformations=s["reformations"],
        warm_reformations=s["warm_reformations"],
        integrated_utility=s["integrated_utility"],
        integrated_optimum=s["integrated_optimum"],
        percent_integrated_utility=s["percent_integrated_utility"],
        availability=s["availability"],
        median_churn_ratio=s["median_churn_ratio"],
        mean_event_bytes=s["mean_event_bytes"],
        median_event_network_time_s=s["median_event_network_time_s"],
        all_valid=int(s["all_valid"]),
        runtime_s=elapsed,
        records=json.dumps([result.initial, *result.events]),
        series=json.dumps([list(p) for p in result.series]),
    )
    return row


def run_mission_grid(
    grid: MissionGrid,
    db: str | os.PathLike[str],
    *,
    workers: int = 1,
    progress: Callable[[int, int], None] | None = None,
) -> int:
    """Run every mission of ``grid`` not yet in ``db``; returns the number run."""
    con = _connect(db)
    done = {r[0] for r in con.execute("SELECT key FROM missions")}
    todo = [t for t in grid.trials() if t.key not in done]
    total = len(todo)

    def store(row: dict[str, Any]) -> None:
        names = ", ".join(f'"{c}"' for c in MISSION_COLUMNS)
        marks = ", ".join("?" for _ in MISSION_COLUMNS)
        con.execute(
            f"INSERT OR REPLACE INTO missions ({names}) VALUES ({marks})",
            [row[c] for c in MISSION_COLUMNS],
        )
        con.commit()

    try:
        if workers <= 1:
            for k, trial in enumerate(todo):
                store(run_one(trial))
                if progress is not None:
                    progress(k + 1, total)
        else:
            from concurrent.futures import ProcessPoolExecutor

            with ProcessPoolExecutor(workers) as pool:
                for k, row in enumerate(pool.map(run_one, todo)):
                    store(row)
                    if progress is not None:
                        progress(k + 1, total)
    finally:
        con.close()
    return total


def load_missions(db: str | os.PathLike[str]) -> Any:
    """The ``missions`` table of ``db`` as a pandas DataFrame (empty when there is none)."""
    import pandas as pd

    path = Path(db)
    if not path.is_file():
        return pd.DataFrame(columns=list(MISSION_COLUMNS))
    con = open_readonly(path, error=DatabaseError)
    try:
        have = con.execute(
            "SELECT name FROM sqlite_master WHERE type='table' AND name='missions'"
        ).fetchone()
        if have is None:
            return pd.DataFrame(columns=list(MISSION_COLUMNS))
        return pd.read_sql_query("SELECT * FROM missions", con)
    finally:
        close_readonly(con)


def export_missions(db: str | os.PathLike[str], path: str | os.PathLike[str]) -> int:
    """Write the ``missions`` table to CSV or Parquet (by suffix), without the JSON columns;
    returns the number of rows."""
    import io

    from coalform.output import write_output

    frame = load_missions(db).drop(columns=["records", "series"])
    if str(path).lower().endswith(".parquet"):
        buf = io.BytesIO()
        frame.to_parquet(buf, index=False)
        write_output(path, buf.getvalue())
    else:
        write_output(path, frame.to_csv(index=False))
    return len(frame)
