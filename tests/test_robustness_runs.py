"""What makes the ``robustness`` profile affordable without changing what it measures: GRAPE's
silence watch on multi-hop networks (outcomes pinned before it was made fast), and the crash
window's lossless reference run computed once per algorithm, instance and topology."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

import pytest

from coalform.problem import generate
from coalform.solve import solve
from coalform.testing import outcome_key

PINS = Path(__file__).parent / "data" / "grape_fault_pins.json"
"""GRAPE outcomes (rows without timings, allocation) on multi-hop networks under loss, delay,
crashes, rejoins and mobility, recorded at commit 5a97d11, before the silence watch used a
link-indexed scratch instead of ``np.unique``/``np.isin`` per round."""


def _digest(out: Any) -> str:
    return hashlib.sha256(
        json.dumps(outcome_key(out), sort_keys=True, default=str).encode()
    ).hexdigest()


@pytest.mark.parametrize(
    "case",
    json.loads(PINS.read_text()),
    ids=lambda c: (
        f"{c['algorithm']}-{c['topology']}-{c['channel']}-{c['failures']}-{c['mobility']}"
    ),
)
def test_grape_on_multi_hop_networks_reproduces_the_pinned_outcomes(case: dict[str, Any]) -> None:
    p = generate(case["robots"], case["percent_tasks"], case["S"], case["k"], seed=case["seed"])
    out = solve(
        p,
        case["algorithm"],
        seed=case["seed"],
        topology=case["topology"],
        channel=case["channel"],
        failures=case["failures"],
        mobility=case["mobility"],
        network_seed=case["seed"] + 1,
    )
    assert (out.status.value, out.rounds) == (case["status"], case["rounds"])
    assert _digest(out) == case["digest"]
