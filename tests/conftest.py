"""Shared fixtures, hypothesis profiles and the optional-extra marker.

A test that needs something the test extra does not install carries
``@pytest.mark.extra(NAME)`` with ``NAME`` from :data:`EXTRAS`. Where that extra is absent the
test is skipped with a reason naming it and the command that installs it, so the README's test
command passes on a fresh machine; where ``COALFORM_REQUIRE_EXTRAS`` lists it (comma-separated,
or ``all``), as ``.ci/run`` does once it has installed the extras, an absent extra is a failure.
"""

from __future__ import annotations

import os

import pytest
from hypothesis import HealthCheck, settings

from extras import EXTRAS, present, required_extras

settings.register_profile(
    "ci", max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow]
)
settings.register_profile("dev", max_examples=25, deadline=None)
settings.load_profile("ci" if os.environ.get("CI") else "dev")


def pytest_configure(config: pytest.Config) -> None:
    config.addinivalue_line(
        "markers", "extra(name): needs an optional extra; skipped (or failed if required) without"
    )
    unknown = required_extras() - set(EXTRAS)
    if unknown:
        raise pytest.UsageError(
            f"COALFORM_REQUIRE_EXTRAS names unknown extras {sorted(unknown)};"
            f" known: {sorted(EXTRAS)}"
        )


def pytest_runtest_setup(item: pytest.Item) -> None:
    for mark in item.iter_markers(name="extra"):
        (name,) = mark.args
        if name not in EXTRAS:
            pytest.fail(f"unknown extra {name!r} in @pytest.mark.extra; known: {sorted(EXTRAS)}")
        needs, install = EXTRAS[name]
        missing = [r.split(":", 1)[-1] for r in needs if not present(r)]
        if missing:
            why = f"needs the {name} extra ({install}); missing: {', '.join(missing)}"
            if name in required_extras():
                pytest.fail(f"{why}; COALFORM_REQUIRE_EXTRAS requires it")
            pytest.skip(why)
