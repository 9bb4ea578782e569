"""The results database: one embedded SQLite file (WAL), one row per finished trial.

Tables: ``trials`` (one row per finished trial, primary key the trial key, so a trial is never
stored twice), ``missions`` (one row per finished dynamic mission, :data:`MISSION_COLUMNS`,
primary key the mission key), ``plan`` (every trial the grids run on this file asked for, with
a hash of its settings), ``runs`` (one row per invocation: grid TOML, version, git commit,
machine, times) and ``meta``. Only the coordinating process writes; every write is one
transaction, committed before the next trial is recorded, so killing the runner at any moment
(SIGKILL included) loses at most the trials still in flight.

**Grid compatibility rule.** A database remembers the plan of every grid run on it. A new grid
is accepted when it contains *every* planned trial with identical settings (same key: algorithm
label, robots, percent tasks, composition, topology, instance; and same registry name,
parameters, seeds, limits); it may add trials (more algorithms, sizes, instances, ...). A grid
that drops or changes a planned trial is refused with :class:`GridMismatchError`: use a new
database for it. Static trials and dynamic missions are planned apart (the plan's ``kind``):
a grid of missions is checked against the planned missions only, a grid of static trials
against the planned static trials only, so one database holds a static study and a mission
study side by side, each resumable and extensible on its own.

**Older databases.** A column added since a database was created (``extras``, added after coalform
0.1.0; ``trial_cpu_s``) is added, empty, when the database is opened; its old rows read
as NULL there (``extras`` is ``None`` in :meth:`ResultStore.frame`). Such columns are always
nullable, so opening never rewrites or refuses old rows; only a newer *schema version* is
refused.
"""

from __future__ import annotations

import json
import os
import sqlite3
import time
from collections import Counter
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from coalform.errors import DatabaseError
from coalform.outcome import RESULT_COLUMNS
from coalform.output import open_output
from coalform.readonly import close_readonly, open_readonly
from coalform.scenario import SCENARIO_COLUMNS

if TYPE_CHECKING:
    import pandas as pd

    from coalform.experiments.grid import AnyTrial, Grid

__all__ = [
    "COLUMNS",
    "EXPORT_FIRST",
    "MISSION_COLUMNS",
    "PROVENANCE_COLUMNS",
    "TRIAL_COLUMNS",
    "GridMismatchError",
    "ResultStore",
    "StoreError",
    "load_missions",
    "trial_label",
]

SCHEMA_VERSION = 1

_SQL_TYPES = {"text": "TEXT", "int": "INTEGER", "real": "REAL", "bool": "INTEGER", "json": "TEXT"}

TRIAL_COLUMNS: tuple[tuple[str, str], ...] = (
    ("algorithm", "text"),
    ("robots", "int"),
    ("percent_tasks", "real"),
    ("service_types", "int"),
    ("services_per_robot", "int"),
    ("instance", "int"),
    ("seed", "int"),
    ("tasks", "int"),
    ("homogeneous", "bool"),
    ("registry_name", "text"),
    ("params", "json"),
    *SCENARIO_COLUMNS,
)
"""What a trial ran (name, kind), copied from its :class:`~coalform.experiments.grid.Trial`
(``algorithm`` is the grid's label, ``seed`` the instance's seed): the instance, the
algorithm, then its :class:`~coalform.scenario.Scenario`'s columns (:meth:`Scenario.to_columns
<coalform.scenario.Scenario.to_columns>`)."""

PROVENANCE_COLUMNS: tuple[tuple[str, str], ...] = (
    ("trial_wall_s", "real"),
    ("trial_cpu_s", "real"),
    ("generate_s", "real"),
    ("optimum_s", "real"),
    ("worker", "text"),
    ("finished_at", "text"),
    ("version", "text"),
    ("commit", "text"),
    ("grid", "text"),
    ("key", "text"),
    ("spec_hash", "text"),
    ("run_id", "int"),
)
"""Where, when and by what a trial ran."""

_NOT_NULL = frozenset(
    {"algorithm", "robots", "percent_tasks", "service_types", "services_per_robot", "instance"}
    | {"seed", "status", "success", "key", "spec_hash"}
)

_KINDS: tuple[tuple[str, str], ...] = TRIAL_COLUMNS + RESULT_COLUMNS + PROVENANCE_COLUMNS

COLUMNS: tuple[tuple[str, str], ...] = tuple(
    (name, _SQL_TYPES[kind] + (" NOT NULL" if name in _NOT_NULL else "")) for name, kind in _KINDS
)
"""Columns of a trial row (SQL types): the trial's settings, the outcome's
:data:`~coalform.outcome.RESULT_COLUMNS` (the one definition of what a run measured), then
provenance. Exports put :data:`EXPORT_FIRST` first, the rest in this order."""

EXPORT_FIRST: tuple[str, ...] = (
    "algorithm",
    "robots",
    "percent_tasks",
    "service_types",
    "services_per_robot",
    "instance",
    "seed",
    "status",
    "success",
    "utility",
    "optimal_utility",
    "percent_utility",
    "runtime_s",
    "communication_bytes",
    "messages",
    "rounds",
)
"""The columns every export starts with: the trial's cell, its status and its measurements."""

MISSION_COLUMNS: tuple[tuple[str, str], ...] = (
    ("key", "TEXT PRIMARY KEY"),
    ("algorithm", "TEXT NOT NULL"),
    ("strategy", "TEXT NOT NULL"),
    ("robots", "INTEGER"),
    ("percent_tasks", "REAL"),
    ("service_types", "INTEGER"),
    ("services_per_robot", "INTEGER"),
    ("instance", "INTEGER"),
    ("arrival_rate", "REAL"),
    ("lifetime", "REAL"),
    ("fail_rate", "REAL"),
    ("rejoin_after", "REAL"),
    ("horizon", "REAL"),
    ("channel", "TEXT"),
    ("events", "INTEGER"),
    ("reformations", "INTEGER"),
    ("warm_reformations", "INTEGER"),
    ("integrated_utility", "REAL"),
    ("integrated_optimum", "REAL"),
    ("percent_integrated_utility", "REAL"),
    ("availability", "REAL"),
    ("median_churn_ratio", "REAL"),
    ("mean_event_bytes", "REAL"),
    ("median_event_network_time_s", "REAL"),
    ("all_valid", "INTEGER"),
    ("status", "TEXT NOT NULL"),
    ("runtime_s", "REAL"),
    ("records", "TEXT"),
    ("series", "TEXT"),
    ("message", "TEXT"),
    ("topology", "TEXT"),
    ("failures", "TEXT"),
    ("mobility", "TEXT"),
    ("radio", "TEXT"),
    ("registry_name", "TEXT"),
    ("params", "TEXT"),
    ("seed", "INTEGER"),
    ("timeline_seed", "INTEGER"),
    ("time_limit_s", "REAL"),
    ("memory_limit_bytes", "INTEGER"),
    ("trial_wall_s", "REAL"),
    ("worker", "TEXT"),
    ("finished_at", "TEXT"),
    ("version", "TEXT"),
    ("commit", "TEXT"),
    ("grid", "TEXT"),
    ("spec_hash", "TEXT"),
    ("run_id", "INTEGER"),
)
"""Columns of the ``missions`` table (SQL types): the mission's cell, the run's numbers
(:meth:`coalform.dynamics.MissionResult.summary`), its status (``ok``, ``not-applicable``,
``timeout``, ``memory``, ``error``) and ``message``, ``records`` (the initial formation and
one record per event) and ``series`` (``[time, utility, optimum]`` per interval) as JSON text,
then its settings and provenance. ``runtime_s`` is the mission's own run time."""

_MISSION_NAMES = tuple(name for name, _ in MISSION_COLUMNS)
_MISSION_JSON = ("records", "series")
"""The missions' JSON columns, left out of an export (the report reads them from here)."""

_BOOL_COLUMNS = tuple(name for name, kind in _KINDS if kind == "bool")
_NAMES = tuple(name for name, _ in COLUMNS)
_QUOTED = ", ".join(f'"{n}"' for n in _NAMES)


class StoreError(DatabaseError):
    """The results database is unusable (not a coalform database, newer schema, locked, ...)."""


class GridMismatchError(StoreError):
    """The grid does not contain every trial the database planned, with the same settings."""


@dataclass(frozen=True)
class _Plan:
    key: str
    spec_hash: str
    algorithm: str


def _same_file(a: Path, b: Path) -> bool:
    """Whether ``a`` and ``b`` name one file (through symlinks, hard links, ``..``)."""
    try:
        return os.path.samefile(a, b)
    except OSError:  # one does not exist (yet): compare where they lead
        return os.path.realpath(a) == os.path.realpath(b)


def _now() -> str:
    return time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())


class ResultStore:
    """An experiment results database (created on first use).

    Examples
    --------
    >>> import tempfile, os
    >>> path = os.path.join(tempfile.mkdtemp(), "r.db")
    >>> store = ResultStore(path)
    >>> len(store.frame()), store.metadata()["grid"]
    (0, None)
    >>> store.close()
    """

    def __init__(self, path: str | Path, *, readonly: bool = False) -> None:
        self.path = Path(path)
        self.readonly = readonly
        if readonly:
            self._db = open_readonly(self.path, error=StoreError)
            try:
                self._verify()
            except sqlite3.DatabaseError as exc:
                self.close()
                raise StoreError(f"{self.path}: not a usable results database: {exc}") from exc
            except BaseException:
                self.close()
                raise
            return
        try:
            self._db = sqlite3.connect(str(self.path), timeout=60, isolation_level=None)
            self._db.execute("PRAGMA journal_mode=WAL")
            self._db.execute("PRAGMA synchronous=NORMAL")
            self._db.execute("PRAGMA busy_timeout=60000")
            self._create()
        except sqlite3.DatabaseError as exc:
            raise StoreError(f"{self.path}: not a usable results database: {exc}") from exc

    @classmethod
    def open_readonly(cls, path: str | Path) -> ResultStore:
        """Open an existing results database for reading only; the file is never changed.

        The connection is SQLite's ``mode=ro``, and ``immutable=1`` when the directory is
        not writable (read-only storage) or no writer left a ``-wal`` or ``-journal`` file
        beside it (so reading creates no files either). Raises :class:`StoreError` when the
        path is missing, a directory, empty, not SQLite, or a database of another schema.
        """
        return cls(path, readonly=True)

    def _verify(self) -> None:
        """Refuse (with :class:`StoreError`) a database that is not a coalform results db."""
        tables = {
            r[0] for r in self._db.execute("SELECT name FROM sqlite_master WHERE type='table'")
        }
        missing = {"meta", "trials", "plan", "runs"} - tables
        if missing:
            shown = ", ".join(sorted(tables)) or "none"
            raise StoreError(
                f"{self.path}: an SQLite database, but not a coalform results database "
                f"(tables: {shown})"
            )
        row = self._db.execute("SELECT value FROM meta WHERE key='schema_version'").fetchone()
        if row is None or not str(row[0]).isdigit():
            raise StoreError(
                f"{self.path}: an SQLite database, but not a coalform results database "
                "(no schema version)"
            )
        if int(row[0]) > SCHEMA_VERSION:
            raise StoreError(
                f"{self.path}: schema version {row[0]} is newer than this coalform's "
                f"({SCHEMA_VERSION}); upgrade coalform"
            )
        have = {r[1] for r in self._db.execute("PRAGMA table_info(trials)")}
        lacking = [c for c in (*EXPORT_FIRST, "key") if c not in have]
        if lacking:
            raise StoreError(
                f"{self.path}: not a usable results database: the trials table lacks "
                f"{', '.join(lacking)}"
            )

    def _trial_columns(self) -> set[str]:
        return self._columns("trials")

    def _columns(self, table: str) -> set[str]:
        """The columns of ``table`` (empty when there is no such table)."""
        return {r[1] for r in self._db.execute(f"PRAGMA table_info({table})")}

    # -- schema -----------------------------------------------------------------------------
    def _create(self) -> None:
        cols = ",\n  ".join(f'"{n}" {t}' for n, t in COLUMNS if n != "key")
        with self._tx():
            self._db.execute("CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT)")
            row = self._db.execute("SELECT value FROM meta WHERE key='schema_version'").fetchone()
            if row is None:
                tables = {
                    r[0]
                    for r in self._db.execute("SELECT name FROM sqlite_master WHERE type='table'")
                }
                if tables - {"meta"}:
                    raise StoreError(f"{self.path}: an SQLite file, but not a coalform results db")
                self._db.execute(
                    "INSERT INTO meta VALUES ('schema_version', ?), ('created_at', ?)",
                    (str(SCHEMA_VERSION), _now()),
                )
            elif int(row[0]) > SCHEMA_VERSION:
                raise StoreError(
                    f"{self.path}: schema version {row[0]} is newer than this coalform's "
                    f"({SCHEMA_VERSION}); upgrade coalform"
                )
            self._db.execute(
                f'CREATE TABLE IF NOT EXISTS trials (\n  "key" TEXT PRIMARY KEY,\n  {cols})'
            )
            have = {r[1] for r in self._db.execute("PRAGMA table_info(trials)")}
            for name, sql in COLUMNS:
                if name not in have:  # a database of an older coalform: compatible, see above
                    self._db.execute(f'ALTER TABLE trials ADD COLUMN "{name}" {sql}')
            self._db.execute(
                "CREATE TABLE IF NOT EXISTS plan (key TEXT PRIMARY KEY, spec_hash TEXT NOT NULL,"
                " algorithm TEXT NOT NULL, grid TEXT NOT NULL, run_id INTEGER, kind TEXT)"
            )
            if "kind" not in self._columns("plan"):  # NULL: a static trial
                self._db.execute("ALTER TABLE plan ADD COLUMN kind TEXT")
            cols = ", ".join(f'"{n}" {t}' for n, t in MISSION_COLUMNS)
            self._db.execute(f"CREATE TABLE IF NOT EXISTS missions ({cols})")
            have = self._columns("missions")
            for name, sql in MISSION_COLUMNS:
                if name not in have:
                    self._db.execute(f'ALTER TABLE missions ADD COLUMN "{name}" {sql}')
            self._db.execute(
                "CREATE TABLE IF NOT EXISTS runs (id INTEGER PRIMARY KEY AUTOINCREMENT,"
                " grid TEXT, grid_source TEXT, grid_toml TEXT, started_at TEXT, finished_at TEXT,"
                " state TEXT, version TEXT, git_commit TEXT, machine TEXT, workers INTEGER,"
                " scheduler TEXT, planned INTEGER, todo INTEGER, completed INTEGER DEFAULT 0)"
            )

    class _Tx:
        def __init__(self, db: sqlite3.Connection) -> None:
            self.db = db

        def __enter__(self) -> sqlite3.Connection:
            self.db.execute("BEGIN IMMEDIATE")
            return self.db

        def __exit__(self, exc_type: Any, *_: Any) -> None:
            self.db.execute("ROLLBACK" if exc_type else "COMMIT")

    def _tx(self) -> ResultStore._Tx:
        return ResultStore._Tx(self._db)

    def close(self) -> None:
        """Close the connection (and remove a private copy of read-only storage's log)."""
        close_readonly(self._db)

    def __enter__(self) -> ResultStore:
        return self

    def __exit__(self, *_: Any) -> None:
        self.close()

    # -- runs and plan ------------------------------------------------------------------------
    def plan(self, kind: str | None = None) -> dict[str, _Plan]:
        """Every planned trial, by key; only the static trials (``kind="trial"``) or only the
        missions (``kind="mission"``) when ``kind`` is given."""
        kinds = "kind" if "kind" in self._columns("plan") else "NULL"  # NULL: a static trial
        rows = self._db.execute(f"SELECT key, spec_hash, algorithm, {kinds} FROM plan")
        return {k: _Plan(k, h, a) for k, h, a, c in rows if kind is None or (c or "trial") == kind}

    def check_grid(self, trials: Sequence[AnyTrial], *, kind: str = "trial") -> list[str]:
        """Why ``trials`` (of ``kind``: ``trial`` or ``mission``) cannot run on this database
        (empty when compatible; see the module docstring)."""
        new = {t.key: t.spec_hash for t in trials}
        problems = []
        for key, p in self.plan(kind).items():
            if key not in new:
                problems.append(f"planned trial {key} is not in the grid")
            elif new[key] != p.spec_hash:
                problems.append(f"trial {key} has different settings (parameters, seeds, limits)")
        return problems

    def refuse_mismatch(self, grid: Grid, trials: Sequence[AnyTrial]) -> None:
        """Raise :class:`GridMismatchError` unless ``trials`` can run on this database (see
        the module docstring); a read-only store can tell, too."""
        problems = self.check_grid(trials, kind=_kind(grid))
        if not problems:
            return
        prior = self._db.execute(
            "SELECT grid, grid_source FROM runs ORDER BY id LIMIT 1"
        ).fetchone()
        origin = f"grid {prior[0]!r} ({prior[1]})" if prior else "another grid"
        shown = "\n  ".join(problems[:5])
        more = f"\n  ... and {len(problems) - 5} more" if len(problems) > 5 else ""
        raise GridMismatchError(
            f"{self.path} was created by {origin}; grid {grid.name!r} ({grid.source}) "
            f"neither equals nor extends it ({len(problems)} planned trial(s) differ):"
            f"\n  {shown}{more}\nA grid may only add trials to a database; use a new "
            "--db for a different grid."
        )

    def begin_run(
        self,
        grid: Grid,
        trials: Sequence[AnyTrial],
        *,
        version: str,
        commit: str,
        machine: Mapping[str, Any],
        workers: int | None,
        scheduler: str | None,
    ) -> int:
        """Check the grid against the plan, extend the plan, record the run; its id.

        Raises :class:`GridMismatchError` (see the module docstring for the rule).
        """
        with self._tx():
            self.refuse_mismatch(grid, trials)
            done = self.finished_keys()
            cur = self._db.execute(
                "INSERT INTO runs (grid, grid_source, grid_toml, started_at, state, version,"
                " git_commit, machine, workers, scheduler, planned, todo)"
                " VALUES (?, ?, ?, ?, 'running', ?, ?, ?, ?, ?, ?, ?)",
                (
                    grid.name,
                    grid.source,
                    grid.toml_text,
                    _now(),
                    version,
                    commit,
                    json.dumps(dict(machine), sort_keys=True),
                    workers,
                    scheduler,
                    len(trials),
                    sum(1 for t in trials if t.key not in done),
                ),
            )
            run_id = int(cur.lastrowid or 0)
            planned = self.plan()
            kind = None if grid.mission is None else "mission"
            self._db.executemany(
                "INSERT INTO plan (key, spec_hash, algorithm, grid, run_id, kind)"
                " VALUES (?, ?, ?, ?, ?, ?)",
                [
                    (t.key, t.spec_hash, trial_label(t), t.grid, run_id, kind)
                    for t in trials
                    if t.key not in planned
                ],
            )
        return run_id

    def end_run(self, run_id: int, *, state: str, completed: int) -> None:
        """Mark a run finished (``state``: ``finished``, ``interrupted``, ``failed``)."""
        with self._tx():
            self._db.execute(
                "UPDATE runs SET finished_at=?, state=?, completed=? WHERE id=?",
                (_now(), state, completed, run_id),
            )

    # -- trial rows --------------------------------------------------------------------------
    def finished_keys(self) -> set[str]:
        """Keys of every recorded trial and mission."""
        keys = {r[0] for r in self._db.execute("SELECT key FROM trials")}
        if self._columns("missions"):
            keys |= {r[0] for r in self._db.execute("SELECT key FROM missions")}
        return keys

    def record_mission(self, row: Mapping[str, Any]) -> bool:
        """Store one mission row in its own transaction; False if the key was already stored."""
        names = ", ".join(f'"{n}"' for n in _MISSION_NAMES)
        marks = ", ".join("?" for _ in _MISSION_NAMES)
        with self._tx():
            cur = self._db.execute(
                f"INSERT INTO missions ({names}) VALUES ({marks}) ON CONFLICT(key) DO NOTHING",
                [row.get(n) for n in _MISSION_NAMES],
            )
        return cur.rowcount == 1

    def count_missions(self) -> int:
        """Number of recorded missions."""
        if not self._columns("missions"):
            return 0
        return int(self._db.execute("SELECT COUNT(*) FROM missions").fetchone()[0])

    def missions(self) -> pd.DataFrame:
        """Every recorded mission as a DataFrame, columns as :data:`MISSION_COLUMNS` (a column
        the file lacks reads as None); empty when there is none."""
        return _missions_frame(self._db)

    def record(self, row: Mapping[str, Any]) -> bool:
        """Store one trial row in its own transaction; False if the key was already stored."""
        values = []
        for name in _NAMES:
            v = row.get(name)
            if name in _BOOL_COLUMNS and v is not None:
                v = int(bool(v))
            values.append(v)
        placeholders = ", ".join("?" for _ in _NAMES)
        with self._tx():
            cur = self._db.execute(
                f"INSERT INTO trials ({_QUOTED}) VALUES ({placeholders})"
                " ON CONFLICT(key) DO NOTHING",
                values,
            )
        return cur.rowcount == 1

    def count(self) -> int:
        """Number of recorded trials."""
        return int(self._db.execute("SELECT COUNT(*) FROM trials").fetchone()[0])

    def frame(self) -> pd.DataFrame:
        """Every recorded trial as a DataFrame, one row per trial, columns as :data:`COLUMNS`.

        Booleans are ``bool``; ``params`` and ``bytes_by_kind`` are JSON text.
        """
        import pandas as pd

        have = self._trial_columns()
        present = [n for n in _NAMES if n in have]  # a column added later reads as None
        quoted = ", ".join(f'"{n}"' for n in present)
        cur = self._db.execute(f"SELECT {quoted} FROM trials ORDER BY rowid")
        df = pd.DataFrame(cur.fetchall(), columns=present)
        for name in _NAMES:
            if name not in have:
                df[name] = None
        df = df[list(_NAMES)]
        for name in _BOOL_COLUMNS:
            df[name] = df[name].astype(bool)
        pct = df["percent_tasks"]
        if len(df) and (pct == pct.round()).all():
            df["percent_tasks"] = pct.astype("int64")
        return df

    def summary(self) -> pd.DataFrame:
        """Done and remaining trials by algorithm, with counts by status."""
        import pandas as pd

        plan = pd.DataFrame(
            self._db.execute("SELECT key, algorithm FROM plan").fetchall(),
            columns=["key", "algorithm"],
        )
        rows = self._db.execute("SELECT key, algorithm, status FROM trials").fetchall()
        if self._columns("missions"):  # a mission counts under "algorithm (strategy)"
            rows += self._db.execute(
                "SELECT key, algorithm || ' (' || strategy || ')', status FROM missions"
            ).fetchall()
        done = pd.DataFrame(rows, columns=["key", "algorithm", "status"])
        counts = done.pivot_table(
            index="algorithm", columns="status", values="key", aggfunc="count", fill_value=0
        )
        out = pd.DataFrame(index=sorted(set(plan["algorithm"]) | set(done["algorithm"])))
        out.index.name = "algorithm"
        out["planned"] = plan.groupby("algorithm")["key"].count()
        out["done"] = done.groupby("algorithm")["key"].count()
        out = out.fillna(0).astype("int64")
        out["remaining"] = (out["planned"] - out["done"]).clip(lower=0)
        for status in counts.columns:
            out[status] = counts[status].reindex(out.index).fillna(0).astype("int64")
        return out

    def metadata(self) -> dict[str, Any]:
        """Grid name and TOML text, version, commit, times and machine of the runs.

        The top-level fields describe the latest run (``started_at`` is the first run's start;
        where several grids ran on the database, ``grid`` names them all, ``grid_source`` and
        ``grid_toml`` hold each one's latest); ``runs`` lists every invocation.
        """
        cols = [
            "id",
            "grid",
            "grid_source",
            "grid_toml",
            "started_at",
            "finished_at",
            "state",
            "version",
            "git_commit",
            "machine",
            "workers",
            "scheduler",
            "planned",
            "todo",
            "completed",
        ]
        runs = [
            dict(zip(cols, r, strict=True))
            for r in self._db.execute(f"SELECT {', '.join(cols)} FROM runs ORDER BY id")
        ]
        recorded: Counter[Any] = Counter(
            dict(self._db.execute("SELECT run_id, COUNT(*) FROM trials GROUP BY run_id"))
        )
        if "run_id" in self._columns("missions"):
            recorded.update(
                dict(self._db.execute("SELECT run_id, COUNT(*) FROM missions GROUP BY run_id"))
            )
        for r in runs:
            r["machine"] = json.loads(r["machine"] or "{}")
            # rows actually stored by the run: right even when it was killed before end_run
            r["completed"] = int(recorded.get(r["id"], 0))
        meta = dict(self._db.execute("SELECT key, value FROM meta").fetchall())
        last = runs[-1] if runs else {}
        grids = {r["grid"]: r for r in runs}  # each grid's latest run, in order of first run
        if len(grids) > 1:  # a static grid and a mission grid share the database, say
            last = {
                **last,
                "grid": " + ".join(map(str, grids)),
                "grid_source": ", ".join(str(r["grid_source"]) for r in grids.values()),
                "grid_toml": "\n".join(
                    f"# {name} ({r['grid_source']})\n{r['grid_toml'] or ''}"
                    for name, r in grids.items()
                ),
            }
        return {
            "grid": last.get("grid"),
            "grid_toml": last.get("grid_toml"),
            "grid_source": last.get("grid_source"),
            "version": last.get("version"),
            "commit": last.get("git_commit"),
            "started_at": runs[0]["started_at"] if runs else None,
            "finished_at": last.get("finished_at"),
            "machine": last.get("machine"),
            "planned": len(self.plan()),
            "finished": self.count() + self.count_missions(),
            "created_at": meta.get("created_at"),
            "schema_version": int(meta.get("schema_version", SCHEMA_VERSION)),
            "runs": runs,
        }

    def _own_files(self) -> list[Path]:
        """The database and the files SQLite and the runner keep beside it."""
        side = ("-wal", "-shm", "-journal", ".lock")
        real = Path(os.path.realpath(self.path))  # SQLite keeps its files beside the target
        return [self.path, *(p.with_name(p.name + x) for p in {self.path, real} for x in side)]

    def export(self, out: str | Path, *, table: str = "trials") -> Path:
        """Write every row of ``table`` to ``out`` (``.csv`` or ``.parquet``): the trials,
        :data:`EXPORT_FIRST` first, or (``table="missions"``) the missions, in the order of
        :data:`MISSION_COLUMNS` without the JSON columns ``records`` and ``series``."""
        out = Path(out)
        for own in self._own_files():
            if _same_file(out, own):
                raise StoreError(
                    f"{out}: is {'the results database' if own == self.path else own} itself; "
                    "write the export to another file"
                )
        if table == "missions":
            df = self.missions().drop(columns=list(_MISSION_JSON))
        elif table == "trials":
            df = self.frame()
            rest = [c for c in df.columns if c not in EXPORT_FIRST]
            df = df[list(EXPORT_FIRST) + rest]
        else:
            raise StoreError(f"{out}: export the table trials or missions, not {table!r}")
        suffix = out.suffix.lower()
        if suffix == ".csv":
            with open_output(out, "w") as fh:
                df.to_csv(fh, index=False)
        elif suffix in (".parquet", ".pq"):
            with open_output(out, "wb") as fb:
                df.to_parquet(fb, index=False)
        else:
            raise StoreError(f"{out}: export to .csv or .parquet")
        return out


def _kind(grid: Grid) -> str:
    """What a grid plans: ``trial`` (static trials) or ``mission``."""
    return "trial" if grid.mission is None else "mission"


def trial_label(trial: AnyTrial) -> str:
    """The name a trial counts under in the plan, the status table and the progress display:
    its algorithm label, and a mission's strategy in parentheses."""
    strategy = getattr(trial, "strategy", None)
    return trial.algorithm if strategy is None else f"{trial.algorithm} ({strategy})"


def _missions_frame(db: sqlite3.Connection) -> pd.DataFrame:
    import pandas as pd

    have = {r[1] for r in db.execute("PRAGMA table_info(missions)")}
    if not have:
        return pd.DataFrame(columns=list(_MISSION_NAMES))
    present = [n for n in _MISSION_NAMES if n in have]
    quoted = ", ".join(f'"{n}"' for n in present)
    cur = db.execute(f"SELECT {quoted} FROM missions ORDER BY rowid")
    df = pd.DataFrame(cur.fetchall(), columns=present)
    for name in _MISSION_NAMES:
        if name not in have:
            df[name] = None
    return df[list(_MISSION_NAMES)]


def load_missions(db: str | os.PathLike[str]) -> pd.DataFrame:
    """The ``missions`` table of the SQLite file ``db``, opened read-only (empty when the file
    or the table is missing); :class:`~coalform.errors.DatabaseError` when it is no SQLite
    file."""
    import pandas as pd

    path = Path(db)
    if not path.is_file():
        return pd.DataFrame(columns=list(_MISSION_NAMES))
    con = open_readonly(path, error=DatabaseError)
    try:
        return _missions_frame(con)
    finally:
        close_readonly(con)
