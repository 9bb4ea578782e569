"""``service-flow``: coalform's own distributed coalition formation, by push-relabel among the
service agents, with tasks bidding their utility only when a service is short.

Mechanism (design note: ``docs/service-flow.md``, one module per heading). Robots register with
one of their own services (:mod:`.registration`); the service agents then move robot
registrations among themselves, downhill along *heights*, by the push-relabel method on the
small graph of services (:mod:`.flow`), until every service holds exactly its demand ``D_s``.
Robots of one service are interchangeable, so each service agent then fills its tasks' slots in
any order and tells every robot its task (:mod:`.finish`). On the paper's achievable missions
this is a perfect matching of robots to slots, so every task is complete and the utility is
optimal. Where the demand cannot be met, the leader service chooses the tasks to staff from the
services' census, or the short services drop their cheapest tasks (:mod:`.selection`).

On an unreliable deployment (``recovery=retransmit``, the default) the same phases run over
the reliable layer :mod:`coalform.network.reliable`, and :mod:`.repair` adds failure detection,
the repair of silent robots' slots and the re-hosting of silent service agents; the drivers
(:mod:`.drivers`) order the phases. Message types: :mod:`.messages`; parameters: :mod:`.params`.
"""

from coalform.algorithms.service_flow.drivers import ServiceFlow

# also importable from here, outside the plugin surface: the message catalogue and its encoding
from coalform.algorithms.service_flow.messages import MASK_BITS as MASK_BITS
from coalform.algorithms.service_flow.messages import decode as _decode  # noqa: F401
from coalform.algorithms.service_flow.messages import encode as _encode  # noqa: F401
from coalform.algorithms.service_flow.messages import message_types as message_types
from coalform.algorithms.service_flow.params import ServiceFlowParams

__all__ = ["ServiceFlow", "ServiceFlowParams"]
