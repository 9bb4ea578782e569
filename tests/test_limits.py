"""OS-enforced limits: every way a limited call can end becomes a Limited record, in seconds."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import psutil
import pytest

from coalform.limits import parse_memory, run_limited
from coalform.outcome import Status
from coalform.pipeline import solve
from coalform.problem import generate
from coalform.problem.io import save_problem

MB = 1_000_000


# ---------------------------------------------------------------------------- plain functions
def _sleep_forever() -> None:
    while True:
        time.sleep(1)


def _allocate(nbytes: int) -> int:
    return int(np.ones(nbytes, dtype=np.uint8).sum())


def _grow_list() -> int:
    chunks = []
    while True:
        chunks.append(bytearray(10 * MB))


def _raise() -> None:
    raise ValueError("boom")


def _exit(code: int) -> None:
    os._exit(code)


def _signal(sig: int) -> None:
    os.kill(os.getpid(), sig)
    time.sleep(5)


def _unpicklable() -> object:
    return lambda: 1


def _start_grandchild(pidfile: str) -> None:
    proc = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    Path(pidfile).write_text(str(proc.pid))
    _sleep_forever()


def _gone(pid: int) -> bool:
    try:
        return psutil.Process(pid).status() == psutil.STATUS_ZOMBIE
    except psutil.NoSuchProcess:
        return True


def _live_children() -> set[int]:
    return {c.pid for c in psutil.Process().children(recursive=True) if not _gone(c.pid)}


@pytest.fixture(autouse=True)
def _children_before() -> None:
    # Other test files (Dask clusters, process pools) may leave helpers of their own running;
    # the assertion is about the children *these* calls start.
    global _BEFORE
    _BEFORE = _live_children()


_BEFORE: set[int] = set()


def _no_children_left() -> bool:
    deadline = time.time() + 5
    while time.time() < deadline:
        if not (_live_children() - _BEFORE):
            return True
        time.sleep(0.05)
    return False


def test_ok_value_is_returned() -> None:
    out = run_limited(sum, [1, 2, 3], time_limit=30, memory_limit=500 * MB)
    assert (out.status, out.value, out.message) == ("ok", 6, "")
    assert out.elapsed_s < 30


def test_timeout_kills_the_child_quickly_and_reaps_it() -> None:
    t0 = time.perf_counter()
    out = run_limited(_sleep_forever, time_limit=0.5)
    assert out.status == "timeout"
    assert "time limit of 0.5 s" in out.message
    assert time.perf_counter() - t0 < 5
    assert _no_children_left()


def test_timeout_kills_the_whole_process_group(tmp_path: Path) -> None:
    pidfile = tmp_path / "pid"
    out = run_limited(_start_grandchild, str(pidfile), time_limit=1.5)
    assert out.status == "timeout"
    grandchild = int(pidfile.read_text())
    deadline = time.time() + 5
    while not _gone(grandchild) and time.time() < deadline:
        time.sleep(0.05)
    assert _gone(grandchild)


def test_memory_limit_gives_memory_not_a_crash() -> None:
    t0 = time.perf_counter()
    out = run_limited(_allocate, 2_000 * MB, time_limit=30, memory_limit=200 * MB)
    assert out.status == "memory"
    assert "memory limit" in out.message
    assert time.perf_counter() - t0 < 10
    # the same call fits a larger budget
    assert run_limited(_allocate, 50 * MB, time_limit=30, memory_limit=500 * MB).status == "ok"


def test_gradual_growth_stops_at_the_limit() -> None:
    out = run_limited(_grow_list, time_limit=30, memory_limit=300 * MB)
    assert out.status == "memory"
    assert _no_children_left()


def test_exceptions_exit_codes_and_signals_are_reported() -> None:
    err = run_limited(_raise, time_limit=30)
    assert err.status == "error" and "ValueError: boom" in err.message
    code = run_limited(_exit, 3, time_limit=30)
    assert code.status == "error" and "code 3" in code.message
    term = run_limited(_signal, signal.SIGTERM, time_limit=30)
    assert term.status == "error" and "SIGTERM" in term.message
    killed = run_limited(_signal, signal.SIGKILL, time_limit=30)
    assert killed.status == "memory" and "SIGKILL" in killed.message


def test_an_unpicklable_result_is_an_error_not_a_hang() -> None:
    out = run_limited(_unpicklable, time_limit=30)
    assert out.status == "error"
    assert "sent back" in out.message or "pickle" in out.message.lower()


def test_large_results_come_back_whole() -> None:
    out = run_limited(np.arange, 2_000_000, time_limit=30)
    assert out.status == "ok"
    assert out.value.shape == (2_000_000,) and int(out.value[-1]) == 1_999_999


@pytest.mark.parametrize(
    ("text", "expected"),
    [("4GB", 4 * 10**9), ("512MiB", 512 * 2**20), ("1.5G", int(1.5 * 2**30)), (1000, 1000)],
)
def test_parse_memory(text: str | int, expected: int) -> None:
    assert parse_memory(text) == expected


@pytest.mark.parametrize("text", ["", "4XB", "-1GB", "0", "GB"])
def test_parse_memory_rejects(text: str) -> None:
    with pytest.raises(ValueError):
        parse_memory(text)


# ---------------------------------------------------------------------------- through solve
@pytest.fixture(scope="module")
def big_coalitions():
    """Two tasks of 11 robots and one of 8 among 30 robots: SDA_SCO enumerates millions."""
    problem = generate(30, 10, 3, 2, seed=0)
    assert max(t.size for t in problem.tasks) >= 10
    return problem


def test_sda_sco_times_out_under_solve(big_coalitions) -> None:
    t0 = time.perf_counter()
    out = solve(big_coalitions, "sda-sco", time_limit=1.5)
    assert out.status is Status.TIMEOUT and not out.success
    assert "time limit" in out.message
    assert time.perf_counter() - t0 < 10
    assert _no_children_left()


def _cli_solve(path: Path, *limits: str) -> dict:
    cmd = [sys.executable, "-m", "coalform.cli", "solve", str(path), "-a", "sda-sco", "--json"]
    res = subprocess.run(
        [*cmd, *limits],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert res.returncode == 3, res.stderr  # the documented status of a limit reached
    return json.loads(res.stdout)


def test_cli_solve_reports_timeout_and_memory(tmp_path: Path, big_coalitions) -> None:
    # a fresh process: the memory budget counts from its address space at the fork (in a
    # long-lived process, heap the parent has freed but kept mapped is not counted)
    path = tmp_path / "p.json"
    save_problem(big_coalitions, path)
    doc = _cli_solve(path, "--time-limit", "1", "--memory-limit", "2GB")
    assert doc["status"] == "timeout" and doc["success"] is False
    doc = _cli_solve(path, "--time-limit", "30", "--memory-limit", "4MB")
    assert doc["status"] == "memory" and doc["success"] is False
    assert "memory" in doc["message"]
