"""Estimate the wall time of the ``reproduction`` profile from a measured sample.

Runs the first ``--instances`` instances of every (algorithm, combination) cell of the profile
(the very same problems: seeds derive from the combination and the instance index) under the
profile's own limits (SDA_SCO 60 s) or a shorter ``--cap`` for the others, then extrapolates
each cell's mean trial wall time (generation, optimum and the algorithm's child process) to the
profile's 25 instances and divides by the workers (perfect packing: a lower bound on the wall
time for that load). Say the load when quoting it: a trial that times out costs its limit
whatever the load, every other trial scales with it.

    python benchmarks/reproduction_estimate.py --db /tmp/repro-sample.db --instances 3 --workers 2

The sample database is resumable like any other (rerun the same command; a larger
``--instances`` extends it).
"""

from __future__ import annotations

import argparse
import re
import sys
import tempfile
from pathlib import Path

import pandas as pd

from coalform.experiments.grid import profile_path
from coalform.experiments.grid_toml import load_grid
from coalform.experiments.runner import run_experiment
from coalform.experiments.store import ResultStore

CELL = ["algorithm", "robots", "percent_tasks", "service_types", "services_per_robot"]


def sample_grid(profile: str, instances: int, cap: str, out_dir: Path) -> Path:
    """The profile with fewer instances and a shorter top-level limit (per-algorithm limits,
    e.g. SDA_SCO's 60 s, are kept)."""
    text = profile_path(profile).read_text()
    text = re.sub(r"^name = .*$", f'name = "{profile}-sample"', text, count=1, flags=re.M)
    text = re.sub(r"^instances = .*$", f"instances = {instances}", text, count=1, flags=re.M)
    text = re.sub(r"^time_limit = .*$", f'time_limit = "{cap}"', text, count=1, flags=re.M)
    path = out_dir / f"{profile}-sample.toml"
    path.write_text(text)
    return path


def estimate(profile: str, frame: pd.DataFrame, workers: int) -> tuple[pd.DataFrame, float]:
    """Per-algorithm core-hours for the full profile, and the total wall hours on ``workers``."""
    full = load_grid(profile)
    keys = [tuple(getattr(t, f) for f in CELL) for t in full.trials()]
    planned = pd.Series(1, index=pd.MultiIndex.from_tuples(keys, names=CELL))
    planned = planned.groupby(level=CELL).sum()
    per = frame.groupby(CELL).agg(
        sampled=("key", "count"),
        wall=("trial_wall_s", "mean"),
        timeouts=("status", lambda s: float((s == "timeout").mean())),
    )
    per = per.reindex(planned.index)
    if per["sampled"].isna().any():
        missing = per.index[per["sampled"].isna()].tolist()
        raise SystemExit(f"cells without a sampled trial: {missing[:5]} ...")
    per["core_s"] = per["wall"] * planned
    by = per.groupby("algorithm").agg(
        cells=("sampled", "count"),
        sampled=("sampled", "sum"),
        timeout_share=("timeouts", "mean"),
        core_h=("core_s", lambda s: s.sum() / 3600),
    )
    by["trials"] = planned.groupby("algorithm").sum()
    return by, float(by["core_h"].sum()) / workers


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--profile", default="reproduction")
    ap.add_argument("--db", type=Path, default=Path("reproduction-sample.db"))
    ap.add_argument("--instances", type=int, default=1)
    ap.add_argument("--cap", default="120s", help="top-level per-trial limit of the sample")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--no-run", action="store_true", help="only analyse the database")
    args = ap.parse_args()
    if not args.no_run:
        grid = load_grid(
            sample_grid(args.profile, args.instances, args.cap, Path(tempfile.mkdtemp()))
        )
        run_experiment(grid, args.db, workers=args.workers, progress=sys.stderr.isatty())
    by, wall_h = estimate(args.profile, ResultStore(args.db).frame(), args.workers)
    print(by.round(3).to_string())
    print(
        f"\n{args.profile}: {int(by['trials'].sum())} trials, {by['core_h'].sum():.2f} core-hours,"
        f" about {wall_h:.2f} h on {args.workers} workers at the sample's load"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
