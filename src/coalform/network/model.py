"""The imperfect network of one run: channel, failures and mobility, with their random state.

A :class:`Network` is built by the harness (:func:`coalform.solve`) from specs and the run's
generators and handed to the :class:`~coalform.network.engine.Engine`, which consults it on
every transmission and at every round's end. The harness keeps its own reference to read what
happened (:meth:`Network.down_at`, :meth:`Network.failed_robots`); the engine exposes none of
it to algorithms, which must detect failures by silence and timeouts.

Routing: messages travel over the *routing topology*, the current links (moving robots: the
geometric links of the current positions) among the robots that are up; a down robot relays
nothing. A unicast with no route when it is transmitted is lost (counted, never sent); a
broadcast reaches the receivers in its sender's connected component (``all``) or among its
neighbours (``neighbours``) that are up when it is delivered.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from coalform.errors import InvalidParameterError
from coalform.network.channel import ChannelSpec, GilbertElliott
from coalform.network.failures import FailureSchedule
from coalform.network.mobility import MobilitySpec, Waypoint
from coalform.network.topology import Topology, geometric_adjacency

if TYPE_CHECKING:
    import scipy.sparse as sp

__all__ = ["Custody", "Network", "NetworkEpoch"]

_I64 = np.int64


@dataclass(frozen=True, eq=False)
class NetworkEpoch:
    """The network as it was when some messages were transmitted: the routing topology and
    which robots were down. :attr:`labels` (every node's connected-component label, ``-1``: the
    robot was down) is computed on first use: only broadcasts need it."""

    topology: Topology
    down: NDArray[np.bool_]

    @cached_property
    def labels(self) -> NDArray[np.int64]:
        """Every node's connected-component label in :attr:`topology` (``-1``: down)."""
        if self.topology.complete:
            return np.where(self.down, -1, 0).astype(_I64)
        labels = self.topology.components()
        return np.where(self.down, -1, labels).astype(_I64) if self.down.any() else labels


@dataclass(frozen=True, eq=False)
class Custody:
    """What unicasts relayed with custody transfer did (:meth:`Network.custody_unicast`), per
    message: ``lost``; ``data`` transmissions of the message (every attempt at every hop it
    reached); ``acks`` hop acknowledgements transmitted; ``first`` the sender's own attempts
    (the first hop's); ``last`` the acknowledgements the destination transmitted (the last
    hop's; 0 when the message was lost before it). For the radio model the message's latency
    is ``data + acks`` transmissions (every attempt and every acknowledgement, one after
    another along the route)."""

    lost: NDArray[np.bool_]
    data: NDArray[np.int64]
    acks: NDArray[np.int64]
    first: NDArray[np.int64]
    last: NDArray[np.int64]


class _Links:
    """The geometric links of one round's positions, found on first use (one k-d tree pair
    search) and shared by the physical and the routing topology of that round."""

    def __init__(self, positions: NDArray[np.float64], radius: float) -> None:
        self.positions = positions
        self.radius = radius

    @cached_property
    def full(self) -> sp.csr_array:
        """All the links."""
        return geometric_adjacency(self.positions, self.radius)

    def adjacency(self, up: NDArray[np.bool_] | None = None) -> sp.csr_array:
        """The links (among the nodes ``up`` only, when given): the same canonical CSR
        whether masked from :attr:`full` (when built already) or searched among the nodes up
        only."""
        if up is None:
            return self.full
        if "full" in self.__dict__:
            return _links_among_up(self.full, up)
        return geometric_adjacency(self.positions, self.radius, up)


def _links_among_up(adjacency: sp.csr_array, up: NDArray[np.bool_]) -> sp.csr_array:
    """``adjacency`` without the links of the nodes not ``up`` (their rows left empty), in the
    same entry order.

    Examples
    --------
    >>> import scipy.sparse as sp
    >>> ring = sp.csr_array(np.array([[0, 1, 1], [1, 0, 1], [1, 1, 0]], dtype=np.int8))
    >>> _links_among_up(ring, np.array([True, False, True])).toarray().tolist()
    [[0, 0, 1], [0, 0, 0], [1, 0, 0]]
    """
    import scipy.sparse as sp

    indptr = adjacency.indptr
    keep = np.repeat(up, np.diff(indptr)) & up[adjacency.indices.astype(np.intp)]
    at = np.flatnonzero(keep)  # (intp indices gather faster than int32 ones or a mask)
    return sp.csr_array(
        (
            adjacency.data[at],
            adjacency.indices[at],
            np.searchsorted(at, indptr).astype(indptr.dtype),  # entries kept before each row
        ),
        shape=adjacency.shape,
    )


class Network:
    """Channel, failures and mobility of one run (see the module docstring).

    Parameters
    ----------
    topology
        The static topology (for mobility: a geometric one, giving the start positions and
        the radius).
    channel
        Loss, bursts, delay and rate (default: perfect).
    failures
        Who goes down when (default: nobody).
    mobility
        Random waypoint speed (default: static).
    channel_rng, mobility_rng
        The run's ``channel`` and ``mobility`` streams (:func:`coalform.seeding`); required
        when the channel loses or delays, or when robots move.

    Examples
    --------
    >>> from coalform.network.failures import FailureSpec
    >>> sched = FailureSchedule.draw(FailureSpec(0.5, at=(1, 1)), 4, np.random.default_rng(0))
    >>> net = Network(Topology(4), failures=sched)
    >>> int(net.down.sum())
    0
    >>> net.begin(1); int(net.down.sum())
    2
    """

    def __init__(
        self,
        topology: Topology,
        *,
        channel: ChannelSpec | None = None,
        failures: FailureSchedule | None = None,
        mobility: MobilitySpec | None = None,
        channel_rng: np.random.Generator | None = None,
        mobility_rng: np.random.Generator | None = None,
    ) -> None:
        self.n = topology.n
        self.base = topology
        self.channel = channel if channel is not None else ChannelSpec()
        self.failures = failures if failures is not None and len(failures.robots) else None
        self.mobility = mobility if mobility is not None and not mobility.static else None
        needs_rng = self.channel.loss > 0 or self.channel.delay != (0, 0)
        if needs_rng and channel_rng is None:
            raise InvalidParameterError("network: a lossy or delaying channel needs channel_rng")
        self.rng = channel_rng if channel_rng is not None else np.random.default_rng(0)
        self.burst = (
            GilbertElliott(self.n, loss=self.channel.loss, burst=self.channel.burst, rng=self.rng)
            if self.channel.burst is not None and self.channel.loss > 0
            else None
        )
        self.walk: Waypoint | None = None
        if self.mobility is not None:
            if topology.positions is None or topology.radius is None:
                raise InvalidParameterError(
                    f"mobility {self.mobility} needs a geometric topology (geometric:R), got"
                    f" {topology.spec!r}"
                )
            if mobility_rng is None:
                raise InvalidParameterError("network: mobility needs mobility_rng")
            self.walk = Waypoint(topology.positions, speed=self.mobility.speed, rng=mobility_rng)
        self.round = 0
        self.down = np.zeros(self.n, dtype=bool)
        self._physical: Topology = topology
        self._physical_round = 0
        self._links: _Links | None = None
        self._epoch: NetworkEpoch | None = None
        self.credit: NDArray[np.float64] | None = (
            np.full(self.n, float(self.channel.rate)) if self.channel.rate is not None else None
        )
        self.begin(0)

    # ------------------------------------------------------------------ the round clock
    @property
    def down(self) -> NDArray[np.bool_]:
        """Which robots are down this round."""
        return self._down

    @down.setter
    def down(self, value: NDArray[np.bool_]) -> None:
        self._down = value
        self.any_down = bool(value.any())  # (the engine skips its down checks without one)

    @property
    def degrades(self) -> bool:
        """True when some robot can be down or a partition can appear (broadcasts then need
        to know who could hear them)."""
        return self.failures is not None or self.walk is not None

    def begin(self, round: int) -> None:
        """Start ``round`` (``>=`` the current one): robots move, radio states step and credit
        grows once per round passed; failures take effect."""
        if round < self.round:
            raise ValueError(f"network: round {round} is before the current {self.round}")
        for _ in range(round - self.round):
            if self.walk is not None:
                self.walk.step()
                self._epoch = None
            if self.burst is not None:
                self.burst.step()
            if self.credit is not None and self.channel.rate is not None:
                rate = float(self.channel.rate)
                self.credit = np.minimum(self.credit + rate, rate)
        self.round = round
        if self.failures is not None:
            new = self.failures.down(round, self.n)
            if not np.array_equal(new, self.down):
                self.down = new
                self._epoch = None

    # ------------------------------------------------------------------ topology now
    def physical(self) -> Topology:
        """The links of the current round (with moving robots: the geometric links of the
        current positions, computed only if something asks for them this round)."""
        if self.walk is not None and self._physical_round != self.round:
            radius = self.base.radius
            assert radius is not None
            links = self._links = _Links(self.walk.positions.copy(), radius)
            self._physical = Topology.deferred(
                self.n,
                links.adjacency,
                f"{self.base.spec}@{self.round}",
                positions=links.positions,
                radius=radius,
            )
            self._physical_round = self.round
        return self._physical

    def epoch(self) -> NetworkEpoch:
        """The routing topology of the current round (links among up robots), built on first
        use in a round; its links and component labels are computed when first needed."""
        if self._epoch is None:
            phys = self.physical()
            down = self.down
            if not down.any() or phys.complete:
                route = phys
            else:
                links = self._links if self.walk is not None else None

                def build() -> sp.csr_array:
                    if links is not None:  # moving robots: straight from this round's pairs
                        return links.adjacency(~down)
                    return _links_among_up(phys.adjacency, ~down)

                route = Topology.deferred(
                    self.n,
                    build,
                    f"{phys.spec}-down{int(down.sum())}",
                    positions=phys.positions,
                    radius=phys.radius,
                )
            self._epoch = NetworkEpoch(route, down)
        return self._epoch

    def routing(self) -> Topology:
        """The current routing topology (see :meth:`epoch`)."""
        return self.epoch().topology

    # ------------------------------------------------------------------ the channel
    def lose_unicast(
        self, src_node: NDArray[np.int64], hops: NDArray[np.int64]
    ) -> tuple[NDArray[np.bool_], NDArray[np.int64]]:
        """``(lost, transmissions)`` of unicasts routed over ``hops`` (``>= 0``) radio hops."""
        k = len(hops)
        tx = np.maximum(hops, 1)
        p = self.channel.loss
        if p == 0 or k == 0:
            return np.zeros(k, dtype=bool), tx
        radio = hops >= 1
        if self.burst is not None:
            first = self.burst.bad[src_node]
        else:
            first = self.rng.random(k) < p
        # relay hops 2..h: the first lost one is hop 1 + Geometric(p)
        fail_at = np.where(first, 1, 1 + self.rng.geometric(p, size=k))
        lost = radio & (fail_at <= hops)
        tx = np.where(lost, fail_at, tx)
        return lost, tx.astype(_I64)

    def custody_unicast(
        self, src_node: NDArray[np.int64], hops: NDArray[np.int64], retries: int
    ) -> Custody:
        """Unicasts relayed hop by hop with custody transfer (see :class:`Custody`): at every
        radio hop the holder sends the message until the next robot acknowledges it, at most
        ``retries + 1`` times; the next robot relays the first copy it gets and acknowledges
        every copy. A message is lost at the first hop where no copy got through.

        Per hop, with data loss ``p_d`` and acknowledgement loss ``p`` per transmission, an
        attempt succeeds outright (data and acknowledgement) with ``q = (1 - p_d)(1 - p)``: the
        attempts are ``min(T, retries + 1)`` with ``T ~ Geometric(q)``, and each earlier,
        failed attempt delivered a copy whose acknowledgement was lost with probability
        ``(1 - p_d) p / (1 - q)`` (those copies are acknowledged too, and they carry the
        message on even when the holder gives up). With bursts (``burst=L``) the first hop's
        data is lost in every attempt exactly when the sender's radio is bad (the bad state
        lasts the round); relay hops and acknowledgements stay independent with ``p``.
        """
        h = np.asarray(hops, dtype=_I64)
        k = len(h)
        data = np.maximum(h, 1).astype(_I64)
        out = Custody(
            np.zeros(k, dtype=bool), data, h.copy(), np.ones(k, _I64), (h >= 1).astype(_I64)
        )
        p = self.channel.loss
        radio = np.flatnonzero(h >= 1)
        if p == 0 or not len(radio):
            return out
        hr = h[radio]
        n_try = retries + 1
        msg = np.repeat(radio, hr)  # one entry per (message, hop)
        starts = np.concatenate([[0], np.cumsum(hr)[:-1]]).astype(_I64)
        hop = np.arange(len(msg), dtype=_I64) - np.repeat(starts, hr)
        p_data = np.full(len(msg), p)
        if self.burst is not None:
            first = np.flatnonzero(hop == 0)
            p_data[first] = np.where(self.burst.bad[src_node[msg[first]]], 1.0, 0.0)
        q = (1.0 - p_data) * (1.0 - p)
        t = np.full(len(msg), n_try + 1, dtype=_I64)
        can = q > 0
        t[can] = self.rng.geometric(q[can])
        acked = t <= n_try
        tries = np.minimum(t, n_try)
        failed = np.where(acked, t - 1, n_try)  # attempts without an acknowledgement
        r = np.where(q < 1.0, (1.0 - p_data) * p / np.where(q < 1.0, 1.0 - q, 1.0), 0.0)
        r = np.clip(r, 0.0, 1.0)  # (1 - q) rounds: with p_d = 0, r is 1 up to an ulp
        late = self.rng.binomial(failed, r)  # ... that delivered a copy anyway
        through = acked | (late > 0)
        never = np.iinfo(_I64).max
        stop = np.minimum.reduceat(np.where(through, never, hop), starts)
        counted = hop <= np.repeat(stop, hr)
        out.lost[radio] = stop != never
        out.data[radio] = np.add.reduceat(np.where(counted, tries, 0), starts)
        out.acks[radio] = np.add.reduceat(np.where(counted, late + acked, 0), starts)
        out.first[radio] = tries[starts]
        ends = starts + hr - 1
        out.last[radio] = np.where(counted[ends], late[ends] + acked[ends], 0)
        return out

    def lose_broadcast(self, src_node: NDArray[np.int64]) -> NDArray[np.bool_]:
        """Which broadcasts are lost (their sender's one transmission)."""
        k = len(src_node)
        if self.channel.loss == 0 or k == 0:
            return np.zeros(k, dtype=bool)
        if self.burst is not None:
            return self.burst.bad[src_node].copy()
        return self.rng.random(k) < self.channel.loss

    def delays(self, k: int) -> NDArray[np.int64]:
        """Rounds of delay of ``k`` delivered messages (uniform in ``[A, B]``)."""
        a, b = self.channel.delay
        if b == 0:
            return np.zeros(k, dtype=_I64)
        return self.rng.integers(a, b + 1, size=k).astype(_I64)

    # ------------------------------------------------------------------ for the harness
    def down_at(self, round: int) -> NDArray[np.bool_]:
        """Which robots are down during ``round`` (harness only: algorithms must not ask)."""
        if self.failures is None:
            return np.zeros(self.n, dtype=bool)
        return self.failures.down(round, self.n)

    def failed_robots(self, rounds: int) -> NDArray[np.int64]:
        """Robot positions down in the last round of a run of ``rounds`` rounds (round 0 for
        a run that delivered nothing): the robots the allocation may not use."""
        return np.flatnonzero(self.down_at(max(rounds - 1, 0))).astype(_I64)
