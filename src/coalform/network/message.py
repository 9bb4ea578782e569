"""Typed messages and the one wire-size model used for every message of every algorithm.

Size model (bytes), deterministic and documented; nothing uses ``sys.getsizeof``:

* header: :data:`HEADER_BYTES` = 12 (message type, sender id, receiver id: three 4-byte ints);
* ``int`` field (ids, counts, evolution numbers): :data:`INT_BYTES` = 4;
* ``float`` field (prices, salaries, utilities, time stamps): :data:`FLOAT_BYTES` = 8;
* ``bool`` field: :data:`BOOL_BYTES` = 1;
* a message that carries a list of records adds :data:`LENGTH_BYTES` = 4 (the list length) and,
  per record, the sum of its fields' sizes.

So ``size = HEADER + sum(fixed fields) + [LENGTH + items * sum(item fields)]``.
"""

from __future__ import annotations

import enum
from collections.abc import Mapping
from dataclasses import dataclass, field
from functools import cached_property
from typing import Literal

__all__ = [
    "BOOL_BYTES",
    "FLOAT_BYTES",
    "HEADER_BYTES",
    "INT_BYTES",
    "LENGTH_BYTES",
    "AgentKind",
    "Field",
    "MessageType",
    "message_type",
]

HEADER_BYTES = 12
INT_BYTES = 4
FLOAT_BYTES = 8
BOOL_BYTES = 1
LENGTH_BYTES = 4

FieldKind = Literal["int", "float", "bool"]
_SIZES: Mapping[str, int] = {"int": INT_BYTES, "float": FLOAT_BYTES, "bool": BOOL_BYTES}


class AgentKind(enum.StrEnum):
    """The kinds of agent that exchange messages."""

    ROBOT = "robot"
    TASK = "task"
    SERVICE = "service"


@dataclass(frozen=True, slots=True)
class Field:
    """One field of a message: a name and a wire kind (``int``, ``float`` or ``bool``)."""

    name: str
    kind: FieldKind

    @property
    def size(self) -> int:
        """Bytes on the wire."""
        return _SIZES[self.kind]


@dataclass(frozen=True)
class MessageType:
    """A message type: who sends it to whom, its fixed fields and its repeated record fields.

    Examples
    --------
    >>> bid = message_type("bid", AgentKind.TASK, AgentKind.SERVICE,
    ...                    fields={"price": "float"}, items={"robot": "int"})
    >>> bid.size(0), bid.size(3)
    (24, 36)
    """

    name: str
    sender: AgentKind
    receiver: AgentKind
    fields: tuple[Field, ...] = ()
    items: tuple[Field, ...] = ()
    doc: str = field(default="", compare=False)

    def __post_init__(self) -> None:
        names = [f.name for f in (*self.fields, *self.items)]
        if len(set(names)) != len(names):
            raise ValueError(f"message type {self.name!r}: duplicate field names {names}")
        for f in (*self.fields, *self.items):
            if f.kind not in _SIZES:
                raise ValueError(f"message type {self.name!r}: unknown field kind {f.kind!r}")

    @cached_property
    def field_names(self) -> frozenset[str]:
        """The names of the fixed fields."""
        return frozenset(f.name for f in self.fields)

    @cached_property
    def item_names(self) -> frozenset[str]:
        """The names of the record fields."""
        return frozenset(f.name for f in self.items)

    @cached_property
    def fixed_size(self) -> int:
        """Bytes of a message with no records (header, fixed fields, list length if any)."""
        size = HEADER_BYTES + sum(f.size for f in self.fields)
        return size + (LENGTH_BYTES if self.items else 0)

    @cached_property
    def item_size(self) -> int:
        """Bytes per record (0 when the type carries no list)."""
        return sum(f.size for f in self.items)

    def size(self, n_items: int = 0) -> int:
        """Bytes of one message carrying ``n_items`` records."""
        return self.fixed_size + n_items * self.item_size


def message_type(
    name: str,
    sender: AgentKind,
    receiver: AgentKind,
    *,
    fields: Mapping[str, FieldKind] | None = None,
    items: Mapping[str, FieldKind] | None = None,
    doc: str = "",
) -> MessageType:
    """Declare a message type from ``{name: kind}`` mappings (order is kept)."""
    return MessageType(
        name,
        sender,
        receiver,
        tuple(Field(k, v) for k, v in (fields or {}).items()),
        tuple(Field(k, v) for k, v in (items or {}).items()),
        doc,
    )
