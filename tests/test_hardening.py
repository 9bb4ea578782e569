"""The command line's edges: how outputs are written, how results databases are read, which
numbers are accepted, the exit statuses, and the conventions of every command."""

from __future__ import annotations

import hashlib
import json
import math
import os
import signal
import socket
import sqlite3
import stat
import subprocess
import sys
import tempfile
import textwrap
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from typer.testing import CliRunner

from coalform.algorithms import Algorithm, RunResult
from coalform.algorithms.base import parse_param_value
from coalform.allocation import Allocation
from coalform.cli import app
from coalform.errors import InvalidGridError, TopologyError
from coalform.experiments.grid_toml import load_grid
from coalform.experiments.runner import run_experiment
from coalform.experiments.store import ResultStore, StoreError
from coalform.network.topology import TOPOLOGY_NAMES, check_topology_spec, parse_topology
from coalform.output import OutputError, open_output, output_dir, write_output
from coalform.problem.generate import generate
from coalform.problem.io import save_problem

runner = CliRunner()
EXIT_CODES = {0, 1, 2, 3, 4}


def run(*args: str | Path):
    return runner.invoke(app, [str(a) for a in args])


def assert_exit(result, code: int, *fragments: str) -> None:
    assert result.exit_code == code, (result.exit_code, result.stdout, result.stderr)
    assert result.exception is None or isinstance(result.exception, SystemExit)
    assert "Traceback" not in result.stderr
    for fragment in fragments:
        assert fragment in result.stderr, (fragment, result.stderr)


def digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def listing(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir())


@pytest.fixture
def problem_file(tmp_path: Path) -> Path:
    path = tmp_path / "p.json"
    save_problem(generate(12, 25, 3, 2, seed=4), path)
    return path


@pytest.fixture
def umask_022():
    old = os.umask(0o022)
    yield
    os.umask(old)


# =============================================================================== writing files
def _generate(out: str | Path, seed: int = 0):
    return run("generate", "-n", 12, "-p", 25, "-S", 3, "-k", 2, "--seed", seed, "-o", out)


def _reader(fifo: Path, sink: list[bytes]) -> threading.Thread:
    def read() -> None:
        with open(fifo, "rb") as fh:
            sink.append(fh.read())

    thread = threading.Thread(target=read, daemon=True)
    thread.start()
    return thread


def test_a_new_file_gets_the_mode_the_umask_allows(tmp_path: Path) -> None:
    for mask, mode in ((0o022, 0o644), (0o077, 0o600), (0o002, 0o664)):
        old = os.umask(mask)
        try:
            path = tmp_path / f"new-{mask:o}.json"
            assert_exit(_generate(path), 0)
        finally:
            os.umask(old)
        assert stat.S_IMODE(path.stat().st_mode) == mode


def test_an_existing_file_keeps_its_mode_and_is_replaced_whole(tmp_path: Path, umask_022) -> None:
    path = tmp_path / "p.json"
    path.write_text("old")
    path.chmod(0o640)
    assert_exit(_generate(path), 0)
    assert stat.S_IMODE(path.stat().st_mode) == 0o640
    assert json.loads(path.read_text())["format"] == "coalform.problem/1"
    assert listing(tmp_path) == ["p.json"]  # no temporary file left


def test_a_symlink_is_written_through_and_stays(tmp_path: Path, umask_022) -> None:
    target = tmp_path / "real.json"
    target.write_text("old")
    target.chmod(0o600)
    link = tmp_path / "link.json"
    link.symlink_to(target.name)
    chain = tmp_path / "chain.json"
    chain.symlink_to(link.name)
    assert_exit(_generate(chain, seed=5), 0)
    assert chain.is_symlink() and link.is_symlink()
    assert os.readlink(chain) == "link.json" and os.readlink(link) == "real.json"
    assert json.loads(target.read_text())["generator"]["seed"] == 5
    assert stat.S_IMODE(target.stat().st_mode) == 0o600
    dangling = tmp_path / "dangling.json"
    dangling.symlink_to("made.json")
    assert_exit(_generate(dangling), 0)
    assert dangling.is_symlink() and (tmp_path / "made.json").is_file()


def test_a_fifo_is_written_into_not_replaced(tmp_path: Path) -> None:
    fifo = tmp_path / "fifo"
    os.mkfifo(fifo)
    got: list[bytes] = []
    thread = _reader(fifo, got)
    assert_exit(_generate(fifo), 0)
    thread.join(10)
    assert stat.S_ISFIFO(fifo.stat().st_mode)
    assert json.loads(got[0])["format"] == "coalform.problem/1"
    assert listing(tmp_path) == ["fifo"]


def test_a_directory_a_socket_and_an_empty_path_are_refused(tmp_path: Path) -> None:
    folder = tmp_path / "dir"
    folder.mkdir()
    assert_exit(_generate(folder), 2, "cannot write: it is a directory, not a regular file")
    assert listing(folder) == []
    sock_path = tmp_path / "s"
    with socket.socket(socket.AF_UNIX) as sock:
        sock.bind(str(sock_path))
        assert_exit(_generate(sock_path), 2, "it is a socket, not a regular file")
        assert stat.S_ISSOCK(sock_path.stat().st_mode)
    assert_exit(_generate(""), 2, "--output: the path is empty; give a file name")
    assert "busy" not in _generate("").stderr
    assert_exit(_generate(f"{tmp_path}/x/"), 2, "a file name cannot end in")


def test_devices_other_than_null_and_terminals_are_refused_without_opening(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # never a real device: a regular file that reports itself as /dev/full (char 1, 7)
    import coalform.output as output

    fake = tmp_path / "full"
    fake.write_text("")
    real_stat = os.stat

    def fake_stat(path, *args, **kwargs):  # type: ignore[no-untyped-def]
        st = real_stat(path, *args, **kwargs)
        if Path(path) == fake:
            return SimpleNamespace(st_mode=stat.S_IFCHR | 0o666, st_rdev=os.makedev(1, 7))
        return st

    monkeypatch.setattr(output.os, "stat", fake_stat)
    with pytest.raises(OutputError, match="it is a character device, not a regular file"):
        write_output(fake, "x")
    assert fake.read_text() == ""

    def device(major: int, minor: int) -> SimpleNamespace:
        return SimpleNamespace(st_mode=stat.S_IFCHR | 0o666, st_rdev=os.makedev(major, minor))

    assert output._direct(device(1, 3))  # /dev/null
    assert output._direct(device(136, 2))  # a pseudo-terminal
    assert not output._direct(device(1, 5))  # /dev/zero
    assert not output._direct(SimpleNamespace(st_mode=stat.S_IFBLK | 0o660, st_rdev=0))


def test_dev_stdout_is_written_into(problem_file: Path, tmp_path: Path) -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "coalform.cli", "generate", "-n", "8", "-p", "25", "-S", "2",
         "-k", "1", "-o", "/dev/stdout"],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout)["format"] == "coalform.problem/1"
    proc = subprocess.run(
        [sys.executable, "-m", "coalform.cli", "solve", str(problem_file), "--time-limit",
         "none", "--allocation-out", "/dev/stdout"],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    assert '"robot": 0' in proc.stdout and "percent utility" in proc.stdout


def test_a_failed_write_leaves_the_old_file_and_no_temporary(tmp_path: Path) -> None:
    path = tmp_path / "keep.txt"
    path.write_text("old")
    with pytest.raises(RuntimeError), open_output(path) as fh:
        fh.write("half")
        raise RuntimeError("boom")
    assert path.read_text() == "old" and listing(tmp_path) == ["keep.txt"]
    with pytest.raises(ValueError, match="mode"):
        open_output(path, "a")  # type: ignore[call-overload]


def test_output_dir(tmp_path: Path) -> None:
    (tmp_path / "f").write_text("x")
    with pytest.raises(OutputError, match="is a regular file, not a directory"):
        output_dir(tmp_path / "f")
    with pytest.raises(OutputError, match="empty"):
        output_dir("")
    (tmp_path / "real").mkdir()
    (tmp_path / "link").symlink_to("real")
    assert output_dir(tmp_path / "link") == tmp_path / "link"
    assert output_dir(tmp_path / "a" / "b").is_dir()
    assert not output_dir(tmp_path / "c", create=False).exists()


GRID = """
name = "h"
instances = 1
robots = [6, 10]
percent_tasks = [50]
compositions = [[2, 1]]
time_limit = 30
[[algorithms]]
name = "optimal"
"""


@pytest.fixture(scope="module")
def results_db(tmp_path_factory: pytest.TempPathFactory) -> Path:
    tmp = tmp_path_factory.mktemp("hard-db")
    grid = tmp / "h.toml"
    grid.write_text(textwrap.dedent(GRID))
    db = tmp / "r.db"
    run_experiment(load_grid(grid), db, workers=1, progress=False)
    (tmp / "r.db.lock").unlink(missing_ok=True)
    return db


@pytest.fixture
def db_copy(results_db: Path, tmp_path: Path) -> Path:
    copy = tmp_path / "db" / "r.db"
    copy.parent.mkdir()
    copy.write_bytes(results_db.read_bytes())
    return copy


@pytest.mark.parametrize("kind", ["symlink", "fifo", "directory", "empty"])
def test_every_writer_follows_the_same_rules(
    kind: str, problem_file: Path, db_copy: Path, tmp_path: Path, umask_022
) -> None:
    out = tmp_path / "out"
    writers = {
        "allocation": lambda p: run(
            "solve", problem_file, "--time-limit", "none", "--allocation-out", p
        ),
        "export": lambda p: run("experiment", "export", "--db", db_copy, "-o", p),
    }
    for name, write in writers.items():
        target = out / f"{name}.target.csv"
        path = out / f"{name}.csv"
        out.mkdir(exist_ok=True)
        if kind == "symlink":
            target.write_text("old")
            path.symlink_to(target.name)
            assert_exit(write(path), 0)
            assert path.is_symlink() and target.read_text() != "old"
        elif kind == "fifo":
            os.mkfifo(path)
            got: list[bytes] = []
            thread = _reader(path, got)
            assert_exit(write(path), 0)
            thread.join(10)
            assert stat.S_ISFIFO(path.stat().st_mode) and len(got[0]) > 10
        elif kind == "directory":
            path.mkdir()
            assert_exit(write(path), 2, "it is a directory, not a regular file")
        else:
            assert_exit(write(""), 2, "the path is empty")
    # the report writes a directory: a file in its place, or an empty name, is refused
    if kind == "directory":
        (tmp_path / "rep").write_text("a file")
        assert_exit(run("report", "--db", db_copy, "-o", tmp_path / "rep"), 2, "not a directory")
    if kind == "empty":
        assert_exit(run("report", "--db", db_copy, "-o", ""), 2, "empty")
    if kind == "symlink":
        (tmp_path / "real-rep").mkdir()
        (tmp_path / "rep").symlink_to("real-rep")
        assert_exit(run("report", "--db", db_copy, "-o", tmp_path / "rep"), 0)
        index = tmp_path / "real-rep" / "index.html"
        assert (tmp_path / "rep").is_symlink() and index.is_file()
        assert stat.S_IMODE(index.stat().st_mode) == 0o644


# ==================================================================== reading results databases
def _readers(db: Path, tmp_path: Path):
    return [
        run("report", "--db", db, "-o", tmp_path / "rep"),
        run("experiment", "status", "--db", db),
        run("experiment", "export", "--db", db, "-o", tmp_path / "x.csv"),
    ]


def test_reading_never_changes_the_database(db_copy: Path, tmp_path: Path) -> None:
    before, files = digest(db_copy), listing(db_copy.parent)
    for result in _readers(db_copy, tmp_path):
        assert_exit(result, 0)
    assert digest(db_copy) == before and listing(db_copy.parent) == files  # no -wal, -shm, .lock


def test_a_database_being_written_is_read_through_its_wal(db_copy: Path, tmp_path: Path) -> None:
    with ResultStore(db_copy) as writer:  # a live writer: the -wal file exists
        assert (db_copy.parent / "r.db-wal").exists()
        writer._db.execute("UPDATE trials SET message = 'live' WHERE rowid = 1")
        with ResultStore.open_readonly(db_copy) as reader:
            assert "live" in set(reader.frame()["message"])
        result = run("experiment", "status", "--db", db_copy)
        assert_exit(result, 0)
        assert "2 of 2 trials done" in result.stdout


@pytest.mark.parametrize(
    ("make", "fragment"),
    [
        (lambda p: p.write_bytes(b""), "an empty file, not a results database"),
        (lambda p: p.write_bytes(b"not sqlite at all\n" * 10), "not an SQLite file"),
        (lambda p: _foreign(p, "delete"), "not a coalform results database (tables: x)"),
        (lambda p: _foreign(p, "wal"), "not a coalform results database (tables: x)"),
        (lambda p: p.write_bytes(b"SQLite format 3\x00" + b"\xff" * 200), "not a usable"),
    ],
)
def test_foreign_and_empty_files_are_refused_and_left_byte_identical(
    make, fragment: str, tmp_path: Path
) -> None:
    folder = tmp_path / "d"
    folder.mkdir()
    db = folder / "x.db"
    make(db)
    before, files = digest(db), listing(folder)
    for result in _readers(db, tmp_path):
        assert_exit(result, 2, fragment)
        assert result.stderr.count("results database") == 1, result.stderr  # said once
    assert digest(db) == before and listing(folder) == files
    assert not (tmp_path / "rep").exists() and not (tmp_path / "x.csv").exists()


def _foreign(path: Path, journal: str) -> None:
    con = sqlite3.connect(path)
    con.execute(f"PRAGMA journal_mode={journal}")
    con.execute("CREATE TABLE x (a)")
    con.commit()
    con.close()


def test_missing_and_directory_databases(tmp_path: Path) -> None:
    for result in _readers(tmp_path / "none.db", tmp_path):
        assert_exit(result, 2, "none.db: results database not found")
    for result in _readers(tmp_path, tmp_path):
        assert_exit(result, 2, "is a directory, not a results database")
        assert "not found" not in result.stderr


def test_a_newer_schema_is_refused(db_copy: Path, tmp_path: Path) -> None:
    con = sqlite3.connect(db_copy)
    con.execute("UPDATE meta SET value = '99' WHERE key = 'schema_version'")
    con.commit()
    con.close()
    (db_copy.parent / "r.db-wal").unlink(missing_ok=True)
    before = digest(db_copy)
    assert_exit(run("experiment", "status", "--db", db_copy), 2, "schema version 99 is newer")
    assert digest(db_copy) == before


def test_read_only_storage_is_readable(
    db_copy: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import coalform.experiments.store as store

    # as root, permissions do not stop writes; the store asks os.access, so ask it to say no
    (db_copy.parent / "r.db-wal").write_bytes(b"")  # a stale -wal would mean mode=ro normally
    monkeypatch.setattr(store.os, "access", lambda *a, **k: False)
    db_copy.chmod(0o444)
    db_copy.parent.chmod(0o555)
    try:
        before = digest(db_copy)
        for result in _readers(db_copy, tmp_path):
            assert_exit(result, 0)
        assert digest(db_copy) == before
        assert listing(db_copy.parent) == ["r.db", "r.db-wal"]
    finally:
        db_copy.parent.chmod(0o755)


def test_a_store_opened_read_only_cannot_write(db_copy: Path) -> None:
    with ResultStore.open_readonly(db_copy) as store:
        with pytest.raises(sqlite3.Error):
            store._db.execute("DELETE FROM trials")
        assert store.count() == 2
    with pytest.raises(StoreError, match="not found"):
        ResultStore.open_readonly(db_copy.parent / "nope.db")


# ================================================================================== numbers
@pytest.mark.parametrize(
    ("args", "fragment"),
    [
        (["--time-limit", "nan"], "--time-limit: must be > 0 seconds"),
        (["--time-limit", "inf"], "--time-limit: must be > 0 seconds"),
        (["--time-limit", "1e300"], "at most 31622400"),
        (["--time-limit", "-3"], "--time-limit: must be > 0"),
        (["--time-limit", "soon"], "is not a number of seconds"),
        (["--memory-limit", "99999999999999999999GB"], "too large"),
        (["--memory-limit", "0"], "must be positive"),
        (["--seed", "99999999999999999999"], "--seed: must be an integer >= 0 and < 2**63"),
        (["--param", "time_limit=nan"], "parameter time_limit: must be a finite number"),
        (["--param", "time_limit=inf"], "must be a finite number"),
        (["--param", "time_limit=1e400"], "must be a finite number"),
        (["--param", "method=flow", "--param", "method=milp"], "--param method: given more"),
        (["--param", "=3"], "use KEY=VALUE"),
        (["-a", "rachna", "--param", "max_rounds=1" + "0" * 3000], "|x| < 2**63"),
        (["-a", "rachna", "--param", "max_rounds=99999999999999999999"], "|x| < 2**63"),
        (["-a", "rachna", "--param", "max_rounds=2.5"], "must be an integer"),
        (["--topology", "small-world:4,1.5"], "must be in [0, 1], got 1.5"),
        (["--topology", "grid:5"], "grid takes no argument (write 'grid')"),
        (["--topology", "ring:3"], "ring takes no argument"),
        (["--topology", "small-world:4"], "write small-world:K,P"),
        (["--topology", "geometric:"], "write geometric:RADIUS"),
        (["--topology", "small-world:0,0"], "K must be an even integer >= 2"),
        (["--topology", "geometric:nan"], "the radius must be a finite number"),
        (["--topology", "geometric:2"], "the radius must be in (0, 1.4142]"),
        (["--topology", "small-world:40,0.1"], "K must be below the number of robots (12)"),
    ],
)
def test_bad_numbers_and_specs_exit_2(problem_file: Path, args: list[str], fragment: str) -> None:
    result = run("solve", problem_file, *args)
    assert_exit(result, 2, fragment)
    assert result.stdout == ""
    assert "not enough values" not in result.stderr and "tries" not in result.stderr


@pytest.mark.parametrize(
    ("args", "fragment"),
    [
        (["-n", "0"], "Invalid value for '--robots'"),
        (["-n", "10000000000"], "Invalid value for '--robots'"),
        (["-p", "nan"], "--percent-tasks: must be a number in (0, 100], got nan"),
        (["-p", "inf"], "--percent-tasks: must be a number in (0, 100]"),
        (["-p", "1e400"], "--percent-tasks"),
        (["-S", "1001"], "Invalid value for '--service-types'"),
        (["--seed", "-1"], "--seed: must be an integer >= 0"),
    ],
)
def test_generate_numbers(tmp_path: Path, args: list[str], fragment: str) -> None:
    base = {"-n": "12", "-p": "25", "-S": "3", "-k": "2"}
    pairs = dict(zip(args[::2], args[1::2], strict=True))
    argv = [x for k, v in {**base, **pairs}.items() for x in (k, v)]
    assert_exit(run("generate", *argv, "-o", tmp_path / "x.json"), 2, fragment)
    assert not (tmp_path / "x.json").exists()


@pytest.mark.parametrize(
    ("threshold", "fragment"),
    [
        ("runtime_s=-5", "--threshold runtime_s: must be a number in (0, 1e+12], got '-5'"),
        ("runtime_s=0", "(0, 1e+12]"),
        ("percent_utility=nan", "--threshold percent_utility: must be a number in [0, 100]"),
        ("percent_utility=101", "[0, 100]"),
        ("communication_mb=inf", "communication_mb"),
        ("speed=3", "use NAME=VALUE"),
    ],
)
def test_bad_thresholds(db_copy: Path, tmp_path: Path, threshold: str, fragment: str) -> None:
    result = run("report", "--db", db_copy, "-o", tmp_path / "rep", "--threshold", threshold)
    assert_exit(result, 2, fragment)
    assert not (tmp_path / "rep").exists()


def test_a_repeated_threshold_is_refused(db_copy: Path, tmp_path: Path) -> None:
    result = run(
        "report", "--db", db_copy, "-o", tmp_path / "r",
        "--threshold", "runtime_s=5", "--threshold", "runtime_s=6",
    )  # fmt: skip
    assert_exit(result, 2, "--threshold runtime_s: given more than once")


@pytest.mark.parametrize(
    ("args", "fragment"),
    [
        (["--workers", "0"], "Invalid value for '--workers'"),
        (["--workers", "100000"], "Invalid value for '--workers'"),
        (["--retries", "-1"], "Invalid value for '--retries'"),
        (["--db", ""], "--db: the path is empty"),
    ],
)
def test_experiment_run_numbers(tmp_path: Path, args: list[str], fragment: str) -> None:
    db = ["--db", str(tmp_path / "r.db")] if "--db" not in args else []
    assert_exit(run("experiment", "run", "quick", *db, *args), 2, fragment)
    assert not (tmp_path / "r.db").exists()


def test_parse_param_value() -> None:
    assert parse_param_value("3", int) == 3 and parse_param_value(" 2.5 ", float) == 2.5
    assert parse_param_value(7, float) == 7.0 and parse_param_value("none", int | None) is None
    for raw in ("nan", "inf", "-inf", "1e400", float("nan"), float("inf"), 10**400):
        with pytest.raises(ValueError, match="finite"):
            parse_param_value(raw, float)
    for raw in (2**63, -(2**63), "9" * 25, True, 1.5, "1.5"):
        with pytest.raises(ValueError):
            parse_param_value(raw, int)


@pytest.mark.parametrize(
    ("spec", "expected"),
    [
        ("complete", ("complete", ())),
        (" Ring ", ("ring", ())),
        ("line", ("path", ())),
        ("geometric:0.25", ("geometric", (0.25,))),
        ("small-world:4, 0.1", ("small-world", (4, 0.1))),
        ("small-world:2,0", ("small-world", (2, 0.0))),
        ("small-world:6,1", ("small-world", (6, 1.0))),
    ],
)
def test_topology_specs_accepted(spec: str, expected: tuple) -> None:
    assert check_topology_spec(spec) == expected


@pytest.mark.parametrize(
    "spec",
    [
        "small-world:4,1.5", "grid:5", "ring:3", "small-world:4", "geometric:", "small-world:0,0",
        "geometric:nan", "geometric:inf", "geometric:-1", "geometric:0", "small-world:3,0.1",
        "small-world:4,0.1,2", "small-world:x,0.1", "small-world:4,nan", "complete:1", "path:",
        "", "moon", "geometric:0x10", "geometric:1e999",
    ],
)  # fmt: skip
def test_topology_specs_refused_with_our_own_message(spec: str) -> None:
    with pytest.raises(TopologyError) as info:
        check_topology_spec(spec)
    message = str(info.value)
    assert repr(spec) in message or repr(spec.strip()) in message
    for leak in ("unpack", "could not convert", "invalid literal", "tries exceeded"):
        assert leak not in message


def test_small_world_that_cannot_connect_says_why(monkeypatch: pytest.MonkeyPatch) -> None:
    import networkx as nx

    def never(*args, **kwargs):  # type: ignore[no-untyped-def]
        raise nx.NetworkXError("Maximum number of tries exceeded")

    monkeypatch.setattr(nx, "connected_watts_strogatz_graph", never)
    with pytest.raises(TopologyError, match="no connected small-world graph") as info:
        parse_topology("small-world:2,1", 40, np.random.default_rng(0))
    assert "tries exceeded" not in str(info.value)
    with pytest.raises(TopologyError, match="K must be below the number of robots"):
        parse_topology("small-world:4,0.1", 4)


def test_the_grid_loader_uses_the_same_topology_list(tmp_path: Path) -> None:
    assert "path" in TOPOLOGY_NAMES
    base = textwrap.dedent(GRID)
    ok = tmp_path / "ok.toml"
    ok.write_text(base.replace('name = "h"', 'name = "h"\ntopology = ["path", "ring"]'))
    assert load_grid(ok).topologies == ("path", "ring")
    for spec, fragment in (("grid:5", "grid takes no argument"), ("geometric:nan", "finite")):
        bad = tmp_path / "bad.toml"
        bad.write_text(base.replace('name = "h"', f'name = "h"\ntopology = "{spec}"'))
        with pytest.raises(InvalidGridError, match=fragment):
            load_grid(bad)


# ============================================================================== exit statuses
class _Sleepy(Algorithm):  # type: ignore[type-arg]
    name = "hard-sleep"
    summary = "sleeps, then assigns nothing"
    source = "coalform"

    @dataclass(frozen=True)
    class Params:
        seconds: float = field(default=30.0, metadata={"doc": "how long to sleep"})

    Params.__qualname__ = "SleepParams"

    def run(self, problem, *, engine, rng):  # type: ignore[no-untyped-def]
        time.sleep(self.params.seconds)
        return RunResult(Allocation.empty(problem.n_robots))


class _Liar(Algorithm):  # type: ignore[type-arg]
    name = "hard-liar"
    summary = "assigns every robot a service it lacks"
    source = "coalform"

    def run(self, problem, *, engine, rng):  # type: ignore[no-untyped-def]
        task = np.zeros(problem.n_robots, dtype=np.int64)
        service = np.full(problem.n_robots, problem.service_types + 5, dtype=np.int64)
        return RunResult(Allocation(task, service))


@pytest.fixture
def fakes(monkeypatch: pytest.MonkeyPatch) -> None:
    """The two fake algorithms, registered for one test only (the registry is shared)."""
    from coalform.algorithms import registry

    for cls in (_Sleepy, _Liar):
        monkeypatch.setitem(registry._LOADED, cls.name, cls)


@pytest.mark.usefixtures("fakes")
def test_exit_statuses_of_solve(problem_file: Path, tmp_path: Path) -> None:
    assert_exit(run("solve", problem_file), 0)
    assert_exit(run("solve", problem_file, "-a", "grape"), 4)  # three service types
    assert_exit(run("solve", problem_file, "-a", "hard-liar", "--time-limit", "none"), 1)
    timed = run("solve", problem_file, "-a", "hard-sleep", "--time-limit", "0.5", "--json")
    assert_exit(timed, 3)
    assert json.loads(timed.stdout)["status"] == "timeout"
    assert_exit(run("solve", tmp_path / "none.json"), 2)


def test_exit_statuses_of_check(problem_file: Path, tmp_path: Path) -> None:
    alloc = tmp_path / "a.json"
    assert_exit(run("solve", problem_file, "--allocation-out", alloc), 0)
    assert_exit(run("check", problem_file, alloc), 0)
    alloc.write_text(json.dumps([{"robot": 0, "task": 0, "service": 99}]))
    assert_exit(run("check", problem_file, alloc), 2)  # malformed: service out of range
    records = json.loads(run("solve", problem_file, "--json").stdout)["allocation"]
    records[0]["service"] = next(
        s for s in range(3) if s not in generate(12, 25, 3, 2, seed=4).robots[0].services
    )
    alloc.write_text(json.dumps(records))
    assert_exit(run("check", problem_file, alloc), 1, "infeasible")


def test_solve_has_a_default_time_limit_that_none_lifts(problem_file: Path) -> None:
    from coalform.cli import DEFAULT_TIME_LIMIT, parse_time_limit

    assert float(DEFAULT_TIME_LIMIT) == 3600.0 and parse_time_limit("none") is None
    help_text = run("solve", "-h").stdout
    assert "[default: 3600]" in help_text and "'none' lifts it" in help_text


def test_exit_statuses_are_documented() -> None:
    for text in (run("--help").stdout, run("solve", "--help").stdout):
        flat = " ".join(text.split())
        for fragment in ("0 solved", "1 infeasible allocation or algorithm error", "2 bad input",
                         "3 time or memory limit", "4 algorithm not applicable"):  # fmt: skip
            assert fragment in flat, fragment
    # the command-line guide of the documentation site (moved there from the README)
    guide = (Path(__file__).parents[1] / "docs" / "guide" / "cli.md").read_text()
    assert "**Exit status**" in guide and "| 3 | the time or memory limit" in guide


# =============================================================================== conventions
def _commands() -> list[list[str]]:
    import typer.main

    group = typer.main.get_command(app)
    found: list[list[str]] = []

    def walk(cmd, path: list[str]) -> None:  # type: ignore[no-untyped-def]
        found.append(path)
        for name, sub in getattr(cmd, "commands", {}).items():
            walk(sub, [*path, name])

    walk(group, [])
    return found


def test_version_and_h_everywhere() -> None:
    import coalform

    result = run("--version")
    assert result.exit_code == 0 and result.stdout == f"coalform {coalform.__version__}\n"
    commands = _commands()
    assert len(commands) >= 11
    for path in commands:
        short, long = run(*path, "-h"), run(*path, "--help")
        assert short.exit_code == 0 and short.stdout == long.stdout, path
        text = short.stdout
        assert "<bool>" not in text and "<list" not in text, (path, text)
        assert "issue" not in text.lower(), (path, text)
        assert "Usage:" in text


def test_algorithm_help_lists_every_name_and_completes_them() -> None:
    from coalform.cli import _complete_algorithm

    # a fresh process: other tests register fake algorithms in this one
    code = "from coalform.algorithms.registry import available; print(' '.join(available()))"
    names = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    shown = subprocess.run(
        [sys.executable, "-m", "coalform.cli", "solve", "-h"], capture_output=True, text=True
    )
    flat = " ".join(shown.stdout.split()).replace("- ", "-")
    assert set(names.stdout.split()) >= {"optimal", "sda-m", "service-flow"}
    for name in names.stdout.split():
        assert name in flat, name
    assert _complete_algorithm("sda") == ["sda-m", "sda-sco"]
    env = {
        **os.environ,
        "_COALFORM_COMPLETE": "complete_bash",
        "COMP_WORDS": "coalform solve x.json -a rach",
        "COMP_CWORD": "4",
    }
    proc = subprocess.run(
        [sys.executable, "-c", "from coalform.cli import app; app(prog_name='coalform')"],
        capture_output=True, text=True, env=env, timeout=60,
    )  # fmt: skip
    assert "rachna" in proc.stdout and "rachna-dt" in proc.stdout, (proc.stdout, proc.stderr)


def test_the_algorithms_table_fits_80_columns() -> None:
    env = {**os.environ, "COLUMNS": "80"}
    listed = subprocess.run(  # a fresh process: other tests register fakes in this one
        [sys.executable, "-m", "coalform.cli", "algorithms", "--json"],
        capture_output=True, text=True, env=env, timeout=120,
    )  # fmt: skip
    described = {d["name"]: d for d in json.loads(listed.stdout)}
    proc = subprocess.run(
        [sys.executable, "-m", "coalform.cli", "algorithms"],
        capture_output=True, text=True, env=env, timeout=120,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.splitlines()
    assert max(len(line) for line in lines) <= 80
    assert "…" not in proc.stdout
    flat = proc.stdout.replace("│", " ")
    for name, entry in described.items():
        assert name in flat
        for param, spec in entry["params"].items():
            assert param in flat, (name, param)
            default = spec["default"]
            shown = "none" if default is None else str(default).lower()
            assert f"{param}={shown}" in flat.replace(" ", ""), (name, param)
    assert "source" not in lines[2]  # the header row: no source column unless --wide
    wide = subprocess.run(
        [sys.executable, "-m", "coalform.cli", "algorithms", "--wide"],
        capture_output=True, text=True, env={**os.environ, "COLUMNS": "160"}, timeout=120,
    )  # fmt: skip
    assert "source" in wide.stdout and "Vig" in wide.stdout


def test_plurals(tmp_path: Path) -> None:
    result = run("generate", "-n", 4, "-p", 25, "-S", 1, "-k", 1, "-o", tmp_path / "one.json")
    assert "4 robots, 1 task, 1 service type" in result.stderr
    result = run("generate", "-n", 8, "-p", 25, "-S", 2, "-k", 1, "-o", tmp_path / "two.json")
    assert "8 robots, 2 tasks, 2 service types" in result.stderr


def test_start_up_loads_no_heavy_module() -> None:
    code = (
        "import sys; from coalform.cli import app; import typer.main;"
        "typer.main.get_command(app);"
        "print(sorted(m for m in ('numpy', 'scipy', 'networkx', 'matplotlib', 'pandas', 'rich')"
        " if m in sys.modules))"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == "[]"
    heavy = "('numpy', 'scipy', 'networkx', 'matplotlib', 'pandas', 'rich', 'pydantic')"
    # typer 0.29 converts a sub-command's parameters with pydantic: `solve -h` loads it
    for argv in (["--help"], ["--version"], ["solve", "-h"]):
        if argv[0] == "solve":
            heavy = heavy.replace(", 'pydantic'", "")
        code = (
            f"import sys; sys.argv = ['coalform', *{argv!r}]; from coalform.cli import main\n"
            "try:\n    main()\nexcept SystemExit:\n    pass\n"
            f"print('LOADED', sorted(m for m in {heavy} if m in sys.modules))"
        )
        proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
        assert proc.stdout.splitlines()[-1] == "LOADED []", (argv, proc.stdout[-300:])


def test_the_lazy_package_keeps_its_public_functions() -> None:
    code = (
        "import coalform.pipeline, coalform.optimum, coalform; import sys;"
        "assert 'numpy' in sys.modules;"
        "assert callable(coalform.solve) and callable(coalform.optimal);"
        "from coalform import Problem, generate, solve, check, __version__;"
        "print(solve.__module__, coalform.optimal.__module__)"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.split() == ["coalform.pipeline", "coalform.optimum.exact"]
    proc = subprocess.run(
        [sys.executable, "-c", "import coalform, sys; print('numpy' in sys.modules)"],
        capture_output=True, text=True,
    )  # fmt: skip
    assert proc.stdout.strip() == "False"


def test_no_submodule_shares_its_name_with_a_public_name() -> None:
    """Importing a submodule sets it as an attribute of its package: ``coalform.solve`` and
    ``coalform.optimal`` must be functions, whatever has been imported."""
    import importlib.util
    import types

    import coalform

    shadowed = [n for n in coalform.__all__ if importlib.util.find_spec(f"coalform.{n}")]
    assert shadowed == []
    assert not any(isinstance(getattr(coalform, n), types.ModuleType) for n in coalform.__all__)


def test_experiment_run_refuses_a_non_file_database(tmp_path: Path) -> None:
    fifo = tmp_path / "f.db"
    os.mkfifo(fifo)
    assert_exit(run("experiment", "run", "quick", "--db", tmp_path), 2, "is a directory")
    assert_exit(run("experiment", "run", "quick", "--db", fifo), 2, "not a regular file")
    assert listing(tmp_path) == ["f.db"]  # no lock file either


# ============================================= values that pass validation never crash (#25)
def _no_traceback(*texts: str) -> None:
    for text in texts:
        assert "Traceback" not in text and "internal error" not in text, text


def test_a_time_limit_of_up_to_a_year_runs(problem_file: Path) -> None:
    for limit in ("2147484", "31622400"):  # past poll()'s 2**31 ms, up to the maximum
        result = run("solve", problem_file, "-a", "sda-m", "--time-limit", limit, "--json")
        assert_exit(result, 0)
        assert json.loads(result.stdout)["status"] == "ok"


def test_long_waits_are_made_in_chunks(monkeypatch: pytest.MonkeyPatch) -> None:
    import coalform.limits as limits

    monkeypatch.setattr(limits, "_POLL_CHUNK_S", 0.05)
    assert limits.run_limited(time.sleep, 0.3, time_limit=0.2).status == "timeout"
    assert limits.run_limited(sum, [1, 2], time_limit=0.5).value == 3
    assert limits.run_limited(sum, [1, 2], time_limit=limits.MAX_TIME_LIMIT_S).value == 3


@pytest.mark.parametrize(
    ("option", "spec", "fragment"),
    [
        ("--channel", "delay=0-99999999999999999999", "channel: delay must be at most"),
        ("--channel", "rate=" + "9" * 5000, "(5000 digits) is too large"),
        (
            "--channel",
            "loss=0.1,burst=1e400",
            "channel: burst must be at most 1,000,000,000 rounds",
        ),
        ("--failures", "crash=0.5,rejoin=9223372036854775808", "failures: rejoin must be at most"),
        ("--failures", "crash=0.5,at=0-99999999999999999999", "failures: at must be at most"),
        ("--radio", "latency=1e308s", "radio: latency must be in 0..3600 s"),
        ("--radio", "rate=1e-300bps", "radio: rate must be in 1..1e+15 bit/s"),
    ],
)
def test_network_values_beyond_their_bounds_exit_2(
    problem_file: Path, option: str, spec: str, fragment: str
) -> None:
    result = run("solve", problem_file, "-a", "sda-m", option, spec, "--json")
    assert_exit(result, 2, fragment)
    assert result.stdout == ""


@pytest.mark.parametrize(
    ("option", "spec"),
    [
        ("--channel", "delay=0-1000000000"),
        ("--channel", "loss=0.5,burst=1000000000,rate=1000000000000000"),
        ("--failures", "crash=0.5,at=999999999-1000000000,rejoin=1000000000"),
        ("--radio", "latency=3600s,rate=1bps"),
    ],
)
def test_network_values_at_their_bounds_run(problem_file: Path, option: str, spec: str) -> None:
    for algorithm in ("sda-m", "rachna", "service-flow"):
        result = run("solve", problem_file, "-a", algorithm, option, spec, "--json")
        assert_exit(result, 0)
        doc = json.loads(result.stdout)
        assert doc["status"] in ("ok", "no_assignment"), doc["message"]
        assert doc["network_time_s"] is not None and math.isfinite(doc["network_time_s"])


def test_an_overflow_is_no_memory_limit() -> None:
    from coalform.limits import run_limited

    limited = run_limited(int.__index__, 2**70, memory_limit=2**30)  # no overflow: a control
    assert limited.status == "ok"
    limited = run_limited(math.factorial, -1, memory_limit=2**30)
    assert limited.status == "error" and "ValueError" in limited.message
    limited = run_limited(np.int64, 2**70, memory_limit=2**30)
    assert limited.status == "error" and limited.message.startswith("OverflowError")
    assert "Traceback" not in limited.message and "(at " in limited.message


@pytest.mark.parametrize("algorithm", ["rachna", "sda-m", "service-flow"])
@pytest.mark.parametrize("limit", ["1", "1MB", "5MB"])
def test_a_memory_limit_too_small_to_start_exits_3(
    problem_file: Path, algorithm: str, limit: str
) -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "coalform.cli", "solve", str(problem_file), "-a", algorithm,
         "--memory-limit", limit, "--json"],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    # scipy is imported before the limit (runtime_s times the algorithm only), so a run may fit
    # in a few MB, or in the heap's top; one byte more than the address space never fits
    expected = {0, 3}
    assert proc.returncode in expected, (proc.returncode, proc.stdout[-500:], proc.stderr[-500:])
    _no_traceback(proc.stdout, proc.stderr)
    doc = json.loads(proc.stdout)
    if proc.returncode == 3:
        assert doc["status"] == "memory" and doc["message"].startswith("memory limit reached")


# ====================================================== no write that destroys a file (#25)
@pytest.mark.usefixtures("fakes")
@pytest.mark.parametrize("suffix", [".json", ".parquet"])
@pytest.mark.parametrize(
    ("args", "code"),
    [
        (["-a", "hard-sleep", "--time-limit", "0.3"], 3),
        (["-a", "hard-liar", "--time-limit", "none"], 1),
        (["-a", "grape"], 4),
    ],
)
def test_a_run_that_is_not_ok_leaves_the_allocation_file(
    problem_file: Path, tmp_path: Path, suffix: str, args: list[str], code: int
) -> None:
    out = tmp_path / f"prev{suffix}"
    assert_exit(run("solve", problem_file, "--allocation-out", out), 0)
    before, files = digest(out), listing(tmp_path)
    result = run("solve", problem_file, *args, "--allocation-out", out, "--json")
    assert_exit(result, code, f"--allocation-out: {out} not written: the run ended")
    assert digest(out) == before and listing(tmp_path) == files
    assert_exit(run("check", problem_file, out), 0)  # still the earlier, feasible allocation


def test_export_refuses_to_write_over_the_database(db_copy: Path) -> None:
    link = db_copy.parent / "link.csv"
    link.symlink_to(db_copy.name)
    hard = db_copy.parent / "hard.csv"
    os.link(db_copy, hard)
    before, files = digest(db_copy), listing(db_copy.parent)
    for db, out in [(db_copy, db_copy), (db_copy, link), (link, db_copy), (db_copy, hard),
                    (db_copy, db_copy.parent / ".." / "db" / "r.db")]:  # fmt: skip
        result = run("experiment", "export", "--db", db, "-o", out)
        if out.suffix == ".db":  # refused by its suffix before anything is opened
            assert_exit(result, 2, "must end in .csv or .parquet")
        else:
            assert_exit(result, 2, "is the results database itself")
    with ResultStore.open_readonly(db_copy) as store:
        for own in ("r.db", "r.db-wal", "r.db.lock"):
            with pytest.raises(StoreError, match="itself"):
                store.export(db_copy.parent / own)
    assert digest(db_copy) == before and listing(db_copy.parent) == files


def _killed_run(db: Path, *, keep_shm: bool) -> None:
    """A results database whose run was killed: every committed row is still in its -wal."""
    script = textwrap.dedent(
        f"""
        import os
        from coalform.experiments.grid_toml import load_grid
        from coalform.experiments.runner import run_experiment
        from coalform.experiments.store import ResultStore

        grid = load_grid({str(db.parent / "g.toml")!r})
        seen = []
        def killed(row):
            seen.append(row)
            if len(seen) == 2:
                os._exit(0)  # SIGKILL-like: no checkpoint, no clean-up
        run_experiment(grid, {str(db)!r}, workers=1, progress=False, on_result=killed)
        """
    )
    (db.parent / "g.toml").write_text(textwrap.dedent(GRID).replace("[6, 10]", "[6, 8, 10]"))
    subprocess.run([sys.executable, "-c", script], check=True, timeout=300)
    assert (db.parent / (db.name + "-wal")).stat().st_size > 0
    (db.parent / "g.toml").unlink()
    (db.parent / (db.name + ".lock")).unlink()
    if not keep_shm:
        (db.parent / (db.name + "-shm")).unlink()


def _as_unprivileged_root() -> list[str] | None:
    """A prefix that runs a command as root without CAP_DAC_OVERRIDE (permissions then hold),
    or None where that cannot be done."""
    import shutil

    if os.geteuid() != 0 or shutil.which("setpriv") is None:
        return None
    prefix = ["setpriv", "--bounding-set", "-dac_override,-dac_read_search"]
    probe = subprocess.run([*prefix, "true"], capture_output=True, timeout=30)
    return prefix if probe.returncode == 0 else None


@pytest.mark.parametrize("keep_shm", [True, False])
def test_committed_rows_in_the_wal_are_read_on_read_only_storage(
    tmp_path: Path, keep_shm: bool, monkeypatch: pytest.MonkeyPatch
) -> None:
    folder = tmp_path / "ro"
    folder.mkdir()
    db = folder / "r.db"
    _killed_run(db, keep_shm=keep_shm)
    for p in folder.iterdir():
        p.chmod(0o444)
    folder.chmod(0o555)
    before = {p.name: digest(p) for p in folder.iterdir()}
    out = tmp_path / "x.csv"
    try:
        prefix = _as_unprivileged_root()
        if prefix is not None:  # the real thing: the directory cannot be written
            cli = [*prefix, sys.executable, "-m", "coalform.cli"]
            status, export = (
                subprocess.run([*cli, *args], capture_output=True, text=True, timeout=120)
                for args in (
                    ["experiment", "status", "--db", str(db)],
                    ["experiment", "export", "--db", str(db), "-o", str(out)],
                )
            )
            assert status.returncode == 0 and export.returncode == 0, export.stderr
            text = status.stdout
        else:  # simulated: the store asks os.access whether it may write
            import coalform.experiments.store as store

            monkeypatch.setattr(store.os, "access", lambda *a, **k: False)
            status_run = run("experiment", "status", "--db", db)
            assert_exit(status_run, 0)
            assert_exit(run("experiment", "export", "--db", db, "-o", out), 0)
            text = status_run.stdout
        assert "2 of 3 trials done" in " ".join(text.split()), text
        assert out.read_text().count("\n") == 3  # the header and both committed rows
        assert {p.name: digest(p) for p in folder.iterdir()} == before
    finally:
        folder.chmod(0o755)
    assert not list(Path(tempfile.gettempdir()).glob("coalform-ro-*/r.db"))  # copies removed


# ======================================================================= refused databases
@pytest.mark.parametrize(
    ("make", "fragment"),
    [
        (lambda p, db: _foreign(p, "delete"), "not a coalform results database (tables: x)"),
        (lambda p, db: _foreign(p, "wal"), "not a coalform results database (tables: x)"),
        (lambda p, db: p.write_bytes(b"not sqlite at all\n" * 10), "not an SQLite file"),
        (lambda p, db: p.write_bytes(b"SQLite format 3\x00" + b"\xff" * 200), "not a usable"),
        (lambda p, db: _newer(p, db), "schema version 99 is newer"),
        (lambda p, db: p.write_bytes(db.read_bytes()), "neither equals nor extends it"),
    ],
)
def test_a_refused_database_is_left_byte_identical_with_nothing_beside_it(
    make, fragment: str, tmp_path: Path, results_db: Path
) -> None:
    folder = tmp_path / "d"
    folder.mkdir()
    db = folder / "x.db"
    make(db, results_db)
    grid = tmp_path / "other.toml"
    grid.write_text(textwrap.dedent(GRID).replace("[6, 10]", "[7]"))
    before, files = digest(db), listing(folder)
    result = run("experiment", "run", grid, "--db", db, "--no-progress")
    assert_exit(result, 2, fragment)
    assert digest(db) == before and listing(folder) == files  # no .lock, -wal or -shm


def _newer(path: Path, db: Path) -> None:
    path.write_bytes(db.read_bytes())
    con = sqlite3.connect(path)
    con.execute("UPDATE meta SET value = '99' WHERE key = 'schema_version'")
    con.commit()
    con.close()


def test_a_database_in_a_missing_or_read_only_directory_exits_2(tmp_path: Path) -> None:
    grid = tmp_path / "g.toml"
    grid.write_text(textwrap.dedent(GRID))
    missing = tmp_path / "missing" / "x.db"
    assert_exit(run("experiment", "run", grid, "--db", missing), 2, "missing does not exist")
    assert not missing.parent.exists()
    (tmp_path / "file").write_text("")
    assert_exit(run("experiment", "run", grid, "--db", tmp_path / "file" / "x.db"), 2,
                "is not a directory")  # fmt: skip
    locked = tmp_path / "locked"
    locked.mkdir()
    locked.chmod(0o555)
    try:
        prefix = _as_unprivileged_root()
        if prefix is not None or os.geteuid() != 0:  # the real thing
            argv = [sys.executable, "-m", "coalform.cli", "experiment", "run", str(grid)]
            argv += ["--db", str(locked / "x.db"), "--no-progress"]
            proc = subprocess.run(
                [*(prefix or []), *argv], capture_output=True, text=True, timeout=120
            )
            assert proc.returncode == 2, proc.stderr
            assert "is not writable" in proc.stderr and "Traceback" not in proc.stderr
        else:  # simulated: root may write anywhere, so make os.access say no
            import coalform.experiments.runner as runner_module

            with pytest.MonkeyPatch.context() as mp:
                mp.setattr(runner_module.os, "access", lambda *a, **k: False)
                result = run("experiment", "run", grid, "--db", locked / "x.db", "--no-progress")
            assert_exit(result, 2, "is not writable")
        assert listing(locked) == []
    finally:
        locked.chmod(0o755)


def test_a_lock_file_that_cannot_be_made_is_a_clean_error(tmp_path: Path) -> None:
    from coalform.experiments.runner import _Lock

    db = tmp_path / "x.db"
    (tmp_path / "x.db.lock").mkdir()  # the lock's name is taken by a directory
    with pytest.raises(StoreError, match="cannot create the lock file"):
        _Lock(db)


# ================================================================ input limits and decoding
@pytest.mark.parametrize("limit", ["100000000000", str(2**63 - 2), str(2**63), str(10**30)])
def test_a_huge_input_limit_reads_a_small_file(
    problem_file: Path, tmp_path: Path, limit: str
) -> None:
    alloc = tmp_path / "a.json"
    assert_exit(
        run("solve", problem_file, "--max-input-bytes", limit, "--allocation-out", alloc), 0
    )
    assert_exit(run("check", problem_file, alloc, "--max-input-bytes", limit), 0)
    assert_exit(run("convert", problem_file, tmp_path / "p.parquet", "--max-input-bytes", limit), 0)
    assert_exit(run("check", tmp_path / "p.parquet", alloc, "--max-input-bytes", limit), 0)


def test_a_file_that_grows_while_read_is_read_whole(tmp_path: Path, monkeypatch) -> None:
    from coalform.problem import io

    path = tmp_path / "grow.json"
    path.write_bytes(b"[1]")
    real_fstat = os.fstat

    def stale(fd: int) -> os.stat_result:  # the size seen before the file grew
        st = real_fstat(fd)
        return os.stat_result((st.st_mode, *st[1:6], 1, *st[7:]))

    monkeypatch.setattr(io.os, "fstat", stale)
    assert io.read_bounded(path) == b"[1]"


@pytest.mark.parametrize(("key", "depth"), [("generator", 100_000), ("service_types", 100_000)])
def test_deeply_nested_parquet_metadata_exits_2(
    problem_file: Path, tmp_path: Path, key: str, depth: int
) -> None:
    import pyarrow.parquet as pq

    plain = tmp_path / "p.parquet"
    assert_exit(run("convert", problem_file, plain), 0)
    table = pq.read_table(plain)
    meta = dict(table.schema.metadata)
    meta[key.encode()] = b"[" * depth + b"]" * depth
    deep = tmp_path / "deep.parquet"
    pq.write_table(table.replace_schema_metadata(meta), deep)
    alloc = tmp_path / "a.json"
    assert_exit(run("solve", problem_file, "--allocation-out", alloc), 0)
    for result in (
        run("solve", deep),
        run("check", deep, alloc),
        run("convert", deep, tmp_path / "o.json"),
    ):
        assert_exit(result, 2, f"{key}: the file's metadata value is nested too deeply")
        assert len(result.stderr) < 500
    assert not (tmp_path / "o.json").exists()


@pytest.mark.parametrize(
    ("form", "edit", "where"),
    [
        ("records", lambda t: t.replace('"task"', '"task": 99, "task"', 1), "[0].task"),
        ("records", lambda t: '{"allocation": ' + t + ', "allocation": []}', "allocation"),
        (
            "records",
            lambda t: '{"algorithm": 1, "algorithm": 2, "allocation": ' + t + "}",
            "algorithm",
        ),
        ("columns", lambda t: t.replace('"robot"', '"robot": [], "robot"', 1), "robot"),
        ("columns", lambda t: t.replace('"format"', '"format": "x", "format"', 1), "format"),
        (
            "columns",
            lambda t: '{"allocation": ' + t.replace('"task"', '"task": [], "task"', 1) + "}",
            "allocation.task",
        ),
    ],
)
def test_duplicate_keys_in_an_allocation_file_exit_2(
    problem_file: Path, tmp_path: Path, form: str, edit, where: str
) -> None:
    solved = run("solve", problem_file, "--json", "--allocation-format", form)
    text = json.dumps(json.loads(solved.stdout)["allocation"])
    path = tmp_path / "a.json"
    path.write_text(text)
    assert_exit(run("check", problem_file, path), 0)
    path.write_text(edit(text))
    assert_exit(run("check", problem_file, path), 2, f"{where}: key given more than once")


def test_an_allocation_with_colons_in_its_strings_still_takes_the_fast_path(
    problem_file: Path, tmp_path: Path
) -> None:
    solved = json.loads(run("solve", problem_file, "--json").stdout)
    path = tmp_path / "a.json"
    path.write_text(json.dumps({"note": "a:b", "x": {"y:": [1, {"z": 2}]}, **solved}))
    assert_exit(run("check", problem_file, path), 0)


# ====================================================== grids refused up front, briefly (#25)
def _grid_text(**fields: str) -> str:
    base = {"name": '"h"', "robots": "[6, 10]", "percent_tasks": "[50]",
            "compositions": "[[2, 1]]", "time_limit": "30"}  # fmt: skip
    lines = [f"{k} = {v}" for k, v in {**base, **fields}.items()]
    return "\n".join([*lines, "[[algorithms]]", 'name = "optimal"', ""])


@pytest.mark.parametrize(
    ("fields", "size"),
    [
        ({"instances": "1000000000"}, "the grid has 2,000,000,000 trials"),
        ({"instances": str(2**63 - 1)}, "the grid has 18,446,744,073,709,551,614 trials"),
        (
            {
                "robots": str(list(range(1, 1001))),
                "percent_tasks": str(list(range(1, 101))),
                "compositions": str([[s, 1] for s in range(1, 11)]),
            },
            "the grid has 1,000,000 trials (1,000 robot sizes x 100 percent values x "
            "10 compositions x 1 instance",
        ),
    ],
)
def test_a_huge_grid_is_refused_at_once_with_its_size(
    tmp_path: Path, fields: dict[str, str], size: str
) -> None:
    path = tmp_path / "g.toml"
    path.write_text(_grid_text(**fields))
    for command in (
        ["experiment", "show", path],
        ["experiment", "run", path, "--db", tmp_path / "r.db"],
    ):
        started = time.perf_counter()
        result = run(*command)
        assert_exit(result, 2, size, "more than the limit of 100,000", "--max-trials")
        assert time.perf_counter() - started < 10
        assert result.stderr.count("\n") <= 3
    assert not (tmp_path / "r.db").exists() and not (tmp_path / "r.db.lock").exists()


def test_max_trials_lifts_or_lowers_the_limit(tmp_path: Path) -> None:
    from coalform.experiments import cli as experiment_cli
    from coalform.experiments.grid import MAX_TRIALS

    assert experiment_cli._DEFAULT_MAX_TRIALS == MAX_TRIALS
    path = tmp_path / "g.toml"
    path.write_text(_grid_text(instances="3"))
    assert_exit(run("experiment", "show", path, "--max-trials", "5"), 2, "6 trials", "limit of 5")
    assert_exit(run("experiment", "show", path, "--max-trials", "6"), 0)
    assert_exit(run("experiment", "show", path, "--max-trials", "none"), 0)
    for bad in ("0", "-1", "nan", "1e3", "9" * 30, ""):
        assert_exit(
            run("experiment", "show", path, "--max-trials", bad), 2, "--max-trials: must be"
        )
    with pytest.raises(InvalidGridError, match="limit of 5"):
        load_grid(path, max_trials=5)


def test_the_exact_count_applies_the_rules(tmp_path: Path) -> None:
    path = tmp_path / "g.toml"
    rules = '\n[[rules]]\nwhen = { robots = 6 }\nrequire = { robots = 7 }\nreason = "no 6"\n'
    path.write_text(_grid_text(instances="3") + rules)
    grid = load_grid(path, max_trials=3)  # the product is 6, the rules leave 3
    assert grid.count_trials(3) == (3, True) == (len(grid.trials()), True)


def test_validation_output_is_bounded(tmp_path: Path) -> None:
    path = tmp_path / "g.toml"
    robots = list(range(1, 1001))
    percent = [round(0.001 * i, 3) for i in range(1, 1001)]
    path.write_text(
        _grid_text(robots=str(robots), percent_tasks=str(percent), compositions="[[1, 1], [2, 1]]")
    )
    started = time.perf_counter()
    result = run("experiment", "show", path, "--max-trials", "none")
    assert time.perf_counter() - started < 60  # about 4 s on an idle core
    assert_exit(result, 2, "... and ", "more")
    assert len(result.stderr) < 20_000 and result.stderr.count("\n") <= 60
    lines = [line for line in result.stderr.splitlines() if "less than one task" in line]
    assert len(lines) == len(set(lines))  # a pair is reported once, whatever the compositions


@pytest.mark.parametrize(
    ("fields", "fragment"),
    [
        ({"robots": "[1000000000000]"}, "robots[0]: must be <= 1,000,000,000"),
        ({"robots": "[10, 20, 40]", "topology": '"small-world:30,0.1"'},
         "topology: topology 'small-world:30,0.1': K must be below the number of robots (10)"),
        ({"compositions": "[[5000, 1]]"}, "compositions[0]: service_types must be in 1..1000"),
        ({"service_types": "[5000]", "services_per_robot": "[1]", "compositions": None},
         "service_types[0]: must be <= 1,000"),
        ({"percent_tasks": "[nan]"}, "percent_tasks[0]: must be a finite number, got nan"),
        ({"percent_tasks": "[inf]"}, "percent_tasks[0]: must be a finite number, got inf"),
        ({"base_seed": str(2**63)}, "base_seed: must be an integer in 0..2**63-1"),
        ({"robots": "[" * 5000 + "]" * 5000}, "nested too deeply"),
        ({"robots": "[" + "9" * 5000 + "]"}, "not TOML this program accepts: Exceeds the limit"),
        ({"robots": "[" * 300 + "]" * 300}, "robots[0]: must be an integer, got [[[["),
        ({"channel": '"delay=0-99999999999999999999"'}, "channel: delay must be at most"),
        ({"memory_limit": "1" + "0" * 400}, "memory_limit: memory size 1000"),
        ({"time_limit": "1" + "0" * 400}, "time_limit: 1000"),
        ({"optimum_time_limit": "-1" + "0" * 400}, "optimum_time_limit: -1000"),
        ({"failures": '"crash=0.5,rejoin=9223372036854775808"'}, "rejoin must be at most"),
        ({"radio": '"latency=1e308s"'}, "radio: latency must be in 0..3600 s"),
    ],
)  # fmt: skip
def test_grid_values_that_could_never_run_are_refused_before_any_trial(
    tmp_path: Path, fields: dict[str, str | None], fragment: str
) -> None:
    text = _grid_text(**{k: v for k, v in fields.items() if v is not None})
    if fields.get("compositions", "") is None:
        text = text.replace("compositions = [[2, 1]]\n", "")
    path = tmp_path / "g.toml"
    path.write_text(text)
    for command in (
        ["experiment", "show", path],
        ["experiment", "run", path, "--db", tmp_path / "r.db"],
    ):
        result = run(*command)
        assert_exit(result, 2, fragment)
        assert len(result.stderr) < 2_000
    assert not (tmp_path / "r.db").exists()


def test_a_grid_time_limit_of_a_month_runs(tmp_path: Path) -> None:
    path = tmp_path / "g.toml"
    path.write_text(_grid_text(robots="[6]", time_limit='"720h"'))
    db = tmp_path / "r.db"
    assert_exit(run("experiment", "run", path, "--db", db, "--no-progress", "-w", "1"), 0)
    with ResultStore.open_readonly(db) as store:
        frame = store.frame()
    assert list(frame["status"]) == ["ok"] and list(frame["time_limit_s"]) == [720 * 3600.0]


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_a_signal_ends_solve_with_its_documented_status(
    tmp_path: Path, sig: signal.Signals
) -> None:
    problem = tmp_path / "big.json"
    save_problem(generate(3000, 30, 5, 2, seed=1), problem)
    out = tmp_path / "a.json"
    out.write_text("previous")
    proc = subprocess.Popen(
        [sys.executable, "-m", "coalform.cli", "solve", str(problem), "-a", "sda-sco",
         "--time-limit", "120", "--allocation-out", str(out)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    time.sleep(3)
    proc.send_signal(sig)
    stdout, stderr = proc.communicate(timeout=60)
    # 130 or 143 as a shell shows them: Python exits 130 on SIGINT (killed by it, -2, if it
    # came before the interpreter was up), SIGTERM kills the process (-15)
    expected = {130, -signal.SIGINT} if sig == signal.SIGINT else {-signal.SIGTERM}
    assert proc.returncode in expected, (proc.returncode, stderr)
    assert "Traceback" not in stdout + stderr
    assert out.read_text() == "previous" and listing(tmp_path) == ["a.json", "big.json"]
