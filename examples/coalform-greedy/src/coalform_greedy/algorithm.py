"""``greedy-claim``: robots claim a place in the task they rank first; task agents accept claims
up to what they still need; at the end, incomplete tasks release their robots.

A deliberately small, complete coalform algorithm (the worked example of
``docs/adding-an-algorithm.md``), not a competitive one: it never reconsiders a place once
taken, so it can strand robots in tasks that stay incomplete.

Agents: one task agent per task and the robots (no service agents). Rounds:

1. every task agent broadcasts what it still needs (one record per service it needs, with
   the number of robots) and its value, utility per required robot;
2. every idle robot, from the needs it heard, picks a task that still needs one of its
   services, ranked by ``order``, and claims one place there with the lowest such service;
3. every task agent accepts, per service, the claims up to its remaining need (lowest robot
   index first), replies to every claimant, and broadcasts its needs again if they changed;
   then back to 2.

The run ends at quiescence, a round in which no robot claims, or before the round cap
``max_rounds`` (engine rounds). Then every incomplete task releases its robots, so only
complete tasks keep robots.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from coalform.algorithms import (
    UNASSIGNED,
    AgentKind,
    Algorithm,
    Allocation,
    Batch,
    Engine,
    Inbox,
    Params,
    Problem,
    RunResult,
    RunState,
    message_type,
    param,
    rank_within_runs,
)

__all__ = ["GreedyClaim", "GreedyClaimParams"]

_R, _T = AgentKind.ROBOT, AgentKind.TASK
_I64 = np.int64

NEEDS = message_type(
    "greedy.needs",
    _T,
    _R,
    fields={"value": "float"},
    items={"service": "int", "count": "int"},
    doc="Task agent -> every robot: the robots it still needs, per service, and its value.",
)
CLAIM = message_type(
    "greedy.claim",
    _R,
    _T,
    fields={"service": "int"},
    doc="Robot -> task agent: I take one place, with this service.",
)
REPLY = message_type(
    "greedy.reply",
    _T,
    _R,
    fields={"accepted": "bool"},
    doc="Task agent -> claimant: your claim is accepted (or not).",
)
RELEASE = message_type(
    "greedy.release", _T, _R, doc="Incomplete task agent -> its robots, at the end: you are free."
)


@dataclass(frozen=True)
class GreedyClaimParams(Params):
    """Parameters of ``greedy-claim``: bounds and docs are declared, the template checks them."""

    order: Literal["value", "index"] = param(
        "value",
        doc="how a robot ranks the tasks it can help: 'value' highest utility per required "
        "robot first (ties at random), 'index' lowest task index first",
    )
    max_rounds: int = param(
        10_000, ge=2, doc="round cap (engine rounds); reaching it sets round_cap_hit"
    )


class _GreedyClaimRun(RunState[GreedyClaimParams]):
    """One run: task arrays ``t_`` (indexed by task), robot arrays ``r_`` (indexed by robot).

    ``t_roster[i]`` is the task whose roster holds robot ``i`` (entry ``i`` is only written by
    that task's agent). Every robot hears every ``needs`` broadcast, so ``r_need`` and
    ``r_value``, one copy, stand for what each robot heard.
    """

    def __init__(
        self,
        problem: Problem,
        params: GreedyClaimParams,
        *,
        engine: Engine,
        rng: np.random.Generator,
    ) -> None:
        super().__init__(problem, params, engine=engine, rng=rng)
        p = problem
        n, m, S = p.n_robots, p.n_tasks, p.service_types
        self.t_need = np.array(p.requirements, dtype=_I64)  # (m, S), still needed
        self.t_value = np.asarray(p.utilities, dtype=float) / np.maximum(p.task_sizes, 1)
        self.t_roster = np.full(n, UNASSIGNED, dtype=_I64)
        self.r_caps = np.asarray(p.capability)
        self.r_need = np.zeros((m, S), dtype=_I64)
        self.r_value = np.zeros(m)
        self.r_task = np.full(n, UNASSIGNED, dtype=_I64)
        self.r_service = np.full(n, UNASSIGNED, dtype=_I64)
        self.r_claim = np.full((n, 2), UNASSIGNED, dtype=_I64)  # pending (task, service)
        self.claims = 0
        self.claim_rounds = 0

    # -- task agents -------------------------------------------------------------------------
    def _announce(self, tasks: np.ndarray) -> None:
        """Tasks ``tasks`` broadcast their open needs."""
        need = self.t_need[tasks]
        rows, services = np.nonzero(need > 0)  # grouped by task, row-major
        self.engine.broadcast(
            NEEDS,
            tasks,
            scope="all",
            fields={"value": self.t_value[tasks]},
            items={"service": services, "count": need[rows, services]},
            counts=(need > 0).sum(axis=1),
        )

    def _accept(self, claims: Batch) -> None:
        """Accept claims per (task, service) up to the need, lowest robot first; reply."""
        m, S = self.problem.n_tasks, self.problem.service_types
        with self.engine.compute(_T, work=np.bincount(claims.dst, minlength=m)):
            task, robot, svc = claims.dst, claims.src, claims.fields["service"].astype(_I64)
            order = np.lexsort((robot, svc, task))
            key = (task * S + svc)[order]
            accepted = np.zeros(len(claims), dtype=bool)
            accepted[order] = rank_within_runs(key) < self.t_need[task[order], svc[order]]
            np.subtract.at(self.t_need, (task[accepted], svc[accepted]), 1)
            self.t_roster[robot[accepted]] = task[accepted]
            changed = np.unique(task[accepted])
        self.engine.send(REPLY, task, robot, fields={"accepted": accepted})
        self._announce(changed)

    def _release(self) -> None:
        """Every incomplete task frees its robots."""
        with self.engine.compute(_T):
            complete = np.asarray(~(self.t_need > 0).any(axis=1), dtype=bool)
            held = np.flatnonzero(self.t_roster >= 0)
            freed = held[~complete[self.t_roster[held]]]
        self.engine.send(RELEASE, self.t_roster[freed], freed)

    # -- robots ------------------------------------------------------------------------------
    def _hear(self, inbox: Inbox) -> None:
        with self.engine.compute(_R):
            needs = inbox.get(NEEDS)
            if len(needs):
                self.r_need[needs.src] = 0
                rec_task = needs.src[needs.item_message()]
                self.r_need[rec_task, needs.items["service"]] = needs.items["count"]
                self.r_value[needs.src] = needs.fields["value"]
            replies = inbox.get(REPLY)
            won = replies.dst[replies.fields["accepted"].astype(bool)]
            self.r_task[won], self.r_service[won] = self.r_claim[won, 0], self.r_claim[won, 1]
            self.r_claim[replies.dst] = UNASSIGNED
            freed = inbox.get(RELEASE).dst
            self.r_task[freed] = self.r_service[freed] = UNASSIGNED

    def _choose(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(robots, tasks, services)`` of the claims the idle robots would make."""
        m = self.problem.n_tasks
        with self.engine.compute(_R):
            idle = np.flatnonzero(self.r_task == UNASSIGNED)
            open_ = self.r_need > 0  # (m, S)
            can = (self.r_caps[idle].astype(_I64) @ open_.T.astype(_I64)) > 0  # (k, m)
            rank = self.r_value if self.params.order == "value" else -np.arange(m, dtype=float)
            score = np.where(can, rank[None, :], -np.inf)
            best = score.max(axis=1, initial=-np.inf)
            tie = self.rng.random(score.shape)
            pick = np.argmax(np.where(can & (score == best[:, None]), tie, -1.0), axis=1)
            claiming = np.isfinite(best)
            robots, tasks = idle[claiming], pick[claiming]
            services = np.argmax(self.r_caps[robots] & open_[tasks], axis=1)
        return robots, tasks.astype(_I64), services.astype(_I64)

    # -- the run -----------------------------------------------------------------------------
    def run(self) -> RunResult:
        eng, cap = self.engine, self.params.max_rounds
        self._announce(np.arange(self.problem.n_tasks, dtype=_I64))
        inbox = eng.deliver()
        cap_hit = False
        while True:
            self._hear(inbox)
            robots, tasks, services = self._choose()
            if not len(robots):
                break  # quiescence: nobody claims any more
            if eng.round + 3 > cap:  # claim, reply and the final release need 3 rounds
                cap_hit = True
                break
            self.r_claim[robots, 0], self.r_claim[robots, 1] = tasks, services
            eng.send(CLAIM, robots, tasks, fields={"service": services})
            self.claims += len(robots)
            self.claim_rounds += 1
            self._accept(eng.deliver().get(CLAIM))
            inbox = eng.deliver()
        self._release()
        self._hear(eng.deliver())
        complete = int((~(self.t_need > 0).any(axis=1)).sum())
        return RunResult(
            Allocation(self.r_task.copy(), self.r_service.copy()),
            round_cap_hit=cap_hit,
            message=f"round cap {cap} reached" if cap_hit else "",
            extras={
                "claims": self.claims,
                "claim_rounds": self.claim_rounds,
                "complete_tasks": complete,
            },
        )


class GreedyClaim(Algorithm[GreedyClaimParams]):
    """Robots claim places greedily; incomplete tasks release their robots at the end.

    ``RunResult.extras``: ``claims`` (claims sent), ``claim_rounds`` (rounds with claims) and
    ``complete_tasks``.

    Examples
    --------
    >>> from coalform import generate, solve
    >>> out = solve(generate(20, 50, 2, 1, seed=1), GreedyClaim(), seed=2)
    >>> out.status.value, out.success, out.extras["complete_tasks"] == out.tasks_complete
    ('ok', True, True)
    """

    name = "greedy-claim"
    summary = "robots claim places greedily by value; incomplete tasks release (worked example)"
    source = "coalform (example plugin)"
    applies_to = "any services-model problem"
    Params = GreedyClaimParams
    State = _GreedyClaimRun
