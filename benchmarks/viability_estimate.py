"""Estimate the total compute of the ``viability`` profile from a measured sample.

Runs the first ``--instances`` instances of every (algorithm, combination) cell of the
viability grid (the very same problems: seeds derive from the combination and instance index)
under a shorter per-trial cap, then extrapolates to 25 instances per cell. A trial that hits
the cap is known only to need between the cap and the profile's 10-minute limit, so the
estimate is a range: lower bound (capped trials cost the cap) and upper bound (they cost the
full 10 minutes, which is what the viability sweep will spend on them if they keep running).

    python benchmarks/viability_estimate.py --db /tmp/viability-sample.db --cap 30 --workers 2

The sample database is resumable like any other (rerun the same command).
"""

from __future__ import annotations

import argparse
import re
import sys
import tempfile
from pathlib import Path

from coalform.experiments.grid import profile_path
from coalform.experiments.grid_toml import load_grid
from coalform.experiments.runner import run_experiment
from coalform.experiments.store import ResultStore


def sample_grid(instances: int, cap: float, out_dir: Path, only: list[str] | None = None) -> Path:
    text = profile_path("viability").read_text()
    if only:
        blocks = re.findall(r'\[\[algorithms\]\]\nname = "([^"]+)"[^\[]*', text)
        for name in blocks:
            if name not in only:
                text = re.sub(rf'\[\[algorithms\]\]\nname = "{re.escape(name)}"[^\[]*', "", text)
    text = re.sub(r"^name = .*$", 'name = "viability-sample"', text, count=1, flags=re.M)
    text = re.sub(r"^instances = .*$", f"instances = {instances}", text, count=1, flags=re.M)
    text = re.sub(r"^time_limit = .*$", f"time_limit = {cap}", text, count=1, flags=re.M)
    path = out_dir / "viability-sample.toml"
    path.write_text(text)
    return path


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--db", type=Path, default=Path("viability-sample.db"))
    ap.add_argument("--instances", type=int, default=1)
    ap.add_argument("--cap", type=float, default=30.0, help="per-trial cap of the sample (s)")
    ap.add_argument("--workers", type=int, default=None)
    ap.add_argument("--no-run", action="store_true", help="only analyse the database")
    ap.add_argument("--only", nargs="*", help="sample only these algorithms")
    args = ap.parse_args()

    full = load_grid("viability")
    if not args.no_run:
        tmp = Path(tempfile.mkdtemp())
        grid = load_grid(sample_grid(args.instances, args.cap, tmp, args.only))
        run_experiment(grid, args.db, workers=args.workers, progress=sys.stderr.isatty())
    df = ResultStore(args.db).frame()
    limit = full.time_limit_s
    cells = ["algorithm", "robots", "percent_tasks", "service_types", "services_per_robot"]
    df["capped"] = df["status"] == "timeout"
    # trial cost = whole trial wall time (generation + optimum + algorithm in its child)
    df["low"] = df["trial_wall_s"]
    df["high"] = df["trial_wall_s"].where(~df["capped"], limit)
    per_cell = df.groupby(cells).agg(
        n=("key", "count"), low=("low", "mean"), high=("high", "mean"), capped=("capped", "mean")
    )
    per_cell["trials"] = full.instances
    per_cell["low_total"] = per_cell["low"] * per_cell["trials"]
    per_cell["high_total"] = per_cell["high"] * per_cell["trials"]
    by_algo = per_cell.groupby("algorithm").agg(
        cells=("n", "count"),
        capped_cells=("capped", lambda s: int((s > 0).sum())),
        low_h=("low_total", lambda s: s.sum() / 3600),
        high_h=("high_total", lambda s: s.sum() / 3600),
    )
    planned = {a: 0 for a in by_algo.index}
    for t in full.trials():
        planned[t.algorithm] = planned.get(t.algorithm, 0) + 1
    by_algo["viability_trials"] = [planned[a] for a in by_algo.index]
    sampled = per_cell.reset_index().groupby("algorithm")["n"].sum()
    by_algo["sampled_trials"] = sampled
    print(by_algo.round(2).to_string())
    lo, hi = by_algo["low_h"].sum(), by_algo["high_h"].sum()
    print(
        f"\nviability ({len(full.trials())} trials): total compute {lo:.1f} to {hi:.1f} core-hours"
        f" (sample: {len(df)} trials, cap {df['time_limit_s'].max():g} s; "
        f"{int(df['capped'].sum())} capped)"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
