"""The parameters of ``service-flow`` (``--param key=value``), validated once, and the reliable
layer's settings they give (docs/service-flow.md, "Fault tolerance")."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

from coalform.algorithms.params import Params
from coalform.network.reliable import ReliableSpec

__all__ = ["ServiceFlowParams"]

SETUP_ROUNDS = 3  # demand, open, join
FINISH_ROUNDS = 3  # assign + roster, dismiss, last delivery
PULSE_ROUNDS = 2  # relabel round, push round
DROP_ROUNDS = 5  # shortage, bid, candidate, drop, withdraw
READMIT_ROUNDS = 5  # candidate, readmit, reinstate, recall, join


@dataclass(frozen=True)
class ServiceFlowParams(Params):
    """Parameters of ``service-flow``; ``retries`` counts resends of one message (the reliable
    layer's), not the auctions' roll-call tries."""

    max_rounds: int = field(
        default=100_000,
        metadata={
            "ge": SETUP_ROUNDS + FINISH_ROUNDS,
            "doc": "safety round cap (engine rounds); at the cap the services staff what they "
            "hold, incomplete tasks release their robots, and round_cap_hit is reported",
        },
    )
    initial: Literal["demand", "uniform"] = field(
        default="demand",
        metadata={
            "doc": "a robot's first service: 'demand' draws among its services in proportion "
            "to their broadcast demand D_s; 'uniform' draws uniformly among those with D_s > 0"
        },
    )

    drop: Literal["exact", "cheapest", "cover"] = field(
        default="exact",
        metadata={
            "doc": "when the demand cannot all be met: 'exact' (default) has the leader service "
            "choose the best set of tasks its registered robots can staff (an integer program "
            "over the services' demand records and robot counts by service set); 'cheapest' "
            "drops, per phase, the one task of least utility per missing slot over all short "
            "services; 'cover' drops at every short service at once its cheapest tasks covering "
            "its shortage (fewer rounds)"
        },
    )
    select_nodes: int = field(
        default=20_000,
        metadata={
            "ge": 1,
            "doc": "drop=exact: branch-and-bound nodes the leader's integer program may explore "
            "(a deterministic budget); past it the best selection found is used",
        },
    )
    select_time: float = field(
        default=60.0,
        metadata={
            "gt": 0,
            "doc": "drop=exact: wall-clock seconds the leader's integer program may take, a "
            "safety net behind select_nodes (the only limit that depends on the machine)",
        },
    )

    readmit: bool = field(
        default=True,
        metadata={
            "doc": "after dropping, try every dropped task once more, highest utility first, "
            "with the idle robots recalled; keeps those that fit (a maximal set of tasks)"
        },
    )

    recovery: Literal["none", "timeout", "retransmit"] = field(
        default="retransmit",
        metadata={
            "doc": "fault tolerance on an unreliable deployment: 'retransmit' (default) "
            "acknowledges every message, resends it every rto rounds up to retries times, "
            "declares a silent agent failed, repairs and re-hosts (docs/service-flow.md); "
            "'timeout' the same without resending; 'none' the lossless protocol everywhere (it "
            "relies on a perfect network). On the perfect deployment (engine.reliable) every "
            "policy runs the lossless protocol"
        },
    )
    recover: Literal["partial", "epoch"] = field(
        default="partial",
        metadata={
            "doc": "recovery: what a re-hosted service agent does. 'partial' (default) rebuilds "
            "only its own state (its tasks send their demand again, the robots registered with "
            "it register again, then a repair); 'epoch' restarts every agent from the mission"
        },
    )
    rto: int = field(
        default=4,
        metadata={
            "ge": 1,
            "doc": "recovery: rounds a sender waits for an acknowledgement before resending",
        },
    )
    retries: int = field(
        default=40,
        metadata={
            "ge": 0,
            "doc": "recovery=retransmit: resends of an unacknowledged message before its "
            "receiver is declared failed",
        },
    )
    repeats: int = field(
        default=3,
        metadata={
            "ge": 1,
            "doc": "recovery: rounds in which each broadcast (open, recall) is repeated",
        },
    )
    transport: Literal["auto", "custody", "end-to-end"] = field(
        default="auto",
        metadata={
            "doc": "recovery=retransmit: how unicasts travel. 'custody' relays them hop by hop, "
            "each hop acknowledged and resent up to hop_retries times (custody transfer); "
            "'end-to-end' sends them over the route and only the receiver acknowledges; "
            "'auto' (default) is custody on a multi-hop network, end-to-end on the complete one "
            "(one hop: the two are the same there, less the hop acknowledgement)"
        },
    )
    hop_retries: int = field(
        default=3,
        metadata={
            "ge": 0,
            "doc": "transport=custody: resends per radio hop before the hop gives the message "
            "up (3: IEEE 802.15.4's macMaxFrameRetries)",
        },
    )

    def reliable_spec(self) -> ReliableSpec:
        """The reliable layer's settings for the fault-tolerant protocol: ``recovery=timeout``
        sends every message once and end to end."""
        retransmit = self.recovery == "retransmit"
        return ReliableSpec(
            rto=self.rto,
            retries=self.retries if retransmit else 0,
            repeats=self.repeats,
            transport=self.transport if retransmit else "end-to-end",
            hop_retries=self.hop_retries,
        )
