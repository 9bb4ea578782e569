"""Solving in a freshly spawned process, for the ``spawned`` check.

The child re-imports the algorithm from its module (or from the plugin file it came from), so
the check sees whatever state a fresh interpreter starts from.
"""

from __future__ import annotations

import importlib
import importlib.util
import multiprocessing
import sys
from collections.abc import Iterator
from concurrent.futures import ProcessPoolExecutor
from contextlib import contextmanager
from typing import Any

from coalform.algorithms.base import Algorithm
from coalform.pipeline import solve
from coalform.problem.model import Problem
from coalform.testing.cases import outcome_key

__all__ = ["spawn_pool"]


def locate(cls: type[Algorithm[Any]]) -> tuple[str, str | None, str]:
    """``(module, file, qualname)`` from which a fresh process can import ``cls``."""
    module = sys.modules.get(cls.__module__)
    path = getattr(module, "__file__", None)
    return cls.__module__, path, cls.__qualname__


def _import_located(module_name: str, path: str | None, qualname: str) -> Any:
    try:
        module = importlib.import_module(module_name)
    except ImportError:
        if path is None:
            raise
        spec = importlib.util.spec_from_file_location(module_name, path)
        if spec is None or spec.loader is None:
            raise
        module = importlib.util.module_from_spec(spec)
        sys.modules[module_name] = module
        spec.loader.exec_module(module)
    obj: Any = module
    for part in qualname.split("."):
        obj = getattr(obj, part)
    return obj


def spawned_solve(
    located: tuple[str, str | None, str],
    plugins: tuple[str, ...],
    options: dict[str, str],
    problem: Problem,
    seed: int,
    topology: str,
) -> tuple[dict[str, Any], list[int], list[int]]:
    """In a fresh process: import the algorithm (and the plugins), solve, return the
    :func:`~coalform.testing.outcome_key`."""
    from coalform.algorithms.registry import load_plugins

    load_plugins(plugins)
    cls = _import_located(*located)
    algo = cls.from_options(options)
    return outcome_key(solve(problem, algo, seed=seed, topology=topology))


@contextmanager
def spawn_pool() -> Iterator[ProcessPoolExecutor]:
    """A one-process pool of *spawned* workers, for :class:`~coalform.testing.Session`'s
    ``spawn_executor``; on exit it is shut down and leaves no process behind (also
    multiprocessing's resource tracker, when the pool started it)."""
    from multiprocessing import resource_tracker

    tracker: Any = resource_tracker._resource_tracker  # type: ignore[attr-defined]
    was_running = getattr(tracker, "_pid", None) is not None
    ctx = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(max_workers=1, mp_context=ctx) as pool:
        yield pool
    # spawning started multiprocessing's resource tracker; stop it again so that no child
    # process outlives the check (coalform's own tests check that they leave no children)
    if not was_running and hasattr(tracker, "_stop"):
        tracker._stop()
