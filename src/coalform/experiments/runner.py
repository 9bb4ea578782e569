"""Run a grid's trials on a local process pool or a Dask cluster, recording rows in the store.

Each trial (:func:`run_trial`, executed on a worker) generates its instance, computes the exact
optimum, then runs the algorithm in a child process under the trial's OS-enforced wall-clock and
memory limits (:func:`coalform.pipeline.solve`, hence :func:`coalform.limits.run_limited`; one child
serves a worker's trials one after another, replaced after any trial that does not end well); a
timeout, a memory overrun, an exception or a crash of the algorithm becomes a row with its
status and reason. Only the coordinating process (:func:`run_experiment`) writes to the
database, one transaction per trial as results arrive; a rerun skips the recorded trials.
A grid of dynamic missions runs the same way, each mission
(:func:`coalform.experiments.missions.run_mission_trial`) in the worker's limited child, its
row going to the ``missions`` table.

A *worker* that dies (an infrastructure failure, not a trial outcome) has its in-flight trials
retried (``retries`` times; on Dask through the scheduler's own rescheduling plus
``submit(..., retries=)``); a trial that still fails is not recorded, so the next run retries it.
"""

from __future__ import annotations

import concurrent.futures as cf
import fcntl
import functools
import json
import logging
import multiprocessing as mp
import os
import platform
import signal
import socket
import stat
import subprocess
import time
from collections import Counter, OrderedDict
from collections.abc import Callable, Generator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from coalform.algorithms.registry import load_plugins
from coalform.errors import CoalformError
from coalform.experiments.grid import AnyTrial, Grid, MissionTrial, Trial
from coalform.experiments.store import ResultStore, StoreError, trial_label

if TYPE_CHECKING:
    from coalform.pipeline import Reference
    from coalform.scenario import Scenario

__all__ = [
    "RunSummary",
    "SchedulerError",
    "check_database",
    "git_commit",
    "machine_info",
    "run_experiment",
    "run_trial",
]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class RunSummary:
    """What one :func:`run_experiment` call did."""

    grid: str
    db: str
    planned: int
    """Trials in the grid."""
    skipped: int
    """Already recorded before this run (resumed past)."""
    completed: int
    """Recorded by this run."""
    failed: int
    """Lost to infrastructure failures after retries (not recorded; a rerun retries them)."""
    by_status: dict[str, int] = field(default_factory=dict)
    """Statuses of the trials this run recorded."""
    wall_s: float = 0.0
    workers: int | None = None
    scheduler: str | None = None

    @property
    def remaining(self) -> int:
        """Trials still unrecorded."""
        return self.planned - self.skipped - self.completed


# -- provenance ------------------------------------------------------------------------------
def git_commit() -> str:
    """``git rev-parse HEAD`` of the checkout coalform runs from; for an installed (non-editable)
    copy, the commit its wheel was built from (``_build_commit.txt``, written by ``setup.py``);
    else ``"unknown"``.

    Examples
    --------
    >>> c = git_commit()
    >>> c == "unknown" or (len(c) == 40 and all(ch in "0123456789abcdef" for ch in c))
    True
    """
    here = Path(__file__).resolve().parent
    commit = ""
    try:
        res = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=here, capture_output=True, text=True, timeout=10
        )
        if res.returncode == 0:
            commit = res.stdout.strip()
    except (OSError, subprocess.SubprocessError):
        commit = ""
    if len(commit) != 40:
        built = here.parent / "_build_commit.txt"
        try:
            commit = built.read_text(encoding="ascii").strip()
        except OSError:
            commit = ""
    return commit if len(commit) == 40 else "unknown"


def _version() -> str:
    from coalform import __version__

    return __version__


def machine_info() -> dict[str, Any]:
    """Host, platform, Python, CPU count, memory and load average at this moment."""
    info: dict[str, Any] = {
        "host": socket.gethostname(),
        "platform": platform.platform(),
        "python": platform.python_version(),
        "cpu_count": os.cpu_count(),
        "cpu_affinity": len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None,
        "pid": os.getpid(),
    }
    try:
        info["load_average"] = list(os.getloadavg())
    except OSError:
        info["load_average"] = None
    try:
        import psutil

        info["memory_bytes"] = int(psutil.virtual_memory().total)
    except Exception:
        info["memory_bytes"] = None
    return info


def default_workers() -> int:
    """The number of cores this process may use."""
    if hasattr(os, "sched_getaffinity"):
        return max(1, len(os.sched_getaffinity(0)))
    return max(1, os.cpu_count() or 1)


# -- one trial (runs on a worker) ------------------------------------------------------------
@functools.lru_cache(maxsize=4)
def _instance(
    robots: int, percent_tasks: float, s: int, k: int, seed: int, opt_limit: float
) -> tuple[Any, float, float, bool, float]:
    """Problem, generation time, optimum, proven flag, optimum time (cached per process)."""
    from coalform.pipeline import optimal_utility
    from coalform.problem.generate import generate

    t0 = time.perf_counter()
    problem = generate(robots, percent_tasks, s, k, seed)
    t1 = time.perf_counter()
    value, proven = optimal_utility(problem, time_limit=opt_limit)
    return problem, t1 - t0, float(value), bool(proven), time.perf_counter() - t1


def _cpu_s() -> float:
    """CPU seconds of this thread (the process where threads cannot be told apart) and of the
    child processes it has waited for: a trial's cost whatever the machine's load (on a
    multi-threaded Dask worker, children that other threads waited for count too)."""
    import resource

    who = getattr(resource, "RUSAGE_THREAD", resource.RUSAGE_SELF)
    own, kids = resource.getrusage(who), resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


def _allow_children() -> None:
    """Let a daemonic worker process (Dask's default) start the limited child process."""
    proc: Any = mp.current_process()
    if proc.daemon:
        # multiprocessing refuses children of daemonic processes only to avoid orphans; the
        # limited child dies with its parent (PR_SET_PDEATHSIG in coalform.limits)
        proc._config["daemon"] = False


_REFERENCES: OrderedDict[tuple[str, str], Reference] = OrderedDict()
"""Lossless reference runs made by this worker process, by the reference trial's key and spec
hash (its rounds, or its failed outcome), so the crash trials of one algorithm, instance and
topology pay for that run once per process."""
_REFERENCES_KEPT = 512


def reference_of(row: dict[str, Any]) -> Reference | None:
    """What a recorded lossless trial's row tells a crash trial: its rounds when it finished
    (``ok`` or ``no_assignment``), its failure when it hit a limit (``timeout``, ``memory``: the
    same run under the same limits), else None (the crash trial makes the run itself)."""
    from coalform.outcome import Outcome, Status

    status = row.get("status")
    if status in (Status.OK.value, Status.NO_ASSIGNMENT.value) and row.get("rounds") is not None:
        return int(row["rounds"])
    if status in (Status.TIMEOUT.value, Status.MEMORY.value):
        return Outcome(
            algorithm=str(row.get("algorithm", "")),
            status=Status(status),
            message=str(row.get("message") or ""),
            runtime_s=float(row.get("runtime_s") or 0.0),
        )
    return None


def _lossless_reference(
    trial: Trial, problem: Any, scenario: Scenario, opt: float, proven: bool
) -> Reference:
    """The lossless reference of ``trial`` (which needs one), made here unless this process
    made it already: the reference trial's own run (:func:`coalform.pipeline.lossless_reference`
    with its run seed), so its rounds equal what that trial records, whichever process runs
    it and in whatever order."""
    from coalform.pipeline import lossless_reference

    ref = trial.reference()
    assert ref is not None
    key = (ref.key, ref.spec_hash)
    hit = _REFERENCES.get(key)
    if hit is not None:
        _REFERENCES.move_to_end(key)
        return hit
    value = lossless_reference(
        problem,
        ref.registry_name,
        scenario,
        params=dict(ref.params),
        seed=ref.run_seed,
        optimal_value=opt,
        optimal_proven=proven,
    )
    _REFERENCES[key] = value
    if len(_REFERENCES) > _REFERENCES_KEPT:
        _REFERENCES.popitem(last=False)
    return value


def run_trial(trial: Trial, reference: Reference | None = None) -> dict[str, Any]:
    """Run one trial and return its row (every field of the results table but provenance).

    Never raises for a trial's own failure: exceptions become ``status = "error"`` rows.
    A trial whose crash window needs the algorithm's lossless run (:meth:`Trial.reference`)
    takes ``reference`` (from that trial's recorded row, :func:`reference_of`) or makes that
    run itself, once per process.

    Examples
    --------
    >>> from coalform.experiments.grid_toml import load_grid
    >>> t = next(t for t in load_grid("quick").trials() if t.algorithm == "optimal")
    >>> row = run_trial(t)
    >>> row["status"], row["percent_utility"], row["key"] == t.key
    ('ok', 100.0, True)
    """
    from coalform.outcome import Outcome, Status
    from coalform.pipeline import solve

    _allow_children()
    t0 = time.perf_counter()
    cpu0 = _cpu_s()
    row: dict[str, Any] = {
        "key": trial.key,
        "spec_hash": trial.spec_hash,
        "grid": trial.grid,
        "algorithm": trial.algorithm,
        "registry_name": trial.registry_name,
        "robots": trial.robots,
        "percent_tasks": trial.percent_tasks,
        "service_types": trial.service_types,
        "services_per_robot": trial.services_per_robot,
        "homogeneous": trial.service_types == trial.services_per_robot,
        "instance": trial.instance,
        "seed": trial.seed,
        "tasks": trial.tasks,
        "params": trial.params_json,
        "worker": f"{socket.gethostname()}:{os.getpid()}",
    }
    try:
        scenario = trial.scenario()
        row.update(scenario.to_columns())
        load_plugins(trial.plugins)
        problem, gen_s, opt, proven, opt_s = _instance(
            trial.robots,
            trial.percent_tasks,
            trial.service_types,
            trial.services_per_robot,
            trial.seed,
            trial.optimum_time_limit_s,
        )
        row.update(generate_s=gen_s, optimum_s=opt_s)
        if reference is None and trial.needs_reference:
            reference = _lossless_reference(trial, problem, scenario, opt, proven)
        outcome = solve(
            problem,
            trial.registry_name,
            params=dict(trial.params),
            scenario=scenario,
            lossless_rounds=reference if trial.needs_reference else None,
            lossless_seed=trial.lossless_seed,
            survivors_time_limit=trial.optimum_time_limit_s,
            optimal_value=opt,
            optimal_proven=proven,
        )
    except Exception as exc:  # a trial's failure is a row, never a lost sweep
        log.debug("trial %s raised", trial.key, exc_info=True)
        outcome = Outcome(
            algorithm=trial.registry_name,
            status=Status.ERROR,
            message=f"{type(exc).__name__}: {exc}",
            optimal_utility=row.get("optimal_utility"),
        )
    row.update(outcome.to_record())
    if outcome.params:
        row["params"] = json.dumps(dict(outcome.params), sort_keys=True, default=str)
    row["trial_wall_s"] = time.perf_counter() - t0
    row["trial_cpu_s"] = _cpu_s() - cpu0
    row["finished_at"] = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
    return row


def _pooled_trial(trial: AnyTrial, reference: Reference | None = None) -> dict[str, Any]:
    """:func:`run_trial` (a mission: :func:`~coalform.experiments.missions.run_mission_trial`)
    on a harness worker: its limited calls reuse one child process
    (:func:`coalform.limits.reuse_children`) instead of forking one per trial."""
    from coalform.limits import reuse_children

    reuse_children()
    if isinstance(trial, MissionTrial):
        from coalform.experiments.missions import run_mission_trial

        _allow_children()
        return run_mission_trial(trial)
    return run_trial(trial, reference)


# -- executors -------------------------------------------------------------------------------
def _die_with_parent() -> None:
    """Linux: SIGKILL this process when its parent dies (no orphaned workers)."""
    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        pr_set_pdeathsig = 1
        libc.prctl(pr_set_pdeathsig, signal.SIGKILL, 0, 0, 0)
    except (OSError, AttributeError):
        pass


_LOCK_FDS: set[int] = set()
"""Descriptors of held database locks, closed in forked workers (the lock stays the
coordinator's: it is released when the coordinator's own descriptor closes)."""


def _worker_init() -> None:
    _die_with_parent()
    for fd in list(_LOCK_FDS):
        try:
            os.close(fd)
        except OSError:
            pass
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the coordinator handles Ctrl-C


_Finished = tuple[AnyTrial, dict[str, Any] | None, str | None]
"""A finished trial: its row, or None and the infrastructure failure."""


def _local(
    trials: list[AnyTrial], workers: int, retries: int, known: dict[str, Reference]
) -> Generator[_Finished, None, None]:
    """Run trials on a local process pool, at most ``2 * workers`` in flight.

    Workers are forked where the platform allows (instant start, no re-import of ``__main__``;
    the first pool is forked before the coordinator starts any thread of its own), else
    spawned. A dead worker breaks the pool: its in-flight trials are retried on a fresh pool.
    """
    method = "fork" if "fork" in mp.get_all_start_methods() else "spawn"

    def new_pool() -> cf.ProcessPoolExecutor:
        pool = cf.ProcessPoolExecutor(
            max_workers=workers, mp_context=mp.get_context(method), initializer=_worker_init
        )
        pool.submit(os.getpid).result()  # launches the workers now
        return pool

    return _drive(new_pool(), new_pool, trials, workers, retries, known)


def _reference_keys(trials: Sequence[AnyTrial]) -> dict[str, str]:
    """Each trial's lossless reference trial's key, for the trials that need one."""
    out: dict[str, str] = {}
    for t in trials:
        ref = t.reference()
        if ref is not None:
            out[t.key] = ref.key
    return out


def _drive(
    pool: cf.ProcessPoolExecutor,
    new_pool: Callable[[], cf.ProcessPoolExecutor],
    trials: list[AnyTrial],
    workers: int,
    retries: int,
    known: dict[str, Reference],
) -> Generator[_Finished, None, None]:
    """Submit in grid order, except that a crash trial whose lossless reference trial is in
    this run and unfinished waits for it (the next ready trial goes first): it then gets that
    trial's rounds (``known``, filled as reference rows arrive) instead of making the run."""
    refs = _reference_keys(trials)
    unfinished = {t.key for t in trials}
    queue = [(t, 0) for t in trials]
    pending: dict[cf.Future[dict[str, Any]], tuple[AnyTrial, int]] = {}

    def next_ready() -> int | None:
        for i, (t, _) in enumerate(queue):
            if refs.get(t.key) not in unfinished:
                return i
        return None

    try:
        while queue or pending:
            while queue and len(pending) < 2 * workers:
                i = next_ready()
                if i is None:
                    break  # every queued trial waits for a reference in flight
                trial, attempt = queue.pop(i)
                ref_key = refs.get(trial.key)
                given = known.get(ref_key) if ref_key is not None else None
                pending[pool.submit(_pooled_trial, trial, given)] = (trial, attempt)
            done, _ = cf.wait(pending, return_when=cf.FIRST_COMPLETED)
            broken = False
            for fut in done:
                trial, attempt = pending.pop(fut)
                try:
                    row = fut.result()
                except cf.process.BrokenProcessPool as exc:
                    broken = True
                    if attempt < retries:
                        queue.insert(0, (trial, attempt + 1))
                    else:
                        unfinished.discard(trial.key)
                        yield trial, None, f"worker process died ({exc})"
                    continue
                except Exception as exc:
                    unfinished.discard(trial.key)
                    yield trial, None, f"{type(exc).__name__}: {exc}"
                    continue
                unfinished.discard(trial.key)
                ref = reference_of(row)
                if ref is not None:
                    known[trial.key] = ref
                yield trial, row, None
            if broken:
                log.warning("a worker process died; retrying its trials on a fresh pool")
                for fut, (trial, attempt) in list(pending.items()):
                    fut.cancel()
                    queue.insert(0, (trial, attempt + (0 if fut.cancelled() else 1)))
                pending.clear()
                pool.shutdown(wait=False, cancel_futures=True)
                pool = new_pool()
    finally:
        for fut in pending:
            fut.cancel()
        pool.shutdown(wait=False, cancel_futures=True)


class SchedulerError(CoalformError):
    """The Dask scheduler cannot be reached."""


def _connect(address: str, timeout: float = 10.0) -> Any:
    """A ``distributed.Client`` for ``address`` (:class:`SchedulerError` when unreachable)."""
    try:
        from distributed import Client
    except ImportError as exc:  # pragma: no cover - a dependency
        raise SchedulerError(f"--scheduler needs dask.distributed: {exc}") from exc
    try:
        return Client(address, timeout=timeout)
    except (OSError, TimeoutError, ValueError) as exc:
        raise SchedulerError(f"cannot reach the Dask scheduler at {address}: {exc}") from exc


def _dask(
    client: Any, trials: list[AnyTrial], retries: int, known: dict[str, Reference]
) -> Generator[_Finished, None, None]:
    """Submit every trial through ``client``; yield results as they complete; close it.

    All at once: a crash trial gets its reference's rounds when that trial was recorded
    before this run (``known``), else its worker makes the run (once per worker process)."""
    from distributed import as_completed

    refs = _reference_keys(trials)
    try:
        futures = {
            client.submit(
                _pooled_trial,
                t,
                known.get(refs[t.key]) if t.key in refs else None,
                key=f"coalform-trial-{t.spec_hash}",
                pure=False,
                retries=retries,
            ): t
            for t in trials
        }
        for fut in as_completed(futures):
            trial = futures[fut]
            try:
                yield trial, fut.result(), None
            except Exception as exc:  # KilledWorker after the scheduler's retries, ...
                yield trial, None, f"{type(exc).__name__}: {exc}"
            fut.release()
    finally:
        client.close()


# -- the coordinator -------------------------------------------------------------------------
class _Lock:
    """An exclusive lock beside the database, released by the OS even on SIGKILL."""

    def __init__(self, db_path: Path) -> None:
        self.path = db_path.with_name(db_path.name + ".lock")
        try:
            self.fh = open(self.path, "w")  # held for the whole run
        except OSError as exc:
            raise StoreError(
                f"{db_path}: cannot create the lock file {self.path}: {exc.strerror or exc}"
            ) from None
        try:
            fcntl.flock(self.fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError as exc:
            self.fh.close()
            raise StoreError(f"{db_path}: another coalform run is writing to it") from exc
        _LOCK_FDS.add(self.fh.fileno())

    def release(self) -> None:
        _LOCK_FDS.discard(self.fh.fileno())
        fcntl.flock(self.fh, fcntl.LOCK_UN)
        self.fh.close()


def check_database(db_path: Path, grid: Grid, trials: Sequence[AnyTrial]) -> None:
    """Refuse, with :class:`StoreError`, a results database ``grid`` cannot run on, before
    anything is written: no lock file beside it, no switch to WAL, no table created.

    The directory must exist and be writable (the lock file and SQLite's ``-wal`` live there);
    an existing non-empty file must be a coalform results database of this coalform's schema
    or older whose plan the grid contains (:meth:`ResultStore.refuse_mismatch`), checked
    through a read-only connection. A missing or empty file is a new database.
    """
    folder = db_path.absolute().parent
    if not folder.is_dir():
        why = "does not exist" if not folder.exists() else "is not a directory"
        raise StoreError(f"{db_path}: cannot create the results database: {folder} {why}")
    try:
        st = os.stat(db_path)
    except FileNotFoundError:
        st = None
    except OSError as exc:
        raise StoreError(f"{db_path}: cannot use the results database: {exc.strerror}") from None
    if not os.access(folder, os.W_OK | os.X_OK):
        raise StoreError(
            f"{db_path}: the directory {folder} is not writable (the runner keeps a lock file "
            "and SQLite its log beside the database)"
        )
    if st is None or (stat.S_ISREG(st.st_mode) and st.st_size == 0):
        return
    if stat.S_ISREG(st.st_mode) and not os.access(db_path, os.R_OK | os.W_OK):
        raise StoreError(f"{db_path}: cannot write to the results database: permission denied")
    with ResultStore.open_readonly(db_path) as store:  # a foreign or newer file: StoreError
        store.refuse_mismatch(grid, trials)


def run_experiment(
    grid: Grid,
    db_path: str | Path,
    *,
    workers: int | None = None,
    scheduler: str | None = None,
    progress: bool = True,
    retries: int = 2,
    on_result: Callable[[dict[str, Any]], None] | None = None,
) -> RunSummary:
    """Run every unrecorded trial of ``grid`` and record the rows in ``db_path``.

    Parameters
    ----------
    grid
        From :func:`coalform.experiments.grid_toml.load_grid`.
    db_path
        The SQLite results file (created if missing; resumed if it holds this grid or one it
        extends, refused otherwise: :class:`~coalform.experiments.store.GridMismatchError`).
    workers
        Local worker processes (default: the number of cores); ignored with ``scheduler``.
    scheduler
        ``tcp://HOST:PORT`` of a Dask distributed scheduler to run the trials on instead.
    progress
        Show a rich progress bar (counts by algorithm and status, ETA) on stderr.
    retries
        Retries of a trial whose worker died (infrastructure failures only).
    on_result
        Called with each recorded row (in the coordinator).

    Examples
    --------
    >>> import os, tempfile
    >>> from coalform.experiments.grid_toml import load_grid
    >>> db = os.path.join(tempfile.mkdtemp(), "q.db")
    >>> g = load_grid("quick")
    >>> s = run_experiment(g, db, workers=1, progress=False)  # doctest: +SKIP
    """
    db_path = Path(db_path)
    t0 = time.perf_counter()
    trials: list[AnyTrial] = list(grid.planned())
    if workers is None:
        workers = default_workers()
    if workers < 1:
        raise ValueError("workers must be >= 1")
    check_database(db_path, grid, trials)  # before the lock file and SQLite touch anything
    version, commit = _version(), git_commit()
    client = _connect(scheduler) if scheduler else None
    try:
        lock = _Lock(db_path)
    except BaseException:
        if client is not None:
            client.close()
        raise
    try:
        store = ResultStore(db_path)
    except BaseException:
        lock.release()
        if client is not None:
            client.close()
        raise
    try:
        run_id = store.begin_run(
            grid,
            trials,
            version=version,
            commit=commit,
            machine=machine_info(),
            workers=None if scheduler else workers,
            scheduler=scheduler,
        )
        done = store.finished_keys()
        todo = [t for t in trials if t.key not in done]
        skipped = len(trials) - len(todo)
        log.info("%s: %d trials, %d done, %d to run", grid.name, len(trials), skipped, len(todo))
        known = _recorded_references(store, todo, done)
        stream = (
            _dask(client, todo, retries, known) if client else _local(todo, workers, retries, known)
        )
        statuses: Counter[str] = Counter()
        failed = 0
        display = _Progress(grid, trials, done, store) if progress else None
        state = "interrupted"
        try:
            if display is not None:
                display.start()
            for trial, row, failure in stream:
                if row is None:
                    failed += 1
                    log.error("trial %s not recorded: %s", trial.key, failure)
                    if display is not None:
                        display.failed(trial)
                    continue
                row.update(version=version, commit=commit, run_id=run_id)
                mission = isinstance(trial, MissionTrial)
                if store.record_mission(row) if mission else store.record(row):
                    statuses[row["status"]] += 1
                    if display is not None:
                        display.advance(row)
                    if on_result is not None:
                        on_result(row)
            state = "finished" if failed == 0 else "incomplete"
        finally:
            stream.close()
            if display is not None:
                display.stop()
            store.end_run(run_id, state=state, completed=sum(statuses.values()))
        return RunSummary(
            grid=grid.name,
            db=str(db_path),
            planned=len(trials),
            skipped=skipped,
            completed=sum(statuses.values()),
            failed=failed,
            by_status=dict(statuses),
            wall_s=time.perf_counter() - t0,
            workers=None if scheduler else workers,
            scheduler=scheduler,
        )
    finally:
        store.close()
        lock.release()
        if client is not None:
            client.close()


def _recorded_references(
    store: ResultStore, todo: list[AnyTrial], done: set[str]
) -> dict[str, Reference]:
    """What the recorded lossless reference trials of ``todo``'s crash trials tell them."""
    wanted = {ref for ref in _reference_keys(todo).values() if ref in done}
    if not wanted:
        return {}
    frame = store.frame()
    rows = frame[frame["key"].isin(wanted)]
    known: dict[str, Reference] = {}
    for row in rows.to_dict("records"):
        ref = reference_of({k: (None if _isna(v) else v) for k, v in row.items()})
        if ref is not None:
            known[str(row["key"])] = ref
    return known


def _isna(value: Any) -> bool:
    try:
        return bool(value != value)  # NaN (pandas' missing value for numbers)
    except (TypeError, ValueError):
        return False


class _Progress:
    """A rich live display: a bar with ETA and a table of counts by algorithm and status."""

    def __init__(
        self, grid: Grid, trials: list[AnyTrial], done: set[str], store: ResultStore
    ) -> None:
        from rich.console import Console
        from rich.progress import (
            BarColumn,
            MofNCompleteColumn,
            Progress,
            TextColumn,
            TimeElapsedColumn,
            TimeRemainingColumn,
        )

        self.console = Console(stderr=True)
        self.progress = Progress(
            TextColumn(f"[bold]{grid.name}"),
            BarColumn(),
            MofNCompleteColumn(),
            TextColumn("elapsed"),
            TimeElapsedColumn(),
            TextColumn("ETA"),
            TimeRemainingColumn(),
            console=self.console,
        )
        todo = sum(t.key not in done for t in trials)  # done: the other kind's keys too
        self.task = self.progress.add_task(grid.name, total=todo)
        self.planned: Counter[str] = Counter(trial_label(t) for t in trials)
        self.counts: dict[str, Counter[str]] = {a: Counter() for a in self.planned}
        ours = {t.key for t in trials}  # this grid's recorded trials (or missions) only
        frame = store.missions() if grid.mission is not None else store.frame()
        for _, row in frame[frame["key"].isin(ours)].iterrows():
            self.counts.setdefault(_row_label(row), Counter())[row["status"]] += 1
        self.lost: Counter[str] = Counter()
        self.live: Any = None

    def _render(self) -> Any:
        from rich.console import Group
        from rich.table import Table

        statuses = sorted({s for c in self.counts.values() for s in c})
        table = Table(box=None, pad_edge=False)
        table.add_column("algorithm")
        table.add_column("done", justify="right")
        for s in statuses:
            table.add_column(s, justify="right")
        if self.lost:
            table.add_column("lost", justify="right")
        for algo in sorted(self.counts):
            c = self.counts[algo]
            cells = [algo, f"{sum(c.values())}/{self.planned.get(algo, 0)}"]
            cells += [str(c.get(s, 0)) for s in statuses]
            if self.lost:
                cells.append(str(self.lost.get(algo, 0)))
            table.add_row(*cells)
        return Group(self.progress, table)

    def start(self) -> None:
        from rich.live import Live

        self.live = Live(self._render(), console=self.console, refresh_per_second=4)
        self.live.start()

    def advance(self, row: dict[str, Any]) -> None:
        self.counts.setdefault(_row_label(row), Counter())[row["status"]] += 1
        self.progress.advance(self.task)
        if self.live is not None:
            self.live.update(self._render())

    def failed(self, trial: AnyTrial) -> None:
        self.lost[trial_label(trial)] += 1
        self.progress.advance(self.task)
        if self.live is not None:
            self.live.update(self._render())

    def stop(self) -> None:
        if self.live is not None:
            self.live.update(self._render())
            self.live.stop()
            if not self.console.is_terminal:  # rich leaves the last frame without a newline
                self.console.line()


def _row_label(row: Any) -> str:
    """A recorded row's name in the progress display (as :func:`trial_label`)."""
    strategy = row.get("strategy") if hasattr(row, "get") else None
    algorithm = str(row["algorithm"])
    return algorithm if strategy is None or strategy != strategy else f"{algorithm} ({strategy})"
