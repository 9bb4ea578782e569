"""SQLite files opened for reading without changing them: no ``-wal`` or ``-shm`` created beside
a database that had none, committed rows of a killed writer's ``-wal`` still read, read-only
storage readable.

The results database (:mod:`coalform.experiments.store`, its trials and its dynamic missions)
is read through :func:`open_readonly`.
"""

from __future__ import annotations

import os
import sqlite3
import stat
from pathlib import Path
from urllib.parse import quote

__all__ = ["close_readonly", "open_readonly"]


def open_readonly(path: Path, *, error: type[Exception]) -> sqlite3.Connection:
    """A read-only connection to the existing SQLite file ``path``; the file is never changed.

    The connection is SQLite's ``mode=ro``, and ``immutable=1`` when no writer left a ``-wal``
    or ``-journal`` file beside it, or when the directory is not writable and the ``-wal`` is
    empty (so reading creates no files). On read-only storage whose ``-wal`` holds committed
    rows, SQLite reads them in place when the ``-shm`` is there, else from a private copy
    (removed by :func:`close_readonly`, or at exit). Raises ``error`` (message: the path and
    the reason) when the path is missing, a directory, not a regular file, empty, not SQLite
    or unreadable.
    """
    try:
        st = path.stat()
    except FileNotFoundError:
        raise error(f"{path}: results database not found") from None
    except OSError as exc:
        raise error(f"{path}: cannot read: {exc.strerror or exc}") from None
    if stat.S_ISDIR(st.st_mode):
        raise error(f"{path}: is a directory, not a results database")
    if not stat.S_ISREG(st.st_mode):
        raise error(f"{path}: not a regular file, not a results database")
    if st.st_size == 0:
        raise error(f"{path}: an empty file, not a results database")
    try:
        with open(path, "rb") as fh:
            header = fh.read(16)
    except OSError as exc:
        raise error(f"{path}: cannot read: {exc.strerror or exc}") from None
    if header != b"SQLite format 3\x00":
        raise error(f"{path}: not a results database (not an SQLite file)")
    folder = path.absolute().parent
    wal = path.with_name(path.name + "-wal")
    side_files = any(path.with_name(path.name + suffix).exists() for suffix in ("-wal", "-journal"))
    writable = os.access(folder, os.W_OK)
    base = f"file:{quote(str(path.absolute()))}?mode=ro"
    try:
        if not side_files or (not writable and not _nonempty(wal)):
            return _connect_ro(base + "&immutable=1")  # nothing outside the file to read
        if writable:
            return _connect_ro(base)
        # read-only storage, and committed rows may still be in the -wal (a killed run):
        # SQLite reads them in place when the -shm is there too, else from a private copy
        try:
            return _connect_ro(base, probe=True)
        except sqlite3.Error:
            return _snapshot(path, wal)
    except (sqlite3.Error, OSError) as exc:
        raise error(f"{path}: cannot open the results database: {exc}") from exc


def _nonempty(path: Path) -> bool:
    try:
        return path.stat().st_size > 0
    except OSError:
        return False


def _connect_ro(uri: str, *, probe: bool = False) -> sqlite3.Connection:
    db = sqlite3.connect(uri, uri=True, timeout=60, isolation_level=None)
    try:
        db.execute("PRAGMA query_only=1")
        if probe:
            db.execute("SELECT COUNT(*) FROM sqlite_master").fetchone()
    except BaseException:
        db.close()
        raise
    return db


def _snapshot(path: Path, wal: Path) -> sqlite3.Connection:
    """A connection to a private copy of the database and its ``-wal`` (in a temporary
    directory, removed by :func:`close_readonly`, or at exit): SQLite recovers
    the committed rows of the copied log there, and the original files are only read."""
    import atexit
    import shutil
    import tempfile

    folder = Path(tempfile.mkdtemp(prefix="coalform-ro-"))
    try:
        shutil.copyfile(path, folder / "r.db")
        shutil.copyfile(wal, folder / "r.db-wal")
        db = sqlite3.connect(str(folder / "r.db"), timeout=60, isolation_level=None)
        db.execute("SELECT COUNT(*) FROM sqlite_master").fetchone()  # recovers the log
        db.execute("PRAGMA query_only=1")
    except BaseException:
        shutil.rmtree(folder, ignore_errors=True)
        raise
    atexit.register(shutil.rmtree, folder, True)
    _SNAPSHOTS[id(db)] = folder
    return db


_SNAPSHOTS: dict[int, Path] = {}
"""The private copy of each snapshot connection, by its id (removed by
:func:`close_readonly`)."""


def close_readonly(db: sqlite3.Connection) -> None:
    """Close a connection of :func:`open_readonly` (and remove its private copy, if any)."""
    db.close()
    copy = _SNAPSHOTS.pop(id(db), None)
    if copy is not None:
        import shutil

        shutil.rmtree(copy, ignore_errors=True)
