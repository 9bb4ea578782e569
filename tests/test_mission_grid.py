"""Grids of dynamic missions through the one experiment harness: ``coalform experiment run`` on
a grid with timeline keys, resumed after an interruption, its status, export and report; the
grid's validation; a database holding static trials and missions side by side."""

from __future__ import annotations

import json
import re
import sqlite3
from pathlib import Path

import pandas as pd
import pytest
from typer.testing import CliRunner

from coalform.cli import app
from coalform.errors import InvalidGridError
from coalform.experiments.grid_toml import load_grid, parse_grid
from coalform.experiments.runner import run_experiment
from coalform.seeding import derive_seed

runner = CliRunner()

GRID = """
name = "tiny-missions"
base_seed = 1
instances = 1
robots = [20]
percent_tasks = [10]
compositions = [[3, 2], [1, 1]]
strategy = ["warm", "restart"]
arrival_rate = 0.2
lifetime = 20.0
fail_rate = 0.01
rejoin_after = 5.0
horizon = 8.0
time_limit = "2min"

[[algorithms]]
name = "service-flow"

[[algorithms]]
name = "grape"
"""


def _grid(tmp_path: Path, text: str = GRID, name: str = "g.toml") -> Path:
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    return path


def test_mission_keys_and_seeds_are_stable() -> None:
    g = parse_grid(GRID, source="inline", base_dir=Path("."))
    assert g.trials() == [] and g.mission is not None
    missions = g.missions()
    assert g.planned() == missions and g.count_trials() == (8, True)
    m = missions[0]
    # the key names every dimension; the default network and no parameters add nothing
    assert json.loads(m.key) == {
        "algorithm": "service-flow", "strategy": "warm", "robots": 20, "percent_tasks": 10.0,
        "service_types": 3, "services_per_robot": 2, "instance": 0, "arrival_rate": 0.2,
        "lifetime": 20.0, "fail_rate": 0.01, "rejoin_after": 5.0, "horizon": 8.0,
        "channel": "none",
    }  # fmt: skip
    assert m.problem_seed == derive_seed(1, 20, 10, 3, 2, 0)
    assert m.timeline_seed == derive_seed(m.problem_seed, "timeline", 0.2, 20.0, 0.01, 5.0, 8.0)
    # every algorithm and strategy plays the same mission
    assert len({(t.problem_seed, t.timeline_seed) for t in missions if t.service_types == 3}) == 1
    lossy = parse_grid('channel = "loss=0.1"\n' + GRID, source="x", base_dir=Path("."))
    assert json.loads(lossy.missions()[0].key)["channel"] == "loss=0.1"
    assert lossy.missions()[0].spec_hash != m.spec_hash


def test_the_dynamic_profile_is_a_mission_grid() -> None:
    g = load_grid("dynamic")
    ms = g.missions()
    assert g.mission is not None and len(ms) == 240 and len({m.key for m in ms}) == 240
    assert {m.strategy for m in ms} == {"warm", "restart"}
    assert {m.arrival_rate for m in ms} == {0.05, 0.1, 0.2}


def test_bad_mission_keys_exit_2_with_the_file_key_and_reason(tmp_path: Path) -> None:
    bad = (
        GRID.replace('strategy = ["warm", "restart"]', 'strategy = ["warm", "hot"]')
        .replace("horizon = 8.0", "horizon = -1")
        .replace("arrival_rate = 0.2", "arrival_rate = [0.2, 0.2]")
        .replace("lifetime = 20.0", 'lifetime = "long"')
    ).replace('time_limit = "2min"', 'time_limit = "2min"\noptimum_time_limit = 5')
    path = _grid(tmp_path, bad, "bad.toml")
    db = tmp_path / "m.db"
    result = runner.invoke(app, ["experiment", "run", str(path), "--db", str(db)])
    assert result.exit_code == 2
    text = result.output
    assert str(path) in text and "Traceback" not in text
    for line in (
        "strategy[1]: must be one of warm, restart, got 'hot'",
        "horizon: must be a finite number of seconds > 0, got -1",
        "arrival_rate[1]: duplicate value 0.2",
        "lifetime: must be a number, got 'long'",
        "optimum_time_limit: not used by a grid of dynamic missions",
    ):
        assert line in text, text
    assert not db.exists()  # refused before anything is written
    # a mission key without the others: the missing ones named
    partial = GRID.replace("horizon = 8.0\n", "").replace("lifetime = 20.0\n", "")
    with pytest.raises(InvalidGridError) as info:
        parse_grid(partial, source="p.toml", base_dir=tmp_path)
    assert {i.path for i in info.value.issues} == {"horizon", "lifetime"}
    # past a double's range, NaN, an empty list: refused, not a crash
    odd = GRID.replace("arrival_rate = 0.2", f"arrival_rate = {10**400}")
    odd = odd.replace("rejoin_after = 5.0", "rejoin_after = nan").replace(
        'strategy = ["warm", "restart"]', "strategy = []"
    )
    with pytest.raises(InvalidGridError) as info:
        parse_grid(odd, source="o.toml", base_dir=tmp_path)
    assert {i.path for i in info.value.issues} == {"arrival_rate", "rejoin_after", "strategy"}


@pytest.mark.timeout(300)
def test_a_mission_grid_runs_resumes_exports_and_reports(tmp_path: Path) -> None:
    path = _grid(tmp_path)
    db = tmp_path / "m.db"
    grid = load_grid(path)

    class Stop(Exception):
        pass

    def stop(row: dict[str, object]) -> None:
        raise Stop  # an interruption after the first recorded mission

    with pytest.raises(Stop):
        run_experiment(grid, db, workers=1, progress=False, on_result=stop)
    con = sqlite3.connect(db)
    first = con.execute("SELECT key, integrated_utility, records FROM missions").fetchall()
    con.close()
    assert len(first) == 1
    args = ["experiment", "run", str(path), "--db", str(db), "--workers", "2", "--no-progress"]
    result = runner.invoke(app, args)
    assert result.exit_code == 0, result.output
    assert "7 missions run" in result.output and "1 already done" in result.output
    result = runner.invoke(app, args)  # nothing left
    assert result.exit_code == 0 and "0 missions run" in result.output
    con = sqlite3.connect(db)
    rows = con.execute("SELECT key, integrated_utility, records FROM missions").fetchall()
    plan = dict(con.execute("SELECT key, spec_hash FROM plan WHERE kind = 'mission'").fetchall())
    con.close()
    assert len(rows) == 8 and first[0] in rows  # the interrupted run's row kept as it was
    assert plan == {m.key: m.spec_hash for m in grid.missions()}

    status = runner.invoke(app, ["experiment", "status", "--db", str(db)])
    assert status.exit_code == 0
    assert re.search(r"service-flow \(warm\)\s*│\s*2\s*│\s*2\s*│\s*0", status.output)

    out = tmp_path / "m.csv"
    result = runner.invoke(app, ["experiment", "export", "--db", str(db), "-o", str(out)])
    assert result.exit_code == 0 and "wrote 8 missions" in result.output
    frame = pd.read_csv(out)
    ok = frame[frame["status"] == "ok"]
    # grape applies to S = 1 only, and has no warm start
    assert set(zip(ok["algorithm"], ok["strategy"], ok["service_types"], strict=True)) == {
        ("service-flow", "warm", 3), ("service-flow", "restart", 3),
        ("service-flow", "warm", 1), ("service-flow", "restart", 1), ("grape", "restart", 1),
    }  # fmt: skip
    assert (ok["all_valid"] == 1).all() and "records" not in frame.columns
    assert (ok["percent_integrated_utility"] > 0).all()

    report = tmp_path / "report"
    result = runner.invoke(app, ["report", "--db", str(db), "-o", str(report)])
    assert result.exit_code == 0, result.output
    html = (report / "index.html").read_text(encoding="utf-8")
    assert re.findall(r'<section id="([\w-]+)">', html) == ["dynamics"]
    assert "tiny-missions" in html
    assert (report / "figures" / "dynamics_timeline.png").is_file()

    # a grid that changes a planned mission is refused, naming the database
    changed = _grid(tmp_path, GRID.replace("horizon = 8.0", "horizon = 9.0"), "h.toml")
    result = runner.invoke(app, ["experiment", "run", str(changed), "--db", str(db)])
    assert result.exit_code == 2 and "neither equals nor extends" in result.output
