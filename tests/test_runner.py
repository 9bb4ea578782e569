"""The runner: trial failures become rows, limits are enforced, a killed run resumes."""

from __future__ import annotations

import json
import os
import signal
import sqlite3
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from coalform.experiments.grid_toml import load_grid
from coalform.experiments.runner import run_experiment, run_trial
from coalform.experiments.store import ResultStore

FAKES = textwrap.dedent(
    '''
    """Fake algorithms for the harness tests (loaded as a grid plugin)."""
    import faulthandler
    import os
    import signal
    import time
    from dataclasses import dataclass, field

    import numpy as np

    from coalform.algorithms import Algorithm, RunResult, register
    from coalform.allocation import Allocation


    def _register(cls):
        try:
            register(cls)
        except ValueError:  # the same plugin loaded again from another test file
            pass
        return cls


    @_register
    class Sleeper(Algorithm):
        name = "fake-sleep"
        summary = "sleeps for `seconds`, then assigns nothing"
        source = "coalform"

        @dataclass(frozen=True)
        class Params:
            seconds: float = field(default=60.0, metadata={"doc": "how long to sleep"})

        def run(self, problem, *, engine, rng):
            time.sleep(self.params.seconds)
            return RunResult(Allocation.empty(problem.n_robots))


    @_register
    class Hog(Algorithm):
        name = "fake-hog"
        summary = "allocates 8 GB"
        source = "coalform"

        def run(self, problem, *, engine, rng):
            block = np.ones(8 * 10**9 // 8)
            return RunResult(Allocation.empty(problem.n_robots), message=str(block.sum()))


    @_register
    class Raiser(Algorithm):
        name = "fake-raise"
        summary = "raises"
        source = "coalform"

        def run(self, problem, *, engine, rng):
            raise RuntimeError("fake failure")


    @_register
    class Exiter(Algorithm):
        name = "fake-exit"
        summary = "kills its own process"
        source = "coalform"

        def run(self, problem, *, engine, rng):
            os._exit(3)


    @_register
    class Segv(Algorithm):
        name = "fake-segv"
        summary = "dies of SIGSEGV"
        source = "coalform"

        def run(self, problem, *, engine, rng):
            faulthandler.disable()  # pytest's handler would dump this child's stack
            os.kill(os.getpid(), signal.SIGSEGV)
            time.sleep(10)


    @_register
    class WorkerKiller(Algorithm):
        """Kills its worker process (the parent of its limited child) once per marker file."""

        name = "fake-kill-worker"
        summary = "kills the worker the first time"
        source = "coalform"

        @dataclass(frozen=True)
        class Params:
            marker: str = field(default="", metadata={"doc": "file that records the kill"})

        def run(self, problem, *, engine, rng):
            if not os.path.exists(self.params.marker):
                open(self.params.marker, "w").close()
                os.kill(os.getppid(), signal.SIGKILL)
                time.sleep(10)
            return RunResult(Allocation.empty(problem.n_robots))


    @_register
    class Lottery(Algorithm):
        """Assigns every robot to a random task for one of its services (seed-dependent)."""

        name = "fake-lottery"
        summary = "random assignment"
        source = "coalform"

        @dataclass(frozen=True)
        class Params:
            delay: float = field(default=0.0, metadata={"doc": "sleep before answering"})

        def run(self, problem, *, engine, rng):
            time.sleep(self.params.delay)
            n, m = problem.n_robots, problem.n_tasks
            cap = np.asarray(problem.capability)
            task = rng.integers(0, m, n)
            service = np.array([rng.choice(np.flatnonzero(cap[i])) for i in range(n)])
            return RunResult(Allocation(task, service))
    '''
)


@pytest.fixture(scope="session")
def fakes(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The fake-algorithm plugin file (one path per session: loaded once per process)."""
    path = tmp_path_factory.getbasetemp() / "coalform_fake_algorithms.py"
    if not path.exists():
        path.write_text(FAKES)
    return path


def write_grid(path: Path, body: str, plugin: Path) -> Path:
    path.write_text(f'plugins = ["{plugin}"]\n' + textwrap.dedent(body))
    return path


def test_failures_and_limits_become_rows_and_the_sweep_completes(
    tmp_path: Path, fakes: Path
) -> None:
    grid = load_grid(
        write_grid(
            tmp_path / "g.toml",
            """
            name = "failures"
            instances = 2
            robots = [8]
            percent_tasks = [25]
            compositions = [[2, 1]]
            time_limit = 1.5
            memory_limit = "300MB"
            [[algorithms]]
            name = "fake-sleep"
            [[algorithms]]
            name = "fake-hog"
            [[algorithms]]
            name = "fake-raise"
            [[algorithms]]
            name = "fake-exit"
            [[algorithms]]
            name = "fake-segv"
            [[algorithms]]
            name = "optimal"
            """,
            fakes,
        )
    )
    db = tmp_path / "r.db"
    t0 = time.perf_counter()
    summary = run_experiment(grid, db, workers=2, progress=False)
    wall = time.perf_counter() - t0
    assert summary.completed == summary.planned == 12 and summary.failed == 0
    df = ResultStore(db).frame().set_index("key")
    by = df.groupby("algorithm")["status"].agg(set).to_dict()
    assert by == {
        "fake-sleep": {"timeout"},
        "fake-hog": {"memory"},
        "fake-raise": {"error"},
        "fake-exit": {"error"},
        "fake-segv": {"error"},
        "optimal": {"ok"},
    }
    assert not df["success"][df["algorithm"] != "optimal"].any()
    assert df["success"][df["algorithm"] == "optimal"].all()
    msgs = df.groupby("algorithm")["message"].first()
    assert "time limit of 1.5 s" in msgs["fake-sleep"]
    assert "memory" in msgs["fake-hog"]
    assert "RuntimeError: fake failure" in msgs["fake-raise"]
    assert "code 3" in msgs["fake-exit"]
    assert "SIGSEGV" in msgs["fake-segv"]
    sleep = df[df["algorithm"] == "fake-sleep"]
    assert (sleep["runtime_s"] >= 1.5).all() and (sleep["runtime_s"] < 10).all()
    assert (df["time_limit_s"] == 1.5).all() and (df["memory_limit_bytes"] == 300 * 10**6).all()
    # every algorithm saw the same problems: same instance seeds and optimum per instance
    assert df.groupby("instance")["seed"].nunique().eq(1).all()
    assert df.groupby("instance")["optimal_utility"].nunique().eq(1).all()
    assert wall < 30  # the 60 s sleeps were cut at the limit


def test_a_dead_local_worker_has_its_trials_retried(tmp_path: Path, fakes: Path) -> None:
    marker = tmp_path / "killed"
    grid = load_grid(
        write_grid(
            tmp_path / "g.toml",
            f"""
            name = "killer"
            instances = 3
            robots = [8]
            percent_tasks = [25]
            compositions = [[2, 1]]
            time_limit = 20
            [[algorithms]]
            name = "fake-kill-worker"
            params = {{ marker = "{marker}" }}
            [[algorithms]]
            name = "optimal"
            """,
            fakes,
        )
    )
    summary = run_experiment(grid, tmp_path / "r.db", workers=2, progress=False)
    assert marker.exists()  # a worker really died
    assert summary.failed == 0 and summary.completed == summary.planned == 6
    df = ResultStore(tmp_path / "r.db").frame()
    assert set(df[df["algorithm"] == "optimal"]["status"]) == {"ok"}
    assert set(df[df["algorithm"] != "optimal"]["status"]) == {"no_assignment"}


def test_run_trial_is_deterministic_across_processes(tmp_path: Path, fakes: Path) -> None:
    grid = load_grid(
        write_grid(
            tmp_path / "g.toml",
            """
            name = "det"
            robots = [10]
            percent_tasks = [30]
            compositions = [[3, 2]]
            time_limit = 20
            [[algorithms]]
            name = "fake-lottery"
            """,
            fakes,
        )
    )
    (trial,) = grid.trials()
    here = run_trial(trial)
    code = (
        "import json, sys; from coalform.experiments.grid_toml import load_grid;"
        "from coalform.experiments.runner import run_trial;"
        f"t = load_grid({str(tmp_path / 'g.toml')!r}).trials()[0];"
        "r = run_trial(t); print(json.dumps([r['utility'], r['seed'], r['run_seed'], r['key']]))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert json.loads(out.stdout) == [here["utility"], here["seed"], here["run_seed"], here["key"]]
    assert here["status"] in ("ok", "no_assignment")


def _count(db: Path) -> int:
    try:
        con = sqlite3.connect(db, timeout=5)
        try:
            return int(con.execute("SELECT COUNT(*) FROM trials").fetchone()[0])
        finally:
            con.close()
    except sqlite3.OperationalError:
        return 0


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:  # a zombie is dead for our purpose
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().split()[2] != "Z"
    except OSError:
        return False


def test_resume_after_sigkill_loses_nothing_and_duplicates_nothing(
    tmp_path: Path, fakes: Path
) -> None:
    grid_path = write_grid(
        tmp_path / "g.toml",
        """
        name = "resume"
        instances = 8
        robots = [8]
        percent_tasks = [25, 50]
        compositions = [[2, 1]]
        time_limit = 20
        [[algorithms]]
        name = "fake-lottery"
        params = { delay = 0.1 }
        [[algorithms]]
        name = "optimal"
        """,
        fakes,
    )
    planned = len(load_grid(grid_path).trials())
    db = tmp_path / "r.db"
    cmd = [sys.executable, "-m", "coalform.cli", "experiment", "run", str(grid_path)]
    cmd += ["--db", str(db), "--workers", "2", "--no-progress"]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    deadline = time.monotonic() + 40
    while _count(db) < 6 and time.monotonic() < deadline and proc.poll() is None:
        time.sleep(0.05)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    first = ResultStore(db).frame().set_index("key")
    assert 6 <= len(first) < planned, "the run must be killed mid-sweep"
    # the workers (and their limited children) died with the coordinator
    pids = {int(w.rsplit(":", 1)[1]) for w in first["worker"]}
    time.sleep(0.5)
    assert not any(_alive(p) for p in pids)

    rerun = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert rerun.returncode == 0, rerun.stderr
    store = ResultStore(db)
    final = store.frame()
    assert len(final) == planned and final["key"].is_unique
    # rows recorded before the kill are untouched; the rest were added by the second run
    again = final.set_index("key").loc[first.index]
    assert (again["finished_at"] == first["finished_at"]).all()
    assert set(final["run_id"]) == {1, 2}
    runs = store.metadata()["runs"]
    assert [r["state"] for r in runs] == ["running", "finished"]  # run 1 was SIGKILLed
    assert runs[1]["todo"] == planned - len(first)

    # and the results equal those of an uninterrupted run
    clean = tmp_path / "clean.db"
    run_experiment(load_grid(grid_path), clean, workers=2, progress=False)
    cols = ["key", "status", "utility", "optimal_utility", "seed", "run_seed", "messages"]
    a = final[cols].sort_values("key").reset_index(drop=True)
    b = ResultStore(clean).frame()[cols].sort_values("key").reset_index(drop=True)
    assert a.equals(b)
