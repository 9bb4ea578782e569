"""The robustness profile and the report's Networks section."""

from __future__ import annotations

import re
from collections import Counter
from pathlib import Path

import pandas as pd
import pytest
from typer.testing import CliRunner

from coalform.analysis.networks import (
    NETWORK_METRICS,
    has_networks,
    network_frame,
    network_viability,
    viability_by_level,
)
from coalform.analysis.report import build_report, load_results
from coalform.analysis.stats import prepare
from coalform.cli import app
from coalform.experiments.grid import PROFILES, profile_path
from coalform.experiments.grid_toml import load_grid
from coalform.experiments.runner import run_experiment

LOSS = ("none", "loss=0.01", "loss=0.05", "loss=0.1", "loss=0.2")
CRASH = ("none", "crash=0.01", "crash=0.05")


def test_robustness_profile_loads_and_expands_to_the_issue_grid(tmp_path: Path) -> None:
    assert "robustness" in PROFILES
    grid = load_grid("robustness")
    assert grid.robots == (1000,) and grid.percent_tasks == (10,)
    assert grid.compositions == ((1, 1), (10, 5)) and grid.instances == 10
    assert grid.topologies == ("complete", "geometric:0.1")
    assert grid.channels == LOSS and grid.failures == CRASH
    assert grid.mobilities == ("none",)
    trials = grid.trials()
    conditions = 2 * len(LOSS) * len(CRASH)  # topologies x loss x crash
    counts = Counter((t.algorithm, t.service_types) for t in trials)
    per_cell = 10 * conditions
    reduced = 2 * conditions  # the reliable variants: instances 0 and 1
    assert counts == {
        **{(a, 1): per_cell for a in ("grape", "grape-paper")},
        **{(f"{a}+reliable", 1): reduced for a in ("grape", "grape-paper")},
        **{
            (a, s): per_cell
            for a in ("rachna", "rachna-dt", "sda-m", "service-flow")
            for s in (1, 10)
        },
        **{
            (f"{a}+reliable", s): reduced for a in ("rachna", "rachna-dt", "sda-m") for s in (1, 10)
        },
    }
    assert len(trials) == 10 * per_cell + 8 * reduced == 3000 + 480
    assert len({t.key for t in trials}) == len(trials)
    assert grid.transports == ("raw", "reliable")
    # the raw trials are the profile's as before the transport key (keys, seeds, hashes)
    for t in trials:
        assert ("+reliable" in t.algorithm) == (dict(t.params).get("transport") == "reliable")
    text = profile_path("robustness").read_text(encoding="utf-8")
    (tmp_path / "raw.toml").write_text(re.sub(r"^transport = .*$", "", text, flags=re.M))
    before = [(t.key, t.spec_hash, t.run_seed) for t in load_grid(tmp_path / "raw.toml").trials()]
    assert before == [(t.key, t.spec_hash, t.run_seed) for t in trials if "+" not in t.algorithm]
    # SDA_SCO is in the grid only to be excluded, with the reason, at this size
    excluded = {label for label, _, _ in grid.excluded()}
    assert excluded == {"sda-sco", "grape", "grape-paper"} | {
        f"{a}+reliable" for a in ("sda-sco", "grape", "grape-paper")
    }
    # paired: one network seed per instance and topology, whatever the algorithm and levels
    seeds: dict[tuple[int, int, str], set[int]] = {}
    for t in trials:
        seeds.setdefault((t.service_types, t.instance, t.topology), set()).add(t.network_seed)
    assert all(len(s) == 1 for s in seeds.values())
    # the lossless trials are the viability profile's problems (same base seed)
    viability = {
        (t.robots, t.percent_tasks, t.service_types, t.services_per_robot, t.instance): t.seed
        for t in load_grid("viability").trials()
    }
    for t in trials:
        assert t.seed == viability[(1000, 10, t.service_types, t.services_per_robot, t.instance)]
    # 10 s per trial, 20 s for GRAPE (its geometric:0.1 runs need 6-7 CPU-s: a margin for load)
    limits = {(t.algorithm.removesuffix("+reliable"), t.time_limit_s) for t in trials}
    assert grid.time_limit_s == 10
    assert limits == {
        *((a, 20.0) for a in ("grape", "grape-paper")),
        *((a, 10.0) for a in ("rachna", "rachna-dt", "sda-m", "service-flow")),
    }


# -- the report's Networks section ------------------------------------------------------------
NET_GRID = """
name = "tiny-net"
base_seed = 5
instances = 2
robots = [12]
percent_tasks = [50]
compositions = [[2, 1]]
channel = ["none", "loss=0.1"]
failures = ["none", "crash=0.2"]
transport = ["raw", "reliable"]
time_limit = "30s"
optimum_time_limit = 10

[[algorithms]]
name = "service-flow"
[[algorithms]]
name = "sda-m"
[[algorithms]]
name = "rachna"
"""


@pytest.fixture(scope="module")
def net_db(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("net")
    (root / "net.toml").write_text(NET_GRID, encoding="utf-8")
    db = root / "results.db"
    summary = run_experiment(load_grid(root / "net.toml"), db, workers=2, progress=False)
    assert summary.failed == 0 and summary.completed == 5 * 2 * 4  # sda-m, rachna twice
    return db


@pytest.fixture(scope="module")
def net_report(net_db: Path) -> Path:
    out = net_db.parent / "report"
    result = CliRunner().invoke(app, ["report", "--db", str(net_db), "-o", str(out)])
    assert result.exit_code == 0, result.output
    return out


def test_networks_section_has_its_tables_figures_and_link(net_report: Path) -> None:
    page = (net_report / "index.html").read_text(encoding="utf-8")
    assert '<section id="networks">' in page and 'href="#networks"' in page
    for table in ("table-network-levels", "table-network-viability", "table-network-cells"):
        assert f'id="{table}"' in page
    for name in ("network_cells", "network_viability", "network_viability_cells", "timing"):
        assert (net_report / "tables" / f"{name}.csv").is_file()
        assert (net_report / "tables" / f"{name}.md").is_file()
    figs = sorted(p.stem for p in (net_report / "figures").glob("network_*.png"))
    assert figs == sorted(f"network_{m}_by_{x}" for m in NETWORK_METRICS for x in ("loss", "crash"))
    for stem in figs:
        assert f'id="fig-{stem}"' in page
    # the status table reports the radio time next to the simulation's and the parallel one
    assert "median network_time_s" in page and "median critical_path_s" in page
    # the Methods list the conditions run
    assert '<th scope="row">network channel</th><td>loss=0.1, none</td>' in page


def test_network_viability_levels_agree_with_the_trials(net_db: Path, net_report: Path) -> None:
    frame, _ = load_results(net_db)
    levels = pd.read_csv(net_report / "tables" / "network_viability.csv")
    assert set(levels["criterion"]) == {"success", "runtime", "communication", "utility", "all"}
    assert set(zip(levels["loss"], levels["crash"], strict=True)) == {
        (0.0, 0.0),
        (0.1, 0.0),
        (0.0, 0.2),
        (0.1, 0.2),
    }
    df = prepare(frame)
    df["pus"] = pd.to_numeric(df["percent_utility_survivors"], errors="coerce")
    for rec in levels[levels["criterion"] != "all"].to_dict("records"):
        chan = "none" if rec["loss"] == 0 else f"loss={rec['loss']:g}"
        fail = "none" if rec["crash"] == 0 else f"crash={rec['crash']:g}"
        rows = df[
            (df["algorithm"] == rec["algorithm"])
            & (df["channel"] == chan)
            & (df["failures"] == fail)
        ]
        assert len(rows) == rec["trials"] == 2
        ok = rows[rows["success"]]
        if rec["criterion"] == "success":
            assert rec["value"] == pytest.approx(100 * len(ok) / len(rows))
        elif rec["criterion"] == "utility" and len(ok):
            assert rec["value"] == pytest.approx(ok["pus"].min())
            assert (rec["verdict"] == "met") == bool((ok["pus"] > 95).all())
    summary = (net_report / "tables" / "network_viability.md").read_text(encoding="utf-8")
    for alg in ("rachna", "rachna+reliable", "sda-m", "sda-m+reliable", "service-flow"):
        assert alg in summary.splitlines()[0]  # the viability table counts both transports
    # a level where every trial of an algorithm failed never counts as met
    whole = levels[levels["criterion"] == "all"]
    for rec in whole.to_dict("records"):
        success = levels[
            (levels["algorithm"] == rec["algorithm"])
            & (levels["panel"] == rec["panel"])
            & (levels["loss"] == rec["loss"])
            & (levels["crash"] == rec["crash"])
            & (levels["criterion"] == "success")
        ]
        if success["value"].iloc[0] < 100:
            assert rec["verdict"] != "met"


def test_raw_against_reliable_transport(net_db: Path, net_report: Path) -> None:
    page = (net_report / "index.html").read_text(encoding="utf-8")
    assert 'id="table-network-transport"' in page and "Raw against reliable" in page
    comp = pd.read_csv(net_report / "tables" / "network_transport.csv")
    assert set(comp["algorithm"]) == {"rachna", "sda-m"}  # service-flow has no variant
    assert set(comp["reliable_label"]) == {"rachna+reliable", "sda-m+reliable"}
    assert len(comp) == 2 * 4 and (comp["trials_raw"] == 2).all()
    # recomputed from the trials: the mean percent of the survivors' optimum, failures as 0
    frame, _ = load_results(net_db)
    df = prepare(frame)
    value = pd.to_numeric(df["percent_utility_survivors"], errors="coerce").fillna(0.0)
    df["v"] = value.where(df["success"], 0.0)
    for rec in comp.to_dict("records"):
        chan = "none" if rec["loss"] == 0 else f"loss={rec['loss']:g}"
        fail = "none" if rec["crash"] == 0 else f"crash={rec['crash']:g}"
        level = (df["channel"] == chan) & (df["failures"] == fail)
        for label, col in ((rec["algorithm"], "raw"), (rec["reliable_label"], "reliable")):
            want = df[level & (df["algorithm"] == label)]["v"].mean()
            assert rec[f"utility_{col}"] == pytest.approx(want)
        if rec["loss"] == 0 and rec["crash"] == 0:  # the perfect network: the same runs
            assert rec["utility_raw"] == rec["utility_reliable"]
        if rec["loss"] > 0 and rec["crash"] == 0:  # no crash: the lossless utility kept
            lossless = comp[(comp["algorithm"] == rec["algorithm"]) & (comp["loss"] == 0)]
            assert rec["utility_reliable"] == pytest.approx(
                lossless[lossless["crash"] == 0]["utility_raw"].iloc[0]
            )


def test_timing_csv_puts_the_three_times_side_by_side(net_report: Path) -> None:
    timing = pd.read_csv(net_report / "tables" / "timing.csv")
    for name in ("runtime_s", "critical_path_s", "network_time_s"):
        assert f"{name}_median" in timing.columns
    ok = timing[timing["successes"] > 0]
    assert (ok["network_time_s_median"] > 0).all() and (ok["runtime_s_median"] > 0).all()


def _rows(**net: str) -> pd.DataFrame:
    base = {
        "algorithm": "a",
        "robots": 10,
        "percent_tasks": 10,
        "service_types": 1,
        "services_per_robot": 1,
        "status": "ok",
        "success": True,
        "percent_utility": 100.0,
        "runtime_s": 1.0,
        "communication_bytes": 10,
        "network_time_s": 0.5,
    }
    return pd.DataFrame([{**base, **net}])


def test_no_networks_section_on_a_perfect_network(tmp_path: Path) -> None:
    frame = pd.concat([_rows(channel="none"), _rows(algorithm="b")], ignore_index=True)
    assert not has_networks(frame)
    out = build_report(frame, tmp_path, with_figures=False)
    page = out.index.read_text(encoding="utf-8")
    assert 'id="networks"' not in page and 'href="#networks"' not in page
    assert not list((tmp_path / "tables").glob("network_*"))
    assert (tmp_path / "tables" / "timing.csv").is_file()


def test_conditions_other_than_loss_and_crash_get_their_own_panel() -> None:
    frame = pd.concat(
        [
            _rows(channel="loss=0.1"),
            _rows(channel="loss=0.1,delay=1-3"),
            _rows(channel="none", failures="crash=0.05,rejoin=4"),
        ],
        ignore_index=True,
    )
    nf = network_frame(prepare(frame))
    assert nf["loss"].tolist() == [0.1, 0.1, 0.0]
    assert nf["crash"].tolist() == [0.0, 0.0, 0.05]
    assert nf["panel"].tolist() == [
        "S=1, k=1 · complete",
        "S=1, k=1 · complete · delay=1-3",
        "S=1, k=1 · complete · rejoin=4",
    ]
    # an older database without percent_utility_survivors judges the plain percent utility
    assert nf["percent_utility_survivors"].tolist() == [100.0] * 3


def test_viability_by_level_names_the_failing_criteria() -> None:
    frame = pd.concat(
        [
            _rows(channel="loss=0.2", percent_utility_survivors=90.0),
            _rows(channel="loss=0.2", topology="geometric:0.5", percent_utility_survivors=99.0),
            _rows(channel="none", percent_utility_survivors=100.0),
        ],
        ignore_index=True,
    )
    nviab = network_viability(network_frame(prepare(frame)))
    table = viability_by_level(nviab).set_index("loss")
    assert table.loc["20 %", "a"] == "met 1/2 (not: utility)"
    assert table.loc["0 %", "a"] == "met 1/1"


def test_viability_by_level_does_not_blame_unmeasured_metrics() -> None:
    frame = pd.concat(
        [
            _rows(channel="loss=0.2", status="timeout", success=False, percent_utility=None),
            _rows(channel="none"),
        ],
        ignore_index=True,
    )
    table = viability_by_level(network_viability(network_frame(prepare(frame))))
    assert table.set_index("loss").loc["20 %", "a"] == "met 0/1 (not: success)"
