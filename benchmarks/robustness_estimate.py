"""Estimate the wall time of the ``robustness`` profile from a measured sample.

Runs the first ``--instances`` instances of every cell of the profile (algorithm x composition
x topology x channel x failures; the very same problems and network draws: seeds derive from
the combination, the instance index and the conditions) under a per-trial cap ``--cap``, then
extrapolates each cell's mean trial wall time (generation, optimum, the crash trials' lossless
reference run and the algorithm's child process) to the profile's instances and divides by the
workers (perfect packing: a lower bound on the wall time for that load).

For every candidate per-trial limit ``L`` of ``--limits`` (each at most the cap) it also says
what the profile would cost under that limit: a sampled trial that took longer than ``L`` would
have been a timeout costing ``L`` (plus its fixed cost: generation, optimum, reference run).
A trial that hit the cap is known only to need at least the cap. Say the load when quoting it.

    python benchmarks/robustness_estimate.py --db /tmp/robustness-sample.db --instances 1 \\
        --cap 15s --workers 2 --limits 5 10 15

The sample database is resumable like any other (rerun the same command; a larger
``--instances`` extends it).

On a loaded machine wall times say little about an idle one: the CPU projection uses
``trial_cpu_s`` (a timeout charged its limit), and ``--rerun-slow CAP`` reruns every sampled
trial past its profile limit alone (one process) under ``CAP``, so that a trial that timed out
only because of the load is charged what it needs and one that does not finish its limit
(an *idle projection*).

Measured on 8658fbf (December 2026), load average falling from 4 to 1 on 2 cores during the
run (another 2-worker experiment ending)::

    python benchmarks/robustness_estimate.py --db sample.db --instances 1 --cap 20s \
        --workers 2 --limits 10 --rerun-slow 30

300 trials in 8 min 15 s (641 s of worker wall time, 448 CPU-s): under the profile's own limits
1.61 core-hours, 0.81 h on 2 workers at that load; CPU projection 1.13 core-hours, 0.57 h on 2
idle cores. The 6 trials past their limit (RACHNA_dt under crashes) rerun alone: 5 still
running at 30 s, one finishing in 20 s. On 248bcb9 at load 5-6: 954 s of worker wall time
(1.33 h projected), GRAPE on geometric:0.1 timing out only because of the load (5.5-7.0 CPU-s
rerun alone). Before (5a97d11, 10 s limit, load 8-12): 5.7 core-hours, 2.9 h.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import re
import sys
import tempfile
from pathlib import Path

import numpy as np
import pandas as pd

from coalform.experiments.grid import parse_duration, profile_path
from coalform.experiments.grid_toml import load_grid
from coalform.experiments.runner import run_experiment, run_trial
from coalform.experiments.store import ResultStore

CELL = [
    "algorithm",
    "service_types",
    "services_per_robot",
    "topology",
    "channel",
    "failures",
]


def sample_grid(profile: str, instances: int, cap: str, out_dir: Path) -> Path:
    """The profile with fewer instances and the top-level limit replaced by ``cap``."""
    text = profile_path(profile).read_text()
    text = re.sub(r"^name = .*$", f'name = "{profile}-sample"', text, count=1, flags=re.M)
    text = re.sub(r"^instances = .*$", f"instances = {instances}", text, count=1, flags=re.M)
    text = re.sub(r"^time_limit = .*$", f'time_limit = "{cap}"', text, count=1, flags=re.M)
    path = out_dir / f"{profile}-sample.toml"
    path.write_text(text)
    return path


def _inherited(frame: pd.DataFrame) -> pd.Series:
    """Crash trials that reported their lossless reference's limit without running (the
    coordinator gave them that trial's timeout): they cost their own short wall time."""
    msg = frame["message"].fillna("").astype(str)
    rt = pd.to_numeric(frame["runtime_s"], errors="coerce").fillna(0.0)
    return msg.str.startswith("lossless reference run:") & (frame["trial_wall_s"] < rt)


def profile_limits(profile: str, frame: pd.DataFrame) -> pd.Series:
    """Each sampled trial's limit in the profile itself (its algorithm's, else the top-level)."""
    by_label = {t.algorithm: t.time_limit_s for t in load_grid(profile).trials()}
    return frame["algorithm"].map(by_label).astype(float)


def trial_cost(
    frame: pd.DataFrame, limit: float | pd.Series | None, *, cpu: bool = False
) -> pd.Series:
    """Each sampled trial's cost in seconds, had it run under ``limit`` seconds (None: as
    measured).

    ``cpu=False``: wall time (``trial_wall_s``), which grows with the load; the algorithm's own
    time is ``runtime_s`` (a timeout's is its elapsed time) and what the trial spends besides it
    (generation, optimum, reference run, process start) is kept. ``cpu=True``: CPU seconds
    (``trial_cpu_s``), what the trial would take on an idle core, except that a timeout is
    charged at least its limit (on an idle core it runs until the limit too).
    """
    wall = frame["trial_wall_s"].astype(float)
    rt = pd.to_numeric(frame["runtime_s"], errors="coerce").fillna(0.0).astype(float)
    inherited = _inherited(frame)
    if cpu:
        used = pd.to_numeric(frame["trial_cpu_s"], errors="coerce").astype(float)
        used = used.fillna(wall)
        own_limit = frame["time_limit_s"].astype(float)
        if limit is not None:
            own_limit = np.minimum(own_limit, limit)
            used = np.minimum(used, limit + (wall - rt).clip(lower=0.0))
        timeout = (frame["status"] == "timeout") & ~inherited
        if limit is not None:
            timeout |= (rt > limit) & ~inherited
        return used.where(~timeout, np.maximum(used, own_limit))
    if limit is None:
        return wall
    fixed = (wall - rt).clip(lower=0.0)
    return (fixed + np.minimum(rt, limit)).where(~inherited, wall)


def estimate(
    profile: str,
    frame: pd.DataFrame,
    workers: int,
    limit: float | pd.Series | None,
    *,
    cpu: bool = False,
) -> tuple[pd.DataFrame, pd.DataFrame, float]:
    """Per-cell and per-algorithm core-hours of the full profile, and its wall hours."""
    full = load_grid(profile)
    keys = [tuple(getattr(t, f) for f in CELL) for t in full.trials()]
    planned = pd.Series(1, index=pd.MultiIndex.from_tuples(keys, names=CELL))
    planned = planned.groupby(level=CELL).sum()
    df = frame.assign(cost=trial_cost(frame, limit, cpu=cpu))
    df["slow"] = (df["status"] == "timeout") | (
        limit is not None and (pd.to_numeric(df["runtime_s"], errors="coerce") > limit)
    )
    per = df.groupby(CELL).agg(
        sampled=("key", "count"),
        wall=("cost", "mean"),
        timeouts=("slow", "mean"),
    )
    per = per.reindex(planned.index)
    if per["sampled"].isna().any():
        missing = per.index[per["sampled"].isna()].tolist()
        raise SystemExit(f"cells without a sampled trial: {missing[:5]} ...")
    per["trials"] = planned
    per["core_s"] = per["wall"] * planned
    by = per.groupby(["algorithm", "service_types"]).agg(
        cells=("sampled", "count"),
        trials=("trials", "sum"),
        timeout_share=("timeouts", "mean"),
        core_h=("core_s", lambda s: s.sum() / 3600),
    )
    return per, by, float(by["core_h"].sum()) / workers


def _instances(profile: str) -> int:
    return load_grid(profile).instances


def idle_projection(
    profile: str, frame: pd.DataFrame, own: pd.Series, cap: float
) -> tuple[float, int]:
    """CPU seconds of the sample on an idle core, and how many of its trials do not finish
    within their limit there: each trial past its limit (not one that inherited its
    reference's timeout) rerun alone under ``cap`` costs its CPU if it then finishes within
    its limit, else its limit; every other trial its ``trial_cpu_s``. Divide by the sampled
    instances and multiply by the profile's for the full profile."""
    by_key = {t.key: t for t in load_grid(profile).trials()}
    rt = pd.to_numeric(frame["runtime_s"], errors="coerce").fillna(0.0).astype(float)
    slow = ((frame["status"] == "timeout") | (rt > own)) & ~_inherited(frame)
    cost = pd.to_numeric(frame["trial_cpu_s"], errors="coerce").fillna(frame["trial_wall_s"])
    late = 0
    for idx in frame.index[slow]:
        trial = by_key[frame.at[idx, "key"]]
        row = run_trial(dataclasses.replace(trial, time_limit_s=cap))
        limit = float(own[idx])
        ran = float(row.get("runtime_s") or 0.0)
        if row["status"] != "timeout" and ran <= limit:
            cost[idx] = float(row["trial_cpu_s"])
        else:
            late += 1
            cost[idx] = limit + max(0.0, float(row["trial_cpu_s"]) - ran)
        print(f"  {row['status']:8s} {row['trial_cpu_s']:6.1f} CPU-s  {trial.key}", flush=True)
    n_sampled = max(1, int(frame["instance"].nunique()))
    return float(cost.sum()) / n_sampled, late


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--profile", default="robustness")
    ap.add_argument("--db", type=Path, default=Path("robustness-sample.db"))
    ap.add_argument("--instances", type=int, default=1)
    ap.add_argument("--cap", default="15s", help="per-trial limit of the sample")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--limits", type=float, nargs="*", default=[], help="candidate limits (s)")
    ap.add_argument("--no-run", action="store_true", help="only analyse the database")
    ap.add_argument(
        "--rerun-slow",
        default=None,
        help="rerun the trials past their profile limit alone under this cap (idle projection)",
    )
    args = ap.parse_args()
    cap = parse_duration(args.cap)
    if not args.no_run:
        grid = load_grid(
            sample_grid(args.profile, args.instances, args.cap, Path(tempfile.mkdtemp()))
        )
        run_experiment(grid, args.db, workers=args.workers, progress=sys.stderr.isatty())
    frame = ResultStore(args.db).frame()
    profile_limit = load_grid(args.profile).time_limit_s
    print(f"sample: {len(frame)} trials, cap {cap:g} s; the profile's limit {profile_limit:g} s")
    own = profile_limits(args.profile, frame)
    if (own > frame["time_limit_s"].astype(float)).any():
        print("some of the profile's limits exceed the sample's cap: estimates are lower bounds")
    per, by, wall_h = estimate(args.profile, frame, args.workers, None)
    print(by.round(3).to_string())
    print(
        f"\nas sampled (timeouts at the {cap:g} s cap): {int(by['trials'].sum())} trials, "
        f"{by['core_h'].sum():.2f} core-hours, about {wall_h:.2f} h on {args.workers} workers"
    )
    top = per.sort_values("core_s", ascending=False).head(8)
    print("\ncells that dominate (core-hours of the full profile):")
    print(
        (top[["trials", "wall", "timeouts", "core_s"]].assign(core_s=top.core_s / 3600))
        .rename(columns={"core_s": "core_h"})
        .round(3)
        .to_string()
    )
    for limit in args.limits:
        if limit > cap:
            print(f"\nlimit {limit:g} s > cap {cap:g} s: a lower bound only")
        _, by_l, wall_l = estimate(args.profile, frame, args.workers, min(limit, cap))
        print(
            f"limit {limit:g} s: {by_l['core_h'].sum():.2f} core-hours, about {wall_l:.2f} h on "
            f"{args.workers} workers"
        )
    _, by_p, wall_p = estimate(args.profile, frame, args.workers, own)
    print(
        f"the profile's own limits: {by_p['core_h'].sum():.2f} core-hours, about {wall_p:.2f} h"
        f" on {args.workers} workers"
    )
    if frame["trial_cpu_s"].notna().any():
        per_c, by_c, wall_c = estimate(args.profile, frame, args.workers, own, cpu=True)
        print(
            f"\nCPU under the profile's limits (trial_cpu_s; a timeout charged its limit): "
            f"{by_c['core_h'].sum():.2f} core-hours, about {wall_c:.2f} h on {args.workers} "
            "idle cores"
        )
        print(by_c.round(3).to_string())
        top_c = per_c.sort_values("core_s", ascending=False).head(8)
        print("\ncells that dominate (CPU core-hours of the full profile):")
        print(
            (top_c[["trials", "wall", "timeouts", "core_s"]].assign(core_s=top_c.core_s / 3600))
            .rename(columns={"wall": "cpu", "core_s": "core_h"})
            .round(3)
            .to_string()
        )
    if args.rerun_slow:
        idle, finished_late = idle_projection(
            args.profile, frame, own, parse_duration(args.rerun_slow)
        )
        print(
            f"\nidle projection (slow trials rerun alone under {args.rerun_slow}; "
            f"{finished_late} do not finish within their limit): "
            f"{idle * _instances(args.profile) / 3600:.2f} core-hours, about "
            f"{idle * _instances(args.profile) / 3600 / args.workers:.2f} h on {args.workers} "
            "workers"
        )
    print(f"\nload average now: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
