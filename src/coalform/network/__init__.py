"""The message-passing engine, its wire-size model, network topologies and the reliable-delivery
layer over the engine."""

from coalform.network.engine import (
    Batch,
    Channel,
    CommStats,
    Engine,
    Inbox,
    PerfectChannel,
    SharedItems,
)
from coalform.network.message import AgentKind, Field, MessageType, message_type
from coalform.network.reliable import ReliableSpec, ReliableTransport
from coalform.network.topology import Topology, parse_topology

__all__ = [
    "AgentKind",
    "Batch",
    "Channel",
    "CommStats",
    "Engine",
    "Field",
    "Inbox",
    "MessageType",
    "PerfectChannel",
    "ReliableSpec",
    "ReliableTransport",
    "SharedItems",
    "Topology",
    "message_type",
    "parse_topology",
]
