"""The report rendered by headless Chromium: tables and figures are really on the page.

The results are real rows made with :func:`coalform.solve` on small generated problems. CI
installs Chromium from the Debian packages (``.ci/run``); without it this test fails under CI
(``CI`` or ``COALFORM_REQUIRE_BROWSER`` set) and is skipped, with the reason, elsewhere.
"""

from __future__ import annotations

import base64
import io
import os
import shutil
import subprocess
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from PIL import Image

from coalform import generate, solve
from coalform.analysis.report import build_report

pytestmark = pytest.mark.browser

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


def chromium() -> str:
    for candidate in (
        "/usr/bin/chromium",
        shutil.which("chromium"),
        shutil.which("chromium-browser"),
    ):
        if candidate and os.access(candidate, os.X_OK):
            return candidate
    why = "headless chromium not installed (apt-get install chromium)"
    if os.environ.get("CI") or os.environ.get("COALFORM_REQUIRE_BROWSER"):
        pytest.fail(why)
    pytest.skip(why)


def solved_rows() -> pd.DataFrame:
    rows = []
    for n in (8, 16):
        for p in (25, 50):
            for s, k in ((1, 1), (3, 1), (3, 3)):
                for i in range(3):
                    seed = 1000 * n + 10 * p + 3 * s + k + i
                    out = solve(generate(n, p, s, k, seed), "optimal", seed=seed)
                    row = out.to_row()
                    row.update(
                        percent_tasks=p,
                        service_types=s,
                        services_per_robot=k,
                        instance=i,
                        seed=seed,
                        time_limit_s=None,
                        memory_limit_bytes=None,
                        grid="browser-test",
                    )
                    rows.append(row)
    return pd.DataFrame(rows)


class _Dom(HTMLParser):
    def __init__(self) -> None:
        super().__init__()
        self.tables = 0
        self.cells = 0
        self.images: list[str] = []

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        if tag == "table":
            self.tables += 1
        elif tag == "td":
            self.cells += 1
        elif tag == "img":
            self.images.append(dict(attrs).get("src") or "")


def run_chromium(binary: str, profile: Path, *args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [binary, *FLAGS, f"--user-data-dir={profile}", *args],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )


def test_report_renders_in_headless_chromium(tmp_path: Path) -> None:
    binary = chromium()
    report = build_report(solved_rows(), tmp_path / "report")
    url = report.index.resolve().as_uri()

    dom = run_chromium(binary, tmp_path / "profile-dom", "--dump-dom", url)
    assert dom.returncode == 0, dom.stderr[-2000:]
    parsed = _Dom()
    parsed.feed(dom.stdout)
    assert parsed.tables >= 10 and parsed.cells > 100
    assert "Kruskal-Wallis" in dom.stdout and "Viability" in dom.stdout
    assert len(parsed.images) == 9
    for src in parsed.images:
        assert src.startswith("data:image/png;base64,")
        img = Image.open(io.BytesIO(base64.b64decode(src.split(",", 1)[1])))
        assert img.width > 300 and img.height > 200

    shot = tmp_path / "shot.png"
    res = run_chromium(
        binary,
        tmp_path / "profile-shot",
        "--hide-scrollbars",
        "--window-size=1280,4000",
        f"--screenshot={shot}",
        url,
    )
    assert res.returncode == 0 and shot.is_file(), res.stderr[-2000:]
    pixels = np.asarray(Image.open(shot).convert("RGB"), dtype=np.int16)
    assert pixels.shape[:2] == (4000, 1280)
    assert pixels.std() > 10  # not blank
    ink = (pixels.sum(axis=2) < 600).mean()
    assert ink > 0.01  # text, table borders and figures drawn
    # the figures' first box colour (matplotlib tab10 blue, #1f77b4) is on screen: an embedded
    # figure was decoded and painted, not just present in the DOM
    blue = np.abs(pixels - np.array([31, 119, 180])).max(axis=2) <= 12
    assert blue.sum() > 500
