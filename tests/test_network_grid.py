"""Network conditions as grid dimensions: keys, seeds, pairing, the store's columns."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

import pytest

from coalform.algorithms import create
from coalform.errors import InvalidGridError
from coalform.experiments.grid_toml import load_grid, parse_grid
from coalform.pipeline import setup_run, solve
from coalform.problem import generate

BASE = [
    'name = "net"',
    "robots = [30]",
    "percent_tasks = [50]",
    "compositions = [[2, 1]]",
    "instances = 2",
    'time_limit = "1min"',
    'topology = ["complete", "geometric:0.5"]',
    "[[algorithms]]",
    'name = "sda-m"',
    "[[algorithms]]",
    'name = "service-flow"',
]


def grid(*lines: str) -> object:
    return parse_grid("\n".join([*lines, *BASE]), source="inline", base_dir=Path("."))


def test_default_conditions_leave_every_profile_unchanged() -> None:
    """Keys, run seeds and spec hashes of the built-in profiles are what they were before the
    network existed (recomputed here from their definitions)."""
    from coalform.seeding import derive_seed

    for name in ("quick", "viability"):
        g = load_grid(name)
        for t in g.trials():
            assert not t.network()
            n, p, s, k, i = (
                t.robots,
                t.percent_tasks,
                t.service_types,
                t.services_per_robot,
                t.instance,
            )
            assert t.key == f"{t.algorithm}|n={n}|p={p}|S={s}|k={k}|{t.topology}|i={i}"
            assert t.run_seed == derive_seed(g.base_seed, n, p, s, k, i, t.registry_name)
            doc = {
                "key": t.key,
                "registry_name": t.registry_name,
                "params": dict(t.params),
                "seed": t.seed,
                "run_seed": t.run_seed,
                "topology_seed": t.topology_seed,
                "time_limit_s": t.time_limit_s,
                "memory_limit_bytes": t.memory_limit_bytes,
                "optimum_time_limit_s": t.optimum_time_limit_s,
            }
            text = json.dumps(doc, sort_keys=True).encode()
            assert t.spec_hash == hashlib.sha256(text).hexdigest()[:16]


def test_network_lists_are_dimensions_of_the_grid() -> None:
    g = grid(
        'channel = ["none", "loss=0.1", "delay=1-3, loss=0.1"]',
        'failures = ["none", "crash=0.05"]',
        'mobility = ["none", "waypoint:0.01"]',
    )
    trials = g.trials()  # type: ignore[attr-defined]
    # 2 algorithms x 2 instances x (complete: 3 x 2 x 1 + geometric: 3 x 2 x 2)
    assert len(trials) == 2 * 2 * (6 + 12)
    assert len({t.key for t in trials}) == len(trials)
    assert all(t.mobility == "none" for t in trials if t.topology == "complete")
    assert {t.channel for t in trials} == {"none", "loss=0.1", "loss=0.1,delay=1-3"}
    lossy = next(t for t in trials if t.channel == "loss=0.1" and t.failures == "none")
    assert "|channel=loss=0.1|" in lossy.key
    # the network seed is shared by every algorithm and condition of an instance and topology
    by_instance: dict[tuple[int, str], set[int]] = {}
    for t in trials:
        by_instance.setdefault((t.instance, t.topology), set()).add(t.network_seed)
    assert all(len(v) == 1 for v in by_instance.values())
    assert len({next(iter(v)) for v in by_instance.values()}) == len(by_instance)
    # run seeds follow the conditions
    same = [t for t in trials if t.algorithm == "sda-m" and t.instance == 0]
    assert len({(t.topology, t.run_seed) for t in same}) == len({t.key for t in same})


def test_bad_network_specs_in_a_grid_are_reported_with_their_field() -> None:
    with pytest.raises(InvalidGridError) as err:
        grid('channel = ["loss=0.1", "loss=2"]', 'failures = "crash=x"', "mobility = []")
    text = str(err.value)
    assert "channel[1]" in text and "loss must be in" in text
    assert "failures" in text and "mobility" in text
    with pytest.raises(InvalidGridError, match="duplicate channel"):
        grid('channel = ["loss=0.1", "loss=0.10"]')


def test_a_network_trial_runs_and_stores_its_columns(tmp_path: Path) -> None:
    from coalform.experiments.runner import run_trial

    g = grid('channel = "loss=0.05"', 'failures = "crash=0.1,at=0-1"')
    t = next(t for t in g.trials() if t.algorithm == "sda-m")  # type: ignore[attr-defined]
    row = run_trial(t)
    assert row["channel"] == "loss=0.05" and row["failures"] == "crash=0.1,at=0-1"
    assert row["network_seed"] == t.network_seed
    assert row["robots_failed"] == 3 and len(json.loads(row["failed_robots"])) == 3
    assert row["messages_lost"] > 0 and row["network_time_s"] > 0
    assert row["optimal_utility_survivors"] is not None
    # radio_bytes: what went on the air, the messages between agents on one robot left out
    assert 0 < row["radio_bytes"] <= row["communication_bytes"]
    from coalform.experiments.store import ResultStore

    with ResultStore(tmp_path / "r.db") as store:
        store.record(row)
        frame = store.frame()
        out = store.export(tmp_path / "r.csv")
    assert frame["radio_bytes"].tolist() == [row["radio_bytes"]]
    assert "radio_bytes" in out.read_text().splitlines()[0].split(",")


def test_radio_bytes_leave_out_the_messages_between_agents_on_one_robot() -> None:
    # recount independently, from every batch the engine counts: the bytes of unicasts whose
    # sender and receiver share a host robot are in communication_bytes, not in radio_bytes
    p = generate(30, 20, 2, 1, seed=3)
    total_off = 0
    for name in ("rachna", "sda-m", "service-flow"):
        engine, rng = setup_run(p, seed=1)
        off = [0]

        def count(batch: Any, tx: Any, engine: Any = engine, off: list[int] = off) -> None:
            if batch.scope == "unicast":
                src = engine.host(batch.type.sender, batch.src)
                dst = engine.host(batch.type.receiver, batch.dst)
                size = batch.type.fixed_size + batch.counts * batch.type.item_size
                off[0] += int((size * tx)[src == dst].sum())

        engine.observe(count)
        create(name).run(p, engine=engine, rng=rng)
        st = engine.stats()
        assert st.radio_bytes == st.bytes - off[0], name
        total_off += off[0]
        out = solve(p, name, seed=1)
        assert (out.communication_bytes, out.radio_bytes) == (st.bytes, st.radio_bytes)
    assert total_off > 0  # agents did talk on one robot
