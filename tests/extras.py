"""The optional extras some tests need, and how to tell whether one is installed.

Used by ``tests/conftest.py`` (the ``extra`` marker) and by tests that need the extra's thing
itself (the Chromium binary).
"""

from __future__ import annotations

import importlib.util
import os
import shutil
from importlib.metadata import PackageNotFoundError, distribution

#: extra -> (modules, ``dist:NAME`` distributions or ``exe:NAME`` programs it brings, and the
#: command that installs it)
EXTRAS: dict[str, tuple[tuple[str, ...], str]] = {
    "docs": (("griffe", "mkdocs", "mkdocstrings", "mathjax"), "pip install '.[docs]'"),
    "example": (("dist:coalform-greedy",), "pip install -e examples/coalform-greedy"),
    "browser": (("exe:chromium",), "apt-get install chromium"),
    "swarm": (("zenoh",), "pip install '.[swarm]'"),
}


def find_chromium() -> str | None:
    """The headless Chromium binary on this machine, or ``None``."""
    for candidate in (
        "/usr/bin/chromium",
        shutil.which("chromium"),
        shutil.which("chromium-browser"),
    ):
        if candidate and os.access(candidate, os.X_OK):
            return candidate
    return None


def present(requirement: str) -> bool:
    if requirement == "exe:chromium":
        return find_chromium() is not None
    if requirement.startswith("dist:"):
        try:
            distribution(requirement.removeprefix("dist:"))
        except PackageNotFoundError:
            return False
        return True
    return importlib.util.find_spec(requirement) is not None


def required_extras() -> set[str]:
    """The extras whose absence fails a test (``COALFORM_REQUIRE_EXTRAS``) instead of skipping."""
    listed = {e.strip() for e in os.environ.get("COALFORM_REQUIRE_EXTRAS", "").split(",")}
    listed.discard("")
    return set(EXTRAS) if "all" in listed else listed
