"""``runtime_s`` times the algorithm only: a process's first run pays no imports on the clock."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap

import pytest


def _registered_in_a_fresh_process() -> list[str]:
    """The built-in algorithms a fresh interpreter's registry lists, not the algorithms other
    test modules registered in this one. Installed plugins are left out: their first run is
    theirs to keep free of imports (``Algorithm.lazy_imports``), not a property of coalform."""
    code = (
        "from coalform.algorithms.registry import _BUILTIN, available;"
        " print(' '.join(n for n in available() if n in _BUILTIN))"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    return proc.stdout.split()


FIRST_AND_LATER = textwrap.dedent(
    """
    import json, sys
    from coalform.problem import generate
    from coalform.pipeline import solve

    name, repeats, limited = sys.argv[1], int(sys.argv[2]), sys.argv[3] == "limited"
    homogeneous = name.startswith("grape")  # GRAPE has no services model
    problem = generate(16, 25, 1 if homogeneous else 3, 1 if homogeneous else 2, seed=4)
    limits = {"time_limit": 60.0, "memory_limit": 2**31}
    runs = []
    for i in range(1 + repeats):  # with limits, only the first runs in a limited child
        out = solve(problem, name, seed=1, **(limits if limited and i == 0 else {}))
        assert out.status.value == "ok", (out.status, out.message)
        runs.append([out.runtime_s, out.critical_path_s])
    print(json.dumps({"runs": runs, "loaded": "scipy.optimize" in sys.modules}))
    """
)


def _first_and_later(name: str, *, limited: bool = False, repeats: int = 3) -> list[list[float]]:
    """``[runtime_s, critical_path_s]`` of the first and ``repeats`` later runs in a fresh
    interpreter (nothing of coalform's run imported before the first call). With ``limited``
    the first runs under limits, in a child process: every such run is a first run there (a
    child forked per run keeps no import), so the later runs, the reference, run in-process."""
    proc = subprocess.run(
        [sys.executable, "-c", FIRST_AND_LATER, name, str(repeats), "limited" if limited else "-"],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    runs: list[list[float]] = json.loads(proc.stdout.splitlines()[-1])["runs"]
    return runs


SLACK_S = 0.010
"""What the first run may take beyond the later runs' median however short they are: a fork's
first touch of its pages and numpy's first calls cost a few ms, any import on the clock far more
(scipy.sparse about 50 ms, scipy.optimize about 190 ms)."""


def _ratio(runs: list[list[float]], column: int) -> float:
    """The first run's figure over the median of the later runs' (1.0 when it exceeds that
    median by no more than :data:`SLACK_S`: runs of 1-5 ms are all noise at that scale)."""
    later = sorted(r[column] for r in runs[1:])
    median = later[len(later) // 2]
    if runs[0][column] - median <= SLACK_S:
        return 1.0
    return runs[0][column] / max(median, 1e-9)


@pytest.mark.parametrize("name", _registered_in_a_fresh_process())
@pytest.mark.parametrize("limited", [False, True], ids=["in-process", "limited-child"])
def test_first_run_in_a_fresh_process_is_timed_like_the_later_ones(
    name: str, limited: bool
) -> None:
    # An import on the clock costs 0.1-0.3 s against runs of 2-50 ms on this problem, a ratio
    # of 5-100 in every process; scheduling noise (a busy 2-core machine) inflates one sample
    # now and then, so a ratio within 1.5 in any of three fresh processes passes.
    ratios = []
    for _ in range(3):
        runs = _first_and_later(name, limited=limited)
        ratios.append(_ratio(runs, 0))
        if ratios[-1] <= 1.5:
            break
    assert min(ratios) <= 1.5, (name, ratios)


def test_critical_path_of_the_first_run_carries_no_import() -> None:
    # the critical path scales each phase's wall time, so an import inside a phase shows there
    ratios = []
    for _ in range(3):
        ratios.append(_ratio(_first_and_later("sda-m"), 1))
        if ratios[-1] <= 1.5:
            break
    assert min(ratios) <= 1.5, ratios


def test_listing_algorithms_stays_lazy_and_prepare_imports_what_a_run_needs() -> None:
    code = (
        "import sys; from coalform.algorithms.registry import available, get\n"
        "classes = [get(n) for n in available()]\n"
        "before = 'scipy.optimize' in sys.modules\n"
        "for cls in classes: cls.prepare()\n"
        "print(before, 'scipy.optimize' in sys.modules)"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.split() == ["False", "True"]
