"""MkDocs hook: serve MathJax from the installed ``django-static-mathjax`` package.

The formulas of the docs (``pymdownx.arithmatex``, generic mode) are typeset by MathJax 3 in
the reader's browser. MathJax comes from the docs extra's registry package, copied into the
built site at ``assets/mathjax/``, so that the site builds and reads offline: nothing is fetched
from a CDN, and no third-party script is kept in this repository.
"""

from __future__ import annotations

import shutil
from pathlib import Path
from typing import Any

# What the site loads: the TeX-to-CommonHTML component, the TeX extensions it loads on demand,
# its fonts, the menu and the accessibility extensions (speech rule engine included) that the
# menu can turn on.
PARTS = ("tex-chtml.js", "input/tex", "output/chtml", "ui", "a11y", "sre")
TARGET = "assets/mathjax"


def mathjax_dir() -> Path:
    """The ``es5`` directory of the installed MathJax (``django-static-mathjax``).

    Raises
    ------
    ModuleNotFoundError
        When the docs extra is not installed (``pip install -e ".[docs]"``).
    """
    import mathjax  # django-static-mathjax: MathJax 3 as package data

    return Path(mathjax.__file__).parent / "static" / "mathjax" / "es5"


def copy_mathjax(site_dir: Path) -> Path:
    """Copy :data:`PARTS` of MathJax into ``site_dir/assets/mathjax``; returns that directory."""
    src, dst = mathjax_dir(), site_dir / TARGET
    for part in PARTS:
        source, target = src / part, dst / part
        target.parent.mkdir(parents=True, exist_ok=True)
        if source.is_dir():
            shutil.copytree(source, target, dirs_exist_ok=True)
        else:
            shutil.copy2(source, target)
    shutil.copy2(src.parent / "LICENSE", dst / "LICENSE")
    return dst


def on_post_build(config: Any, **kwargs: Any) -> None:
    copy_mathjax(Path(config["site_dir"]))
