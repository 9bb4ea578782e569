"""The command line: generate, solve, check, algorithms, with good and bad files."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from typer.testing import CliRunner

from coalform.cli import app
from coalform.problem.generate import generate
from coalform.problem.io import load_problem, save_problem

runner = CliRunner()


def run(*args: str | Path):
    return runner.invoke(app, [str(a) for a in args])


def assert_bad_input(result, *fragments: str) -> None:
    """Exit status 2, a readable message on stderr naming every fragment, no traceback."""
    assert result.exit_code == 2, (result.exit_code, result.stdout, result.stderr)
    assert result.exception is None or isinstance(result.exception, SystemExit)
    assert "Traceback" not in result.stderr
    for fragment in fragments:
        assert fragment in result.stderr, (fragment, result.stderr)
    assert result.stdout == ""


@pytest.fixture
def mission(tmp_path: Path) -> Path:
    path = tmp_path / "m.json"
    result = run(
        "generate", "--robots", 60, "--percent-tasks", 10, "--service-types", 4,
        "--services-per-robot", 2, "--seed", 3, "-o", path,
    )  # fmt: skip
    assert result.exit_code == 0, result.stderr
    assert "wrote" in result.stderr and result.stdout == ""
    return path


def test_generate_writes_the_library_s_bytes(mission: Path, tmp_path: Path) -> None:
    expected = tmp_path / "lib.json"
    save_problem(generate(60, 10, 4, 2, 3), expected)
    assert mission.read_bytes() == expected.read_bytes()
    p = load_problem(mission)
    assert (p.n_robots, p.n_tasks) == (60, 6)


def test_generate_bad_arguments(tmp_path: Path) -> None:
    base = ["generate", "-n", "100", "-p", "10", "-S", "5", "-k", "2", "-o", str(tmp_path / "x")]
    bad_k = [*base[:7], "-k", "6", *base[9:]]
    assert_bad_input(run(*bad_k), "services_per_robot", "1..service_types=5")
    assert_bad_input(run(*base, "--seed", "-4"), "--seed: must be an integer >= 0")
    assert_bad_input(run("generate", "-n", "5", "-p", "10", "-S", "2", "-k", "1"), "0 tasks")
    assert_bad_input(run(*base[:-1], str(tmp_path)), "cannot write")
    assert_bad_input(run(*base[:2], "lots"), "Invalid value for '--robots'")
    assert not (tmp_path / "x").exists()


def test_solve_json_is_one_object_with_records(mission: Path) -> None:
    result = run("solve", mission, "--algorithm", "optimal", "--json")
    assert result.exit_code == 0, result.stderr
    doc = json.loads(result.stdout)
    for key in (
        "algorithm", "success", "status", "message", "utility", "optimal_utility",
        "percent_utility", "runtime_s", "communication_bytes", "messages", "rounds",
        "allocation", "params", "bytes_by_kind",
    ):  # fmt: skip
        assert key in doc, key
    assert (doc["algorithm"], doc["status"], doc["success"]) == ("optimal", "ok", True)
    assert doc["percent_utility"] == 100.0
    problem = load_problem(mission)
    assert doc["utility"] == doc["optimal_utility"] == int(problem.utilities.sum())
    assert len(doc["allocation"]) == 60
    robot_ids = {r.id for r in problem.robots}
    for rec in doc["allocation"]:
        assert set(rec) == {"robot", "task", "service"}
        assert rec["robot"] in robot_ids
    assert doc["params"] == {"time_limit": 60.0, "method": "auto"}


def test_solve_output_checks_and_human_output(mission: Path, tmp_path: Path) -> None:
    out = tmp_path / "alloc.json"
    result = run("solve", mission, "--allocation-out", out)
    assert result.exit_code == 0, result.stderr
    assert "percent utility" in result.stdout and "100.00 %" in result.stdout
    checked = run("check", mission, out, "--json")
    assert checked.exit_code == 0, checked.stderr
    doc = json.loads(checked.stdout)
    assert doc["feasible"] and doc["tasks_complete"] == doc["tasks"] == 6
    # the whole solve --json document is also accepted by check
    solved = tmp_path / "solved.json"
    solved.write_text(run("solve", mission, "--json").stdout)
    human = run("check", mission, solved)
    assert human.exit_code == 0 and "feasible: 6/6 tasks complete" in human.stdout


def test_check_rejects_an_infeasible_allocation(mission: Path, tmp_path: Path) -> None:
    problem = load_problem(mission)
    robot = problem.robots[0]
    lacking = min(set(range(4)) - robot.services)
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps([{"robot": robot.id, "task": 0, "service": lacking}]))
    result = run("check", mission, bad)
    assert result.exit_code == 1
    assert "infeasible" in result.stderr and f"does not offer service {lacking}" in result.stderr


@pytest.mark.parametrize(
    ("content", "fragments"),
    [
        ("{not json", ["$: not JSON", "line 1 column 2"]),
        ('{"format": "x"}', ["format: expected 'coalform.problem/1'", "robots: missing"]),
        (
            '{"format": "coalform.problem/1", "service_types": 2, '
            '"robots": [{"id": 0, "services": [0, 2]}], '
            '"tasks": [{"id": 0, "utility": 0, "requirements": {"1": 0}}]}',
            [
                "3 problem(s) found",
                "robots[0].services[1]: unknown service type 2",
                "tasks[0].utility: must be in 1..1000000000, got 0",
                "tasks[0].requirements.1: count must be in 1..1000000000, got 0",
            ],
        ),
        (
            '{"format": "coalform.problem/1", "service_types": 1, '
            '"robots": [{"id": 0, "services": [0]}], '
            '"tasks": [{"id": 0, "utility": 1, "requirements": {"0": 1}, "note": "[red]x[/red]"}],'
            ' "bad": [1, 2'
            "",
            ["not JSON"],
        ),
    ],
)
@pytest.mark.parametrize("command", ["solve", "check"])
def test_bad_problem_files(tmp_path: Path, command: str, content: str, fragments) -> None:
    path = tmp_path / "bad.json"
    path.write_text(content)
    args = [command, path] + ([path] if command == "check" else [])
    assert_bad_input(run(*args), str(path), *fragments)


def test_markup_in_a_reason_is_printed_verbatim(tmp_path: Path) -> None:
    path = tmp_path / "p.json"
    path.write_text('{"format": "[bold]x[/bold]"}')
    assert_bad_input(run("solve", path), "got '[bold]x[/bold]'")


def test_unreadable_inputs(mission: Path, tmp_path: Path) -> None:
    assert_bad_input(run("solve", tmp_path / "none.json"), "none.json", "problem file not found")
    assert_bad_input(run("solve", tmp_path), str(tmp_path), "is a directory, not a file")
    assert_bad_input(run("check", mission, tmp_path), "is a directory, not a file")
    assert_bad_input(run("check", mission, tmp_path / "a.json"), "allocation file not found")
    broken = tmp_path / "a.json"
    broken.write_text('[{"robot": 0, "task": 99999, "service": 0}, {"robot": "r"}]')
    assert_bad_input(
        run("check", mission, broken),
        str(broken),
        "[0].task: unknown task id 99999",
        "[1].robot: must be an integer, got 'r'",
        "[1].task: missing",
    )


@pytest.mark.parametrize(
    ("args", "fragments"),
    [
        (["--param", "time_limit"], ["--param 'time_limit': use KEY=VALUE"]),
        (
            ["--param", "speed=3"],
            ["unknown parameter 'speed'", "valid parameters: method, time_limit"],
        ),
        (["--param", "method=fast"], ["parameter method: must be one of auto, flow, milp"]),
        (["--param", "time_limit=soon"], ["parameter time_limit"]),
        (["--algorithm", "nope"], ["unknown algorithm 'nope'", "registered: ", "optimal"]),
        (["--seed", "-1"], ["--seed: must be an integer >= 0"]),
        (["--time-limit", "0"], ["--time-limit: must be > 0"]),
        (["--memory-limit", "lots"], ["--memory-limit"]),
        (["--topology", "torus"], ["unknown topology 'torus'"]),
        (["--topology", "geometric:-1"], ["the radius must be in (0, 1.4142]"]),
    ],
)
def test_bad_solve_options(mission: Path, args: list[str], fragments: list[str]) -> None:
    assert_bad_input(run("solve", mission, *args), *fragments)


def test_algorithms_json() -> None:
    result = run("algorithms", "--json")
    assert result.exit_code == 0
    listed = json.loads(result.stdout)
    assert isinstance(listed, list) and listed
    for entry in listed:
        assert {"name", "summary", "source", "applies_to", "params"} <= set(entry)
        for param in entry["params"].values():
            assert {"default", "type", "doc"} <= set(param)
    names = [e["name"] for e in listed]
    assert names == sorted(names)
    opt = next(e for e in listed if e["name"] == "optimal")
    assert opt["source"] == "coalform"
    assert set(opt["params"]) == {"time_limit", "method"}
    human = run("algorithms")
    assert human.exit_code == 0 and "optimal" in human.stdout


def test_the_installed_command_exits_2_without_traceback(tmp_path: Path) -> None:
    bad = tmp_path / "bad.json"
    bad.write_text('{"format": "coalform.problem/1"}')
    proc = subprocess.run(
        [sys.executable, "-m", "coalform.cli", "solve", str(bad)], capture_output=True, text=True
    )
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr
    assert f"{bad}: 3 problem(s) found" in proc.stderr
    assert "service_types: missing" in proc.stderr


def test_solve_takes_a_network_seed_apart_from_the_run_seed(mission: Path) -> None:
    def failed(*extra: str) -> list[int]:
        args = ["solve", mission, "-a", "sda-m", "--failures", "crash=0.1,at=0-2", "--json"]
        result = run(*args, *extra)
        assert result.exit_code == 0, result.stderr
        return json.loads(result.stdout)["failed_robots"]

    default = failed("--seed", "4")
    assert failed("--seed", "4", "--network-seed", "4") == default  # default: the run seed
    assert failed("--seed", "9", "--network-seed", "4") == default  # the crashes follow it
    assert failed("--seed", "4", "--network-seed", "5") != default
    assert len(default) == 6  # floor(0.1 x 60 + 1/2)
    assert_bad_input(run("solve", mission, "--network-seed", "-1"), "--network-seed: must be")
