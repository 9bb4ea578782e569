"""Fuzzing the command line: mutated problem and allocation files, and hostile arguments.

Every run must end with an exit status in the documented set (0..4), print no traceback, keep
stderr bounded, and leave every file that existed before it unchanged. Runs are in-process
(typer's CliRunner) with a bounded number of examples; a few go through a real process.
"""

from __future__ import annotations

import copy
import hashlib
import json
import math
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
from coalform.experiments.grid import MAX_ROBOTS, MAX_TRIALS
from coalform.experiments.grid_toml import load_grid
from coalform.experiments.runner import run_experiment
from coalform.limits import MAX_TIME_LIMIT_S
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
    assert "Traceback" not in result.stdout, (args, result.stdout[-2000:])  # tables, JSON
    assert "internal error" not in result.stderr, (args, result.stderr)
    assert len(result.stderr) <= MAX_STDERR, (args, len(result.stderr))
    assert ws.snapshot() == before, args  # no pre-existing file changed
    return result


# ------------------------------------------------------------------------ document mutations
BOUNDARY_INTS = [2**31 - 1, 2**31, 2**32, 2**53, 2**53 + 1, 2**63 - 2, 2**63 - 1, 2**63,
                 2**64, -(2**31) - 1, -(2**63) - 1, 10**20, 10**400]  # fmt: skip
"""Integers where a C int, a double's mantissa, int64 and uint64 end (and far beyond)."""
huge_ints = st.one_of(
    st.sampled_from(BOUNDARY_INTS), st.integers(min_value=-(2**70), max_value=2**70)
)
DEPTHS = [50, 999, 5_000, 100_000]
"""Nesting depths: below, at and far beyond the interpreter's recursion limit."""


def deep_text(depth: int, kind: str = "list") -> str:
    """``depth`` nested empty lists (or tables) as JSON/TOML text (no encoder nests this far)."""
    if kind == "list":
        return "[" * depth + "]" * depth
    return '{"a": ' * depth + "1" + "}" * depth


json_leaf = st.one_of(
    st.none(),
    st.booleans(),
    huge_ints,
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
    damage = draw(
        st.sampled_from(["none", "none", "truncate", "bytes", "utf16", "bom", "const", "deep"])
    )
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
    elif damage == "deep":  # a value nested past any recursion limit
        deep = deep_text(draw(st.sampled_from(DEPTHS)), draw(st.sampled_from(["list", "dict"])))
        data = data.replace(b"1", deep.encode(), 1)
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


# ------------------------------------------------------------------------------ grid numbers
NON_FINITE = [math.nan, math.inf, -math.inf]


def toml_value(value: Any) -> str:
    """``value`` as TOML text (``nan`` and ``inf`` included; a str is taken as raw TOML when it
    starts with ``[`` or ``{`` or is all digits: how deep nesting and 5,000-digit integers get
    in)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return (
            "nan"
            if math.isnan(value)
            else ("inf" if value > 0 else "-inf")
            if math.isinf(value)
            else repr(value)
        )
    if isinstance(value, int):
        return str(value)
    if isinstance(value, str):
        raw = value[:1] in "[{" or value.isdigit()  # deep nesting, an integer too long for int()
        return value if raw else json.dumps(value)
    if isinstance(value, list):
        return "[" + ", ".join(toml_value(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{" + ", ".join(f"{k} = {toml_value(v)}" for k, v in value.items()) + "}"
    raise TypeError(value)


grid_number = st.one_of(
    st.sampled_from(NON_FINITE),
    huge_ints,
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([0, -1, 1, 0.5, 1e-300, 1e300, "10min", "8GB", "", "nan", "9" * 5000]),
    st.sampled_from(DEPTHS).map(lambda d: deep_text(min(d, 5_000))),  # tomllib's own limit
)
"""A value for a numeric grid key: non-finite, huge, tiny, of the wrong type, or deep."""

GRID_BASE: dict[str, Any] = {
    "name": "fz",
    "instances": 1,
    "robots": [6],
    "percent_tasks": [50],
    "compositions": [[2, 1]],
    "time_limit": 30,
}
NUMERIC_GRID_KEYS = ["base_seed", "instances", "robots", "percent_tasks", "compositions",
                     "service_types", "services_per_robot", "time_limit", "memory_limit",
                     "optimum_time_limit", "algorithms.time_limit", "algorithms.memory_limit",
                     "algorithms.params", "rules.when", "rules.require"]  # fmt: skip


@st.composite
def grid_documents(draw: st.DrawFn) -> str:
    """A small grid whose numeric keys (one or more) got a hostile value (as TOML text)."""
    top = dict(GRID_BASE)
    algo: dict[str, Any] = {"name": draw(st.sampled_from(["optimal", "service-flow"]))}
    rule: dict[str, Any] | None = None
    for key in draw(st.lists(st.sampled_from(NUMERIC_GRID_KEYS), min_size=1, max_size=3)):
        value = draw(grid_number)
        listed = draw(st.booleans()) and key in ("robots", "percent_tasks", "service_types",
                                                  "services_per_robot")  # fmt: skip
        if key in ("service_types", "services_per_robot"):
            top.pop("compositions", None)
            top.setdefault("service_types", [2])
            top.setdefault("services_per_robot", [1])
        if key == "compositions":
            value = [[value, 1]] if draw(st.booleans()) else [[2, value]]
        elif key.startswith("algorithms."):
            field = key.split(".")[1]
            algo[field] = {"time_limit": value} if field == "params" else value
            continue
        elif key.startswith("rules."):
            field = draw(st.sampled_from(["robots", "percent_tasks", "tasks"]))
            cond = draw(st.sampled_from(["eq", "in", "bounds"]))
            cell = value if cond == "eq" else [value] if cond == "in" else {"min": value}
            rule = rule or {"require": {"robots": 6}}
            rule[key.split(".")[1]] = {field: cell}
            continue
        top[key] = [value] if listed else value
    lines = [f"{k} = {toml_value(v)}" for k, v in top.items()]
    lines += ["[[algorithms]]", *(f"{k} = {toml_value(v)}" for k, v in algo.items())]
    if rule is not None:
        lines += ["[[rules]]", *(f"{k} = {toml_value(v)}" for k, v in rule.items())]
    return "\n".join(lines) + "\n"


@settings(FUZZ, max_examples=60)
@given(text=grid_documents())
def test_hostile_grid_numbers(ws: Workspace, text: str) -> None:
    path = Path(ws.fresh(".toml"))
    path.write_text(text)
    shown = invoke_checked(ws, ["experiment", "show", str(path)])
    assert shown.exit_code in (0, 2), shown.stderr
    if shown.exit_code == 2:  # refused by show: refused by run before anything is written
        db = Path(ws.fresh(".db"))
        refused = invoke_checked(ws, ["experiment", "run", str(path), "--db", str(db)])
        assert refused.exit_code == 2 and refused.stderr == shown.stderr
        assert not db.exists() and not db.with_name(db.name + ".lock").exists()
    else:  # accepted: every number the trials carry is finite and within its range
        grid = load_grid(path)
        trials = grid.trials()
        assert len(trials) <= MAX_TRIALS  # a rule may exclude every trial: 0 is a grid, too
        for t in trials:
            assert 1 <= t.robots <= MAX_ROBOTS and 0 < t.percent_tasks <= 100 and t.tasks >= 1
            assert 1 <= t.services_per_robot <= t.service_types <= 1000
            assert 0 < t.time_limit_s <= MAX_TIME_LIMIT_S and math.isfinite(t.time_limit_s)
            assert 0 <= t.seed < 2**63 and 0 <= t.run_seed < 2**63


# --------------------------------------------------------------------------- file metadata
@st.composite
def metadata_values(draw: st.DrawFn) -> bytes:
    kind = draw(st.sampled_from(["json", "deep", "int", "bytes", "text"]))
    if kind == "json":
        return json.dumps(draw(json_value)).encode()
    if kind == "deep":
        return deep_text(
            draw(st.sampled_from(DEPTHS)), draw(st.sampled_from(["list", "dict"]))
        ).encode()
    if kind == "int":
        return str(draw(huge_ints)).encode()
    if kind == "bytes":
        return draw(st.binary(max_size=40))
    return draw(st.text(max_size=40)).encode("utf-8", "surrogatepass")


@FUZZ
@given(data=st.data())
def test_mutated_parquet_metadata(ws: Workspace, data: st.DataObject) -> None:
    import pyarrow.parquet as pq

    base = ws.root / "base.parquet"
    if not base.exists():
        assert runner.invoke(app, ["convert", str(ws.problem), str(base)]).exit_code == 0
    table = pq.read_table(base)
    meta = dict(table.schema.metadata or {})
    keys = st.sampled_from([b"format", b"service_types", b"generator", b"other"])
    for key in data.draw(st.lists(keys, min_size=1, max_size=3)):
        if data.draw(st.booleans()) and key in meta:
            del meta[key]
        else:
            meta[key] = data.draw(metadata_values())
    path = Path(ws.fresh(".parquet"))
    pq.write_table(table.replace_schema_metadata(meta), path)
    invoke_checked(ws, ["solve", str(path), "--time-limit", "20", "--json"])
    invoke_checked(ws, ["check", str(path), str(ws.allocation)])
    invoke_checked(ws, ["convert", str(path), ws.fresh(".json")])


# ---------------------------------------------------- writers: a failed run changes nothing
def _writers(ws: Workspace) -> dict[str, Any]:
    """Per writer, how to make it fail (each way a run that does not end ok) at ``out``."""
    p, a = str(ws.problem), str(ws.allocation)
    return {
        "allocation": [
            lambda out: ["solve", p, "-a", "grape", "--allocation-out", out],  # exit 4
            lambda out: [
                "solve",
                p,
                "-a",
                "rachna",
                "--memory-limit",
                "1",
                "--allocation-out",
                out,
            ],  # exit 3
            lambda out: ["solve", p, "--seed", "-1", "--allocation-out", out],  # exit 2
            lambda out: ["solve", str(ws.sentinel), "--allocation-out", out],  # exit 2
            lambda out: ["solve", p, "--channel", "delay=0-" + "9" * 30, "--allocation-out", out],
        ],
        "generate": [
            lambda out: ["generate", "-n", "8", "-p", "nan", "-S", "2", "-k", "1", "-o", out],
            lambda out: ["generate", "-n", "8", "-p", "50", "-S", "2", "-k", "3", "-o", out],
            lambda out: ["generate", "-n", "1", "-p", "1", "-S", "2", "-k", "1", "-o", out],
        ],
        "convert": [
            lambda out: ["convert", str(ws.sentinel), out],
            lambda out: ["convert", a, out],
            lambda out: ["convert", p, out, "--max-input-bytes", "10"],
        ],
        "export": [
            lambda out: ["experiment", "export", "--db", str(ws.foreign_db), "-o", out],
            lambda out: ["experiment", "export", "--db", str(ws.empty_db), "-o", out],
            lambda out: ["experiment", "export", "--db", str(ws.folder), "-o", out],
        ],
        "report": [
            lambda out: ["report", "--db", str(ws.foreign_db), "-o", out],
            lambda out: ["report", "--db", str(ws.db), "-o", out, "--threshold", "x=1"],
        ],
    }


@settings(FUZZ, max_examples=40)
@given(data=st.data())
def test_a_failed_run_never_changes_an_existing_output(ws: Workspace, data: st.DataObject) -> None:
    writers = _writers(ws)
    name = data.draw(st.sampled_from(sorted(writers)))
    make = data.draw(st.sampled_from(writers[name]))
    folder = Path(ws.fresh(""))
    folder.mkdir()
    if name == "report":
        out = folder / "rep"
        out.mkdir()
        existing = out / "index.html"
    else:
        suffix = data.draw(st.sampled_from([".json", ".parquet", ".csv"]))
        out = existing = folder / f"out{suffix}"
    existing.write_bytes(data.draw(st.binary(min_size=0, max_size=64)))
    before = {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in out.parent.rglob("*")
              if p.is_file()}  # fmt: skip
    result = invoke_checked(ws, make(str(out)))
    assert result.exit_code != 0
    after = {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in out.parent.rglob("*")
             if p.is_file()}  # fmt: skip
    assert after == before, (name, result.stderr)


# ------------------------------------------- databases: a refused one is left as it was
def _refused_databases(ws: Workspace, folder: Path) -> dict[str, Path]:
    made: dict[str, Path] = {}
    for kind in ("foreign-delete", "foreign-wal", "garbage", "header-only", "newer", "other-grid"):
        db = folder / f"{kind}.db"
        if kind.startswith("foreign"):
            con = sqlite3.connect(db)
            con.execute(f"PRAGMA journal_mode={kind.split('-')[1]}")
            con.execute("CREATE TABLE x (a)")
            con.commit()
            con.close()
        elif kind == "garbage":
            db.write_bytes(b"not a database\n" * 20)
        elif kind == "header-only":
            db.write_bytes(b"SQLite format 3\x00" + b"\xff" * 200)
        else:
            db.write_bytes(ws.db.read_bytes())
            if kind == "newer":
                con = sqlite3.connect(db)
                con.execute("UPDATE meta SET value = '99' WHERE key = 'schema_version'")
                con.commit()
                con.close()
        made[kind] = db
    return made


DB_COMMANDS = ["run", "status", "export", "report"]


@pytest.mark.parametrize("command", DB_COMMANDS)
def test_every_db_command_leaves_a_refused_database_byte_identical(
    ws: Workspace, command: str, tmp_path: Path
) -> None:
    folder = tmp_path / "dbs"
    folder.mkdir()
    other = tmp_path / "other.toml"
    other.write_text(
        "\n".join(f"{k} = {toml_value(v)}" for k, v in {**GRID_BASE, "robots": [7]}.items())
        + '\n[[algorithms]]\nname = "optimal"\n'
    )
    for kind, db in _refused_databases(ws, folder).items():
        if kind == "other-grid" and command != "run":
            continue  # a coalform database every reader accepts
        before = {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in folder.iterdir()}
        argv = {
            "run": ["experiment", "run", str(other), "--db", str(db), "--no-progress"],
            "status": ["experiment", "status", "--db", str(db)],
            "export": ["experiment", "export", "--db", str(db), "-o", str(tmp_path / "x.csv")],
            "report": ["report", "--db", str(db), "-o", str(tmp_path / "rep")],
        }[command]
        result = invoke_checked(ws, argv)
        assert result.exit_code == 2, (kind, result.stderr)
        after = {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in folder.iterdir()}
        assert after == before, (kind, command)  # same bytes, and nothing created beside it
        assert not (tmp_path / "x.csv").exists() and not (tmp_path / "rep").exists()


# -------------------------------------------------------------- no traceback in the store
PLUGIN = """
import numpy as np
from coalform.algorithms import Algorithm, register


class _Boom(Algorithm):
    name = "fuzz-boom"
    summary = "raises inside its run"
    source = "coalform"

    def run(self, problem, *, engine, rng):
        raise RuntimeError("boom in the algorithm")


register(_Boom)
"""


def test_no_traceback_reaches_the_store(ws: Workspace, tmp_path: Path) -> None:
    (tmp_path / "boom.py").write_text(PLUGIN)
    grid = tmp_path / "g.toml"
    body = {**GRID_BASE, "plugins": ["boom.py"], "channel": ["none", "delay=0-1000000000"]}
    grid.write_text(
        "\n".join(f"{k} = {toml_value(v)}" for k, v in body.items())
        + '\n[[algorithms]]\nname = "fuzz-boom"\n[[algorithms]]\nname = "sda-m"\n'
    )
    db = tmp_path / "r.db"
    result = invoke_checked(ws, ["experiment", "run", str(grid), "--db", str(db), "-w", "1",
                                 "--no-progress"])  # fmt: skip
    assert result.exit_code == 0, result.stderr
    con = sqlite3.connect(db)
    rows = con.execute("SELECT algorithm, status, message FROM trials").fetchall()
    con.close()
    assert len(rows) == 4
    for algorithm, status, message in rows:
        assert "Traceback" not in (message or ""), message
        if algorithm == "fuzz-boom":
            assert status == "error" and message.startswith("RuntimeError: boom in the algorithm")
            assert "(at " in message and "\n" not in message
        else:
            assert status in ("ok", "no_assignment"), message
