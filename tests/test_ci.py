"""CI tests what a user runs: the README's quick start, read by ``.ci/run`` itself, the declared
floors derived from ``pyproject.toml``, and a README that says which Pythons and extras exist."""

from __future__ import annotations

import importlib.util
import re
import tomllib
from pathlib import Path
from types import ModuleType

import pytest

ROOT = Path(__file__).resolve().parents[1]
CI = ROOT / ".ci"


def _ci_module(name: str) -> ModuleType:
    spec = importlib.util.spec_from_file_location(name, CI / f"{name}.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _pyproject() -> dict:
    return tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))


def test_the_quick_start_is_two_commands_and_ci_runs_the_test_one_verbatim() -> None:
    commands = _ci_module("readme").quick_start(ROOT / "README.md")
    assert commands["demo"].endswith("coalform demo")
    assert commands["test"].endswith("python -m pytest -q")
    run = (CI / "run").read_text(encoding="utf-8")
    # .ci/run reads the command from the README and evaluates it: no copy that could drift
    assert '.ci/readme.py test)"' in run and 'eval "$test_cmd"' in run
    assert "python -m pytest" not in run.split('eval "$test_cmd"')[0]
    # in a fresh environment, never the machine's preinstalled packages
    assert "system-site-packages" not in run and '-m venv "$1"' in run


def test_the_readme_parser_refuses_a_quick_start_that_drifted(tmp_path: Path) -> None:
    readme = _ci_module("readme")
    bad = tmp_path / "README.md"
    bad.write_text("# x\n\n## Quick start\n\n```bash\npip install .\n```\n", encoding="utf-8")
    with pytest.raises(SystemExit, match="1 commands, not 2"):
        readme.quick_start(bad)
    bad.write_text(
        "## Quick start\n\n```bash\npip install . && coalform demo\npytest\n```\n", encoding="utf-8"
    )
    with pytest.raises(SystemExit, match="exactly one test command"):
        readme.quick_start(bad)


def test_the_floors_pin_every_declared_lower_bound() -> None:
    project = _pyproject()["project"]
    pins = _ci_module("floors").floors(ROOT / "pyproject.toml", ["test"])
    declared = [*project["dependencies"], *project["optional-dependencies"]["test"]]
    assert len(pins) == len(declared)
    for req, pin in zip(declared, pins, strict=True):
        name, bound = re.match(r"([A-Za-z0-9._-]+)(?:\[[^\]]*\])?>=([^,\s;]+)", req).groups()
        assert pin == f"{name.lower()}=={bound}"


def test_the_floors_refuse_an_unknown_extra() -> None:
    with pytest.raises(SystemExit, match="no 'nope'"):
        _ci_module("floors").floors(ROOT / "pyproject.toml", ["nope"])


def test_the_readme_names_the_supported_pythons_and_every_extra() -> None:
    project = _pyproject()["project"]
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    floor = project["requires-python"].removeprefix(">=")
    assert f"Python {floor}" in readme
    for extra in project["optional-dependencies"]:
        assert f"`{extra}`" in readme, extra


def test_the_sdist_manifest_carries_tests_docs_and_examples() -> None:
    manifest = (ROOT / "MANIFEST.in").read_text(encoding="utf-8").split("\n")
    for folder in ("tests", "docs", "examples", "benchmarks"):
        assert f"graft {folder}" in manifest
