"""Every file coalform writes goes through here, written the way coreutils writes.

* A regular file (new or existing) is written atomically: a temporary file in the same
  directory, flushed and synced, then renamed over the path. A new file gets the mode the
  umask allows (``0666 & ~umask``: 0644 under umask 022); an existing file keeps its mode.
* A symlink is followed (through every link) and its *target* is written that way; the link
  stays. A dangling link creates its target.
* A FIFO, ``/dev/null``, a terminal, and the standard streams (``/dev/stdout``,
  ``/dev/stderr``, ``/dev/fd/N``, ``/proc/self/fd/N``) are written into directly, never
  replaced.
* Anything else that exists and is not a regular file (a directory, a socket, a block device,
  another character device such as ``/dev/full``) is refused with :class:`OutputError`; so is
  an empty path.

:func:`write_output` writes text or bytes; :func:`open_output` is the same as a context manager
for writers that want a stream (``pandas.DataFrame.to_csv``); :func:`output_dir` prepares a
directory that files are written into (``coalform report -o DIR``).
"""

from __future__ import annotations

import contextlib
import os
import re
import stat
import sys
import tempfile
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import IO, Literal, overload

from coalform.errors import CoalformError

__all__ = ["OutputError", "open_output", "output_dir", "write_output"]

_FD_PATH = re.compile(r"/dev/(stdout|stderr|fd/(\d+))|/proc/self/fd/(\d+)")
_NULL_DEVICE = (1, 3)  # Linux major/minor of /dev/null
_TTY_MAJORS = frozenset({4, 5, 136, 137, 138, 139, 140, 141, 142, 143})


class OutputError(CoalformError):
    """An output path cannot be written (refused, or the OS said no)."""


def _umask() -> int:
    try:
        with open("/proc/self/status", encoding="ascii") as fh:
            for line in fh:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError):  # pragma: no cover - not Linux
        pass
    mask = os.umask(0o022)  # pragma: no cover - the portable (racy) way
    os.umask(mask)  # pragma: no cover
    return mask  # pragma: no cover


def _why(exc: OSError) -> str:
    return exc.strerror or str(exc)


def _fd_of(path: str) -> int | None:
    """The file descriptor a standard-stream path names, or None."""
    match = _FD_PATH.fullmatch(os.path.normpath(path) if path.startswith("/") else path)
    if match is None:
        return None
    if match.group(1) == "stdout":
        return 1
    if match.group(1) == "stderr":
        return 2
    return int(match.group(2) or match.group(3))


def _kind(mode: int) -> str:
    if stat.S_ISDIR(mode):
        return "a directory"
    if stat.S_ISSOCK(mode):
        return "a socket"
    if stat.S_ISBLK(mode):
        return "a block device"
    if stat.S_ISCHR(mode):
        return "a character device"
    return "not a regular file"


def _direct(st: os.stat_result) -> bool:
    """Whether an existing non-regular file is one that is written into rather than refused."""
    if stat.S_ISFIFO(st.st_mode):
        return True
    if stat.S_ISCHR(st.st_mode):
        dev = (os.major(st.st_rdev), os.minor(st.st_rdev))
        return dev == _NULL_DEVICE or dev[0] in _TTY_MAJORS
    return False


def _target(path: str | os.PathLike[str]) -> tuple[str, Path, os.stat_result | None]:
    """``(shown name, resolved target, its stat or None when it does not exist)``."""
    shown = os.fspath(path)
    if not shown:
        raise OutputError("the output path is empty: give a file name")
    target = Path(os.path.realpath(shown))
    try:
        st: os.stat_result | None = os.stat(target)
    except FileNotFoundError:
        st = None
    except OSError as exc:
        raise OutputError(f"{shown}: cannot write: {_why(exc)}") from None
    if shown.endswith(os.sep) and (st is None or not stat.S_ISDIR(st.st_mode)):
        raise OutputError(f"{shown}: cannot write: a file name cannot end in {os.sep!r}")
    if st is not None and not stat.S_ISREG(st.st_mode) and not _direct(st):
        raise OutputError(f"{shown}: cannot write: it is {_kind(st.st_mode)}, not a regular file")
    return shown, target, st


@overload
def open_output(
    path: str | os.PathLike[str], mode: Literal["w"] = "w"
) -> contextlib.AbstractContextManager[IO[str]]: ...
@overload
def open_output(
    path: str | os.PathLike[str], mode: Literal["wb"]
) -> contextlib.AbstractContextManager[IO[bytes]]: ...
def open_output(
    path: str | os.PathLike[str], mode: Literal["w", "wb"] = "w"
) -> contextlib.AbstractContextManager[IO[str]] | contextlib.AbstractContextManager[IO[bytes]]:
    """A stream to write ``path`` through (``mode`` ``"w"``: UTF-8 text, ``"wb"``: bytes).

    The file appears only when the block ends without an exception (a regular file is renamed
    into place then; see the module docstring); on an exception nothing is left behind and an
    existing file is unchanged. Raises :class:`OutputError` for a refused path or a failed
    write.

    Examples
    --------
    >>> import tempfile, pathlib
    >>> d = pathlib.Path(tempfile.mkdtemp())
    >>> with open_output(d / "a.txt") as fh:
    ...     _ = fh.write("hello\\n")
    >>> (d / "a.txt").read_text()
    'hello\\n'
    """
    if mode not in ("w", "wb"):
        raise ValueError(f"mode must be 'w' or 'wb', not {mode!r}")
    return _open_output(path, mode)  # type: ignore[return-value]


@contextlib.contextmanager
def _open_output(path: str | os.PathLike[str], mode: str) -> Iterator[IO[str] | IO[bytes]]:
    text = mode == "w"
    fd_no = _fd_of(os.fspath(path))
    if fd_no is not None:
        shown = os.fspath(path)
        if fd_no == 1:
            sys.stdout.flush()
        elif fd_no == 2:
            sys.stderr.flush()
        yield from _write_in_place(
            shown, lambda: os.fdopen(os.dup(fd_no), mode, encoding="utf-8" if text else None)
        )
        return
    shown, target, st = _target(path)
    if st is not None and not stat.S_ISREG(st.st_mode):  # a FIFO, /dev/null, a terminal
        yield from _write_in_place(
            shown, lambda: open(target, mode, encoding="utf-8" if text else None)
        )
        return
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent)
    except OSError as exc:
        raise OutputError(f"{shown}: cannot write: {_why(exc)}") from None
    try:
        if st is not None:
            os.fchmod(fd, stat.S_IMODE(st.st_mode))
            if (st.st_uid, st.st_gid) != (os.geteuid(), os.getegid()):
                with contextlib.suppress(OSError):  # only root may give a file away
                    os.fchown(fd, st.st_uid, st.st_gid)
        else:
            os.fchmod(fd, 0o666 & ~_umask())
        with os.fdopen(fd, mode, encoding="utf-8" if text else None) as fh:
            yield fh
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, target)
    except OSError as exc:
        Path(tmp).unlink(missing_ok=True)
        raise OutputError(f"{shown}: cannot write: {_why(exc)}") from None
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def _write_in_place(
    shown: str, opener: Callable[[], IO[str] | IO[bytes]]
) -> Iterator[IO[str] | IO[bytes]]:
    """Yield the stream ``opener`` opens, for a file written into directly (never replaced).

    An :class:`OSError` from opening, writing or closing becomes :class:`OutputError`.
    """
    try:
        stream = opener()
    except OSError as exc:
        raise OutputError(f"{shown}: cannot write: {_why(exc)}") from None
    try:
        with stream:
            yield stream
    except OSError as exc:
        raise OutputError(f"{shown}: cannot write: {_why(exc)}") from None


def write_output(path: str | os.PathLike[str], data: str | bytes) -> None:
    """Write ``data`` (text as UTF-8, or bytes) to ``path`` (see the module docstring).

    Raises :class:`OutputError` for a refused path or a failed write.

    Examples
    --------
    >>> import tempfile, pathlib
    >>> p = pathlib.Path(tempfile.mkdtemp()) / "out.json"
    >>> write_output(p, "{}\\n")
    >>> p.read_text(), oct(p.stat().st_mode & 0o777) == oct(0o666 & ~_umask())
    ('{}\\n', True)
    """
    if isinstance(data, str):
        with open_output(path, "w") as fh:
            fh.write(data)
    else:
        with open_output(path, "wb") as fb:
            fb.write(data)


def output_dir(path: str | os.PathLike[str], *, create: bool = True) -> Path:
    """Create (with parents) the directory ``path`` unless it exists; return it.

    A symlink to a directory is used as that directory. Raises :class:`OutputError` when
    ``path`` is empty, exists and is not a directory, or cannot be created. With
    ``create=False`` only the checks are made (the files written later create it).
    """
    shown = os.fspath(path)
    if not shown:
        raise OutputError("the output directory is empty: give a directory name")
    target = Path(shown)
    if target.exists() and not target.is_dir():
        try:
            kind = _kind(os.stat(target).st_mode)
        except OSError:  # pragma: no cover - vanished meanwhile
            kind = "not a directory"
        kind = "a regular file" if target.is_file() else kind
        raise OutputError(f"{shown}: is {kind}, not a directory")
    if not create:
        return target
    try:
        target.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputError(f"{shown}: cannot create the directory: {_why(exc)}") from None
    return target
