"""The results store: one row per trial, grid compatibility, metadata, export, locking."""

from __future__ import annotations

import sqlite3
import textwrap
from pathlib import Path

import pandas as pd
import pytest

from coalform.experiments.grid_toml import load_grid
from coalform.experiments.runner import _Lock, git_commit, run_experiment
from coalform.experiments.store import (
    EXPORT_FIRST,
    GridMismatchError,
    ResultStore,
    StoreError,
)

REQUIRED = {
    "algorithm",
    "robots",
    "percent_tasks",
    "service_types",
    "services_per_robot",
    "instance",
    "seed",
    "status",
    "success",
    "utility",
    "optimal_utility",
    "percent_utility",
    "runtime_s",
    "critical_path_s",
    "communication_bytes",
    "messages",
    "transmissions",
    "rounds",
    "round_cap_hit",
    "topology",
    "params",
    "time_limit_s",
    "memory_limit_bytes",
    "message",
    "version",
    "commit",
    "grid",
}

BASE = """
name = "{name}"
instances = {instances}
robots = [6, 10]
percent_tasks = [50]
compositions = [[2, 1]]
time_limit = {limit}
[[algorithms]]
name = "optimal"
"""


def grid_file(tmp_path: Path, name: str = "g", instances: int = 2, limit: int = 30) -> Path:
    path = tmp_path / f"{name}-{instances}-{limit}.toml"
    path.write_text(textwrap.dedent(BASE.format(name=name, instances=instances, limit=limit)))
    return path


@pytest.fixture(scope="module")
def ran(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    tmp = tmp_path_factory.mktemp("store")
    grid = grid_file(tmp)
    run_experiment(load_grid(grid), tmp / "r.db", workers=1, progress=False)
    return grid, tmp / "r.db"


def test_frame_has_one_row_per_trial_with_every_field(ran: tuple[Path, Path]) -> None:
    grid_path, db = ran
    grid = load_grid(grid_path)
    df = ResultStore(db).frame()
    assert REQUIRED <= set(df.columns)
    assert len(df) == len(grid.trials()) == 4 and df["key"].is_unique
    assert df["success"].dtype == bool and df["success"].all()
    assert (df["percent_utility"] == 100.0).all() and (df["utility"] == df["optimal_utility"]).all()
    assert set(df["grid"]) == {"g"} and set(df["commit"]) == {git_commit()}
    assert (df["time_limit_s"] == 30).all() and df["memory_limit_bytes"].isna().all()
    assert df["percent_tasks"].dtype.kind == "i"
    expected = {(t.key, t.seed, t.run_seed) for t in grid.trials()}
    assert set(zip(df["key"], df["seed"], df["run_seed"], strict=True)) == expected


def test_metadata(ran: tuple[Path, Path]) -> None:
    grid_path, db = ran
    meta = ResultStore(db).metadata()
    assert meta["grid"] == "g" and meta["grid_toml"] == grid_path.read_text()
    assert meta["version"] and meta["commit"] == git_commit()
    assert meta["started_at"] <= meta["finished_at"]
    assert meta["machine"]["cpu_count"] >= 1 and "host" in meta["machine"]
    assert meta["planned"] == meta["finished"] == 4
    assert [r["state"] for r in meta["runs"]] == ["finished"]


def test_recording_a_trial_twice_keeps_one_row(ran: tuple[Path, Path], tmp_path: Path) -> None:
    _, db = ran
    copy = tmp_path / "copy.db"
    src = sqlite3.connect(db)
    dst = sqlite3.connect(copy)
    src.backup(dst)
    src.close()
    dst.close()
    store = ResultStore(copy)
    row = store.frame().iloc[0].to_dict()
    row["utility"] = -1.0
    assert store.record(row) is False
    df = store.frame()
    assert len(df) == 4 and -1.0 not in set(df["utility"])


def test_rerun_skips_and_an_extension_adds(ran: tuple[Path, Path], tmp_path: Path) -> None:
    grid_path, db = ran
    copy = tmp_path / "copy.db"
    src, dst = sqlite3.connect(db), sqlite3.connect(copy)
    src.backup(dst)
    src.close()
    dst.close()
    again = run_experiment(load_grid(grid_path), copy, workers=1, progress=False)
    assert again.skipped == 4 and again.completed == 0
    bigger = run_experiment(
        load_grid(grid_file(tmp_path, instances=3)), copy, workers=1, progress=False
    )
    assert bigger.skipped == 4 and bigger.completed == 2
    assert len(ResultStore(copy).frame()) == 6


def test_a_different_grid_is_refused(ran: tuple[Path, Path], tmp_path: Path) -> None:
    _, db = ran
    before = ResultStore(db).metadata()["runs"]
    for grid in (
        grid_file(tmp_path, limit=99),  # changed limits
        grid_file(tmp_path, instances=1),  # drops planned trials
    ):
        with pytest.raises(GridMismatchError) as info:
            run_experiment(load_grid(grid), db, workers=1, progress=False)
        assert str(db) in str(info.value) and "grid 'g'" in str(info.value)
    assert ResultStore(db).metadata()["runs"] == before  # nothing recorded


def test_export_csv_and_parquet_put_the_issue_columns_first(
    ran: tuple[Path, Path], tmp_path: Path
) -> None:
    _, db = ran
    store = ResultStore(db)
    frame = store.frame()
    for name in ("results.csv", "results.parquet"):
        out = store.export(tmp_path / name)
        df = pd.read_csv(out) if name.endswith(".csv") else pd.read_parquet(out)
        assert list(df.columns[: len(EXPORT_FIRST)]) == list(EXPORT_FIRST)
        assert len(df) == len(frame) and set(df["key"]) == set(frame["key"])
    with pytest.raises(StoreError):
        store.export(tmp_path / "results.xlsx")


def test_summary_counts_done_and_remaining(ran: tuple[Path, Path], tmp_path: Path) -> None:
    _, db = ran
    copy = tmp_path / "copy.db"
    src, dst = sqlite3.connect(db), sqlite3.connect(copy)
    src.backup(dst)
    src.close()
    dst.close()
    store = ResultStore(copy)
    grid = load_grid(grid_file(tmp_path, instances=5))
    store.begin_run(
        grid, grid.trials(), version="x", commit="y", machine={}, workers=1, scheduler=None
    )
    summary = store.summary()
    assert summary.loc["optimal", "planned"] == 10
    assert summary.loc["optimal", "done"] == summary.loc["optimal", "ok"] == 4
    assert summary.loc["optimal", "remaining"] == 6


def test_not_a_results_database(tmp_path: Path) -> None:
    other = tmp_path / "other.db"
    con = sqlite3.connect(other)
    con.execute("CREATE TABLE people (name TEXT)")
    con.commit()
    con.close()
    with pytest.raises(StoreError, match="not a coalform results db"):
        ResultStore(other)
    junk = tmp_path / "junk.db"
    junk.write_bytes(b"not sqlite at all" * 100)
    with pytest.raises(StoreError):
        ResultStore(junk)


def test_one_writer_at_a_time(ran: tuple[Path, Path], tmp_path: Path) -> None:
    grid_path, _ = ran
    db = tmp_path / "locked.db"
    lock = _Lock(db)
    try:
        with pytest.raises(StoreError, match="another coalform run"):
            run_experiment(load_grid(grid_path), db, workers=1, progress=False)
    finally:
        lock.release()
    assert run_experiment(load_grid(grid_path), db, workers=1, progress=False).completed == 4


def test_cli_status_export_show_and_errors(ran: tuple[Path, Path], tmp_path: Path) -> None:
    from typer.testing import CliRunner

    from coalform.cli import app

    grid_path, db = ran
    cli = CliRunner()
    res = cli.invoke(app, ["experiment", "status", "--db", str(db)])
    # rich wraps the first line at the terminal's width, where a long temporary path may fall
    status = " ".join(res.stdout.split())
    assert res.exit_code == 0 and "4 of 4 trials done" in status and "optimal" in status
    out = tmp_path / "r.parquet"
    res = cli.invoke(app, ["experiment", "export", "--db", str(db), "-o", str(out)])
    assert res.exit_code == 0 and len(pd.read_parquet(out)) == 4
    res = cli.invoke(app, ["experiment", "show", str(grid_path)])
    assert res.exit_code == 0 and "4 trials" in res.stdout
    res = cli.invoke(app, ["experiment", "status", "--db", str(tmp_path / "none.db")])
    assert res.exit_code == 2 and "results database not found" in res.stderr
    bad = tmp_path / "bad.toml"
    bad.write_text(
        'name = "b"\nrobots = [5]\npercent_tasks = [20]\ncompositions = [[1, 1]]\n'
        'time_limit = 5\n[[algorithms]]\nname = "nope"\n'
    )
    res = cli.invoke(app, ["experiment", "run", str(bad), "--db", str(tmp_path / "b.db")])
    assert res.exit_code == 2 and str(bad) in res.stderr and "algorithms[0].name" in res.stderr
    other = grid_file(tmp_path, limit=7)
    res = cli.invoke(app, ["experiment", "run", str(other), "--db", str(db), "--no-progress"])
    assert res.exit_code == 2 and "neither equals nor extends" in res.stderr
