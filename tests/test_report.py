"""The report built from a real small sweep (the experiment harness), through the CLI."""

from __future__ import annotations

import base64
import re
import xml.etree.ElementTree as ET
from pathlib import Path

import pandas as pd
import pytest
from markupsafe import escape
from typer.testing import CliRunner

from coalform.analysis.report import build_report, load_results
from coalform.analysis.reproduction import load_findings
from coalform.analysis.stats import METRICS, InvalidResultsError
from coalform.cli import app
from coalform.experiments.grid_toml import load_grid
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
    "cells",
    "reproduction",
)
FIGURES = 3 * 3 + 2  # 3 metrics x 3 groupings, the success rate, the viability grid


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
    assert len(pngs) == FIGURES
    for png in pngs:
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        svg = png.with_suffix(".svg")
        assert ET.fromstring(svg.read_bytes()).tag.endswith("svg")
    leftovers = [p for p in report_dir.rglob(".*") if p.is_file()]
    assert leftovers == []  # atomic writes leave no temporary files


def test_page_is_self_contained_and_embeds_every_figure(report_dir: Path) -> None:
    page = (report_dir / "index.html").read_text(encoding="utf-8")
    # one inline script (sorting, filtering), nothing loaded from anywhere
    assert page.count("<script>") == 1 and page.count("<script") == 1
    assert "<link" not in page and "@import" not in page
    assert not re.search(r"""(src|href)\s*=\s*["']?(https?:|//|file:)""", page)
    assert not re.search(r"url\((?!data:)", page)
    assert "fetch(" not in page and "XMLHttpRequest" not in page
    srcs = re.findall(r'<img[^>]*src="([^"]+)"', page)
    assert len(srcs) == FIGURES
    for src in srcs:
        assert src.startswith("data:image/png;base64,")
        assert base64.b64decode(src.split(",", 1)[1])[:4] == b"\x89PNG"
    assert page.count('<table id="') >= 10
    for anchor in re.findall(r'href="#([^"]+)"', page):
        assert f'id="{anchor}"' in page, anchor


def test_each_metric_csv_holds_its_own_metric(report_dir: Path) -> None:
    tables = report_dir / "tables"
    texts = {n: (tables / f"{n}.csv").read_bytes() for n in ("success_cells", *METRICS)}
    assert len(set(texts.values())) == len(texts)  # no two files alike
    keys = {"algorithm", "robots", "percent_tasks", "service_types", "services_per_robot"}
    for name in texts:
        cols = set(pd.read_csv(tables / f"{name}.csv").columns)
        assert keys <= cols
        measured = {c for c in cols if c.endswith(("_median", "_min", "_max", "_rate"))}
        if name == "success_cells":
            want = {"success_rate"}
        else:
            want = {f"{name}_median", f"{name}_min", f"{name}_max"}
        assert measured == want, name
    cells = pd.read_csv(tables / "cells.csv")
    runtime = pd.read_csv(tables / "runtime_s.csv")
    pd.testing.assert_series_equal(cells["runtime_s_max"], runtime["runtime_s_max"])


def test_page_explains_and_labels(report_dir: Path) -> None:
    page = (report_dir / "index.html").read_text(encoding="utf-8")
    for term in ("runtime_s", "critical_path_s", "communication", "sequential simulation"):
        assert term in page
    assert "collective size (robots)" in page
    assert "coalform (trials) 1" not in page and "coalform (the trials)" in page
    # optimal sends nothing: left out of the communication plots, and the page says so
    assert "communication plots leave out optimal" in page
    svg = (report_dir / "figures" / "communication_mb_by_robots.svg").read_text("utf-8")
    assert ">optimal<" not in svg
    assert ">optimal<" in (report_dir / "figures" / "runtime_s_by_robots.svg").read_text("utf-8")
    # the reproduction section: one row per finding
    findings, _ = load_findings()
    section = page[page.index('id="reproduction-table"') :]
    section = section[: section.index("</table>")]
    assert section.count("<tr>") == len(findings) + 1  # and the header
    # the long per-cell viability table sits behind its summary, collapsed
    assert re.search(r"<details>\s*<summary>Viability per algorithm", page)


def test_methods_section_renders_generator_and_size_model(report_dir: Path, sweep: Path) -> None:
    page = (report_dir / "index.html").read_text(encoding="utf-8")
    methods = page[page.index('<section id="methods">') :]
    # reStructuredText rendered as prose, not shown raw
    assert "``" not in methods and ":data:`" not in methods
    assert '<span class="docutils literal">numpy.random.default_rng(seed)</span>' in methods
    assert "HEADER_BYTES" in methods and "<li>" in methods
    meta = ResultStore(sweep).metadata()
    assert str(escape(meta["grid_toml"])) in page
    assert "30 s" in page and "2 GB" in page  # the limits
    assert meta["commit"] in page
    assert "Holm" in page
    # machine details: a table, not a JSON dict
    assert '<th scope="row">CPUs</th>' in methods and '"cpu_count"' not in methods


def test_statistics_say_no_variation_once(report_dir: Path) -> None:
    page = (report_dir / "index.html").read_text(encoding="utf-8")
    stats = pd.read_csv(report_dir / "tables" / "statistics.csv")
    flat = stats[stats.note == "no variation"]
    # the exact optimum's percent utility is 100 in every trial: nothing to test
    assert ((flat.algorithm == "optimal") & (flat.metric == "percent_utility")).any()
    section = page[page.index('<section id="statistics">') : page.index('<section id="viability">')]
    assert section.count("No variation") == 1
    table = section[section.index('id="table-tests"') :]
    assert "no variation" not in table.split("</table>")[0]


def test_tables_agree_with_the_trials(report_dir: Path, sweep: Path) -> None:
    trials, _ = load_results(sweep)
    cells = pd.read_csv(report_dir / "tables" / "cells.csv")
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


def test_each_section_is_a_module_a_partial_and_a_registration(report_dir: Path) -> None:
    from importlib.resources import files

    from coalform.analysis.report import SECTIONS

    names = [s.name for s in SECTIONS]
    assert len(names) == len(set(names))
    partials = files("coalform.analysis") / "templates" / "report"
    assert all((partials / f"{name}.html.j2").is_file() for name in names)
    html = (report_dir / "index.html").read_text(encoding="utf-8")
    nav = re.findall(r"<nav>(.*?)</nav>", html, re.S)[0]
    shown = re.findall(r'href="#([\w-]+)"', nav)
    # every section the store has something for, in registration order; the perfect network's
    # sweep has no Networks section and no dynamic missions, so neither partial nor navigation
    assert shown == [n for n in names if n not in ("networks", "dynamics")]
    assert re.findall(r'<section id="([\w-]+)">', html) == shown


_MISSIONS = """
name = "tiny-missions"
robots = [12]
percent_tasks = [20]
compositions = [[2, 1]]
strategy = "warm"
arrival_rate = 0.3
lifetime = 10.0
horizon = 6.0
time_limit = "1min"

[[algorithms]]
name = "service-flow"
"""


@pytest.mark.timeout(120)
def test_dynamics_is_a_section_of_the_page_when_the_store_has_missions(
    sweep: Path, tmp_path: Path
) -> None:
    import shutil

    db = tmp_path / "both.db"
    shutil.copy(sweep, db)
    (tmp_path / "m.toml").write_text(_MISSIONS, encoding="utf-8")
    # a mission grid and a static grid share one database, each planned on its own
    args = ["experiment", "run", str(tmp_path / "m.toml"), "--db", str(db), "--no-progress"]
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 0 and "1 mission run" in result.output, result.output
    from coalform.experiments.runner import _Progress

    missions = load_grid(tmp_path / "m.toml")
    with ResultStore(db) as store:  # the progress bar counts this grid's kind only
        bar = _Progress(missions, list(missions.planned()), store.finished_keys(), store)
        assert bar.progress.tasks[0].total == 0 and bar.counts["service-flow (warm)"]["ok"] == 1
    static = load_grid(sweep.parent / "tiny.toml")
    again = run_experiment(static, db, workers=1, progress=False)  # resumed: nothing left
    assert again.completed == 0 and again.skipped == again.planned
    export = tmp_path / "t.csv"
    result = CliRunner().invoke(app, ["experiment", "export", "--db", str(db), "-o", str(export)])
    assert result.exit_code == 0 and "also holds 1 mission" in result.output
    with ResultStore.open_readonly(db) as store:
        assert len(pd.read_csv(export)) == store.count() and store.count_missions() == 1
    out = tmp_path / "report"
    result = CliRunner().invoke(app, ["report", "--db", str(db), "-o", str(out)])
    assert result.exit_code == 0, result.output
    html = (out / "index.html").read_text(encoding="utf-8")
    sections = re.findall(r'<section id="([\w-]+)">', html)
    assert "dynamics" in sections and "overview" in sections
    assert sections.index("dynamics") == len(sections) - 2  # before Methods, after the rest
    assert 'id="fig-dynamics_timeline"' in html and 'id="dynamics-table"' in html
    assert (out / "figures" / "dynamics_timeline.png").is_file()
    assert (out / "tables" / "dynamics.csv").stat().st_size > 0
    assert not (out / "dynamics.html").exists()  # one page
