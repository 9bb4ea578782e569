"""Real kernel loss under the Zenoh swarm: inside a user and network namespace
(``unshare -rn``), ``tc netem`` drops packets on the namespace's own loopback, and a whole
``coalform swarm --transport zenoh`` run happens there. Where the kernel (or the machine)
cannot do it, the test skips and says what is missing (docs/guide/deploying.md, "Kernel
loss")."""

from __future__ import annotations

import json
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from coalform.allocation import Allocation, check
from coalform.problem import generate
from coalform.problem.io import dump_problem

NETEM = "ip link set lo up && tc qdisc add dev lo root netem loss 10%"


def netem_in_namespace() -> str | None:
    """Why kernel loss is not possible here, or ``None`` when it is."""
    for tool in ("unshare", "ip", "tc"):
        if shutil.which(tool) is None:
            return f"no {tool} binary"
    try:
        r = subprocess.run(
            ["unshare", "-rn", "sh", "-c", NETEM], capture_output=True, text=True, timeout=20
        )
    except (OSError, subprocess.TimeoutExpired) as e:
        return f"unshare -rn failed: {e}"
    if r.returncode != 0:
        return f"`{NETEM}` inside `unshare -rn` failed: {r.stderr.strip() or r.returncode}"
    return None


@pytest.mark.extra("swarm")
@pytest.mark.timeout(180)
def test_zenoh_run_under_kernel_loss_in_a_network_namespace(tmp_path: Path) -> None:
    why = netem_in_namespace()
    if why is not None:
        pytest.skip(f"kernel loss not available: {why}")
    p = generate(30, 10, 4, 2, seed=8)
    path = tmp_path / "p.json"
    path.write_text(dump_problem(p))
    args = ["swarm", str(path), "--transport", "zenoh", "--processes", "2", "--json"]
    cli = shlex.join([sys.executable, "-m", "coalform.cli", *args])
    r = subprocess.run(
        ["unshare", "-rn", "sh", "-c", f"{NETEM} && exec {cli}"],
        capture_output=True,
        text=True,
        timeout=150,
    )
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout)
    verdict = check(p, Allocation.from_records(p, doc["allocation"]))
    assert verdict.feasible, verdict.violations
    # TCP under the namespace's loss: the kernel resends, the protocol only sees delay
    assert doc["utility"] == doc["optimal_utility"]
