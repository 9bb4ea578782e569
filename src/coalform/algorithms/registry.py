"""The algorithm registry: stable names -> algorithm classes, imported lazily.

Built-in algorithms are listed by module path so that ``import coalform`` stays cheap; third
parties register with :func:`register` or through the ``coalform.algorithms`` entry-point group,
or ship a plugin (a module or a ``.py`` file) that registers on import (:func:`load_plugins`).
"""

from __future__ import annotations

import hashlib
import importlib
import importlib.util
import sys
from collections.abc import Sequence
from importlib.metadata import entry_points
from pathlib import Path
from typing import TYPE_CHECKING, Any

from coalform.errors import UnknownAlgorithmError

if TYPE_CHECKING:  # the base classes load numpy and the engine: not needed to list names
    from coalform.algorithms.base import Algorithm

__all__ = ["available", "create", "get", "load_plugins", "register"]

_BUILTIN: dict[str, str] = {
    "optimal": "coalform.algorithms.optimal:Optimal",
    "service-flow": "coalform.algorithms.service_flow:ServiceFlow",
    "grape": "coalform.algorithms.grape:Grape",
    "grape-paper": "coalform.algorithms.grape:GrapePaper",
    "rachna": "coalform.algorithms.rachna:Rachna",
    "rachna-dt": "coalform.algorithms.rachna:RachnaDT",
    "sda-sco": "coalform.algorithms.sda:SdaSco",
    "sda-m": "coalform.algorithms.sda:SdaM",
}
_LOADED: dict[str, type[Algorithm[Any]]] = {}
_ENTRY_POINTS_READ = False


def register(cls: type[Algorithm[Any]]) -> type[Algorithm[Any]]:
    """Register an algorithm class under ``cls.name`` (usable as a class decorator)."""
    from coalform.algorithms.base import Algorithm

    if not (isinstance(cls, type) and issubclass(cls, Algorithm)):
        raise TypeError(f"{cls!r} is not an Algorithm subclass")
    existing = _LOADED.get(cls.name)
    if existing is not None and existing is not cls:
        raise ValueError(f"an algorithm named {cls.name!r} is already registered")
    _LOADED[cls.name] = cls
    return cls


def _read_entry_points() -> None:
    global _ENTRY_POINTS_READ
    if _ENTRY_POINTS_READ:
        return
    _ENTRY_POINTS_READ = True
    for ep in entry_points(group="coalform.algorithms"):
        _BUILTIN.setdefault(ep.name, ep.value)


def available() -> list[str]:
    """Every registered name, sorted."""
    _read_entry_points()
    return sorted(set(_BUILTIN) | set(_LOADED))


def get(name: str) -> type[Algorithm[Any]]:
    """The algorithm class registered as ``name``.

    Examples
    --------
    >>> get("optimal").name
    'optimal'
    >>> get("nope")
    Traceback (most recent call last):
    ...
    coalform.errors.UnknownAlgorithmError: unknown algorithm 'nope'; registered: ...
    """
    _read_entry_points()
    if name in _LOADED:
        return _LOADED[name]
    path = _BUILTIN.get(name)
    if path is None:
        raise UnknownAlgorithmError(
            f"unknown algorithm {name!r}; registered: {', '.join(available())}"
        )
    module, _, attr = path.partition(":")
    cls = getattr(importlib.import_module(module), attr)
    if cls.name != name:
        raise UnknownAlgorithmError(f"{path} is named {cls.name!r}, registered as {name!r}")
    _LOADED[name] = cls
    return cls  # type: ignore[no-any-return]


def create(name: str, options: dict[str, Any] | None = None) -> Algorithm[Any]:
    """An instance of algorithm ``name`` with parameters parsed from ``options``."""
    return get(name).from_options(options)


_PLUGINS_LOADED: dict[str, object] = {}


def load_plugins(plugins: Sequence[str]) -> None:
    """Import plugin modules (dotted names) or files (paths ending in ``.py``), once each.

    Importing a plugin registers its algorithms (``coalform.algorithms.register``).
    """
    for plugin in plugins:
        if plugin in _PLUGINS_LOADED:
            continue
        if plugin.endswith(".py"):
            path = Path(plugin)
            mod_name = "coalform_plugin_" + hashlib.sha256(str(path).encode()).hexdigest()[:12]
            spec = importlib.util.spec_from_file_location(mod_name, path)
            if spec is None or spec.loader is None:
                raise ImportError(f"cannot load plugin file {path}")
            module = importlib.util.module_from_spec(spec)
            sys.modules[mod_name] = module
            try:
                spec.loader.exec_module(module)
            except BaseException:
                del sys.modules[mod_name]
                raise
        else:
            module = importlib.import_module(plugin)
        _PLUGINS_LOADED[plugin] = module
