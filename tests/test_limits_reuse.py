"""A reused limited child: limits per call, a fresh child after any call that did not end well."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import psutil
import pytest

from coalform.limits import reuse_children, run_limited

MB = 1_000_000


@pytest.fixture(autouse=True)
def _reusing() -> Iterator[None]:
    reuse_children()
    yield
    reuse_children(False)


def _pid() -> int:
    return os.getpid()


def _allocate(nbytes: int) -> int:
    return int(np.ones(nbytes, dtype=np.uint8).sum())


def _raise() -> None:
    raise ValueError("boom")


def _exit(code: int) -> None:
    os._exit(code)


def _sleep(seconds: float) -> None:
    time.sleep(seconds)


def _leave_a_process() -> int:
    return subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"]).pid


def _leave_an_orphan() -> int:
    # double fork: the grandchild's parent exits at once, so it is no child of the caller
    code = (
        "import subprocess, sys; print(subprocess.Popen([sys.executable, '-c',"
        " 'import time; time.sleep(60)'], stdout=subprocess.DEVNULL,"
        " stderr=subprocess.DEVNULL).pid)"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    return int(proc.stdout)


def _alive(pid: int) -> bool:
    try:
        return bool(psutil.Process(pid).status() != psutil.STATUS_ZOMBIE)
    except psutil.NoSuchProcess:
        return False


def _gone_soon(pid: int) -> bool:
    deadline = time.time() + 5
    while time.time() < deadline:
        if not _alive(pid):
            return True
        time.sleep(0.05)
    return False


def test_ok_calls_share_one_child_and_the_parent_is_not_it() -> None:
    pids = {run_limited(_pid, time_limit=30, memory_limit=500 * MB).value for _ in range(4)}
    assert len(pids) == 1 and os.getpid() not in pids


@pytest.mark.parametrize(
    ("call", "status"),
    [
        ((_allocate, 2_000 * MB), "memory"),
        ((_raise,), "error"),
        ((_exit, 3), "error"),
        ((_sleep, 30.0), "timeout"),
    ],
    ids=["memory", "exception", "exit", "timeout"],
)
def test_a_call_that_does_not_end_ok_is_never_followed_in_its_child(
    call: tuple[Any, ...], status: str
) -> None:
    before = run_limited(_pid, time_limit=30).value
    fn, *args = call
    out = run_limited(fn, *args, time_limit=1.5, memory_limit=300 * MB)
    assert out.status == status, out
    assert _gone_soon(before)
    after = run_limited(_pid, time_limit=30)
    assert after.status == "ok" and after.value != before


def test_the_memory_limit_is_set_per_call() -> None:
    # a generous call after a tight one, and a tight one after it: each gets its own budget
    assert run_limited(_allocate, 50 * MB, time_limit=30, memory_limit=200 * MB).status == "ok"
    assert run_limited(_allocate, 600 * MB, time_limit=30, memory_limit=1_000 * MB).status == "ok"
    assert run_limited(_allocate, 600 * MB, time_limit=30, memory_limit=200 * MB).status == "memory"


@pytest.mark.parametrize("leave", [_leave_a_process, _leave_an_orphan], ids=["child", "orphan"])
def test_a_process_left_behind_ends_with_its_child(leave: Callable[[], int]) -> None:
    before = run_limited(_pid, time_limit=30).value
    out = run_limited(leave, time_limit=30)
    assert out.status == "ok"
    assert _gone_soon(out.value) and _gone_soon(before)
    assert run_limited(_pid, time_limit=30).value != before


def _keep(nbytes: int) -> int:
    global _KEPT
    _KEPT = bytearray(nbytes)  # still mapped after the call returns
    return os.getpid()


_KEPT = bytearray()


def test_a_child_that_grew_is_not_reused() -> None:
    # what a call leaves mapped would otherwise add to the next call's memory budget
    small = run_limited(_keep, 1 * MB, time_limit=30, memory_limit=1_000 * MB).value
    assert run_limited(_pid, time_limit=30).value == small
    big = run_limited(_keep, 300 * MB, time_limit=30, memory_limit=1_000 * MB).value
    assert big == small and _gone_soon(big)
    assert run_limited(_pid, time_limit=30).value != big


def test_an_unpicklable_call_gets_a_child_of_its_own() -> None:
    reused = run_limited(_pid, time_limit=30).value
    assert run_limited(lambda: os.getpid(), time_limit=30).value != reused
    assert run_limited(_pid, time_limit=30).value == reused


def test_a_module_imported_since_the_fork_gets_a_new_child() -> None:
    before = run_limited(_pid, time_limit=30).value
    sys.modules["coalform_test_new_module"] = type(sys)("coalform_test_new_module")
    try:
        assert run_limited(_pid, time_limit=30).value != before
        assert _gone_soon(before)
    finally:
        del sys.modules["coalform_test_new_module"]


def test_turning_reuse_off_ends_the_child() -> None:
    child = run_limited(_pid, time_limit=30).value
    reuse_children(False)
    assert _gone_soon(child)
    assert run_limited(_pid, time_limit=30).value != run_limited(_pid, time_limit=30).value


_TIMED = {"runtime_s", "critical_path_s", "network_time_s", "optimal_survivors_s"}


def test_a_sweep_on_reused_children_records_what_fresh_children_give(tmp_path: Path) -> None:
    # every field but the timings and provenance, byte for byte, whatever ran before a trial
    # in its child and on whichever worker it landed
    from coalform.experiments.grid_toml import load_grid
    from coalform.experiments.runner import run_experiment, run_trial
    from coalform.experiments.store import ResultStore

    reuse_children(False)
    path = tmp_path / "g.toml"
    path.write_text(
        'name = "reuse"\ninstances = 3\nrobots = [12]\npercent_tasks = [25]\n'
        'compositions = [[1, 1], [3, 2]]\ntime_limit = 30\nmemory_limit = "1GB"\n'
        '[[algorithms]]\nname = "sda-m"\n[[algorithms]]\nname = "rachna"\n'
        '[[algorithms]]\nname = "service-flow"\n'
    )
    grid = load_grid(path)
    fresh = {t.key: run_trial(t) for t in grid.trials()}
    run_experiment(grid, tmp_path / "r.db", workers=2, progress=False)
    rows = ResultStore(tmp_path / "r.db").frame().to_dict("records")
    assert len(rows) == len(fresh) == 18
    for row in rows:
        want = fresh[row["key"]]
        fields = set(want) & set(row) - _TIMED
        fields -= {"worker", "finished_at", "trial_wall_s", "trial_cpu_s", "generate_s"}
        fields -= {"optimum_s"}
        assert fields >= {"utility", "rounds", "communication_bytes", "extras", "bytes_by_kind"}
        assert {f: row[f] for f in fields} == {f: want[f] for f in fields}, row["key"]
