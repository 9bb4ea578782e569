"""What makes the ``robustness`` profile affordable without changing what it measures: GRAPE's
silence watch on multi-hop networks (outcomes pinned before it was made fast), and the crash
window's lossless reference run computed once per algorithm, instance and topology."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

import pytest

from coalform.pipeline import solve
from coalform.problem import generate
from coalform.testing import outcome_key

PINS = Path(__file__).parent / "data" / "grape_fault_pins.json"
"""GRAPE outcomes (rows without timings, allocation) on multi-hop networks under loss, delay,
crashes, rejoins and mobility, recorded at commit 5a97d11, before the silence watch used a
link-indexed scratch instead of ``np.unique``/``np.isin`` per round. Re-digested (issue 23)
when the row gained ``radio_bytes`` and ``param_transport``: every other field, the allocation
and ``network_time_s`` checked equal to the outcomes the pinned digests were made from."""


def _digest(out: Any) -> str:
    return hashlib.sha256(
        json.dumps(outcome_key(out), sort_keys=True, default=str).encode()
    ).hexdigest()


@pytest.mark.parametrize(
    "case",
    json.loads(PINS.read_text()),
    ids=lambda c: (
        f"{c['algorithm']}-{c['topology']}-{c['channel']}-{c['failures']}-{c['mobility']}"
    ),
)
def test_grape_on_multi_hop_networks_reproduces_the_pinned_outcomes(case: dict[str, Any]) -> None:
    p = generate(case["robots"], case["percent_tasks"], case["S"], case["k"], seed=case["seed"])
    out = solve(
        p,
        case["algorithm"],
        seed=case["seed"],
        topology=case["topology"],
        channel=case["channel"],
        failures=case["failures"],
        mobility=case["mobility"],
        network_seed=case["seed"] + 1,
    )
    assert (out.status.value, out.rounds) == (case["status"], case["rounds"])
    assert _digest(out) == case["digest"]


# ---------------------------------------------------------------- the crash window's reference
GRID = [
    'name = "ref"',
    "robots = [24]",
    "percent_tasks = [25]",
    "compositions = [[1, 1], [3, 2]]",
    "instances = 2",
    'time_limit = "1min"',
    'topology = ["complete", "ring"]',
    'channel = ["none", "loss=0.1"]',
    'failures = ["none", "crash=0.2"]',
    "[[algorithms]]",
    'name = "grape"',
    "[[algorithms]]",
    'name = "sda-m"',
    "[[algorithms]]",
    'name = "service-flow"',
    "[[rules]]",
    'algorithms = ["grape"]',
    "require = { service_types = 1 }",
    'reason = "one service type"',
]

VOLATILE = {
    "trial_wall_s",
    "trial_cpu_s",
    "finished_at",
    "worker",
    "run_id",
    "generate_s",
    "optimum_s",
}
"""Row fields that are timings or provenance, not results."""


def _grid(*replace: tuple[str, str]) -> Any:
    from coalform.experiments.grid_toml import parse_grid

    lines = list(GRID)
    for old, new in replace:
        lines = [new if line == old else line for line in lines]
    return parse_grid("\n".join(lines), source="inline", base_dir=Path("."))


def _result(row: dict[str, Any]) -> dict[str, Any]:
    from coalform.testing import TIMING_COLUMNS

    return {k: v for k, v in row.items() if k not in VOLATILE and k not in TIMING_COLUMNS}


def test_a_crash_trials_reference_is_the_algorithms_lossless_trial() -> None:
    trials = _grid().trials()
    by_key = {t.key: t for t in trials}
    crash = [t for t in trials if t.failures != "none"]
    assert crash and all(t.needs_reference for t in crash)
    for t in crash:
        ref = t.reference()
        assert ref is not None and ref.key in by_key  # the very trial the grid runs
        assert by_key[ref.key] == ref and by_key[ref.key].spec_hash == ref.spec_hash
    # one reference per algorithm, instance and topology, whatever the loss level
    refs = {(t.algorithm, t.service_types, t.instance, t.topology): t.reference() for t in crash}
    assert len({r.key for r in refs.values() if r is not None}) == len(refs)
    # trials that need none: no reference, and their spec hash does not carry the seed
    for t in trials:
        if t.failures == "none":
            assert t.reference() is None and not t.needs_reference
    explicit = _grid(('failures = ["none", "crash=0.2"]', 'failures = ["crash=0.2,at=0-3"]'))
    assert all(t.reference() is None for t in explicit.trials())


def test_the_reused_reference_equals_a_fresh_one() -> None:
    """The rounds a crash trial is given (its reference trial's recorded row) and the run it
    makes itself (per-process cache cleared) give the very same row; the reference's rounds
    are that trial's recorded rounds."""
    from coalform.experiments import runner

    trials = _grid().trials()
    for t in [t for t in trials if t.failures != "none" and t.channel != "none"][::3]:
        ref = t.reference()
        assert ref is not None
        ref_row = runner.run_trial(ref)
        given = runner.reference_of(ref_row)
        assert given == ref_row["rounds"]
        runner._REFERENCES.clear()
        fresh = runner.run_trial(t)
        assert list(runner._REFERENCES.values()) == [ref_row["rounds"]]
        runner._REFERENCES.clear()
        reused = runner.run_trial(t, given)
        assert not runner._REFERENCES  # given: no run made
        assert _result(fresh) == _result(reused)
        assert fresh["status"] == "ok" or fresh["status"] == "no_assignment"


def test_a_reference_that_hit_its_limit_makes_the_crash_trial_report_it() -> None:
    from coalform.experiments.runner import reference_of
    from coalform.outcome import Status

    p = generate(24, 25, 3, 2, seed=1)
    timed_out = reference_of(
        {"algorithm": "sda-m", "status": "timeout", "message": "time limit 1 s", "runtime_s": 1.0}
    )
    assert reference_of({"status": "error", "rounds": 0, "message": "boom"}) is None
    out = solve(p, "sda-m", seed=3, failures="crash=0.2", lossless_rounds=timed_out)
    assert out.status is Status.TIMEOUT and out.runtime_s == 1.0
    assert out.message == "lossless reference run: time limit 1 s"
    assert (out.failures, out.seed, out.rounds) == ("crash=0.2", 3, 0)
    # rounds given: the run uses them and makes no reference run of its own
    ran = solve(p, "sda-m", seed=3, failures="crash=0.2", lossless_rounds=40)
    made = solve(p, "sda-m", seed=3, failures="crash=0.2", lossless_seed=9)
    lossless = solve(p, "sda-m", seed=9)
    again = solve(p, "sda-m", seed=3, failures="crash=0.2", lossless_rounds=lossless.rounds)
    assert outcome_key(made) == outcome_key(again)
    assert ran.status in (Status.OK, Status.NO_ASSIGNMENT)


def test_results_are_identical_whatever_the_workers_and_whether_the_reference_is_in_the_grid(
    tmp_path: Path,
) -> None:
    """One worker, two workers, and a grid without the lossless trials (every crash trial makes
    its reference itself) record the very same rows for the crash trials."""
    import pandas as pd

    from coalform.experiments.runner import run_experiment
    from coalform.experiments.store import ResultStore

    def rows(grid: Any, db: Path, workers: int) -> dict[str, dict[str, Any]]:
        run_experiment(grid, db, workers=workers, progress=False)
        frame = ResultStore(db).frame()
        out = {}
        for rec in frame.to_dict("records"):
            rec = {
                k: (None if not isinstance(v, list | dict) and pd.isna(v) else v)
                for k, v in rec.items()
            }
            out[rec["key"]] = _result(rec)
        return out

    full = _grid()
    one = rows(full, tmp_path / "one.db", 1)
    two = rows(full, tmp_path / "two.db", 2)
    assert one == two and len(one) == len(full.trials())
    crash_only = _grid(
        ('channel = ["none", "loss=0.1"]', 'channel = ["loss=0.1"]'),
        ('failures = ["none", "crash=0.2"]', 'failures = ["crash=0.2"]'),
    )
    alone = rows(crash_only, tmp_path / "alone.db", 2)
    assert alone and all(one[k] == {**v, "grid": one[k]["grid"]} for k, v in alone.items())


def test_the_coordinator_hands_each_crash_trial_its_references_row(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """A crash trial is submitted only after its lossless trial finished, with that trial's
    rounds (or its timeout); trials that need none go ahead meanwhile."""
    import concurrent.futures as cf

    from coalform.experiments import runner
    from coalform.outcome import Outcome, Status

    trials = _grid().trials()
    finished: set[str] = set()
    seen: list[tuple[str, Any]] = []

    def fake_run_trial(trial: Any, reference: Any = None) -> dict[str, Any]:
        ref = trial.reference()
        if ref is not None:
            assert ref.key in finished  # submitted after its reference's row arrived
        seen.append((trial.key, reference))
        lossless = trial.reference() is None and trial.channel == "none"
        timed_out = lossless and trial.algorithm == "sda-m" and trial.instance == 1
        row = {"key": trial.key, "algorithm": trial.algorithm, "message": "limit"}
        if timed_out:
            row.update(status="timeout", rounds=0, runtime_s=60.0)
        else:
            row.update(status="ok", rounds=len(trial.key), runtime_s=0.1)
        finished.add(trial.key)
        return row

    monkeypatch.setattr(runner, "run_trial", fake_run_trial)
    pool = cf.ThreadPoolExecutor(max_workers=1)
    rows = [row for _, row, _ in runner._drive(pool, lambda: pool, trials, 2, 0, {})]
    assert len(rows) == len(trials) and len(seen) == len(trials)
    by_key = {t.key: t for t in trials}
    for key, given in seen:
        ref = by_key[key].reference()
        if ref is None:
            assert given is None
        elif ref.algorithm == "sda-m" and ref.instance == 1:
            assert isinstance(given, Outcome) and given.status is Status.TIMEOUT
            assert given.runtime_s == 60.0
        else:
            assert given == len(ref.key)
    # a crash trial waiting for its reference does not hold up the trials behind it that need
    # none: they ran ahead of it (the grid order, crash trials right after their lossless one,
    # is not the order of submission)
    order = [key for key, _ in seen]
    assert sorted(order) == sorted(t.key for t in trials) and order != [t.key for t in trials]
