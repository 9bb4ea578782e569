"""The plugin API: ``coalform.algorithms`` exports every name a plugin needs, cheaply, and each
built-in algorithm module exports just its classes and their parameters."""

from __future__ import annotations

import importlib
import subprocess
import sys

import pytest

import coalform.algorithms as algorithms
from coalform.algorithms import registry


def test_every_exported_name_resolves() -> None:
    for name in algorithms.__all__:
        assert getattr(algorithms, name) is not None, name
    assert set(algorithms.__all__) <= set(dir(algorithms))
    with pytest.raises(AttributeError):
        algorithms.no_such_name  # noqa: B018


def test_the_exports_are_the_defining_modules_objects() -> None:
    from coalform.algorithms.base import RunState
    from coalform.arrays import ranges
    from coalform.network.engine import Engine
    from coalform.network.message import message_type

    assert algorithms.RunState is RunState and algorithms.Engine is Engine
    assert algorithms.message_type is message_type and algorithms.ranges is ranges
    assert importlib.import_module("coalform.algorithms.arrays").ranges is ranges


def test_importing_the_plugin_api_loads_nothing_heavy() -> None:
    code = (
        "import sys, coalform.algorithms;"
        "print(sorted(m for m in ('numpy', 'scipy') if m in sys.modules))"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == "[]"


def _builtin_modules() -> dict[str, list[str]]:
    by_module: dict[str, list[str]] = {}
    for target in registry._BUILTIN.values():
        module, _, cls = target.partition(":")
        by_module.setdefault(module, []).append(cls)
    return by_module


@pytest.mark.parametrize(("module", "classes"), sorted(_builtin_modules().items()))
def test_a_builtin_module_exports_its_classes_and_their_params(
    module: str, classes: list[str]
) -> None:
    mod = importlib.import_module(module)
    expected = set(classes) | {getattr(mod, c).Params.__name__ for c in classes}
    assert sorted(mod.__all__) == sorted(expected)
