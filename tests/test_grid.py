"""Grids: validation with file/field/reason, expansion, applicability rules, seeds."""

from __future__ import annotations

import json
import re
import subprocess
import sys
import textwrap
from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import pytest
from hypothesis import given
from hypothesis import strategies as st

from coalform.algorithms import Algorithm, RunResult, register
from coalform.allocation import Allocation
from coalform.errors import InvalidGridError
from coalform.experiments.grid import PROFILES, parse_duration, profile_path
from coalform.experiments.grid_toml import load_grid
from coalform.seeding import derive_seed

PAPER_ALGOS = ("grape", "rachna", "rachna-dt", "sda-sco", "sda-m")
PROFILE_ALGOS = (*PAPER_ALGOS, "grape-paper")  # the paper-grid profiles also run grape-paper


@register
class _Stand(Algorithm):
    """Stands in for the paper's algorithms when expanding their grid (never run here)."""

    name = "test-grid-stand-in"
    summary = "assigns nothing"
    source = "coalform"

    @dataclass(frozen=True)
    class Params:
        x: int = 0

    def run(self, problem, *, engine, rng):  # type: ignore[no-untyped-def]
        return RunResult(Allocation.empty(problem.n_robots))


def write(tmp_path: Path, text: str, name: str = "g.toml") -> Path:
    path = tmp_path / name
    path.write_text(textwrap.dedent(text))
    return path


def paper_with_stand_ins(tmp_path: Path, profile: str) -> Path:
    """The profile's TOML with each paper algorithm replaced by a stand-in of the same label."""
    text = re.sub(r"^params = .*$", "", profile_path(profile).read_text(), flags=re.M)
    for algo in PROFILE_ALGOS:
        text = re.sub(
            rf'^name = "{re.escape(algo)}"(.*)$',
            rf'name = "test-grid-stand-in"\nlabel = "{algo}"\1',
            text,
            flags=re.M,
        )
    return write(tmp_path, text, f"{profile}.toml")


@pytest.mark.parametrize("profile", ["paper", "viability", "reproduction"])
def test_paper_grid_expands_as_in_the_paper(tmp_path: Path, profile: str) -> None:
    grid = load_grid(paper_with_stand_ins(tmp_path, profile))
    trials = grid.trials()
    counts = Counter(t.algorithm for t in trials)
    # 5 compositions (S, k) with k <= S: (1,1) (5,1) (5,5) (10,1) (10,5); size x percent pairs:
    # 25, 50, 100 robots with 10 and 50 %, 500 and 1000 with 1, 10 and 50 % -> 12; 25 instances
    assert sorted(grid.compositions) == [(1, 1), (5, 1), (5, 5), (10, 1), (10, 5)]
    assert counts == {
        "grape": 12 * 25,  # one service type only
        "grape-paper": 12 * 25,
        "rachna": 60 * 25,
        "rachna-dt": 60 * 25,
        "sda-m": 60 * 25,
        "sda-sco": 4 * 5 * 25,  # 25 and 50 robots, 10 and 50 %
    }
    assert len(trials) == 5600 and len({t.key for t in trials}) == 5600
    assert not any(t.percent_tasks == 1 and t.robots <= 100 for t in trials)
    assert all(t.service_types == 1 for t in trials if t.algorithm.startswith("grape"))
    assert all(t.robots <= 50 for t in trials if t.algorithm == "sda-sco")
    limit = {"paper": 12 * 3600.0, "viability": 600.0, "reproduction": 600.0}[profile]
    assert grid.time_limit_s == limit
    assert grid.instances == 25 and grid.robots == (25, 50, 100, 500, 1000)
    assert grid.percent_tasks == (1, 10, 50) and grid.topologies == ("complete",)
    excluded = {
        (label, combo["robots"], combo["percent_tasks"]) for label, combo, _ in grid.excluded()
    }
    assert ("sda-sco", 100, 10) in excluded and ("rachna", 25, 1) in excluded


def test_reproduction_profile_is_the_paper_grid_with_sda_sco_at_60_s(tmp_path: Path) -> None:
    paper = load_grid(paper_with_stand_ins(tmp_path, "paper")).trials()
    repro = load_grid(paper_with_stand_ins(tmp_path, "reproduction")).trials()
    cells = ("algorithm", "robots", "percent_tasks", "service_types", "services_per_robot")

    def cell(t: object) -> tuple[object, ...]:
        return tuple(getattr(t, f) for f in (*cells, "instance", "seed"))

    assert sorted(map(cell, repro)) == sorted(map(cell, paper))  # the very same problems
    assert {t.time_limit_s for t in repro if t.algorithm == "sda-sco"} == {60.0}
    assert {t.time_limit_s for t in repro if t.algorithm != "sda-sco"} == {600.0}
    real = {a.label: a for a in load_grid("reproduction").algorithms}
    assert real["grape-paper"].name == "grape-paper" and real["sda-m"].params_dict == {
        "eps_dec": 1.0
    }


def test_builtin_profiles_load() -> None:
    expected = {"paper": 5600, "viability": 5600, "reproduction": 5600}
    for profile in PROFILES:
        grid = load_grid(profile)
        assert grid.name == profile and grid.source == str(profile_path(profile))
        assert grid.skipped_algorithms == ()
        if profile in expected:
            assert len(grid.trials()) == expected[profile]
            params = {a.label: a.params_dict for a in grid.algorithms}
            assert params["rachna"] == {"eps_inc": 1.0} and params["sda-m"] == {"eps_dec": 1.0}


def test_quick_profile_covers_every_paper_algorithm_ours_and_the_optimum() -> None:
    grid = load_grid("quick")
    expected = {*PAPER_ALGOS, "service-flow", "optimal"}
    assert {a.label for a in grid.algorithms} == expected
    assert {s == k for s, k in grid.compositions} == {True, False}
    assert {t.algorithm for t in grid.trials()} == expected


def test_seeds_derive_from_the_combination_and_instance(tmp_path: Path) -> None:
    grid = load_grid(
        write(
            tmp_path,
            """
            name = "s"
            base_seed = 11
            instances = 3
            robots = [10, 20]
            percent_tasks = [10, 50.0]
            compositions = [[2, 1]]
            time_limit = "1min"
            [[algorithms]]
            name = "optimal"
            [[algorithms]]
            name = "test-grid-stand-in"
            [[algorithms]]
            name = "test-grid-stand-in"
            label = "variant"
            params = { x = 3 }
            """,
        )
    )
    trials = grid.trials()
    assert len(trials) == 2 * 2 * 3 * 3
    for t in trials:
        assert t.seed == derive_seed(11, t.robots, t.percent_tasks, 2, 1, t.instance)
        assert t.run_seed == derive_seed(
            11, t.robots, t.percent_tasks, 2, 1, t.instance, t.registry_name
        )
    by_instance: dict[tuple, set[int]] = {}
    for t in trials:
        by_instance.setdefault((t.robots, t.percent_tasks, t.instance), set()).add(t.seed)
    assert all(len(s) == 1 for s in by_instance.values())  # every algorithm: same problem
    assert len({s for (s,) in by_instance.values()}) == len(by_instance)  # instances differ
    variant = next(t for t in trials if t.algorithm == "variant")
    assert variant.params == (("x", 3),)
    assert 50 in grid.percent_tasks and isinstance(grid.percent_tasks[1], int)


def test_trials_are_stable_across_processes(tmp_path: Path) -> None:
    path = write(
        tmp_path,
        """
        name = "p"
        instances = 4
        robots = [10, 30]
        percent_tasks = [10, 33.5]
        compositions = [[1, 1], [4, 2]]
        time_limit = 5
        topology = ["complete", "geometric:0.5"]
        [[algorithms]]
        name = "optimal"
        """,
    )
    here = [
        [t.key, t.seed, t.run_seed, t.topology_seed, t.spec_hash] for t in load_grid(path).trials()
    ]
    code = (
        "import json; from coalform.experiments.grid_toml import load_grid;"
        "print(json.dumps([[t.key, t.seed, t.run_seed, t.topology_seed, t.spec_hash]"
        f" for t in load_grid({str(path)!r}).trials()]))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert json.loads(out.stdout) == here and len(here) == 2 * 2 * 2 * 4 * 2


def test_a_rule_on_the_instance_index(tmp_path: Path) -> None:
    grid = load_grid(
        write(
            tmp_path,
            """
            name = "i"
            instances = 5
            robots = [10]
            percent_tasks = [10]
            compositions = [[1, 1]]
            time_limit = 5
            [[algorithms]]
            name = "optimal"
            [[algorithms]]
            name = "test-grid-stand-in"
            [[rules]]
            algorithms = ["test-grid-stand-in"]
            require = { instance = { lt = 2 } }
            """,
        )
    )
    got = Counter((t.algorithm, t.instance) for t in grid.trials())
    assert sorted(i for a, i in got if a == "test-grid-stand-in") == [0, 1]
    assert sorted(i for a, i in got if a == "optimal") == [0, 1, 2, 3, 4]


def test_every_problem_is_reported_with_file_and_field(tmp_path: Path) -> None:
    path = write(
        tmp_path,
        """
        name = "bad name"
        instances = 0
        robots = [10, -1, 10]
        percent_tasks = [0, 150]
        compositions = [[2, 3], [1]]
        topology = "torus"
        time_limit = "10 parsecs"
        memory_limit = "lots"
        colour = "blue"
        [[algorithms]]
        name = "no-such-algorithm"
        [[algorithms]]
        name = "optimal"
        params = { nope = 1 }
        [[rules]]
        when = { colour = 1 }
        """,
    )
    with pytest.raises(InvalidGridError) as info:
        load_grid(path)
    err = info.value
    assert err.source == str(path) and str(path) in str(err)
    fields = {i.path for i in err.issues}
    assert {
        "name",
        "instances",
        "robots[1]",
        "robots[2]",
        "percent_tasks[0]",
        "percent_tasks[1]",
        "compositions[0]",
        "compositions[1]",
        "topology",
        "time_limit",
        "memory_limit",
        "colour",
        "algorithms[0].name",
        "algorithms[1].params",
        "rules[0].when.colour",
        "rules[0].require",
    } <= fields
    reasons = {i.path: i.reason for i in err.issues}
    assert "unknown algorithm 'no-such-algorithm'" in reasons["algorithms[0].name"]
    assert "unknown parameter 'nope'" in reasons["algorithms[1].params"]


@pytest.mark.parametrize(
    ("body", "field"),
    [
        ("robots = [10]\npercent_tasks = [10]\ncompositions = [[1, 1]]", "time_limit"),
        (
            "robots = [10]\npercent_tasks = [1]\ncompositions = [[1, 1]]\ntime_limit = 5",
            "percent_tasks",
        ),
        (
            "robots = [10]\npercent_tasks = [10]\ntime_limit = 5\nservice_types = [1]",
            "compositions",
        ),
        (
            "robots = [10]\npercent_tasks = [10]\ncompositions = [[1, 1]]\ntime_limit = 5\n"
            "service_types = [1]\nservices_per_robot = [1]",
            "compositions",
        ),
    ],
)
def test_missing_or_inconsistent_fields(tmp_path: Path, body: str, field: str) -> None:
    path = write(tmp_path, f'name = "x"\n{body}\n[[algorithms]]\nname = "optimal"\n')
    with pytest.raises(InvalidGridError) as info:
        load_grid(path)
    assert field in {i.path for i in info.value.issues}


def test_not_toml_and_missing_files(tmp_path: Path) -> None:
    with pytest.raises(InvalidGridError, match="not TOML"):
        load_grid(write(tmp_path, "name = [unclosed"))
    with pytest.raises(InvalidGridError, match="not a file and not a built-in profile"):
        load_grid(str(tmp_path / "missing.toml"))


def test_optional_algorithms_are_skipped_only_when_unregistered(tmp_path: Path) -> None:
    grid = load_grid(
        write(
            tmp_path,
            """
            name = "o"
            robots = [10]
            percent_tasks = [10]
            compositions = [[1, 1]]
            time_limit = 5
            [[algorithms]]
            name = "not-registered-anywhere"
            optional = true
            [[algorithms]]
            name = "optimal"
            optional = true
            """,
        )
    )
    assert grid.skipped_algorithms == ("not-registered-anywhere",)
    assert [t.algorithm for t in grid.trials()] == ["optimal"]


def test_duplicate_labels_are_refused(tmp_path: Path) -> None:
    path = write(
        tmp_path,
        """
        name = "d"
        robots = [10]
        percent_tasks = [10]
        compositions = [[1, 1]]
        time_limit = 5
        [[algorithms]]
        name = "optimal"
        [[algorithms]]
        name = "optimal"
        """,
    )
    with pytest.raises(InvalidGridError, match=r"algorithms\[1\].label: duplicate label"):
        load_grid(path)


def test_per_algorithm_limits_override_the_grid(tmp_path: Path) -> None:
    grid = load_grid(
        write(
            tmp_path,
            """
            name = "l"
            robots = [10]
            percent_tasks = [10]
            compositions = [[1, 1]]
            time_limit = "2h"
            memory_limit = "1GB"
            topology = ["complete", "ring"]
            [[algorithms]]
            name = "optimal"
            time_limit = "90s"
            memory_limit = "512MiB"
            [[algorithms]]
            name = "test-grid-stand-in"
            """,
        )
    )
    limits = {
        (t.algorithm, t.topology): (t.time_limit_s, t.memory_limit_bytes) for t in grid.trials()
    }
    assert limits == {
        ("optimal", "complete"): (90.0, 512 * 2**20),
        ("optimal", "ring"): (90.0, 512 * 2**20),
        ("test-grid-stand-in", "complete"): (7200.0, 10**9),
        ("test-grid-stand-in", "ring"): (7200.0, 10**9),
    }


SIZES = st.lists(st.integers(4, 300), min_size=1, max_size=4, unique=True)
PERCENTS = st.lists(st.sampled_from([5, 10, 25, 50, 100]), min_size=1, max_size=3, unique=True)


@given(
    robots=SIZES,
    percents=PERCENTS,
    s_list=st.lists(st.integers(1, 6), min_size=1, max_size=3, unique=True),
    k_list=st.lists(st.integers(1, 6), min_size=1, max_size=3, unique=True),
    instances=st.integers(1, 3),
    max_robots=st.integers(4, 300),
)
def test_expansion_equals_the_rules_applied_by_hand(
    tmp_path_factory: pytest.TempPathFactory,
    robots: list[int],
    percents: list[int],
    s_list: list[int],
    k_list: list[int],
    instances: int,
    max_robots: int,
) -> None:
    if not any(k <= s for s in s_list for k in k_list):
        return
    # 5 % of 4 robots is no task: such values must be excluded by a rule, as the paper does
    path = write(
        tmp_path_factory.mktemp("h"),
        f"""
        name = "h"
        instances = {instances}
        robots = {robots}
        percent_tasks = {percents}
        service_types = {s_list}
        services_per_robot = {k_list}
        time_limit = 5
        [[algorithms]]
        name = "optimal"
        [[algorithms]]
        name = "test-grid-stand-in"
        label = "one-type"
        [[algorithms]]
        name = "test-grid-stand-in"
        label = "small"
        [[rules]]
        algorithms = ["one-type"]
        require = {{ service_types = 1 }}
        [[rules]]
        algorithms = ["small"]
        require = {{ robots = {{ max = {max_robots} }} }}
        [[rules]]
        require = {{ tasks = {{ min = 1 }} }}
        """,
    )
    trials = load_grid(path).trials()
    expected = Counter()
    for n in robots:
        for p in percents:
            if n * p // 100 < 1:
                continue
            for s in s_list:
                for k in k_list:
                    if k > s:
                        continue
                    expected["optimal"] += instances
                    expected["one-type"] += instances * (s == 1)
                    expected["small"] += instances * (n <= max_robots)
    assert Counter(t.algorithm for t in trials) == +expected
    assert len({t.key for t in trials}) == len(trials)


def test_parse_duration() -> None:
    assert parse_duration("1.5h") == 5400.0 and parse_duration(3) == 3.0
    for bad in ("0s", "-1", "ten", True, "5 weeks"):
        with pytest.raises(ValueError):
            parse_duration(bad)  # type: ignore[arg-type]


def test_parse_duration_refuses_more_than_a_year() -> None:
    from coalform.limits import MAX_TIME_LIMIT_S

    assert parse_duration(MAX_TIME_LIMIT_S) == MAX_TIME_LIMIT_S
    for bad in (1e300, "400d", MAX_TIME_LIMIT_S * 2):
        with pytest.raises(ValueError, match="longer than a year"):
            parse_duration(bad)


@register
class _Transported(Algorithm):
    """Stands in for an algorithm taking ``transport=raw|reliable`` (never run here)."""

    name = "test-grid-transported"
    summary = "assigns nothing"
    source = "coalform"

    @dataclass(frozen=True)
    class Params:
        transport: Literal["raw", "reliable"] = "raw"
        x: int = 0

    def run(self, problem, *, engine, rng):  # type: ignore[no-untyped-def]
        return RunResult(Allocation.empty(problem.n_robots))


TRANSPORT_GRID = """
    name = "t"
    robots = [10]
    percent_tasks = [50]
    compositions = [[1, 1]]
    channel = ["none", "loss=0.1"]
    time_limit = "1min"
    {transport}
    [[algorithms]]
    name = "test-grid-transported"
    label = "tt"
    params = {{ x = 2 }}
    [[algorithms]]
    name = "test-grid-transported"
    label = "fixed"
    params = {{ transport = "reliable" }}
    [[algorithms]]
    name = "test-grid-stand-in"
"""


def test_the_transport_key_adds_reliable_variants_and_leaves_raw_trials_as_they_were(
    tmp_path: Path,
) -> None:
    plain = load_grid(write(tmp_path, TRANSPORT_GRID.format(transport=""), "a.toml")).trials()
    both = load_grid(
        write(tmp_path, TRANSPORT_GRID.format(transport='transport = ["raw", "reliable"]'))
    )
    assert both.transports == ("raw", "reliable")
    trials = both.trials()
    assert Counter(t.algorithm for t in trials) == {
        "tt": 2,
        "tt+reliable": 2,
        "fixed": 2,  # sets its transport itself: run once, as given
        "test-grid-stand-in": 2,  # takes no transport: run once
    }
    # the raw trials are exactly those of the grid without the key (keys, seeds, hashes)
    raw = [t for t in trials if not t.algorithm.endswith("+reliable")]
    assert [(t.key, t.spec_hash, t.run_seed) for t in raw] == [
        (t.key, t.spec_hash, t.run_seed) for t in plain
    ]
    by_key = {t.key: t for t in trials}
    for t in trials:
        if t.algorithm == "tt+reliable":
            twin = by_key[t.key.replace("tt+reliable|", "tt|")]
            assert dict(t.params) == {"x": 2, "transport": "reliable"}
            assert (t.run_seed, t.network_seed, t.seed) == (
                twin.run_seed,
                twin.network_seed,
                twin.seed,
            )
            assert t.spec_hash != twin.spec_hash
    only = load_grid(write(tmp_path, TRANSPORT_GRID.format(transport='transport = "reliable"')))
    assert {t.algorithm for t in only.trials()} == {"tt+reliable", "fixed", "test-grid-stand-in"}


@pytest.mark.parametrize(
    ("line", "field"),
    [
        ('transport = "tcp"', "transport"),
        ('transport = ["raw", "raw"]', "transport[1]"),
        ("transport = []", "transport"),
        ("network_base_seed = -1", "network_base_seed"),
    ],
)
def test_bad_transport_and_network_seed_keys(tmp_path: Path, line: str, field: str) -> None:
    with pytest.raises(InvalidGridError) as info:
        load_grid(write(tmp_path, TRANSPORT_GRID.format(transport=line)))
    assert field in {i.path for i in info.value.issues}


def test_network_base_seed_redraws_the_network_only(tmp_path: Path) -> None:
    a = load_grid(write(tmp_path, TRANSPORT_GRID.format(transport=""), "a.toml")).trials()
    b = load_grid(write(tmp_path, TRANSPORT_GRID.format(transport="network_base_seed = 7")))
    for s, t in zip(a, b.trials(), strict=True):
        assert (s.key, s.seed, s.run_seed, s.topology_seed) == (
            t.key,
            t.seed,
            t.run_seed,
            t.topology_seed,
        )
        assert s.network_seed != t.network_seed


@pytest.mark.timeout(60)
def test_a_huge_grid_whose_rules_exclude_every_trial_lists_none_at_once(tmp_path: Path) -> None:
    """2**53 + 1 instances of one combination that a rule excludes: no trial, and no walk over
    the instances (this hung `experiment show`)."""
    path = tmp_path / "g.toml"
    path.write_text(
        'name = "g"\ninstances = 9007199254740993\nrobots = [6]\npercent_tasks = [50]\n'
        'compositions = [[2, 1]]\ntime_limit = 30\n[[algorithms]]\nname = "service-flow"\n'
        "[[rules]]\nrequire = {robots = [7]}\n"
    )
    assert load_grid(path).trials() == []
