"""The Scenario: one value parsed at the edge, one set of columns, one parser of the string forms,
the lossless reference made in one place, and the outcome's error type."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from coalform.cli import app
from coalform.errors import InvalidParameterError, TopologyError
from coalform.experiments.grid_toml import parse_grid
from coalform.experiments.runner import run_trial
from coalform.experiments.store import TRIAL_COLUMNS
from coalform.network.topology import check_topology_spec
from coalform.options import scenario_from_cli_options
from coalform.pipeline import lossless_reference, solve
from coalform.problem.generate import generate
from coalform.problem.io import save_problem
from coalform.scenario import NETWORK_COLUMNS, SCENARIO_COLUMNS, NetworkSpecs, Scenario

_TIMING = {"runtime_s", "critical_path_s", "optimal_survivors_s"}


def _decimal(low: int, high: int, scale: int) -> st.SearchStrategy[str]:
    """A short decimal ``k / scale`` as text (canonical specs keep 6 significant digits)."""
    return st.integers(low, high).map(lambda k: f"{k / scale:g}")


@st.composite
def scenarios(draw: st.DrawFn) -> Scenario:
    """Any valid scenario, built from its string forms."""
    geometric = draw(st.booleans())
    if geometric:
        topology = "geometric:" + draw(_decimal(1, 141, 100))
    else:
        k = draw(st.sampled_from([2, 4, 6]))
        topology = draw(
            st.sampled_from(["complete", "ring", "grid", "path", f"small-world:{k},0.1"])
        )
    loss = draw(_decimal(0, 50, 100))
    channel_parts = [f"loss={loss}"]
    if float(loss) > 0 and draw(st.booleans()):
        channel_parts.append(f"burst={draw(st.integers(2, 9))}")
    if draw(st.booleans()):
        a = draw(st.integers(0, 5))
        channel_parts.append(f"delay={a}-{a + draw(st.integers(0, 5))}")
    if draw(st.booleans()):
        channel_parts.append(f"rate={draw(st.integers(1, 10**6))}")
    failures = draw(
        st.one_of(
            st.just("none"),
            _decimal(1, 100, 100).map(lambda f: f"crash={f}"),
            st.tuples(_decimal(1, 100, 100), st.integers(0, 9), st.integers(0, 9)).map(
                lambda t: f"crash={t[0]},at={t[1]}-{t[1] + t[2]}"
            ),
            st.tuples(_decimal(1, 100, 100), st.integers(1, 50)).map(
                lambda t: f"crash={t[0]},rejoin={t[1]}"
            ),
        )
    )
    mobility = "none"
    if geometric and draw(st.booleans()):
        mobility = "waypoint:" + draw(_decimal(1, 500, 10000))
    radio = f"latency={draw(st.integers(0, 50))}ms,rate={draw(st.integers(1, 5000))}kbps"
    seeds = st.one_of(st.none(), st.integers(0, 2**63 - 1))
    return Scenario.parse(
        topology=topology,
        seed=draw(seeds),
        topology_seed=draw(seeds),
        network_seed=draw(seeds),
        time_limit=draw(st.one_of(st.none(), st.floats(1e-3, 1e7, allow_nan=False))),
        memory_limit=draw(st.one_of(st.none(), st.integers(1, 2**62))),
        channel=",".join(channel_parts),
        failures=failures,
        mobility=mobility,
        radio=radio,
    )


@given(scenarios())
@settings(max_examples=200, deadline=None)
def test_a_scenario_round_trips_through_its_columns_and_its_string_forms(s: Scenario) -> None:
    columns = s.to_columns()
    assert list(columns) == [name for name, _ in SCENARIO_COLUMNS]
    assert Scenario.from_columns(columns) == s
    assert Scenario.parse(**s.format()) == s
    assert s.network.to_columns() == {name: columns[name] for name in NETWORK_COLUMNS}


def test_every_network_condition_is_a_column_of_the_results_table() -> None:
    trial_columns = [name for name, _ in TRIAL_COLUMNS]
    assert all(name in trial_columns for name, _ in SCENARIO_COLUMNS)
    assert list(NETWORK_COLUMNS) == [f.name for f in NetworkSpecs.__dataclass_fields__.values()]


def test_a_missing_column_reads_as_the_default() -> None:
    s = Scenario.from_columns({"topology": "ring", "run_seed": 3.0, "network_seed": math.nan})
    assert s == Scenario.parse(topology="ring", seed=3)
    assert s.network.off and s.network_seed is None and s.time_limit is None


def test_bad_input_is_refused_naming_the_field() -> None:
    with pytest.raises(TopologyError) as info:
        Scenario.parse(topology="grid:5")
    with pytest.raises(TopologyError) as same:
        check_topology_spec("grid:5")
    assert str(info.value) == str(same.value)
    with pytest.raises(InvalidParameterError, match=r"mobility waypoint:0\.1 needs a geometric"):
        Scenario.parse(topology="ring", mobility="waypoint:0.1")
    with pytest.raises(InvalidParameterError, match=r"channel: loss must be in"):
        Scenario.parse(channel="loss=2")
    with pytest.raises(InvalidParameterError, match="network_seed: must be an integer"):
        Scenario.parse(network_seed=-1)
    with pytest.raises(InvalidParameterError, match="time_limit: must be > 0"):
        Scenario(time_limit=0.0)
    with pytest.raises(InvalidParameterError, match="memory_limit: must be > 0"):
        Scenario(memory_limit=0)
    with pytest.raises(TypeError, match="unknown network conditions: weather"):
        NetworkSpecs.parse(weather="rain")


def test_the_lossless_reference_keeps_the_radio_topology_and_limits_only() -> None:
    s = Scenario.parse(
        topology="geometric:0.5", channel="loss=0.1", failures="crash=0.2",
        mobility="waypoint:0.01", radio="rate=1Mbps", seed=4, topology_seed=9, time_limit=5,
    )  # fmt: skip
    ref = s.lossless(7)
    assert ref.network == NetworkSpecs.parse(radio="rate=1Mbps")
    assert (ref.topology, ref.topology_seed, ref.time_limit, ref.seed) == ("geometric:0.5", 9, 5, 7)


# -- the three edges build the same value ------------------------------------------------------
_SPECS = {
    "topology": "geometric:0.6",
    "channel": "loss=0.1",
    "failures": "crash=0.1,at=1-2",
    "mobility": "waypoint:0.01",
    "radio": "latency=5ms,rate=250kbps",
}


def test_cli_toml_and_api_give_one_scenario(tmp_path: Path) -> None:
    text = "\n".join(
        [
            'name = "s"',
            "base_seed = 1",
            "instances = 1",
            "robots = [12]",
            "percent_tasks = [50]",
            "compositions = [[1, 1]]",
            'time_limit = "30s"',
            *(f'{k} = "{v}"' for k, v in _SPECS.items()),
            '[[algorithms]]\nname = "sda-m"',
        ]
    )
    (trial,) = parse_grid(text, source="s.toml", base_dir=tmp_path).trials()
    from_toml = trial.scenario()
    common = {
        "seed": trial.run_seed,
        "network_seed": trial.network_seed,
    }
    from_api = Scenario.parse(
        **_SPECS, **common, topology_seed=trial.topology_seed, time_limit=30.0
    )
    assert from_toml == from_api
    from_cli = scenario_from_cli_options(**_SPECS, **common, time_limit="30")
    assert from_cli == Scenario.parse(**_SPECS, **common, time_limit=30.0)
    row = run_trial(trial)
    assert {k: row[k] for k in from_toml.to_columns()} == from_toml.to_columns()
    assert row["status"] == "ok", row["message"]


def _row(out) -> dict:
    return {k: v for k, v in out.to_row().items() if k not in _TIMING}


def test_solve_takes_the_keywords_or_a_scenario_not_both() -> None:
    p = generate(20, 50, 2, 1, seed=5)
    keywords = solve(p, "service-flow", seed=3, topology="ring", channel="loss=0.2")
    whole = solve(
        p, "service-flow", scenario=Scenario.parse(seed=3, topology="ring", channel="loss=0.2")
    )
    assert _row(keywords) == _row(whole) and keywords.channel == "loss=0.2"
    with pytest.raises(InvalidParameterError, match="either as scenario= or as keywords"):
        solve(p, "service-flow", scenario=Scenario(), channel="loss=0.2")


def test_the_crash_window_comes_from_the_one_lossless_reference() -> None:
    p = generate(30, 50, 2, 1, seed=8)
    crash = Scenario.parse(topology="ring", failures="crash=0.2", seed=2, network_seed=6)
    made_here = solve(p, "sda-m", scenario=crash, lossless_seed=11)
    rounds = lossless_reference(p, "sda-m", crash, seed=11)
    assert isinstance(rounds, int) and rounds > 0
    given_rounds = solve(p, "sda-m", scenario=crash, lossless_rounds=rounds)
    assert _row(made_here) == _row(given_rounds) and made_here.robots_failed > 0
    # the lossless run itself, as the harness records it, gives the same rounds
    assert solve(p, "sda-m", scenario=crash.lossless(11)).rounds == rounds


# -- the outcome's error type ------------------------------------------------------------------
@pytest.mark.timeout(120)
@pytest.mark.parametrize("time_limit", [None, 30.0])
def test_the_outcome_carries_its_error_type(time_limit: float | None) -> None:
    # a collective of 3 cannot have a small world of 4 neighbours: raised during the run
    p = generate(3, 100, 1, 1, seed=0)
    out = solve(p, "sda-m", topology="small-world:4,0.1", time_limit=time_limit)
    assert out.status.value == "error" and out.error_type == "TopologyError"
    assert out.message.startswith("TopologyError: topology 'small-world:4,0.1': K must be below")
    assert "error_type" not in out.to_row()  # not a column: the message starts with it
    fine = solve(p, "sda-m", time_limit=time_limit)
    assert fine.status.value in ("ok", "no_assignment") and fine.error_type == ""


def test_the_cli_reads_the_error_type_not_the_message(tmp_path: Path) -> None:
    path = tmp_path / "p.json"
    save_problem(generate(3, 100, 1, 1, seed=0), path)
    result = CliRunner().invoke(app, ["solve", str(path), "--topology", "small-world:4,0.1"])
    assert result.exit_code == 2 and "Traceback" not in result.stderr
    assert result.stderr.startswith(
        "error: topology 'small-world:4,0.1': K must be below the number of robots (3), got 4"
    )


@pytest.mark.parametrize(
    ("flags", "message"),
    [
        (["--topology", "grid:5"], "error: topology 'grid:5': grid takes no argument"
            " (write 'grid')"),
        (
            ["--mobility", "waypoint:0.1"],
            "error: mobility waypoint:0.1 needs a geometric topology (geometric:R), got 'complete'",
        ),
        (["--channel", "loss=2"], "error: channel: loss must be in [0, 1), got 2.0"),
        (["--failures", "crash=2"], "error: failures: crash must be in [0, 1], got 2.0"),
        (["--radio", "rate=fast"], "error: radio: rate='fast' needs a number and a unit"
            " (bps, kbps, mbps)"),
        (["--seed", "-1"], "error: --seed: must be an integer >= 0 and < 2**63, got -1"),
        (["--time-limit", "0"], "error: --time-limit: must be > 0 seconds and at most 31622400"
            " (a year), got '0'; 'none' lifts the limit"),
    ],
)  # fmt: skip
def test_cli_scenario_errors_exit_2_with_their_message(
    tmp_path: Path, flags: list[str], message: str
) -> None:
    path = tmp_path / "p.json"
    save_problem(generate(10, 50, 1, 1, seed=0), path)
    result = CliRunner().invoke(app, ["solve", str(path), *flags])
    assert result.exit_code == 2, result.stderr
    assert " ".join(result.stderr.split()) == message
    assert result.stdout == ""
