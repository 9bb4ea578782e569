"""Algorithm-specific results (``RunResult.extras``) reach the outcome, the store and exports;
one row schema; old databases gain the new column on open."""

from __future__ import annotations

import json
import sqlite3
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from coalform.algorithms.base import Algorithm, RunResult, RunState
from coalform.allocation import Allocation
from coalform.experiments.grid_toml import load_grid
from coalform.experiments.runner import run_trial
from coalform.experiments.store import COLUMNS, PROVENANCE_COLUMNS, TRIAL_COLUMNS, ResultStore
from coalform.outcome import OUTCOME_FIELDS, RESULT_COLUMNS, Outcome, Status, json_extras
from coalform.pipeline import solve
from coalform.problem import generate


@dataclass(frozen=True)
class _EchoParams:
    payload: str = field(default="{}", metadata={"doc": "extras to return, as JSON text"})
    proven: bool | None = field(default=None, metadata={"doc": "RunResult.optimal_proven"})


class _EchoRun(RunState[_EchoParams]):
    def run(self) -> RunResult:
        extras = json.loads(self.params.payload)
        if extras.get("numpy"):
            extras["numpy"] = {"i": np.int64(4), "f": np.float32(0.5), "a": np.arange(3)}
        if extras.get("bad"):
            extras["bad"] = object()
        alloc = Allocation.empty(self.problem.n_robots)
        return RunResult(alloc, extras=extras, optimal_proven=self.params.proven)


class _Echo(Algorithm[_EchoParams]):
    name = "test-echo-extras"
    summary = "returns the extras it is given"
    source = "coalform"
    Params = _EchoParams
    State = _EchoRun


PROBLEM = generate(8, 50, 2, 1, seed=3)


def test_extras_reach_the_outcome_row_and_json() -> None:
    algo = _Echo(_EchoParams(payload='{"rounds_won": 3, "trace": [{"p": 1.5}]}'))
    out = solve(PROBLEM, algo, optimal_value=1.0)
    assert dict(out.extras) == {"rounds_won": 3, "trace": [{"p": 1.5}]}
    assert json.loads(out.to_row()["extras"]) == {"rounds_won": 3, "trace": [{"p": 1.5}]}
    assert out.to_json(PROBLEM)["extras"] == {"rounds_won": 3, "trace": [{"p": 1.5}]}
    assert json.loads(out.to_record()["extras"]) == dict(out.extras)


def test_numpy_values_become_plain_and_unserialisable_extras_are_an_error_row() -> None:
    out = solve(PROBLEM, _Echo(_EchoParams(payload='{"numpy": 1}')), optimal_value=1.0)
    assert out.extras["numpy"] == {"i": 4, "f": 0.5, "a": [0, 1, 2]}
    assert type(out.extras["numpy"]["i"]) is int
    bad = solve(PROBLEM, _Echo(_EchoParams(payload='{"bad": 1}')), optimal_value=1.0)
    assert bad.status is Status.ERROR and "not JSON-serialisable" in bad.message
    assert "extras['bad']" in bad.message


def test_json_extras_is_json_and_keeps_plain_values() -> None:
    doc = {"a": [1, 2.5, None, True, "x"], "b": {"c": (1, 2)}, "inf": float("-inf")}
    plain = json_extras(doc)
    assert plain == {"a": [1, 2.5, None, True, "x"], "b": {"c": [1, 2]}, "inf": "-inf"}
    assert json.loads(json.dumps(plain, allow_nan=False)) == plain


def test_optimal_proven_is_a_result_field_not_a_name_check() -> None:
    unproven = solve(PROBLEM, _Echo(_EchoParams(proven=False)), optimal_value=1.0)
    assert unproven.optimal_proven is False
    silent = solve(PROBLEM, _Echo(_EchoParams()), optimal_value=1.0)
    assert silent.optimal_proven is True
    still_unproven = solve(
        PROBLEM, _Echo(_EchoParams(proven=True)), optimal_value=1.0, optimal_proven=False
    )
    assert still_unproven.optimal_proven is False
    # an "extras" key of that name is only data now
    keyed = solve(PROBLEM, _Echo(_EchoParams(payload='{"optimal_proven": false}')), optimal_value=1)
    assert keyed.optimal_proven is True and keyed.extras["optimal_proven"] is False


@pytest.mark.parametrize("name", ["rachna", "sda-m"])
def test_trace_reaches_solve(name: str) -> None:
    problem = generate(10, 50, 2, 1, seed=1)
    out = solve(problem, name, params={"trace": "true"})
    assert out.status is Status.OK
    assert isinstance(out.extras["trace"], list) and out.extras["trace"]
    without = solve(problem, name)
    assert "trace" not in without.extras


def test_one_row_schema() -> None:
    row = Outcome("x", Status.OK, params={"a": 1}, bytes_by_kind={"bid": 3}).to_row()
    assert [k for k in row if not k.startswith(("param_", "bytes_"))] == list(OUTCOME_FIELDS)
    assert row["param_a"] == 1 and row["bytes_bid"] == 3
    names = [n for n, _ in COLUMNS]
    assert len(names) == len(set(names))
    for name, _ in RESULT_COLUMNS:
        assert name in names
    assert set(names) == {n for n, _ in TRIAL_COLUMNS + RESULT_COLUMNS + PROVENANCE_COLUMNS}


def test_run_trial_fills_every_column_but_the_coordinators() -> None:
    trial = next(t for t in load_grid("quick").trials() if t.algorithm == "service-flow")
    row = run_trial(trial)
    assert set(row) == {n for n, _ in COLUMNS} - {"version", "commit", "run_id"}
    assert json.loads(row["extras"])["dropped_tasks"] >= 0


def _stored(tmp_path: Path) -> ResultStore:
    trial = next(t for t in load_grid("quick").trials() if t.algorithm == "optimal")
    row = run_trial(trial)
    store = ResultStore(tmp_path / "r.db")
    assert store.record(row)
    return store


def test_store_frame_and_exports_carry_extras(tmp_path: Path) -> None:
    store = _stored(tmp_path)
    df = store.frame()
    extras = json.loads(df["extras"].iloc[0])
    assert extras["optimal_proven"] is True and "bound" in extras
    for suffix in ("csv", "parquet"):
        out = store.export(tmp_path / f"r.{suffix}")
        back = pd.read_csv(out) if suffix == "csv" else pd.read_parquet(out)
        assert json.loads(back["extras"].iloc[0]) == extras
    store.close()


def test_an_old_database_gains_the_extras_column_on_open(tmp_path: Path) -> None:
    store = _stored(tmp_path)
    store.close()
    db = sqlite3.connect(tmp_path / "r.db")
    db.execute('ALTER TABLE trials DROP COLUMN "extras"')  # as created before the column
    db.commit()
    db.close()
    with ResultStore(tmp_path / "r.db") as reopened:
        df = reopened.frame()
        assert len(df) == 1 and df["extras"].isna().all()
        cols = {r[1] for r in reopened._db.execute("PRAGMA table_info(trials)")}
        assert "extras" in cols
        row = df.iloc[0].to_dict()
        row.update(key="another", extras='{"x": 1}')
        assert reopened.record(row)
        assert json.loads(reopened.frame()["extras"].iloc[1]) == {"x": 1}


def test_a_grid_parameter_trace_reaches_the_row(tmp_path: Path) -> None:
    grid = tmp_path / "g.toml"
    grid.write_text(
        'name = "t"\nrobots = [8]\npercent_tasks = [50]\ncompositions = [[2, 1]]\n'
        'time_limit = "30s"\n[[algorithms]]\nname = "sda-m"\nparams = { trace = true }\n'
    )
    row = run_trial(load_grid(grid).trials()[0])
    assert row["status"] == "ok"
    trace = json.loads(row["extras"])["trace"]
    assert isinstance(trace, list) and trace and "price" in trace[0]
