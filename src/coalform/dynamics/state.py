"""The state of a mission between events: which robots and tasks are present, and the standing
assignment (what every present robot is doing), kept by global index (the order robots and
tasks first appeared in) so that ids survive every change of the current problem."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from coalform.allocation import UNASSIGNED, Allocation
from coalform.dynamics.timeline import Event
from coalform.problem.model import Problem

__all__ = ["MissionState", "Snapshot"]

_I64 = np.int64


@dataclass(frozen=True, eq=False)
class Snapshot:
    """The mission's state as a static problem: ``problem`` (ids are positions) and, per
    position, the global index of the robot (``robots``) and of the task (``tasks``).
    ``problem`` is None when no robot or no task is present (nothing to form)."""

    problem: Problem | None
    robots: NDArray[np.int64]
    tasks: NDArray[np.int64]
    robot_ids: NDArray[np.int64]
    task_ids: NDArray[np.int64]


class MissionState:
    """Present robots and tasks, and the standing assignment.

    A robot-fail removes the robot (its task, now short, is unstaffed until a re-formation
    staffs it again); a task-leave frees its robots (they become idle: forced by the event, so
    no churn). A robot that joins is idle; a task that arrives is unstaffed.
    """

    def __init__(self, problem: Problem) -> None:
        self.S = problem.service_types
        self.r_id = np.asarray(problem.robot_ids, dtype=_I64).copy()
        self.r_cap = np.asarray(problem.capability, dtype=bool).copy()
        self.r_on = np.ones(len(self.r_id), dtype=bool)
        self.t_id = np.asarray(problem.task_ids, dtype=_I64).copy()
        self.t_req = np.asarray(problem.requirements, dtype=_I64).copy()
        self.t_util = np.asarray(problem.utilities, dtype=_I64).copy()
        self.t_on = np.ones(len(self.t_id), dtype=bool)
        self.r_task = np.full(len(self.r_id), UNASSIGNED, dtype=_I64)  # global task index
        self.r_svc = np.full(len(self.r_id), UNASSIGNED, dtype=_I64)
        self._robot_at = {int(r): i for i, r in enumerate(self.r_id.tolist())}
        self._task_at = {int(t): j for j, t in enumerate(self.t_id.tolist())}
        self._snap: Snapshot | None = None  # of the present state (events invalidate it)

    def apply(self, event: Event) -> None:
        """Apply one (validated) event to the state and the standing assignment."""
        self._snap = None
        if event.kind == "task-arrive":
            assert event.task is not None
            row = np.zeros((1, self.S), dtype=_I64)
            for s, c in event.task.requirements.items():
                row[0, s] = c
            self._task_at[event.ident] = len(self.t_id)
            self.t_id = np.append(self.t_id, event.ident)
            self.t_req = np.vstack([self.t_req, row])
            self.t_util = np.append(self.t_util, int(event.task.utility))
            self.t_on = np.append(self.t_on, True)
        elif event.kind == "task-leave":
            j = self._task_at[event.ident]
            self.t_on[j] = False
            freed = self.r_task == j
            self.r_task[freed] = UNASSIGNED
            self.r_svc[freed] = UNASSIGNED
        elif event.kind == "robot-fail":
            i = self._robot_at[event.ident]
            self.r_on[i] = False
            self.r_task[i] = UNASSIGNED
            self.r_svc[i] = UNASSIGNED
        else:
            assert event.robot is not None
            cap = np.zeros(self.S, dtype=bool)
            cap[sorted(event.robot.services)] = True
            known = self._robot_at.get(event.ident)
            if known is None:
                self._robot_at[event.ident] = len(self.r_id)
                self.r_id = np.append(self.r_id, event.ident)
                self.r_cap = np.vstack([self.r_cap, cap[None, :]])
                self.r_on = np.append(self.r_on, True)
                self.r_task = np.append(self.r_task, UNASSIGNED)
                self.r_svc = np.append(self.r_svc, UNASSIGNED)
            else:
                self.r_on[known] = True
                self.r_cap[known] = cap

    def index_of(self, event: Event) -> int:
        """The global index of the robot or task an (applied) event concerns."""
        if event.kind in ("task-arrive", "task-leave"):
            return self._task_at[event.ident]
        return self._robot_at[event.ident]

    def snapshot(self) -> Snapshot:
        """The present robots and tasks as a static problem (positions in global order); the
        same object until the next event, so that per-problem caches (the optimum) apply."""
        if self._snap is not None:
            return self._snap
        robots = np.flatnonzero(self.r_on).astype(_I64)
        tasks = np.flatnonzero(self.t_on).astype(_I64)
        problem = None
        if len(robots) and len(tasks):
            problem = Problem.from_arrays(
                self.r_cap[robots],
                self.t_req[tasks],
                self.t_util[tasks],
                robot_ids=self.r_id[robots],
                task_ids=self.t_id[tasks],
            )
        self._snap = Snapshot(problem, robots, tasks, self.r_id[robots], self.t_id[tasks])
        return self._snap

    def standing(self, snap: Snapshot) -> Allocation:
        """The standing assignment in the positions of ``snap`` (which must be current)."""
        pos = np.full(len(self.t_id), UNASSIGNED, dtype=_I64)
        pos[snap.tasks] = np.arange(len(snap.tasks), dtype=_I64)
        gt = self.r_task[snap.robots]
        task = np.where(gt >= 0, pos[np.maximum(gt, 0)], UNASSIGNED)
        service = np.where(task >= 0, self.r_svc[snap.robots], UNASSIGNED)
        return Allocation(task.astype(_I64), service.astype(_I64))

    def adopt(self, snap: Snapshot, allocation: Allocation) -> None:
        """Adopt an allocation computed on ``snap`` (possibly outdated): every robot of the
        snapshot still present takes its pair when its task is still present, else idles."""
        t = np.asarray(allocation.task, dtype=_I64)
        if not len(snap.tasks):
            t = np.full(len(snap.robots), UNASSIGNED, dtype=_I64)
        gt = np.where(t >= 0, snap.tasks[np.maximum(t, 0)] if len(snap.tasks) else 0, UNASSIGNED)
        ok = (gt >= 0) & self.r_on[snap.robots]
        ok &= np.where(gt >= 0, self.t_on[np.maximum(gt, 0)] if len(self.t_on) else False, False)
        present = self.r_on[snap.robots]
        robots = snap.robots[present]
        self.r_task[robots] = np.where(ok, gt, UNASSIGNED)[present]
        self.r_svc[robots] = np.where(ok, np.asarray(allocation.service, dtype=_I64), UNASSIGNED)[
            present
        ]
