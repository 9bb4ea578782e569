"""Problem files: reading them within bounds, writing them atomically, the codec by suffix.

A ``.parquet`` path is the columnar encoding (:mod:`coalform.problem.parquet_codec`), any other
path JSON (:mod:`coalform.problem.json_codec`); both validate completely on load
(:mod:`coalform.problem.format`) and report every issue found, each with its path and reason,
in one :class:`~coalform.errors.InvalidProblemError`. Files are data only (JSON or Parquet; no
pickle, no eval), and no bigger than ``max_bytes`` (:data:`MAX_INPUT_BYTES` by default), refused
before they are read whole. Saving is atomic (write to a temporary file, then rename), so an
existing file is never left half-written, and deterministic (same problem, same bytes).

The format's names (:data:`FORMAT`, :data:`MAX_ISSUES`, :func:`problem_from_dict`,
:func:`problem_to_dict`) and the JSON writer (:func:`dump_problem`) are importable from here too.
"""

from __future__ import annotations

import os
import stat
from pathlib import Path
from typing import Any

from coalform.errors import InvalidProblemError, Issue
from coalform.problem.format import FORMAT, MAX_ISSUES, problem_from_dict, problem_to_dict
from coalform.problem.json_codec import decode_json, dump_problem, problem_from_json
from coalform.problem.model import Problem
from coalform.problem.parquet_codec import problem_from_parquet, problem_to_parquet

__all__ = [
    "FORMAT",
    "MAX_INPUT_BYTES",
    "MAX_ISSUES",
    "dump_problem",
    "load_problem",
    "problem_from_dict",
    "problem_to_dict",
    "read_bounded",
    "read_json",
    "save_problem",
    "write_atomic",
]

MAX_INPUT_BYTES = 2 * 1024**3
"""Default input size limit (2 GiB): a 10-million-robot problem of 10 service types is 0.6 GB."""

problem_from_bytes = problem_from_json
"""Decode and validate the bytes of a JSON problem file
(:func:`coalform.problem.json_codec.problem_from_json`)."""


def read_bounded(
    path: str | os.PathLike[str], *, what: str = "file", max_bytes: int = MAX_INPUT_BYTES
) -> bytes:
    """The bytes of ``path``, refused beyond ``max_bytes`` before they are read whole.

    A regular file is measured first; a stream (a FIFO, ``/dev/stdin``, a device) is read in
    chunks and refused as soon as it passes the limit or shows a NUL byte (which no JSON text
    contains), so ``/dev/zero`` fails at once instead of filling the memory. Raises
    :class:`InvalidProblemError` with path ``$``.

    Examples
    --------
    >>> read_bounded("/dev/zero")
    Traceback (most recent call last):
    ...
    coalform.errors.InvalidProblemError: /dev/zero: 1 problem(s) found
      $: not JSON: a NUL byte at byte 0 (is this a device?)
    """
    source = str(path)

    def fail(reason: str) -> InvalidProblemError:
        return InvalidProblemError([Issue("$", reason)], source=source)

    def too_big(size: str) -> InvalidProblemError:
        return fail(
            f"larger than the input limit: {size} > {max_bytes} bytes "
            "(raise it with --max-input-bytes)"
        )

    try:
        with open(path, "rb") as fh:
            info = os.fstat(fh.fileno())
            if stat.S_ISDIR(info.st_mode):
                raise IsADirectoryError
            chunks: list[bytes] = []
            size = 0
            chunks_of_file = stat.S_ISREG(info.st_mode)  # a Parquet file holds NUL bytes
            if chunks_of_file:
                if info.st_size > max_bytes:
                    raise too_big(f"{info.st_size}")
                # never ask for more than the file holds: read(n) allocates n bytes up front
                data = fh.read(min(max_bytes, info.st_size) + 1)
                if len(data) > max_bytes:  # grew while being read
                    raise too_big(f"more than {max_bytes}")
                if len(data) <= info.st_size:
                    return data
                chunks, size = [data], len(data)  # it grew: read the rest as a stream
            while chunk := fh.read(min(1 << 20, max_bytes + 1 - size) or 1):
                if not chunks_of_file and (nul := chunk.find(b"\0")) >= 0:
                    raise fail(f"not JSON: a NUL byte at byte {size + nul} (is this a device?)")
                chunks.append(chunk)
                size += len(chunk)
                if size > max_bytes:
                    raise too_big(f"more than {max_bytes}")
            return b"".join(chunks)
    except FileNotFoundError:
        raise fail(f"{what} not found") from None
    except IsADirectoryError:
        raise fail(f"is a directory, not a {what.split()[-1]}") from None
    except PermissionError:
        raise fail("permission denied") from None
    except OSError as exc:
        raise fail(f"cannot read: {exc.strerror or exc}") from None


def read_json(
    path: str | os.PathLike[str], *, what: str = "file", max_bytes: int = MAX_INPUT_BYTES
) -> Any:
    """Read and decode a JSON file, strictly (duplicate keys are kept for the validators).

    Raises :class:`InvalidProblemError` with path ``$`` and a readable reason when the file is
    missing, a directory, unreadable, larger than ``max_bytes``, not UTF-8 or not JSON (``NaN``
    and ``Infinity`` included). Callers that load something other than a problem re-raise the
    issues as their own error.

    Examples
    --------
    >>> read_json("/nonexistent.json")
    Traceback (most recent call last):
    ...
    coalform.errors.InvalidProblemError: /nonexistent.json: 1 problem(s) found
      $: file not found
    """
    return decode_json(read_bounded(path, what=what, max_bytes=max_bytes), str(path))


def write_atomic(path: str | os.PathLike[str], text: str | bytes) -> None:
    """Write ``text`` (str as UTF-8, or bytes) to ``path`` the way every coalform output is
    written.

    See :func:`coalform.output.write_output`: atomic for a regular file, through a symlink to
    its target, into a FIFO or standard stream directly, the umask respected; raises
    :class:`~coalform.output.OutputError` for a path that cannot be written.
    """
    from coalform.output import write_output

    write_output(path, text)


def save_problem(problem: Problem, path: str | os.PathLike[str]) -> None:
    """Save a problem (atomically): JSON, or the columnar encoding for a ``.parquet`` path."""
    if _is_parquet(path):
        write_atomic(path, problem_to_parquet(problem))
    else:
        write_atomic(path, dump_problem(problem))


def _is_parquet(path: str | os.PathLike[str]) -> bool:
    return Path(path).suffix.lower() == ".parquet"


def load_problem(path: str | os.PathLike[str], *, max_bytes: int = MAX_INPUT_BYTES) -> Problem:
    """Load and validate a problem file; every issue is reported with its JSON path.

    A ``.parquet`` path is read as the columnar encoding, anything else as JSON. Files larger
    than ``max_bytes`` are refused before they are read.

    Examples
    --------
    >>> import tempfile, pathlib
    >>> from coalform.problem.generate import generate
    >>> with tempfile.TemporaryDirectory() as d:
    ...     f = pathlib.Path(d) / "p.json"
    ...     save_problem(generate(20, 10, 3, 2, seed=1), f)
    ...     load_problem(f)
    Problem(service_types=3, robots=20, tasks=2)
    """
    data = read_bounded(path, what="problem file", max_bytes=max_bytes)
    if _is_parquet(path):
        return problem_from_parquet(data, source=str(path))
    return problem_from_json(data, source=str(path))
