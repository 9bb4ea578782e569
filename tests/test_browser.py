"""The report rendered by headless Chromium at 1280 px: everything fits, sticks and decodes.

The results are real rows made with :func:`coalform.solve` on small generated problems, seven
algorithms (as many as the demo). A probe script, added to a copy of the page, measures the
laid-out page after load (every ``<details>`` opened) and writes its findings into the DOM,
which ``--dump-dom`` returns. CI installs Chromium from the Debian packages (``.ci/run``);
without it this test is skipped with the reason (the ``browser`` entry of ``tests/conftest.py``'s
extras), and fails where ``COALFORM_REQUIRE_EXTRAS`` names ``browser``, as ``.ci/run`` does.
"""

from __future__ import annotations

import base64
import functools
import io
import json
import re
import subprocess
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from PIL import Image

from coalform import generate, solve
from coalform.analysis.report import Report, build_report
from extras import find_chromium

pytestmark = [pytest.mark.browser, pytest.mark.extra("browser")]

WIDTH = 1280
ALGORITHMS = ("grape", "optimal", "rachna", "rachna-dt", "sda-m", "sda-sco", "service-flow")
FLAGS = (
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
)

PROBE = """
<script>
window.addEventListener("load", function () {
  var out = {clipped: [], outside: [], images: [], tables: {}, sticky: null, filter: null,
             sort: null};
  document.querySelectorAll("details").forEach(function (d) { d.open = true; });
  var vw = document.documentElement.clientWidth;
  out.viewport = vw;
  document.querySelectorAll("table").forEach(function (t, i) {
    var r = t.getBoundingClientRect();
    var name = t.id || ("table#" + i);
    if (r.left < -0.5 || r.right > vw + 0.5) { out.outside.push([name, r.left, r.right]); }
    var first = [];
    Array.prototype.forEach.call(t.tBodies[0] ? t.tBodies[0].rows : [], function (row) {
      if (row.cells.length) { first.push(row.cells[0].textContent); }
    });
    out.tables[name] = first;
    t.querySelectorAll("td, th").forEach(function (c) {
      var cr = c.getBoundingClientRect();
      if (c.scrollWidth > c.clientWidth + 1 || cr.right > vw + 0.5) {
        out.clipped.push([name, c.textContent.slice(0, 60), c.scrollWidth, c.clientWidth]);
      }
    });
  });
  document.querySelectorAll("img").forEach(function (img) {
    out.images.push([img.complete, img.naturalWidth, img.naturalHeight,
                     img.getBoundingClientRect().right <= vw + 0.5]);
  });
  /* a long table keeps its header in view: scroll to its middle, the header is at the top */
  var t = document.getElementById("table-viability-cells");
  var th = t.tHead.rows[0].cells[0];
  var body = t.tBodies[0];
  var mid = body.rows[Math.floor(body.rows.length / 2)];
  window.scrollTo(0, window.scrollY + mid.getBoundingClientRect().top - 200);
  out.sticky = [th.getBoundingClientRect().top, mid.getBoundingClientRect().top];
  window.scrollTo(0, 0);
  /* filtering by algorithm, then sorting by a number */
  var table = document.getElementById("table-runtime_s");
  var bar = document.querySelector('.filters[data-for="table-runtime_s"]');
  var sel = bar.querySelector("select");
  sel.value = "sda-m";
  sel.dispatchEvent(new Event("change"));
  var shown = Array.prototype.filter.call(table.tBodies[0].rows, function (r) {
    return !r.hidden;
  });
  out.filter = [sel.parentNode.textContent.trim().split(/\\s/)[0],
                shown.map(function (r) { return r.cells[0].textContent; }),
                bar.querySelector(".count").textContent];
  var col = table.tHead.rows[0].cells.length - 1;
  table.tHead.rows[0].cells[col].querySelector("button").click();
  out.sort = Array.prototype.map.call(table.tBodies[0].rows, function (r) {
    return r.cells[col].getAttribute("data-sort");
  });
  out.height = document.documentElement.scrollHeight;
  var pre = document.createElement("pre");
  pre.id = "probe";
  pre.textContent = JSON.stringify(out);
  document.body.appendChild(pre);
});
</script>
"""


def chromium() -> str:
    """The headless Chromium binary (the ``extra("browser")`` marker has checked it is there)."""
    binary = find_chromium()
    assert binary is not None
    return binary


def solved_rows() -> pd.DataFrame:
    rows = []
    for n in (8, 16):
        for p in (25, 50):
            for s, k in ((1, 1), (3, 1), (3, 3)):
                for i in range(2):
                    seed = 1000 * n + 10 * p + 3 * s + k + i
                    problem = generate(n, p, s, k, seed)
                    for alg in ALGORITHMS:
                        out = solve(problem, alg, seed=seed, time_limit=30)
                        row = out.to_row()
                        row.update(
                            percent_tasks=p,
                            service_types=s,
                            services_per_robot=k,
                            instance=i,
                            seed=seed,
                            time_limit_s=30.0,
                            memory_limit_bytes=None,
                            grid="browser-test",
                        )
                        rows.append(row)
    return pd.DataFrame(rows)


def run_chromium(binary: str, profile: Path, *args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [binary, *FLAGS, f"--user-data-dir={profile}", *args],
        capture_output=True,
        text=True,
        timeout=180,
        check=False,
    )


@functools.cache
def _report(root: str) -> Report:
    return build_report(solved_rows(), Path(root) / "report")


@pytest.fixture(scope="module")
def rendered(tmp_path_factory: pytest.TempPathFactory) -> tuple[str, Path, dict]:
    binary = chromium()
    root = tmp_path_factory.mktemp("browser")
    report = _report(str(root))
    page = report.index.read_text(encoding="utf-8")
    probed = report.index.with_name("probed.html")
    probed.write_text(page.replace("</body>", PROBE + "</body>"), encoding="utf-8")
    dom = run_chromium(
        binary,
        root / "profile-dom",
        f"--window-size={WIDTH},900",
        "--virtual-time-budget=10000",
        "--dump-dom",
        probed.resolve().as_uri(),
    )
    assert dom.returncode == 0, dom.stderr[-2000:]
    found = re.search(r'<pre id="probe">(.*?)</pre>', dom.stdout, re.S)
    assert found, dom.stdout[-2000:]
    probe = json.loads(
        found.group(1).replace("&amp;", "&").replace("&lt;", "<").replace("&gt;", ">")
    )
    return binary, report.index, probe


def test_every_algorithm_and_every_cell_fits_1280_px(rendered: tuple[str, Path, dict]) -> None:
    _, _, probe = rendered
    # 1280 px less the vertical scroll bar, as a reader sees it
    assert WIDTH - 20 <= probe["viewport"] <= WIDTH
    assert probe["outside"] == []  # no table reaches past the viewport
    assert probe["clipped"] == []  # no cell cut off
    tables = probe["tables"]
    for name in ("table-runtime_s", "table-communication_mb", "table-percent_utility"):
        assert set(tables[name]) == set(ALGORITHMS), name  # one row group per algorithm
    assert set(tables["table-success"]) == set(ALGORITHMS)
    assert set(tables["table-viability-summary"]) == set(ALGORITHMS)


def test_long_tables_keep_their_header_and_scripts_sort_and_filter(
    rendered: tuple[str, Path, dict],
) -> None:
    _, _, probe = rendered
    head_top, row_top = probe["sticky"]
    assert abs(head_top) <= 1 and row_top > 100  # the header stuck at the top of the screen
    label, shown, count = probe["filter"]
    assert label == "algorithm" and shown and set(shown) == {"sda-m"}
    assert count == f"{len(shown)} of {len(probe['tables']['table-runtime_s'])} rows"
    keys = [float(k) for k in probe["sort"] if k is not None]
    assert keys and keys == sorted(keys)


def test_every_figure_decodes_and_is_painted(
    rendered: tuple[str, Path, dict], tmp_path: Path
) -> None:
    binary, index, probe = rendered
    page = index.read_text(encoding="utf-8")
    srcs = re.findall(r'<img[^>]*src="([^"]+)"', page)
    assert len(srcs) == len(probe["images"]) == 11
    for complete, w, h, inside in probe["images"]:
        assert complete and w > 300 and h > 200 and inside  # decoded by the browser
    for src in srcs:
        img = Image.open(io.BytesIO(base64.b64decode(src.split(",", 1)[1])))
        img.verify()

    height = int(probe["height"])
    shot = tmp_path / "shot.png"
    res = run_chromium(
        binary,
        tmp_path / "profile-shot",
        "--hide-scrollbars",
        f"--window-size={WIDTH},{height}",
        f"--screenshot={shot}",
        index.resolve().as_uri(),
    )
    assert res.returncode == 0 and shot.is_file(), res.stderr[-2000:]
    pixels = np.asarray(Image.open(shot).convert("RGB"), dtype=np.int16)
    assert pixels.shape[:2] == (height, WIDTH)
    assert pixels.std() > 10  # not blank
    # the figures' first box colour (matplotlib tab10 blue, #1f77b4) and the viability grid's
    # green (#2e7d32) are on screen: embedded figures were decoded and painted
    for colour in ((31, 119, 180), (46, 125, 50)):
        near = np.abs(pixels - np.array(colour)).max(axis=2) <= 12
        assert near.sum() > 500, colour
    # nothing painted right of the page's content column (no overflowing table)
    right = pixels[:, WIDTH - 40 :, :]
    assert (np.abs(right - 255).max(axis=2) <= 8).mean() > 0.999
