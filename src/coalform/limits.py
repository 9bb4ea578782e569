"""Run a function in a child process under wall-clock and memory limits set by the OS.

The child (forked where the platform allows, so nothing is re-imported) lowers its own
``RLIMIT_AS`` to its current address space plus the memory budget, so an allocation past the
budget fails with ``MemoryError`` inside the child; the parent waits at most the time limit and
then kills the child's whole process group with SIGKILL. The parent is never at risk: whatever
the child does, :func:`run_limited` returns a :class:`Limited` record.

With :func:`reuse_children` (the experiment harness's workers), one forked child serves the
limited calls one after another, its limits set anew for each call; it is replaced after any
call that did not end ``ok``, that left a process or thread behind, or once the parent has
imported more modules than it had when forking it.
"""

from __future__ import annotations

import errno
import math
import multiprocessing as mp
import os
import pickle
import re
import signal
import sys
import threading
import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Literal

__all__ = [
    "MAX_MEMORY",
    "Limited",
    "describe_exception",
    "parse_memory",
    "reuse_children",
    "run_limited",
]

MAX_TIME_LIMIT_S = 366 * 24 * 3600.0
"""The largest wall-clock limit anything accepts (a year): beyond it ``poll`` would overflow."""

MAX_MEMORY = 2**60
"""The largest memory limit accepted (1 EiB): the address-space limit must fit the OS's."""

LimitStatus = Literal["ok", "timeout", "memory", "error"]

_POLL_CHUNK_S = 86400.0
"""The longest single wait on the child's pipe: ``poll`` takes milliseconds in a C int, so one
wait of more than about 24.8 days overflows; longer limits wait in chunks of a day."""

_EXIT_MEMORY = 86
"""The child's exit status when even reporting failed under its memory limit."""

_UNITS = {
    "": 1,
    "B": 1,
    "K": 1024,
    "KB": 1000,
    "KIB": 1024,
    "M": 1024**2,
    "MB": 1000**2,
    "MIB": 1024**2,
    "G": 1024**3,
    "GB": 1000**3,
    "GIB": 1024**3,
    "T": 1024**4,
    "TB": 1000**4,
    "TIB": 1024**4,
}


def parse_memory(text: str | int | float) -> int:
    """Bytes from ``"4GB"``, ``"512MiB"``, ``"1.5G"`` or a number of bytes.

    Examples
    --------
    >>> parse_memory("4GB"), parse_memory("512MiB"), parse_memory(1000)
    (4000000000, 536870912, 1000)
    """
    if isinstance(text, int | float):
        try:
            amount = float(text)
        except OverflowError:  # an int past a double's range
            amount = math.inf if text > 0 else -math.inf
    else:
        match = re.fullmatch(r"\s*([0-9]*\.?[0-9]+)\s*([A-Za-z]*)\s*", text)
        if not match or match.group(2).upper() not in _UNITS:
            raise ValueError(f"memory size {text!r}: use a number with B, KB, MB, GB, MiB, GiB...")
        amount = float(match.group(1)) * _UNITS[match.group(2).upper()]
    if not math.isfinite(amount) or amount > MAX_MEMORY:
        raise ValueError(f"memory size {text!r} is too large: at most {MAX_MEMORY} bytes (1 EiB)")
    value = int(amount)
    if value <= 0:
        raise ValueError(f"memory size {text!r} must be positive")
    return value


@dataclass(frozen=True)
class Limited:
    """The result of a limited call: ``status`` and the function's value (when ``ok``)."""

    status: LimitStatus
    value: Any = None
    message: str = ""
    elapsed_s: float = 0.0
    error_type: str = ""
    """The class name of the exception the call raised (status ``error``; empty when the child
    died or its result could not be sent back)."""


def _limited(status: LimitStatus, value: Any, message: str, elapsed: float) -> Limited:
    """The record of a child's report: an ``error`` report carries the exception's class name
    in place of the value (:func:`_call`)."""
    if status == "error":
        return Limited(status, None, message, elapsed, value if isinstance(value, str) else "")
    return Limited(status, value, message, elapsed)


def _address_space() -> int:
    try:
        with open("/proc/self/statm") as fh:
            return int(fh.read().split()[0]) * os.sysconf("SC_PAGE_SIZE")
    except OSError:  # pragma: no cover - not Linux
        return 0


def _child(
    conn: Any,
    fn: Callable[..., Any],
    args: tuple[Any, ...],
    kwargs: dict[str, Any],
    memory: int | None,
) -> None:
    os.setpgrp()
    _die_with_parent()
    try:
        if memory is not None:
            import resource

            _trim_heap()
            limit = _address_space() + memory
            resource.setrlimit(resource.RLIMIT_AS, (limit, limit))
        _send(conn, _call(fn, args, kwargs, memory is not None))
        conn.close()
    except BaseException:
        # nothing may escape to multiprocessing, which would print a traceback on stderr: the
        # parent reads this status as the memory limit (with one) or as a failed child
        os._exit(_EXIT_MEMORY if memory is not None else 1)
    os._exit(0)


_OUT_OF_MEMORY = ("memory", None, "memory limit reached (MemoryError)")
"""Made before any limit is set: a child at its limit may have no memory left to word it."""


def _call(
    fn: Callable[..., Any], args: tuple[Any, ...], kwargs: dict[str, Any], limited: bool
) -> tuple[str, Any, str]:
    """``(status, value, message)`` of the call, whatever it raises (for ``error``, the value
    is the exception's class name)."""
    # the report is sent after the except blocks, once the failed call's frames (and whatever
    # memory they hold) are released, so a child at its memory limit can still report
    report: tuple[str, Any, str]
    try:
        report = ("ok", fn(*args, **kwargs), "")
    except MemoryError:
        report = _OUT_OF_MEMORY
    except BaseException as exc:  # report everything; the parent decides
        if _is_memory(exc, limited):
            report = ("memory", None, f"memory limit reached ({type(exc).__name__}: {exc})")
        else:
            report = ("error", type(exc).__name__, describe_exception(exc))
    return report


def _send(conn: Any, report: tuple[str, Any, str]) -> None:
    try:
        conn.send(report)
    except MemoryError:
        conn.send(("memory", None, "memory limit reached while sending the result back"))
    except Exception as exc:  # an unpicklable result
        conn.send(("error", None, f"result cannot be sent back: {type(exc).__name__}: {exc}"))


def _is_memory(exc: BaseException, limited: bool) -> bool:
    """Whether ``exc`` means the memory ran out: a MemoryError anywhere in its chain, or, under
    a memory limit, an import that failed (a shared library that cannot be mapped)."""
    seen: set[int] = set()
    cause: BaseException | None = exc
    while cause is not None and id(cause) not in seen:
        seen.add(id(cause))
        if isinstance(cause, MemoryError) or "Unable to allocate" in str(cause):
            return True
        if limited and isinstance(cause, ImportError):
            return True
        if isinstance(cause, OSError) and cause.errno == errno.ENOMEM:
            return True
        cause = cause.__cause__ or cause.__context__
    return False


def describe_exception(exc: BaseException) -> str:
    """``"Type: message (at file.py:LINE in function)"``: one line for an outcome's message.

    A traceback is for developers and goes no further than the log, unless
    ``COALFORM_DEBUG`` is set, when it is appended.

    Examples
    --------
    >>> describe_exception(ValueError("bad"))
    'ValueError: bad'
    """
    text = f"{type(exc).__name__}: {exc}"
    frames = traceback.extract_tb(exc.__traceback__)
    if frames:
        last = frames[-1]
        text += f" (at {os.path.basename(last.filename)}:{last.lineno} in {last.name})"
    if os.environ.get("COALFORM_DEBUG"):
        text += "\n" + "".join(traceback.format_exception(exc, limit=8))
    return text


def _trim_heap() -> None:
    """glibc: give the free top of the heap inherited from the parent back before measuring the
    address space. RLIMIT_AS counts mappings, so free heap still mapped (what trimming cannot
    return: free blocks below live ones) is usable on top of the budget; in a fresh process,
    such as ``coalform solve``, there is little of it."""
    try:
        import ctypes

        ctypes.CDLL(None).malloc_trim(0)
    except (OSError, AttributeError):  # pragma: no cover - not glibc
        pass


def _die_with_parent() -> None:
    """Linux: SIGKILL the child when its parent dies, so no orphan outlives the time limit."""
    try:
        import ctypes

        ctypes.CDLL(None).prctl(1, signal.SIGKILL, 0, 0, 0)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):  # pragma: no cover - not Linux
        pass


_PR_SET_CHILD_SUBREAPER = 36
"""Linux prctl: orphaned descendants of the reused child become its children, so that it can
tell whether a call left a process behind (``/proc/self/task/*/children``)."""

_KEPT_GROWTH = 128 * 2**20
"""Address space (bytes) the reused child may have gained since its fork and still serve: heap
that a call freed but the allocator keeps mapped would count towards the next call's budget."""


def _serve(conn: Any) -> None:
    """The reused child's process: :func:`_serve_calls`, with nothing escaping to
    multiprocessing (which would print a traceback on stderr); the parent reads the closed pipe
    as a child that died without a result."""
    try:
        _serve_calls(conn)
    except BaseException:
        os._exit(1)
    os._exit(0)


def _serve_calls(conn: Any) -> None:
    """The reused child: run ``(fn, args, kwargs, memory)`` calls from ``conn`` until EOF.

    Each report is followed by a flag: True when the child is fit for another call (no
    descendant process or extra thread left running, no more than :data:`_KEPT_GROWTH` of
    address space gained since the fork, the call's limit lifted again)."""
    os.setpgrp()
    _die_with_parent()
    import ctypes
    import resource

    try:
        ctypes.CDLL(None).prctl(_PR_SET_CHILD_SUBREAPER, 1, 0, 0, 0)
    except (OSError, AttributeError):  # pragma: no cover - not Linux: _alone() says False
        pass
    soft, hard = resource.getrlimit(resource.RLIMIT_AS)
    _trim_heap()
    start = _address_space()
    while True:
        try:
            fn, args, kwargs, memory = pickle.loads(conn.recv_bytes())
        except EOFError:
            return
        except BaseException as exc:  # a class the child cannot import: the parent forks anew
            conn.send(("stale", None, f"{type(exc).__name__}: {exc}"))
            conn.send(False)
            return
        if memory is not None:
            _trim_heap()
            limit = _address_space() + memory
            if hard != resource.RLIM_INFINITY:
                limit = min(limit, hard)
            resource.setrlimit(resource.RLIMIT_AS, (limit, hard))
        report = _call(fn, args, kwargs, memory is not None)
        del fn, args, kwargs
        _send(conn, report)
        del report
        resource.setrlimit(resource.RLIMIT_AS, (soft, hard))
        _trim_heap()
        conn.send(_alone() and _address_space() - start <= _KEPT_GROWTH)


def _alone() -> bool:
    """True when this process has no live child and no thread but its main one (Linux)."""
    try:
        while os.waitpid(-1, os.WNOHANG)[0]:
            pass
    except ChildProcessError:
        pass
    if threading.active_count() > 1:
        return False
    try:
        tasks = os.listdir("/proc/self/task")
        return all(not open(f"/proc/self/task/{t}/children").read().split() for t in tasks)
    except OSError:  # pragma: no cover - no /proc: cannot tell, so never reuse
        return False


@dataclass
class _Reused:
    """This process's reused child: its connection and the module count it was forked with."""

    proc: Any
    conn: Any
    modules: int
    owner: int


_REUSE = False


class _PerThread(threading.local):
    reused: _Reused | None = None


_MINE = _PerThread()
"""Each thread's reused child (a multi-threaded Dask worker runs several trials at once)."""


def reuse_children(enabled: bool = True) -> None:
    """Let :func:`run_limited` in this process reuse one forked child across calls.

    Only where the platform forks: a spawned child would not see the caller's modules. The
    limits stay per call; a call that does not end ``ok`` or leaves anything running is never
    followed by another in the same child. For many short calls, such as the trials of an
    experiment: a fork per call costs more than the call itself.

    Examples
    --------
    >>> reuse_children()
    >>> [run_limited(sum, [i, 1], time_limit=30).value for i in range(3)]
    [1, 2, 3]
    >>> reuse_children(False)
    """
    global _REUSE
    _REUSE = enabled and "fork" in mp.get_all_start_methods()
    if not _REUSE:
        _retire()


def _retire() -> None:
    reused, _MINE.reused = _MINE.reused, None
    if reused is not None and reused.owner == os.getpid():
        reused.conn.close()
        _kill(reused.proc)


def _reused_child() -> _Reused:
    """The reused child, forked now if there is none, or if this process imported modules
    since (the child would lack them) or is not the process that forked it."""
    reused = _MINE.reused
    if reused is not None and (
        reused.owner != os.getpid()
        or reused.modules != len(sys.modules)
        or not reused.proc.is_alive()
    ):
        _retire()  # (a child inherited from the forking parent is that parent's to end)
        reused = None
    if reused is None:
        ctx: Any = mp.get_context("fork")
        parent, child = ctx.Pipe(duplex=True)
        proc = ctx.Process(target=_serve, args=(child,), daemon=True)
        proc.start()
        child.close()
        reused = _MINE.reused = _Reused(proc, parent, len(sys.modules), os.getpid())
    return reused


def _run_reused(call: bytes, time_limit: float | None) -> Limited | None:
    """The pickled call run in the reused child; None when that child cannot run it."""
    reused = _reused_child()
    t0 = time.perf_counter()
    try:
        reused.conn.send_bytes(call)
    except OSError:
        _retire()
        return None
    fit = False
    try:
        if not _wait(reused.conn, time_limit):
            return Limited(
                "timeout", None, f"time limit of {time_limit:g} s reached", time.perf_counter() - t0
            )
        try:
            status, value, message = reused.conn.recv()
        except EOFError:
            return _died(reused.proc, t0, limited=False)
        elapsed = time.perf_counter() - t0
        if status == "stale":
            return None
        try:
            fit = bool(reused.conn.recv()) and status == "ok"
        except EOFError:
            fit = False
        return _limited(status, value, message, elapsed)
    finally:
        if not fit:
            _retire()


def run_limited(
    fn: Callable[..., Any],
    *args: Any,
    time_limit: float | None = None,
    memory_limit: int | None = None,
    **kwargs: Any,
) -> Limited:
    """Call ``fn(*args, **kwargs)`` in a child process under the given limits.

    ``fn`` and its arguments must be picklable where the platform cannot fork. The value is
    sent back by pickle. ``time_limit`` is wall-clock seconds; ``memory_limit`` bytes of
    address space the call may add.

    Examples
    --------
    >>> run_limited(sum, [1, 2, 3], time_limit=30).value
    6
    """
    if _REUSE:
        try:
            call = pickle.dumps((fn, args, kwargs, memory_limit), protocol=pickle.HIGHEST_PROTOCOL)
        except Exception:  # a lambda, a local class: such a call gets a child of its own
            call = None
        limited = _run_reused(call, time_limit) if call is not None else None
        if limited is not None:
            return limited
    method = "fork" if "fork" in mp.get_all_start_methods() else "spawn"
    ctx: Any = mp.get_context(method)
    parent, child = ctx.Pipe(duplex=False)
    proc = ctx.Process(target=_child, args=(child, fn, args, kwargs, memory_limit), daemon=True)
    t0 = time.perf_counter()
    proc.start()
    child.close()
    try:
        if not _wait(parent, time_limit):
            _kill(proc)
            return Limited(
                "timeout", None, f"time limit of {time_limit:g} s reached", time.perf_counter() - t0
            )
        try:
            status, value, message = parent.recv()
        except EOFError:
            return _died(proc, t0, limited=memory_limit is not None)
        return _limited(status, value, message, time.perf_counter() - t0)
    finally:
        parent.close()
        _kill(proc)


def _died(proc: Any, t0: float, *, limited: bool) -> Limited:
    """The record of a child that closed its end without a result."""
    proc.join(5)
    code = proc.exitcode
    if code is not None and code < 0:
        name = signal.Signals(-code).name
        why = "killed by the OS (likely out of memory)" if -code == signal.SIGKILL else ""
        return Limited(
            "memory" if why else "error",
            None,
            f"child died with {name} {why}".strip(),
            time.perf_counter() - t0,
        )
    if code == _EXIT_MEMORY and limited:
        return Limited(
            "memory",
            None,
            "memory limit reached (too small for the child to report)",
            time.perf_counter() - t0,
        )
    return Limited(
        "error", None, f"child exited with code {code} without a result", time.perf_counter() - t0
    )


def _wait(conn: Any, timeout: float | None) -> bool:
    """Whether ``conn`` has something to read within ``timeout`` seconds (None: for ever)."""
    if timeout is None:
        return bool(conn.poll(None))
    deadline = time.monotonic() + timeout
    while True:
        left = deadline - time.monotonic()
        if conn.poll(max(0.0, min(left, _POLL_CHUNK_S))):
            return True
        if left <= _POLL_CHUNK_S:
            return False


def _kill(proc: Any) -> None:
    # the whole group, even when the child itself has exited: processes it started live on in
    # its group (a group id is never reused while the group has members)
    try:
        os.killpg(proc.pid, signal.SIGKILL)
    except (ProcessLookupError, PermissionError):
        if proc.is_alive():
            proc.kill()
    proc.join(5)
