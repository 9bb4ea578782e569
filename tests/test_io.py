"""Problem files: round trips, deterministic bytes, and every validation issue with its path."""

from __future__ import annotations

import copy
import json
import os
from pathlib import Path
from typing import Any

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from coalform.errors import InvalidProblemError
from coalform.problem.generate import generate
from coalform.problem.io import (
    FORMAT,
    dump_problem,
    load_problem,
    problem_from_dict,
    problem_to_dict,
    read_json,
    save_problem,
    write_atomic,
)
from coalform.problem.model import Problem

ISSUE_EXAMPLE = {
    "format": "coalform.problem/1",
    "service_types": 5,
    "robots": [{"id": 0, "services": [0, 3]}],
    "tasks": [{"id": 0, "utility": 17, "requirements": {"0": 2, "3": 1}}],
    "generator": {
        "robots": 100,
        "percent_tasks": 10,
        "service_types": 5,
        "services_per_robot": 2,
        "seed": 7,
    },
}


def issues(doc: Any) -> list[str]:
    with pytest.raises(InvalidProblemError) as info:
        problem_from_dict(doc)
    return [str(i) for i in info.value.issues]


def file_issues(path: Path) -> tuple[str, list[str]]:
    with pytest.raises(InvalidProblemError) as info:
        load_problem(path)
    return str(info.value), [str(i) for i in info.value.issues]


def test_the_issue_example_loads() -> None:
    p = problem_from_dict(ISSUE_EXAMPLE)
    assert p.service_types == 5
    assert p.robots[0].services == frozenset({0, 3})
    assert dict(p.tasks[0].requirements) == {0: 2, 3: 1}
    assert p.generator is not None and p.generator["seed"] == 7


def test_extra_fields_are_allowed() -> None:
    doc = copy.deepcopy(ISSUE_EXAMPLE)
    doc["comment"] = "more fields may be added"
    doc["robots"][0]["name"] = "r0"
    assert problem_from_dict(doc).n_robots == 1


@settings(max_examples=20)
@given(
    st.integers(1, 80),
    st.sampled_from([1, 10, 50, 100, 12.5]),
    st.integers(1, 5),
    st.data(),
)
def test_round_trip(tmp_path_factory, n: int, p: float, S: int, data: st.DataObject) -> None:
    k = data.draw(st.integers(1, S))
    if n * p < 100:
        p = 100
    prob = generate(n, p, S, k, data.draw(st.integers(0, 1000)))
    path = tmp_path_factory.mktemp("io") / "p.json"
    save_problem(prob, path)
    back = load_problem(path)
    Problem(back.service_types, back.robots, back.tasks)  # the loader's checks are the model's
    assert back.fingerprint() == prob.fingerprint()
    assert back.generator == prob.generator
    assert dump_problem(back) == path.read_text(encoding="utf-8")
    assert json.loads(path.read_text()) == problem_to_dict(prob)


def test_dump_is_one_robot_or_task_per_line() -> None:
    text = dump_problem(generate(5, 40, 2, 1, seed=3))
    lines = text.splitlines()
    assert lines[0] == "{" and lines[-1] == "}"
    assert sum('"services"' in line for line in lines) == 5
    assert sum('"utility"' in line for line in lines) == 2
    assert text.endswith("}\n")


def test_write_atomic_replaces_and_leaves_no_temporary(tmp_path: Path) -> None:
    target = tmp_path / "sub" / "f.json"
    write_atomic(target, "one")
    write_atomic(target, "two")
    assert target.read_text() == "two"
    assert os.listdir(target.parent) == ["f.json"]


def test_write_atomic_failure_keeps_the_old_file(tmp_path: Path) -> None:
    target = tmp_path / "f.json"
    target.write_text("old")

    with pytest.raises(TypeError):
        write_atomic(target, 5)  # type: ignore[arg-type]
    assert target.read_text() == "old"
    assert os.listdir(tmp_path) == ["f.json"]


def with_(**changes: Any) -> dict[str, Any]:
    doc = copy.deepcopy(ISSUE_EXAMPLE)
    for key, value in changes.items():
        if value is None:
            del doc[key]
        else:
            doc[key] = value
    return doc


@pytest.mark.parametrize(
    ("doc", "expected"),
    [
        ([], "$: the document must be a JSON object"),
        (with_(format=None), "format: missing; expected 'coalform.problem/1'"),
        (with_(format="coalform.problem/0"), "format: expected 'coalform.problem/1', got"),
        (with_(service_types=None), "service_types: missing"),
        (with_(service_types=0), "service_types: must be in 1..1000, got 0"),
        (with_(service_types="5"), "service_types: must be an integer, got '5'"),
        (with_(robots=None), "robots: missing"),
        (with_(robots=[]), "robots: must be a non-empty list of robot objects"),
        (with_(robots={"id": 0}), "robots: must be a non-empty list of robot objects"),
        (with_(tasks=None), "tasks: missing"),
        (with_(tasks=[]), "tasks: must be a non-empty list of task objects"),
        (with_(robots=[7]), "robots[0]: must be an object, got 7"),
        (with_(robots=[{"services": [0]}]), "robots[0].id: missing"),
        (with_(robots=[{"id": 0}]), "robots[0].services: missing"),
        (with_(robots=[{"id": True, "services": [0]}]), "robots[0].id: must be an integer"),
        (with_(robots=[{"id": -3, "services": [0]}]), "robots[0].id: must be in 0..2**63-1"),
        (
            with_(robots=[{"id": 0, "services": [0]}, {"id": 0, "services": [1]}]),
            "robots[1].id: duplicate robot id 0 (also robots[0])",
        ),
        (with_(robots=[{"id": 0, "services": []}]), "robots[0].services: must be a non-empty"),
        (
            with_(robots=[{"id": 0, "services": [0, 5]}]),
            "robots[0].services[1]: unknown service type 5 (service_types is 5)",
        ),
        (
            with_(robots=[{"id": 0, "services": [-1]}]),
            "robots[0].services[0]: unknown service type -1",
        ),
        (
            with_(robots=[{"id": 0, "services": [3, 1, 3]}]),
            "robots[0].services[2]: service 3 listed twice",
        ),
        (with_(robots=[{"id": 0, "services": [1.0]}]), "robots[0].services[0]: must be an integer"),
        (with_(tasks=[{"utility": 1, "requirements": {"0": 1}}]), "tasks[0].id: missing"),
        (with_(tasks=[{"id": 0, "requirements": {"0": 1}}]), "tasks[0].utility: missing"),
        (with_(tasks=[{"id": 0, "utility": 3}]), "tasks[0].requirements: missing"),
        (
            with_(tasks=[{"id": 0, "utility": 0, "requirements": {"0": 1}}]),
            "tasks[0].utility: must be in 1..1000000000, got 0",
        ),
        (
            with_(tasks=[{"id": 0, "utility": -4, "requirements": {"0": 1}}]),
            "tasks[0].utility: must be in 1..1000000000, got -4",
        ),
        (
            with_(tasks=[{"id": 0, "utility": 2.5, "requirements": {"0": 1}}]),
            "tasks[0].utility: must be an integer, got 2.5",
        ),
        (
            with_(tasks=[{"id": 0, "utility": "9", "requirements": {"0": 1}}]),
            "tasks[0].utility: must be an integer, got '9'",
        ),
        (
            with_(tasks=[{"id": 0, "utility": 1, "requirements": {}}]),
            "tasks[0].requirements: must be a non-empty object",
        ),
        (
            with_(tasks=[{"id": 0, "utility": 1, "requirements": [[0, 1]]}]),
            "tasks[0].requirements: must be a non-empty object",
        ),
        (
            with_(tasks=[{"id": 0, "utility": 1, "requirements": {"7": 1}}]),
            "tasks[0].requirements.7: unknown service type 7 (service_types is 5)",
        ),
        (
            with_(tasks=[{"id": 0, "utility": 1, "requirements": {"x": 1}}]),
            "tasks[0].requirements.x: service key 'x' is not an integer",
        ),
        (
            with_(tasks=[{"id": 0, "utility": 1, "requirements": {"01": 1}}]),
            "tasks[0].requirements.01: service key '01' is not an integer",
        ),
        (
            with_(tasks=[{"id": 0, "utility": 1, "requirements": {"-1": 1}}]),
            "service key '-1' is not an integer",
        ),
        (
            with_(tasks=[{"id": 0, "utility": 1, "requirements": {"0": 0}}]),
            "tasks[0].requirements.0: count must be in 1..1000000000, got 0",
        ),
        (
            with_(tasks=[{"id": 0, "utility": 1, "requirements": {"0": -2}}]),
            "tasks[0].requirements.0: count must be in 1..1000000000, got -2",
        ),
        (
            with_(tasks=[{"id": 0, "utility": 1, "requirements": {"0": 1.5}}]),
            "tasks[0].requirements.0: count must be an integer, got 1.5",
        ),
        (
            with_(
                tasks=[
                    {"id": 4, "utility": 1, "requirements": {"0": 1}},
                    {"id": 4, "utility": 1, "requirements": {"0": 1}},
                ]
            ),
            "tasks[1].id: duplicate task id 4 (also tasks[0])",
        ),
        (with_(generator=[1]), "generator: must be an object when present"),
    ],
)
def test_each_issue_has_its_path_and_reason(doc: Any, expected: str) -> None:
    found = issues(doc)
    assert any(expected in f for f in found), found


def test_every_issue_is_reported_at_once() -> None:
    doc = {
        "format": "nope",
        "service_types": 2,
        "robots": [{"id": 0, "services": [0, 0]}, {"id": 0, "services": [9]}],
        "tasks": [{"id": 0, "utility": 0, "requirements": {"5": 0}}],
    }
    found = issues(doc)
    assert found == [
        "format: expected 'coalform.problem/1', got 'nope'",
        "robots[0].services[1]: service 0 listed twice",
        "robots[1].id: duplicate robot id 0 (also robots[0])",
        "robots[1].services[0]: unknown service type 9 (service_types is 2)",
        "tasks[0].utility: must be in 1..1000000000, got 0",
        "tasks[0].requirements.5: unknown service type 5 (service_types is 2)",
        "tasks[0].requirements.5: count must be in 1..1000000000, got 0",
    ]


def test_unknown_service_types_are_found_even_when_service_types_is_bad() -> None:
    found = issues(with_(service_types=-1))
    assert found == ["service_types: must be in 1..1000, got -1"]


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("{", "$: not JSON: Expecting property name enclosed in double quotes at line 1 column 2"),
        ("", "$: not JSON: Expecting value at line 1 column 1"),
        ('{"a": NaN}', "$: not JSON this program accepts: NaN is not valid JSON"),
        ('{"a": -Infinity}', "$: not JSON this program accepts: -Infinity is not valid JSON"),
        ("[" * 100000 + "]" * 100000, "$: not JSON this program accepts: nested too deeply"),
        ('{"a": ' + "9" * 5000 + "}", "$: not JSON this program accepts: Exceeds the limit"),
    ],
)
def test_not_json(tmp_path: Path, text: str, expected: str) -> None:
    path = tmp_path / "p.json"
    path.write_text(text)
    message, found = file_issues(path)
    assert len(found) == 1 and found[0].startswith(expected), found
    assert message.startswith(f"{path}: 1 problem(s) found")


def test_duplicate_keys_are_reported(tmp_path: Path) -> None:
    path = tmp_path / "p.json"
    path.write_text(
        '{"format": "coalform.problem/1", "service_types": 2, "service_types": 3,'
        ' "robots": [{"id": 0, "id": 1, "services": [0]}],'
        ' "tasks": [{"id": 0, "utility": 1, "requirements": {"1": 1, "1": 2}}]}'
    )
    _, found = file_issues(path)
    assert found == [
        "service_types: key given more than once",
        "robots[0].id: key given more than once",
        "tasks[0].requirements.1: service listed twice",
    ]


def test_unreadable_files(tmp_path: Path) -> None:
    assert file_issues(tmp_path / "missing.json")[1] == ["$: problem file not found"]
    assert file_issues(tmp_path)[1] == ["$: is a directory, not a file"]
    binary = tmp_path / "b.json"
    binary.write_bytes(b'{"a": "\xff"}')
    assert file_issues(binary)[1] == ["$: not UTF-8 text (byte 7)"]
    if os.geteuid() != 0:  # root reads anything
        locked = tmp_path / "locked.json"
        locked.write_text("{}")
        locked.chmod(0)
        assert file_issues(locked)[1] == ["$: permission denied"]


def test_read_json_names_the_file(tmp_path: Path) -> None:
    with pytest.raises(InvalidProblemError, match=str(tmp_path / "x.json")):
        read_json(tmp_path / "x.json")


def test_no_code_is_executed(tmp_path: Path) -> None:
    """Files are data: a pickle or a Python expression is simply not JSON."""
    import pickle

    path = tmp_path / "p.json"
    path.write_bytes(pickle.dumps({"format": FORMAT}))
    assert file_issues(path)[1][0].startswith("$: not")
    path.write_text("__import__('os').system('false')")
    assert file_issues(path)[1][0].startswith("$: not JSON")


# ---------------------------------------------------------------- fast paths, bounds, Parquet
from coalform.problem import json_codec  # noqa: E402
from coalform.problem.io import MAX_ISSUES, problem_from_bytes, read_bounded  # noqa: E402
from strategies import arbitrary_problems  # noqa: E402


def strict(data: bytes) -> Problem | str:
    """The reference: the standard library's strict decoder and the entry-by-entry checks."""
    try:
        return problem_from_dict(json_codec.decode_json(data, "f"), source="f")
    except InvalidProblemError as exc:
        return str(exc)


def fast(data: bytes) -> Problem | str:
    try:
        return problem_from_bytes(data, source="f")
    except InvalidProblemError as exc:
        return str(exc)


def same(a: Problem | str, b: Problem | str) -> bool:
    if isinstance(a, str) or isinstance(b, str):
        return a == b
    return a.fingerprint() == b.fingerprint() and a.generator == b.generator


@settings(max_examples=60, deadline=None)
@given(arbitrary_problems(max_robots=12, max_services=12, max_tasks=6, max_count=3))
def test_the_writers_layout_is_scanned_from_the_bytes(p: Problem) -> None:
    data = dump_problem(p).encode()
    scanned = json_codec._scan_problem(data)
    assert scanned is not None
    assert same(scanned, p) and same(strict(data), p)


MUTATIONS = st.sampled_from([*b'0123456789 ,:[]{}"-\n.e', b"", b'"id": 0, ', b", 0"])


@settings(max_examples=300, deadline=None)
@given(
    arbitrary_problems(max_robots=6, max_services=4, max_tasks=3),
    st.lists(st.tuples(st.floats(0, 1), MUTATIONS), min_size=1, max_size=3),
)
def test_every_fast_path_agrees_with_the_strict_decoder(p: Problem, edits: list[Any]) -> None:
    """Mutated files (bytes replaced, dropped or inserted): the fast paths accept a file only
    when the strict path accepts it, build the same problem, and word errors identically."""
    data = bytearray(dump_problem(p).encode())
    for where, what in edits:
        k = int(where * (len(data) - 1))
        if isinstance(what, int):
            data[k] = what
        else:
            data[k:k] = what
    blob = bytes(data)
    assert same(fast(blob), strict(blob)), blob


@pytest.mark.parametrize(
    ("old", "new"),
    [
        ('{"id": 3, ', '{", 9id": 3, '),  # a ", " and a number inside a key
        ('[0, 2]},\n    {"id": 4', '[0, 2], 5},\n    {"id": 4'),  # a number after the services
        ('[0, 2]},\n    {"id": 4', '[0, 2]}, 5,\n    {"id": 4'),  # a number after a robot
        ('    {"id": 3', '  , 9  {"id": 3'),  # a number in the indent
        ('{"id": 3, ', '{"i9d": , '),  # the id's digits inside its key
        ('{"id": 3, ', '{"id": 3, 7, '),  # a second number in the id's place
        ('[0, 2]},\n    {"id": 4', '[0, 2]}, 5, 6,\n    {"id": 4'),  # numbers after a robot
    ],
)
def test_the_byte_scan_refuses_what_only_looks_like_the_writers_layout(old: str, new: str) -> None:
    """Text that matches the layout once its digits and ", " are deleted, with as many numbers
    as the layout has places: the scan declines it, and the strict verdict stands."""
    # ten service types, six robots of services [0, 2]: the numbers put in are valid ones
    p = Problem.from_arrays([[1, 0, 1] + [0] * 7] * 6, [[1, 0, 1] + [0] * 7], [5])
    text = dump_problem(p)
    assert text.count(old) == 1
    blob = text.replace(old, new).encode()
    assert json_codec._scan_problem(blob) is None
    assert isinstance(strict(blob), str)
    assert fast(blob) == strict(blob)


def test_duplicate_keys_in_the_writers_layout_are_found() -> None:
    p = generate(30, 10, 3, 2, seed=1)
    text = dump_problem(p)
    twice = text.replace('{"id": 4, ', '{"id": 4, "id": 4, ', 1)
    assert fast(twice.encode()) == strict(twice.encode())
    assert "robots[4].id: key given more than once" in str(fast(twice.encode()))
    nested = text.replace('"seed": 1', '"seed": 1, "seed": 1')
    assert "generator.seed: key given more than once" in str(fast(nested.encode()))


def test_extra_fields_and_other_layouts_load_the_same() -> None:
    p = generate(40, 10, 4, 2, seed=2)
    doc = problem_to_dict(p)
    doc["robots"][3]["note"] = "a: b"
    doc["tasks"][0]["x"] = {"y": [1, "z:"]}
    for text in (
        json.dumps(doc),
        json.dumps(doc, indent=3),
        json.dumps(doc, separators=(",", ":")),
    ):
        assert same(fast(text.encode()), p)


def test_issue_reports_are_capped_and_lists_stop_being_checked() -> None:
    doc = copy.deepcopy(ISSUE_EXAMPLE)
    doc["robots"] = [{"id": i, "services": [9]} for i in range(10_000)]
    with pytest.raises(InvalidProblemError) as info:
        problem_from_dict(doc)
    assert len(info.value.issues) == MAX_ISSUES
    lines = str(info.value).splitlines()
    assert lines[0] == f"more than {MAX_ISSUES} problem(s) found"
    assert len(lines) == MAX_ISSUES + 2
    assert (
        lines[-1]
        == "  ... and 1 more; checking stopped at robots[51], tasks[0] (the report was full)"
    )
    # A few issues past the cap, none stopped: counted exactly.
    doc["robots"] = [{"id": 0, "services": [0]}]
    doc["tasks"] = [{"id": j, "utility": 0, "requirements": {"0": 1}} for j in range(MAX_ISSUES)]
    doc["format"] = "x"
    with pytest.raises(InvalidProblemError) as info:
        problem_from_dict(doc)
    assert str(info.value).splitlines()[-1] == "  ... and 1 more"


def test_one_robot_with_a_million_bad_services_is_bounded() -> None:
    doc = copy.deepcopy(ISSUE_EXAMPLE)
    doc["robots"] = [{"id": 0, "services": [99] * 1_000_000}]
    with pytest.raises(InvalidProblemError) as info:
        problem_from_dict(doc)
    assert len(str(info.value).splitlines()) <= MAX_ISSUES + 2


def test_inputs_beyond_the_limit_are_refused_before_reading(tmp_path: Path) -> None:
    path = tmp_path / "p.json"
    save_problem(generate(50, 10, 3, 2, seed=0), path)
    size = path.stat().st_size
    assert load_problem(path, max_bytes=size).n_robots == 50
    with pytest.raises(InvalidProblemError, match=f"larger than the input limit: {size} >"):
        load_problem(path, max_bytes=size - 1)
    with pytest.raises(InvalidProblemError, match="a NUL byte at byte 0"):
        read_bounded("/dev/zero")


def test_a_stream_is_refused_once_it_passes_the_limit(tmp_path: Path) -> None:
    import threading

    fifo = tmp_path / "f"
    os.mkfifo(fifo)

    def feed() -> None:
        with open(fifo, "wb") as fh:
            try:
                fh.write(b" " * 100_000)
            except BrokenPipeError:
                pass

    thread = threading.Thread(target=feed)
    thread.start()
    with pytest.raises(InvalidProblemError, match="more than 1000"):
        read_bounded(fifo, max_bytes=1000)
    thread.join(timeout=10)


@settings(max_examples=25, deadline=None)
@given(arbitrary_problems(max_robots=10, max_services=5, max_tasks=4))
def test_parquet_round_trip(tmp_path_factory: Any, p: Problem) -> None:
    path = tmp_path_factory.mktemp("pq") / "p.parquet"
    save_problem(p, path)
    back = load_problem(path)
    assert same(back, p) and dump_problem(back) == dump_problem(p)


def test_parquet_defects_get_the_json_messages(tmp_path: Path) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    p = generate(20, 10, 3, 2, seed=4)
    save_problem(p, tmp_path / "p.parquet")
    table = pq.read_table(tmp_path / "p.parquet")
    services = table.column("services").to_pylist()
    services[1], services[2] = [0, 0], [7]
    ids = table.column("id").to_pylist()
    ids[3] = None
    ids[21] = 0  # task id 0 twice
    bad = table.set_column(2, "services", pa.array(services, pa.list_(pa.int16())))
    bad = bad.set_column(1, "id", pa.array(ids, pa.int64()))
    pq.write_table(bad, tmp_path / "bad.parquet")
    _, found = file_issues(tmp_path / "bad.parquet")
    assert found == [
        "robots[1].services[1]: service 0 listed twice",
        "robots[2].services[0]: unknown service type 7 (service_types is 3)",
        "robots[3].id: missing",
        "tasks[1].id: duplicate task id 0 (also tasks[0])",
    ]
    (tmp_path / "junk.parquet").write_text("{}")
    assert file_issues(tmp_path / "junk.parquet")[1][0].startswith("$: not a Parquet file")


# ---------------------------------------------------------------- the commands
def cli(*args: Any) -> Any:
    from typer.testing import CliRunner

    from coalform.cli import app

    return CliRunner().invoke(app, [str(a) for a in args])


def test_convert_round_trips_between_the_encodings(tmp_path: Path) -> None:
    src = tmp_path / "p.json"
    save_problem(generate(200, 10, 5, 3, seed=9), src)
    assert cli("convert", src, tmp_path / "p.parquet").exit_code == 0
    assert cli("convert", tmp_path / "p.parquet", tmp_path / "q.json").exit_code == 0
    assert (tmp_path / "q.json").read_bytes() == src.read_bytes()
    result = cli("convert", tmp_path / "missing.json", tmp_path / "r.json")
    assert result.exit_code == 2 and "problem file not found" in result.output


def test_check_accepts_every_allocation_solve_writes(tmp_path: Path) -> None:
    prob = tmp_path / "p.parquet"
    save_problem(generate(60, 10, 4, 2, seed=3), prob)
    outs = []
    for form, name in (("records", "r.json"), ("columns", "c.json"), ("records", "a.parquet")):
        out = tmp_path / name
        result = cli(
            "solve",
            prob,
            "-a",
            "optimal",
            "--allocation-format",
            form,
            "--allocation-out",
            out,
            "--json",
        )
        assert result.exit_code == 0, result.output
        outs.append(out)
        printed = tmp_path / f"printed-{form}-{name}.json"
        printed.write_text(result.stdout)
        outs.append(printed)
    for out in outs:
        result = cli("check", prob, out)
        assert result.exit_code == 0 and "feasible: 6/6 tasks complete" in result.output, out
    bad = cli("solve", prob, "--allocation-format", "xml")
    assert bad.exit_code == 2 and "--allocation-format" in bad.output


def test_size_limits_and_devices_exit_2(tmp_path: Path) -> None:
    import subprocess
    import sys
    import time

    prob = tmp_path / "p.json"
    save_problem(generate(60, 10, 4, 2, seed=3), prob)
    for cmd in (("solve", prob), ("check", prob, prob), ("convert", prob, tmp_path / "x.json")):
        result = cli(*cmd, "--max-input-bytes", 100)
        assert result.exit_code == 2 and "larger than the input limit" in result.output
    assert cli("solve", prob, "--max-input-bytes", 0).exit_code == 2
    start = time.monotonic()
    done = subprocess.run(
        [sys.executable, "-m", "coalform.cli", "solve", "/dev/zero"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == 2 and "NUL byte" in done.stderr
    assert time.monotonic() - start < 60
    result = cli("generate", "-n", 10**9, "-p", 10, "-S", 10, "-k", 5, "-o", tmp_path / "g.json")
    assert result.exit_code == 2 and "GiB of memory" in result.output
    assert not (tmp_path / "g.json").exists()
