"""The swarm's wire bytes against the simulator's counted bytes under the same conditions
(the same loss, the same robots crashed), where they go by layer, and the virtual clock that
makes an in-process run reproducible from its seed."""

from __future__ import annotations

from typing import Any

import pytest

from coalform.allocation import Allocation, check
from coalform.optimum import optimal_utility, optimal_utility_survivors
from coalform.problem import generate
from coalform.swarm.launcher import SwarmInputError, run_swarm
from coalform.swarm.runtime import LAYERS

CASES = {
    # name: (robots, processes, kill, loss)
    "loss": (40, 2, None, 0.1),
    "kill": (40, 4, (1, 0.05), 0.0),
    "one-robot-per-process": (20, 20, None, 0.0),
}


def _run(name: str, seed: int) -> dict[str, Any]:
    n, processes, kill, loss = CASES[name]
    p = generate(n, 10, 10, 5, seed=seed)
    return run_swarm(
        p, transport="inproc", processes=processes, kill=kill, loss=loss, seed=seed, clock="virtual"
    )


@pytest.mark.timeout(60)
@pytest.mark.parametrize("name", sorted(CASES))
def test_wire_bytes_within_twice_the_simulators_under_the_same_conditions(name: str) -> None:
    n, _, kill, loss = CASES[name]
    p = generate(n, 10, 10, 5, seed=1)
    doc = _run(name, 1)
    failed = [int(p.robot_index[i]) for i in doc["failed_robots"]]
    verdict = check(p, Allocation.from_records(p, doc["allocation"]), failed=failed or None)
    assert verdict.feasible and doc["status"] == "ok", verdict.violations
    target = optimal_utility_survivors(p, failed)[0] if failed else optimal_utility(p)[0]
    assert verdict.utility == doc["utility"] == target
    assert bool(failed) == (kill is not None)
    sim = doc["simulated"]
    assert sim["conditions"]["loss"] == loss and sim["conditions"]["failed"] == len(failed)
    assert doc["wire_bytes"] <= 2 * sim["communication_bytes"], (doc["wire_bytes"], sim)
    # every wire byte is in one layer, and the payload is the messages' first transmissions
    assert set(doc["wire_by_layer"]) == set(LAYERS)
    assert sum(doc["wire_by_layer"].values()) == doc["wire_bytes"]
    assert doc["wire_by_layer"]["payload"] == sum(doc["wire_by_type"].values())
    if loss or kill:
        assert doc["wire_by_layer"]["acks"] > 0 and doc["wire_by_layer"]["resends"] > 0
    else:
        assert doc["wire_by_layer"]["acks"] == doc["wire_by_layer"]["resends"] == 0


@pytest.mark.timeout(60)
@pytest.mark.parametrize("name", ["loss", "kill"])
def test_a_virtual_clock_run_is_reproducible_from_its_seed(name: str) -> None:
    a, b = _run(name, 2), _run(name, 2)
    for key in ("allocation", "wire_bytes", "wire_by_layer", "messages_by_type", "wall_s"):
        assert a[key] == b[key], key
    assert a["clock"] == "virtual"


def test_the_virtual_clock_needs_the_inproc_transport() -> None:
    with pytest.raises(SwarmInputError, match="clock"):
        run_swarm(generate(10, 10, 2, 1, seed=0), transport="zenoh", clock="virtual")
