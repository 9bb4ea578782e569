"""The report built from a real small sweep (the experiment harness), through the CLI."""

from __future__ import annotations

import base64
import html
import importlib
import inspect
import re
import xml.etree.ElementTree as ET
from pathlib import Path

import pandas as pd
import pytest
from typer.testing import CliRunner

from coalform.analysis.report import build_report, load_results
from coalform.analysis.stats import METRICS, InvalidResultsError
from coalform.cli import app
from coalform.experiments.grid import load_grid
from coalform.experiments.runner import run_experiment
from coalform.experiments.store import ResultStore

GRID = """
name = "tiny"
description = "test sweep for the report"
base_seed = 3
instances = 2
robots = [6, 12]
percent_tasks = [25, 50]
compositions = [[1, 1], [2, 1]]
time_limit = "30s"
memory_limit = "2GB"
optimum_time_limit = 10

[[algorithms]]
name = "optimal"

[[algorithms]]
name = "optimal"
label = "optimal-milp"
params = { method = "milp" }

[[algorithms]]
name = "grape"
optional = true

[[rules]]
algorithms = ["grape"]
require = { service_types = 1 }
reason = "GRAPE has no services model"
"""

TABLES = (
    "success",
    "success_cells",
    *METRICS,
    "statistics",
    "posthoc",
    "viability_summary",
    "viability_cells",
)


@pytest.fixture(scope="module")
def sweep(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("sweep")
    (root / "tiny.toml").write_text(GRID, encoding="utf-8")
    db = root / "results.db"
    summary = run_experiment(load_grid(root / "tiny.toml"), db, workers=2, progress=False)
    assert summary.failed == 0 and summary.completed > 0
    return db


@pytest.fixture(scope="module")
def report_dir(sweep: Path) -> Path:
    out = sweep.parent / "report"
    result = CliRunner().invoke(app, ["report", "--db", str(sweep), "-o", str(out)])
    assert result.exit_code == 0, result.output
    assert str((out / "index.html").resolve()) in result.stdout
    return out


def test_report_files_are_complete(report_dir: Path) -> None:
    for name in TABLES:
        assert (report_dir / "tables" / f"{name}.csv").stat().st_size > 0
        md = (report_dir / "tables" / f"{name}.md").read_text(encoding="utf-8")
        assert md.startswith("| ") and "\n|---|" in md
    pngs = sorted((report_dir / "figures").glob("*.png"))
    assert len(pngs) == 9  # 3 metrics x (collective size, percent tasks, composition)
    for png in pngs:
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        svg = png.with_suffix(".svg")
        assert ET.fromstring(svg.read_bytes()).tag.endswith("svg")
    leftovers = [p for p in report_dir.rglob(".*") if p.is_file()]
    assert leftovers == []  # atomic writes leave no temporary files


def test_page_is_self_contained_and_embeds_every_figure(report_dir: Path) -> None:
    page = (report_dir / "index.html").read_text(encoding="utf-8")
    assert "<script" not in page and "<link" not in page and "@import" not in page
    assert not re.search(r"""(src|href)\s*=\s*["']?(https?:|//|file:)""", page)
    assert not re.search(r"url\((?!data:)", page)
    srcs = re.findall(r'<img[^>]*src="([^"]+)"', page)
    assert len(srcs) == 9
    for src in srcs:
        assert src.startswith("data:image/png;base64,")
        assert base64.b64decode(src.split(",", 1)[1])[:4] == b"\x89PNG"
    assert page.count("<table>") >= 10


def test_methods_section_quotes_generator_and_size_model(report_dir: Path, sweep: Path) -> None:
    page = (report_dir / "index.html").read_text(encoding="utf-8")
    for module in ("coalform.problem.generate", "coalform.network.message"):
        doc = inspect.cleandoc(importlib.import_module(module).__doc__ or "")
        assert html.escape(doc) in page
    meta = ResultStore(sweep).metadata()
    assert html.escape(meta["grid_toml"]) in page
    assert "30 s" in page and "2 GB" in page  # the limits
    assert meta["commit"] in page
    assert "Holm" in page


def test_tables_agree_with_the_trials(report_dir: Path, sweep: Path) -> None:
    trials, _ = load_results(sweep)
    cells = pd.read_csv(report_dir / "tables" / "success_cells.csv")
    keys = ["algorithm", "robots", "percent_tasks", "service_types", "services_per_robot"]
    assert len(cells) == len(trials.drop_duplicates(keys))
    ok = trials[trials.success.astype(bool)]
    for rec in cells.to_dict("records"):
        mine = trials
        for k in keys:
            mine = mine[mine[k] == rec[k]]
        good = ok.loc[mine.index.intersection(ok.index)]
        assert rec["trials"] == len(mine)
        assert rec["success_rate"] == pytest.approx(100 * len(good) / len(mine))
        if len(good):
            assert rec["runtime_s_median"] == pytest.approx(good.runtime_s.median())
            assert rec["communication_mb_max"] == pytest.approx(
                good.communication_bytes.max() / 1e6
            )
    # the exact optimum is optimal everywhere and viable on these tiny problems
    summary = pd.read_csv(report_dir / "tables" / "viability_summary.csv")
    opt = summary[(summary.algorithm == "optimal") & (summary.criterion == "utility")]
    assert set(opt.level) == {"> 90 %"}
    stats = pd.read_csv(report_dir / "tables" / "statistics.csv")
    kw = stats[(stats.variable == "robots") & (stats.metric == "runtime_s")]
    assert set(kw.test) == {"Kruskal-Wallis"}
    assert kw.p.between(0, 1).all()
    if "grape" in set(trials.algorithm):
        # grape is not in the grid for S=2: those combinations are invalid for it
        vc = pd.read_csv(report_dir / "tables" / "viability_cells.csv")
        g = vc[(vc.algorithm == "grape") & (vc.service_types == 2)]
        assert len(g) and set(g.verdict) == {"invalid"}


def test_bad_input_exits_2_with_a_clear_error(tmp_path: Path) -> None:
    runner = CliRunner()
    missing = tmp_path / "nope.db"
    r = runner.invoke(app, ["report", "--db", str(missing), "-o", str(tmp_path / "out")])
    assert r.exit_code == 2 and "not found" in r.output
    assert not missing.exists() and not (tmp_path / "out").exists()
    empty = tmp_path / "empty.db"
    ResultStore(empty).close()
    r = runner.invoke(app, ["report", "--db", str(empty), "-o", str(tmp_path / "out")])
    assert r.exit_code == 2 and "no trials" in r.output
    junk = tmp_path / "junk.db"
    junk.write_text("this is not sqlite " * 100, encoding="utf-8")
    r = runner.invoke(app, ["report", "--db", str(junk), "-o", str(tmp_path / "out")])
    assert r.exit_code == 2 and "junk.db" in r.output
    r = runner.invoke(
        app, ["report", "--db", str(empty), "-o", str(tmp_path / "o"), "--threshold", "x=1"]
    )
    assert r.exit_code == 2 and "--threshold" in r.output
    with pytest.raises(InvalidResultsError, match="missing column"):
        build_report(pd.DataFrame({"algorithm": ["a"]}), tmp_path / "o2")
