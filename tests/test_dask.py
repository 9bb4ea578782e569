"""A sweep on a real Dask cluster (loopback) equals the local sweep, also when a worker dies."""

from __future__ import annotations

import os
import signal
import textwrap
import time
from pathlib import Path

import pytest

from coalform.experiments.grid_toml import load_grid
from coalform.experiments.runner import run_experiment
from coalform.experiments.store import ResultStore

PLUGIN = textwrap.dedent(
    '''
    import time
    from dataclasses import dataclass, field

    import numpy as np

    from coalform.algorithms import Algorithm, RunResult, register
    from coalform.allocation import Allocation


    class SlowLottery(Algorithm):
        """Sleeps, then assigns every robot at random (seed-dependent results)."""

        name = "fake-slow-lottery"
        summary = "random assignment after a delay"
        source = "coalform"

        @dataclass(frozen=True)
        class Params:
            delay: float = field(default=0.2, metadata={"doc": "sleep before answering"})

        def run(self, problem, *, engine, rng):
            time.sleep(self.params.delay)
            cap = np.asarray(problem.capability)
            task = rng.integers(0, problem.n_tasks, problem.n_robots)
            service = np.array([rng.choice(np.flatnonzero(row)) for row in cap])
            return RunResult(Allocation(task, service))


    try:
        register(SlowLottery)
    except ValueError:
        pass
    '''
)

TIMING = {
    "runtime_s",
    "critical_path_s",
    "trial_wall_s",
    "trial_cpu_s",
    "generate_s",
    "optimum_s",
}
PROVENANCE = {"worker", "finished_at", "run_id", "version", "commit"}


@pytest.fixture(scope="module")
def plugin(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.getbasetemp() / "coalform_dask_plugin.py"
    if not path.exists():
        path.write_text(PLUGIN)
    return path


def _grid(tmp_path: Path, plugin: Path) -> Path:
    path = tmp_path / "g.toml"
    path.write_text(
        f'plugins = ["{plugin}"]\n'
        + textwrap.dedent(
            """
            name = "dask"
            instances = 3
            robots = [8, 12]
            percent_tasks = [25]
            compositions = [[1, 1], [3, 2]]
            time_limit = 30
            [[algorithms]]
            name = "optimal"
            [[algorithms]]
            name = "fake-slow-lottery"
            [[rules]]
            algorithms = ["fake-slow-lottery"]
            require = { service_types = 3 }
            """
        )
    )
    return path


def _comparable(db: Path):  # type: ignore[no-untyped-def]
    df = ResultStore(db).frame()
    cols = [c for c in df.columns if c not in TIMING | PROVENANCE]
    return df[cols].sort_values("key").reset_index(drop=True)


@pytest.fixture(scope="module")
def cluster():  # type: ignore[no-untyped-def]
    from distributed import LocalCluster

    with LocalCluster(
        n_workers=2,
        threads_per_worker=1,
        processes=True,
        host="127.0.0.1",
        scheduler_port=0,
        dashboard_address=None,
        silence_logs=40,
    ) as c:
        yield c
    # leave no worker process behind for later tests that count this process's children
    import psutil

    def workers_left() -> bool:
        for child in psutil.Process().children(recursive=True):
            try:
                if "multiprocessing.spawn" in " ".join(child.cmdline()):
                    return True
            except psutil.Error:
                pass
        return False

    deadline = time.monotonic() + 20
    while workers_left() and time.monotonic() < deadline:
        time.sleep(0.1)


@pytest.fixture(scope="module")
def local_run(tmp_path_factory: pytest.TempPathFactory, plugin: Path) -> tuple[Path, Path]:
    """The grid file and its local (process pool) results database."""
    tmp = tmp_path_factory.mktemp("local")
    grid_path = _grid(tmp, plugin)
    run_experiment(load_grid(grid_path), tmp / "local.db", workers=2, progress=False)
    return grid_path, tmp / "local.db"


def test_dask_run_equals_local_run(tmp_path: Path, cluster, local_run) -> None:  # type: ignore[no-untyped-def]
    grid_path, local = local_run
    grid = load_grid(grid_path)
    remote = tmp_path / "dask.db"
    a = ResultStore(local).summary()["done"].sum()
    b = run_experiment(grid, remote, scheduler=cluster.scheduler_address, progress=False)
    assert a == b.completed == b.planned == len(grid.trials()) and b.failed == 0
    dask_rows = ResultStore(remote).frame()
    assert dask_rows["worker"].nunique() >= 1
    assert set(dask_rows["status"]) <= {"ok", "no_assignment"}
    assert _comparable(local).equals(_comparable(remote))
    assert ResultStore(remote).metadata()["runs"][0]["scheduler"] == cluster.scheduler_address


def test_a_worker_lost_mid_run_has_its_trials_retried(
    tmp_path: Path,
    cluster,
    plugin: Path,  # type: ignore[no-untyped-def]
) -> None:
    from distributed import Client

    grid = load_grid(_grid(tmp_path, plugin))
    local, remote = tmp_path / "local.db", tmp_path / "dask.db"
    run_experiment(grid, local, workers=2, progress=False)
    killed: list[int] = []
    client = Client(cluster.scheduler_address)
    pids = client.run(os.getpid)

    def kill_a_busy_worker(row: dict) -> None:  # type: ignore[type-arg]
        if killed:
            return
        busy = [w for w, keys in client.processing().items() if keys]
        if busy:
            killed.append(pids[busy[0]])
            os.kill(pids[busy[0]], signal.SIGKILL)  # the nanny restarts it

    try:
        summary = run_experiment(
            grid,
            remote,
            scheduler=cluster.scheduler_address,
            progress=False,
            on_result=kill_a_busy_worker,
        )
    finally:
        client.close()
    assert killed
    assert summary.failed == 0 and summary.completed == summary.planned
    assert _comparable(local).equals(_comparable(remote))
