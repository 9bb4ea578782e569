"""The worked example of docs/adding-an-algorithm.md: ``examples/coalform-greedy``, a plugin in
its own package, registered through its entry point, passes the conformance suite, runs in a
grid and shows in a report.

``.ci/run`` installs it (``pip install -e examples/coalform-greedy``); elsewhere the module is
skipped, with the reason, unless ``COALFORM_REQUIRE_EXTRAS`` names ``example`` (``.ci/run`` sets
it), where a missing install is a failure (the ``extra`` marker of ``tests/conftest.py``).
"""

from __future__ import annotations

import ast
from importlib.metadata import distribution
from pathlib import Path

import pytest

from coalform.algorithms import available, get
from coalform.experiments.grid_toml import load_grid
from coalform.experiments.runner import run_experiment
from coalform.testing import check_algorithm

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "coalform-greedy"


pytestmark = pytest.mark.extra("example")


@pytest.fixture(scope="module")
def installed() -> None:
    dist = distribution("coalform-greedy")
    names = {ep.name for ep in dist.entry_points if ep.group == "coalform.algorithms"}
    assert names == {"greedy-claim"}, names


def test_it_imports_from_coalform_algorithms_only() -> None:
    imported = set()
    for path in sorted((EXAMPLE / "src").rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                imported.add(node.module)
            elif isinstance(node, ast.Import):
                imported |= {alias.name for alias in node.names}
    assert {m for m in imported if m.split(".")[0] == "coalform"} == {"coalform.algorithms"}
    assert "coalform_greedy.algorithm" in imported  # the walk sees the package's own imports


def test_the_entry_point_registers_it(installed: None) -> None:
    assert "greedy-claim" in available()
    cls = get("greedy-claim")
    assert cls.__module__ == "coalform_greedy.algorithm" and cls.name == "greedy-claim"


def test_it_passes_the_conformance_suite(installed: None) -> None:
    report = check_algorithm("greedy-claim")
    assert not report.failures and len(report.results) > 20


def test_it_runs_in_a_grid_and_shows_in_the_report(installed: None, tmp_path: Path) -> None:
    from coalform.analysis.report import report_from_db

    grid = load_grid(EXAMPLE / "grid.toml")
    db = tmp_path / "r.db"
    summary = run_experiment(grid, db, workers=1, progress=False)
    assert summary.by_status == {"ok": len(grid.trials())}
    out = tmp_path / "report"
    report_from_db(db, out)
    html = (out / "index.html").read_text(encoding="utf-8")
    assert "greedy-claim-index" in html and "greedy-claim" in html
    table = (out / "tables" / "percent_utility.md").read_text(encoding="utf-8")
    assert "greedy-claim" in table.splitlines()[0]
