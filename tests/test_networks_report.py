"""The robustness profile and the report's Networks section."""

from __future__ import annotations

from collections import Counter

from coalform.experiments.grid import PROFILES, load_grid

LOSS = ("none", "loss=0.01", "loss=0.05", "loss=0.1", "loss=0.2")
CRASH = ("none", "crash=0.01", "crash=0.05")


def test_robustness_profile_loads_and_expands_to_the_issue_grid() -> None:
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
    assert counts == {
        **{(a, 1): per_cell for a in ("grape", "grape-paper")},
        **{
            (a, s): per_cell
            for a in ("rachna", "rachna-dt", "sda-m", "service-flow")
            for s in (1, 10)
        },
    }
    assert len(trials) == 10 * per_cell == 3000
    assert len({t.key for t in trials}) == len(trials)
    # SDA_SCO is in the grid only to be excluded, with the reason, at this size
    excluded = {label for label, _, _ in grid.excluded()}
    assert excluded == {"sda-sco", "grape", "grape-paper"}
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
    assert {t.time_limit_s for t in trials} == {grid.time_limit_s}
