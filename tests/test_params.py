"""Declarative parameters (:mod:`coalform.algorithms.params`): each bound kind, the property
that a value inside the bounds builds and one outside is refused naming its field, the same
rule from Python, ``--param`` and the registry, and one documented field per built-in
parameter."""

from __future__ import annotations

import dataclasses
import pickle
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from coalform.algorithms import Params, available, create, get, param
from coalform.algorithms.base import Algorithm, RunResult, RunState
from coalform.algorithms.params import bounds_text, check_params, parse_options
from coalform.allocation import Allocation
from coalform.errors import CoalformError, InvalidParameterError

SRC = Path(__file__).resolve().parents[1] / "src" / "coalform"


@dataclass(frozen=True)
class Knobs(Params):
    """One field per bound kind."""

    at_least: int = param(1, ge=1, doc="ge")
    above: float = param(0.5, gt=0, doc="gt")
    at_most: int = param(10, le=10, doc="le")
    below: float = param(0.5, lt=1, doc="lt")
    window: float = param(0.0, ge=0, lt=1, doc="ge and lt")
    pick: str = param("a", choices=("a", "b"), doc="choices of a str")
    mode: Literal["on", "off"] = param("on", doc="a Literal's choices")
    flag: bool = param(False, doc="a bool")
    cap: int | None = param(None, ge=2, doc="None or >= 2")


@pytest.mark.parametrize(
    ("name", "value", "reason"),
    [
        ("at_least", 0, "must be >= 1, got 0"),
        ("above", 0.0, "must be > 0, got 0.0"),
        ("at_most", 11, "must be <= 10, got 11"),
        ("below", 1.0, "must be < 1, got 1.0"),
        ("window", 1.0, "must be in [0, 1), got 1.0"),
        ("window", -0.5, "must be in [0, 1), got -0.5"),
        ("pick", "c", "must be one of a, b, got 'c'"),
        ("mode", "maybe", "must be one of on, off, got 'maybe'"),
        ("at_least", 2.5, "must be an integer, got 2.5"),
        ("at_least", True, "must be an integer, got True"),
        ("above", float("nan"), "must be a finite number, got nan"),
        ("above", "1", "must be a number, got '1'"),
        ("above", 10**400, f"must be a finite number, got {10**400}"),
        ("at_least", 2**63, f"must be an integer with |x| < 2**63, got {2**63}"),
        ("flag", 1, "must be true or false, got 1"),
        ("pick", 3, "must be a string, got 3"),
        ("cap", 1, "must be >= 2, got 1"),
        ("cap", 2.0, "must be an integer, got 2.0"),
    ],
)
def test_each_bound_kind_is_refused_with_its_reason(name: str, value: Any, reason: str) -> None:
    with pytest.raises(InvalidParameterError) as info:
        Knobs(**{name: value})
    err = info.value
    assert str(err) == f"Knobs: parameter {name}: {reason}"
    assert (err.owner, err.param, err.reason) == ("Knobs", name, reason)
    assert err.value is value


def test_values_on_the_bounds_and_none_are_accepted() -> None:
    k = Knobs(at_least=1, above=1e-300, at_most=10, below=0.999, window=0, pick="b", cap=None)
    assert (k.at_least, k.window, k.pick) == (1, 0, "b")
    assert Knobs(cap=2, mode="off", flag=True).cap == 2
    assert Knobs(above=1).above == 1  # an int is a number: kept as given, not converted


def test_bounds_are_described_in_words() -> None:
    meta = {f.name: f.metadata for f in dataclasses.fields(Knobs)}
    assert bounds_text(meta["window"]) == "in [0, 1)"
    assert bounds_text(meta["pick"]) == "one of a, b"
    assert bounds_text({"ge": 0, "le": 2**53}) == "in [0, 2**53]"
    assert bounds_text(meta["mode"]) == ""  # the Literal type says it


_INT = {"ge": 1, "le": 10}


@given(st.integers(-(2**70), 2**70))
@settings(max_examples=200, deadline=None)
def test_any_int_inside_the_bounds_builds_and_any_outside_names_the_field(value: int) -> None:
    inside = 1 <= value <= 10
    if inside:
        assert Knobs(at_least=max(value, 1), at_most=value).at_most == value
        return
    field_name = "at_least" if value < 1 else "at_most"
    with pytest.raises(InvalidParameterError, match=rf"parameter {field_name}:") as info:
        Knobs(**{field_name: value})
    assert info.value.param == field_name


@given(st.floats(allow_nan=True, allow_infinity=True))
@settings(max_examples=200, deadline=None)
def test_any_float_inside_the_bounds_builds_and_any_outside_names_the_field(value: float) -> None:
    if 0 <= value < 1:
        assert Knobs(window=value).window == value
    else:
        with pytest.raises(InvalidParameterError) as info:
            Knobs(window=value)
        assert info.value.param == "window" and "parameter window:" in str(info.value)


def _bounded_fields() -> list[tuple[str, str, dict[str, Any], bool]]:
    """``(algorithm, field, bounds, integer)`` for every bounded number of every built-in."""
    out = []
    for name in available():
        cls = get(name)
        for f in dataclasses.fields(cls.Params):
            bounds = {k: f.metadata[k] for k in ("ge", "gt", "le", "lt") if k in f.metadata}
            if bounds:
                out.append((name, f.name, bounds, "int" in str(f.type)))
    return out


BOUNDED = _bounded_fields()


def test_the_built_ins_declare_their_bounds() -> None:
    declared = {(a, f) for a, f, _, _ in BOUNDED}
    assert {("sda-m", "eps_dec"), ("rachna", "roll_call_tries"), ("grape", "tolerance")} <= declared
    assert ("service-flow", "retries") in declared and ("optimal", "time_limit") in declared


def _inside(bounds: dict[str, Any], x: float) -> bool:
    return (
        ("ge" not in bounds or x >= bounds["ge"])
        and ("gt" not in bounds or x > bounds["gt"])
        and ("le" not in bounds or x <= bounds["le"])
        and ("lt" not in bounds or x < bounds["lt"])
    )


@pytest.mark.parametrize(("algorithm", "name", "bounds", "integer"), BOUNDED)
@given(data=st.data())
@settings(max_examples=25, deadline=None)
def test_every_builtin_bound_from_the_command_line(
    algorithm: str, name: str, bounds: dict[str, Any], integer: bool, data: st.DataObject
) -> None:
    """A value inside the declared bounds builds the algorithm through the registry (as
    ``--param`` does, from text); one outside raises ``InvalidParameterError`` naming the
    algorithm, the parameter and the value."""
    edges = list(bounds.values())
    if integer:
        near = [e + d for e in edges for d in (-1, 0, 1)]
        value: float = data.draw(st.one_of(st.integers(-(2**60), 2**60), st.sampled_from(near)))
    else:
        value = data.draw(
            st.one_of(
                st.floats(-1e6, 1e6, allow_nan=False),
                st.sampled_from([float(e) for e in edges]),
            )
        )
    if _inside(bounds, value):
        assert getattr(create(algorithm, {name: str(value)}).params, name) == value
    else:
        with pytest.raises(InvalidParameterError) as info:
            create(algorithm, {name: str(value)})
        err = info.value
        assert (err.owner, err.param) == (algorithm, name)
        assert str(err).startswith(f"{algorithm}: parameter {name}: must be ")
        assert str(err).endswith(f", got {value!r}")


def test_an_unknown_name_suggests_the_one_meant() -> None:
    for name in ("sda-m", "sda-sco", "rachna", "rachna-dt"):
        with pytest.raises(InvalidParameterError, match="did you mean 'roll_call_tries'"):
            create(name, {"retries": "3"})
    with pytest.raises(InvalidParameterError, match=r"'eps_dex' \(did you mean 'eps_dec'\?\)"):
        create("sda-m", {"eps_dex": "1"})
    # service-flow's retries are resends of a message: a parameter of its own
    assert create("service-flow", {"retries": "5"}).params.retries == 5
    with pytest.raises(InvalidParameterError, match=r"valid parameters: method, time_limit$"):
        create("optimal", {"zzz": "1"})


def test_errors_name_the_algorithm_from_the_registry_and_the_class_from_python() -> None:
    from coalform.algorithms.sda import SdaParams

    with pytest.raises(InvalidParameterError, match=r"^SdaParams: parameter eps_dec: must be > 0"):
        SdaParams(eps_dec=0)
    with pytest.raises(InvalidParameterError, match=r"^sda-m: parameter eps_dec: must be > 0"):
        create("sda-m", {"eps_dec": 0})  # a typed value, as from a grid file
    with pytest.raises(InvalidParameterError, match=r"^sda-sco: parameter max_coalitions"):
        create("sda-sco", {"max_coalitions": "0"})


def test_the_error_is_a_value_error_a_coalform_error_and_pickles_whole() -> None:
    with pytest.raises(InvalidParameterError) as info:
        create("grape", {"tolerance": "1"})
    err = info.value
    assert isinstance(err, ValueError) and isinstance(err, CoalformError)
    back = pickle.loads(pickle.dumps(err))
    assert (str(back), back.owner, back.param, back.value, back.reason) == (
        str(err),
        "grape",
        "tolerance",
        1.0,
        "must be in [0, 1), got 1.0",
    )


# -------------------------------------------------------------- a plain dataclass plugin
@dataclass(frozen=True)
class PlainParams:
    """A plugin's parameters that do not derive from Params: the template checks them."""

    rounds: int = field(default=5, metadata={"ge": 2, "doc": "engine-round cap"})


class _Idle(RunState[PlainParams]):
    def run(self) -> RunResult:
        return RunResult(Allocation.empty(self.problem.n_robots))


class Plain(Algorithm[PlainParams]):
    name = "plain-params-test"
    summary = "test"
    source = "test"
    Params = PlainParams
    State = _Idle


def test_a_plain_dataclass_is_checked_by_the_template() -> None:
    assert PlainParams(rounds=1).rounds == 1  # nothing checks a plain dataclass on its own
    with pytest.raises(InvalidParameterError, match=r"^plain-params-test: parameter rounds"):
        Plain(PlainParams(rounds=1))
    with pytest.raises(InvalidParameterError, match=r"^plain-params-test: parameter rounds"):
        Plain.from_options({"rounds": "1"})
    assert parse_options(PlainParams, {"rounds": "3"}, owner="x") == PlainParams(3)
    check_params(PlainParams(), owner="x")


# -------------------------------------------------------------- docs from the fields
def test_no_doc_constants_remain_apart_from_their_fields() -> None:
    found = [
        f"{p.relative_to(SRC)}:{i}"
        for p in sorted(SRC.rglob("*.py"))
        for i, line in enumerate(p.read_text(encoding="utf-8").splitlines(), 1)
        if re.search(r"\b_?DOC_\w*\s*=", line)
    ]
    assert not found, found


@pytest.mark.parametrize(
    "name", [n for n in available() if get(n).__module__.startswith("coalform.")]
)
def test_every_builtin_parameter_is_documented_and_described(name: str) -> None:
    described = get(name).describe()["params"]
    assert described
    for pname, p in described.items():
        assert isinstance(p["doc"], str) and len(p["doc"].strip()) > 10, (name, pname)
        assert {"default", "type", "bounds", "doc"} == set(p), (name, pname)
    for f in dataclasses.fields(get(name).Params):
        assert issubclass(get(name).Params, Params) and f.metadata.get("doc"), (name, f.name)


# -------------------------------------------------------------- the command line
def test_solve_with_a_bad_parameter_exits_2_with_a_clear_message(tmp_path: Path) -> None:
    from coalform.cli import app
    from coalform.problem.generate import generate
    from coalform.problem.io import save_problem

    mission = tmp_path / "m.json"
    save_problem(generate(10, 20, 1, 1, seed=1), mission)
    runner = CliRunner()
    cases = [
        (["-a", "sda-m", "--param", "bad=1"], "sda-m: unknown parameter 'bad'; valid parameters:"),
        (["-a", "rachna", "--param", "retries=2"], "did you mean 'roll_call_tries'"),
        (["-a", "grape", "--param", "timeout=0"], "grape: parameter timeout: must be >= 1, got 0"),
    ]
    for args, fragment in cases:
        result = runner.invoke(app, ["solve", str(mission), *args])
        assert result.exit_code == 2, (args, result.stderr)
        assert fragment in result.stderr and "Traceback" not in result.stderr, result.stderr
        assert result.stdout == ""


def test_a_grid_file_refuses_a_parameter_the_same_way(tmp_path: Path) -> None:
    from coalform.errors import InvalidGridError
    from coalform.experiments.grid_toml import parse_grid

    text = """
name = "t"
instances = 1
robots = [10]
percent_tasks = [50]
compositions = [[1, 1]]
time_limit = "10s"
[[algorithms]]
name = "rachna"
params = { retries = 2 }
[[algorithms]]
name = "sda-m"
params = { roll_call_tries = 0 }
[[algorithms]]
name = "grape"
params = { timeout = 4 }
"""
    with pytest.raises(InvalidGridError) as info:
        parse_grid(text, source="t.toml", base_dir=tmp_path)
    reasons = {i.path: i.reason for i in info.value.issues}
    assert set(reasons) == {"algorithms[0].params", "algorithms[1].params"}, reasons
    assert "did you mean 'roll_call_tries'" in reasons["algorithms[0].params"]
    assert reasons["algorithms[1].params"] == (
        "sda-m: parameter roll_call_tries: must be >= 1, got 0"
    )
