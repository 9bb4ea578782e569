"""Fuzzing the command line: mutated problem and allocation files, and hostile arguments.

Every run must end with an exit status in the documented set (0..4), print no traceback, keep
stderr bounded, and leave every file that existed before it unchanged. Runs are in-process
(typer's CliRunner) with a bounded number of examples; a few go through a real process.
"""

from __future__ import annotations

import copy
import hashlib
import json
import sqlite3
import subprocess
import sys
import textwrap
from pathlib import Path
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from coalform.cli import app
from coalform.experiments.grid import load_grid
from coalform.experiments.runner import run_experiment
from coalform.problem.generate import generate
from coalform.problem.io import dump_problem

EXIT_CODES = {0, 1, 2, 3, 4}
MAX_STDERR = 100_000
"""Characters of stderr a run may print (a mutation adds at most a few dozen issues)."""

runner = CliRunner()
FUZZ = settings(
    max_examples=30,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
    derandomize=False,
)


class Workspace:
    """Input files that must never change, and a folder for outputs."""

    def __init__(self, root: Path) -> None:
        self.root = root
        self.problem = root / "p.json"
        self.problem.write_text(dump_problem(generate(10, 30, 3, 2, seed=1)))
        solved = runner.invoke(app, ["solve", str(self.problem), "--json", "--time-limit", "none"])
        assert solved.exit_code == 0, solved.stderr
        self.allocation = root / "a.json"
        self.allocation.write_text(json.dumps(json.loads(solved.stdout)["allocation"]))
        self.sentinel = root / "keep.txt"
        self.sentinel.write_text("must not change\n")
        self.empty_db = root / "empty.db"
        self.empty_db.write_bytes(b"")
        self.foreign_db = root / "foreign.db"
        con = sqlite3.connect(self.foreign_db)
        con.execute("CREATE TABLE x (a)")
        con.commit()
        con.close()
        grid = root / "g.toml"
        grid.write_text(
            textwrap.dedent(
                """
                name = "fz"
                instances = 1
                robots = [6]
                percent_tasks = [50]
                compositions = [[2, 1]]
                time_limit = 30
                [[algorithms]]
                name = "optimal"
                """
            )
        )
        self.db = root / "r.db"
        run_experiment(load_grid(grid), self.db, workers=1, progress=False)
        (root / "r.db.lock").unlink(missing_ok=True)
        self.folder = root / "adir"
        self.folder.mkdir()
        self.out = root / "out"
        self.out.mkdir()
        self.counter = 0

    def snapshot(self) -> dict[str, str]:
        return {
            str(p.relative_to(self.root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(self.root.rglob("*"))
            if p.is_file() and self.out not in p.parents
        }

    def fresh(self, suffix: str = ".json") -> str:
        self.counter += 1
        return str(self.out / f"o{self.counter}{suffix}")


@pytest.fixture(scope="module")
def ws(tmp_path_factory: pytest.TempPathFactory) -> Workspace:
    return Workspace(tmp_path_factory.mktemp("fuzz"))


def invoke_checked(ws: Workspace, args: list[str]) -> Any:
    before = ws.snapshot()
    result = runner.invoke(app, args)
    assert result.exception is None or isinstance(result.exception, SystemExit), (
        args,
        repr(result.exception),
    )
    assert result.exit_code in EXIT_CODES, (args, result.exit_code, result.stderr)
    assert "Traceback" not in result.stderr, (args, result.stderr)
    assert "internal error" not in result.stderr, (args, result.stderr)
    assert len(result.stderr) <= MAX_STDERR, (args, len(result.stderr))
    assert ws.snapshot() == before, args  # no pre-existing file changed
    return result


# ------------------------------------------------------------------------ document mutations
json_leaf = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(min_value=-(2**70), max_value=2**70),
    st.sampled_from([0, -1, 1, 2, 10**9, 10**9 + 1, 2**63, -(2**63) - 1]),
    st.floats(allow_nan=False, allow_infinity=False),
    st.text(max_size=12),
    st.sampled_from(["", "0", "1", "[red]x[/red]", "\u202e", "é", "coalform.problem/1"]),
)
json_value = st.recursive(
    json_leaf,
    lambda inner: (
        st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=6), inner, max_size=4)
    ),
    max_leaves=10,
)


def _paths(doc: Any, prefix: tuple[Any, ...] = ()) -> list[tuple[Any, ...]]:
    found = [prefix]
    if isinstance(doc, dict):
        for key, value in doc.items():
            found += _paths(value, (*prefix, key))
    elif isinstance(doc, list):
        for i, value in enumerate(doc):
            found += _paths(value, (*prefix, i))
    return found


def _at(doc: Any, path: tuple[Any, ...]) -> Any:
    for step in path:
        doc = doc[step]
    return doc


@st.composite
def mutated_document(draw: st.DrawFn, base: Any) -> bytes:
    """``base`` (a JSON document) after a few structural mutations, then encoding damage."""
    doc = copy.deepcopy(base)
    for _ in range(draw(st.integers(1, 3))):
        paths = _paths(doc)
        path = draw(st.sampled_from(paths))
        op = draw(st.sampled_from(["set", "delete", "duplicate", "wrap"]))
        if not path:
            if op == "set":
                doc = draw(json_value)
            continue
        parent, key = _at(doc, path[:-1]), path[-1]
        if op == "set":
            parent[key] = draw(json_value)
        elif op == "delete":
            del parent[key]
        elif op == "duplicate" and isinstance(parent, list):
            parent.extend([copy.deepcopy(parent[key])] * draw(st.integers(1, 20)))
        else:
            parent[key] = [parent[key]] if draw(st.booleans()) else {"x": parent[key]}
    text = json.dumps(doc)
    data = text.encode("utf-8")
    damage = draw(st.sampled_from(["none", "none", "truncate", "bytes", "utf16", "bom", "const"]))
    if damage == "truncate":
        data = data[: draw(st.integers(0, max(0, len(data) - 1)))]
    elif damage == "bytes":
        at = draw(st.integers(0, len(data)))
        data = data[:at] + draw(st.binary(min_size=1, max_size=8)) + data[at:]
    elif damage == "utf16":
        data = text.encode("utf-16")
    elif damage == "bom":
        data = b"\xef\xbb\xbf" + data
    elif damage == "const":
        token = draw(st.sampled_from(["NaN", "Infinity", "-Infinity", "1e999", "9" * 5000]))
        data = data.replace(b"1", token.encode(), 1)
    return data


def _problem_doc(ws: Workspace) -> Any:
    return json.loads(ws.problem.read_text())


@FUZZ
@given(data=st.data())
def test_mutated_problem_files(ws: Workspace, data: st.DataObject) -> None:
    path = Path(ws.fresh(".json"))
    path.write_bytes(data.draw(mutated_document(_problem_doc(ws))))
    algorithm = data.draw(st.sampled_from(["optimal", "service-flow", "sda-m", "rachna-dt"]))
    invoke_checked(ws, ["solve", str(path), "-a", algorithm, "--time-limit", "20", "--json"])
    invoke_checked(ws, ["check", str(path), str(ws.allocation)])


@FUZZ
@given(data=st.data())
def test_mutated_allocation_files(ws: Workspace, data: st.DataObject) -> None:
    base = json.loads(ws.allocation.read_text())
    if data.draw(st.booleans()):
        base = {"allocation": base, "algorithm": "x"}
    path = Path(ws.fresh(".json"))
    path.write_bytes(data.draw(mutated_document(base)))
    result = invoke_checked(ws, ["check", str(path), str(path), "--json"])
    assert result.exit_code == 2  # the allocation is no problem file
    invoke_checked(ws, ["check", str(ws.problem), str(path)])


# ---------------------------------------------------------------------------- argument fuzzing
NUMBERS = ["0", "-1", "1", "3", "12", "nan", "inf", "-inf", "1e300", "99999999999999999999",
           "1.5", "abc", "", " ", "0x10", "١٢", "1_000", "+5"]  # fmt: skip
TIME_LIMITS = ["nan", "inf", "-1", "0", "1e300", "abc", "", "3", "20"]
TOPOLOGIES = ["complete", "ring", "path", "grid", "grid:5", "ring:3", "geometric:0.9",
              "geometric:", "geometric:nan", "small-world:4,1.5", "small-world:4",
              "small-world:0,0", "small-world:2,0.5", "moon", "", "small-world:2,.5,1"]  # fmt: skip
PARAMS = ["time_limit=nan", "time_limit=5", "method=milp", "method=x", "=", "a", "a=b",
          "max_rounds=50", "max_rounds=-1", "max_rounds=1e3", "eps_inc=nan", "eps_dec=2",
          "trace=maybe", "eps_inc=0", "tolerance=inf"]  # fmt: skip
MEMORY = ["lots", "0", "99999999999999999999GB", "2GB", "", "1e300GB", "none"]
NETWORK = ["loss=nan", "loss=0.1", "x", "crash=2", "crash=0.2,at=1-3", "waypoint:1",
           "rate=-1", "loss=1e300", "", "none", "latency=2ms,rate=250kbps"]  # fmt: skip
ALGORITHMS = ["optimal", "grape", "rachna", "rachna-dt", "sda-m", "service-flow", "nope", ""]


@st.composite
def generate_args(draw: st.DrawFn, ws: Workspace) -> list[str]:
    robots = draw(st.sampled_from(["0", "-5", "1", "8", "40", "nan", "1e300", "10000000000", ""]))
    args = ["generate", "-n", robots, "-p", draw(st.sampled_from(NUMBERS)),
            "-S", draw(st.sampled_from(NUMBERS)), "-k", draw(st.sampled_from(NUMBERS))]  # fmt: skip
    if draw(st.booleans()):
        args += ["--seed", draw(st.sampled_from(NUMBERS))]
    out = draw(st.sampled_from(["fresh", "", ".", "dir", "dir/", "slash/"]))
    path = {"fresh": ws.fresh(), "dir": str(ws.folder), "dir/": f"{ws.folder}/",
            "slash/": ws.fresh("/")}.get(out, out)  # fmt: skip
    return [*args, "-o", path]


@st.composite
def solve_args(draw: st.DrawFn, ws: Workspace) -> list[str]:
    problem = draw(st.sampled_from([str(ws.problem), str(ws.folder), ws.fresh(), ""]))
    args = ["solve", problem, "--time-limit", draw(st.sampled_from(TIME_LIMITS))]
    if draw(st.booleans()):
        args += ["-a", draw(st.sampled_from(ALGORITHMS))]
    for param in draw(st.lists(st.sampled_from(PARAMS), max_size=3)):
        args += ["--param", param]
    if draw(st.booleans()):
        args += ["--topology", draw(st.sampled_from(TOPOLOGIES))]
    if draw(st.booleans()):
        args += ["--seed", draw(st.sampled_from(NUMBERS))]
    if draw(st.booleans()):
        args += ["--memory-limit", draw(st.sampled_from(MEMORY))]
    if draw(st.booleans()):
        option = draw(st.sampled_from(["--channel", "--failures", "--mobility", "--radio"]))
        args += [option, draw(st.sampled_from(NETWORK))]
    if draw(st.booleans()):
        args += ["--allocation-out", draw(st.sampled_from([ws.fresh(), "", str(ws.folder)]))]
    if draw(st.booleans()):
        args.append("--json")
    return args


@st.composite
def results_args(draw: st.DrawFn, ws: Workspace) -> list[str]:
    dbs = [str(ws.empty_db), str(ws.foreign_db), str(ws.folder), ws.fresh(".db"), ""]
    command = draw(st.sampled_from(["status", "export", "report"]))
    if command != "report":
        dbs.append(str(ws.db))  # a real report takes seconds: only its refusals are fuzzed
    db = draw(st.sampled_from(dbs))
    if command == "status":
        return ["experiment", "status", "--db", db]
    if command == "export":
        out = draw(st.sampled_from([ws.fresh(".csv"), ws.fresh(".parquet"), ws.fresh(".txt"),
                                    "", str(ws.folder), str(ws.sentinel)]))  # fmt: skip
        return ["experiment", "export", "--db", db, "-o", out]
    thresholds = draw(
        st.lists(
            st.sampled_from(["runtime_s=-5", "percent_utility=nan", "runtime_s=60", "x=1",
                             "runtime_s", "communication_mb=inf", "success_percent=101"]),
            max_size=3,
        )
    )  # fmt: skip
    out = draw(st.sampled_from([ws.fresh(""), "", str(ws.sentinel), str(ws.folder)]))
    args = ["report", "--db", db, "-o", out]
    for th in thresholds:
        args += ["--threshold", th]
    return args


@settings(FUZZ, max_examples=60)
@given(data=st.data())
def test_hostile_arguments(ws: Workspace, data: st.DataObject) -> None:
    kind = data.draw(st.sampled_from(["generate", "solve", "results", "junk"]))
    if kind == "generate":
        args = data.draw(generate_args(ws))
    elif kind == "solve":
        args = data.draw(solve_args(ws))
    elif kind == "results":
        args = data.draw(results_args(ws))
    else:
        words = ["solve", "check", "generate", "experiment", "report", "algorithms",
                 "demo", "-h", "--version", "--json", "--wide", "-o", "--db", "--nope", "",
                 "-"]  # fmt: skip
        args = data.draw(st.lists(st.sampled_from(words), min_size=1, max_size=4))
        if "demo" in args or ("experiment" in args and "run" in args):
            args = ["--version"]  # these run whole experiments
    result = invoke_checked(ws, args)
    if args[:2] == ["experiment", "export"] and args[-1] == str(ws.sentinel):
        assert result.exit_code == 2  # a .txt sentinel is refused by its suffix, never written


# ------------------------------------------------------------------------- real processes
@settings(FUZZ, max_examples=4)
@given(data=st.data())
def test_mutated_problem_files_in_a_real_process(ws: Workspace, data: st.DataObject) -> None:
    path = Path(ws.fresh(".json"))
    path.write_bytes(data.draw(mutated_document(_problem_doc(ws))))
    before = ws.snapshot()
    proc = subprocess.run(
        [sys.executable, "-m", "coalform.cli", "solve", str(path), "--time-limit", "20"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode in EXIT_CODES, (proc.returncode, proc.stderr)
    assert "Traceback" not in proc.stderr and "internal error" not in proc.stderr, proc.stderr
    assert len(proc.stderr) <= MAX_STDERR
    assert ws.snapshot() == before


@pytest.mark.parametrize(
    "args",
    [
        ["solve", "{problem}", "--time-limit", "nan"],
        ["solve", "{problem}", "--memory-limit", "99999999999999999999GB"],
        ["generate", "-n", "5", "-p", "50", "-S", "2", "-k", "1", "-o", ""],
        ["report", "--db", "{foreign}", "-o", "{out}"],
        ["experiment", "status", "--db", "{empty}"],
    ],
)
def test_hostile_arguments_in_a_real_process(ws: Workspace, args: list[str]) -> None:
    fill = {"problem": ws.problem, "foreign": ws.foreign_db, "empty": ws.empty_db,
            "out": ws.fresh("")}  # fmt: skip
    argv = [a.format(**fill) for a in args]
    before = ws.snapshot()
    proc = subprocess.run(
        [sys.executable, "-m", "coalform.cli", *argv], capture_output=True, text=True, timeout=120
    )
    assert proc.returncode == 2, (argv, proc.stderr)
    assert proc.stderr.startswith("error: ") and "Traceback" not in proc.stderr
    assert proc.stderr.count("\n") == 1  # one line, said once
    assert ws.snapshot() == before
