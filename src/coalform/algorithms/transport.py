"""How an algorithm's messages travel: the named policy ``transport = raw | reliable`` of the
paper's algorithms (``grape``, ``grape-paper``, ``rachna``, ``rachna-dt``, ``sda-sco``,
``sda-m``).

``raw`` (default)
    the published protocol on the bare channel: a lost message is missing, a late one arrives
    late; the algorithm's own ``recovery`` rules are all it has.
``reliable``
    the same protocol over the network's reliable-delivery layer
    (:mod:`coalform.network.reliable`): acknowledgements, adaptive retransmission, duplicate
    suppression, custody on multi-hop networks, repeated broadcasts. The protocol's code is
    the same; only the object it posts and receives through changes.

The experiment grid's ``transport`` key (:mod:`coalform.experiments.grid_toml`) runs each such
algorithm under both, as ``<label>`` and ``<label>+reliable``.
"""

from __future__ import annotations

from typing import Literal, get_args

__all__ = ["TRANSPORTS", "Transport", "check_transport"]

Transport = Literal["raw", "reliable"]
"""The transports of the paper's algorithms (see the module docstring)."""
TRANSPORTS: tuple[str, ...] = get_args(Transport)

DOC = (
    "raw (default): the published protocol on the bare channel; reliable: the same messages "
    "over the network's reliable-delivery layer (acknowledged, retransmitted, deduplicated; "
    "custody on multi-hop networks), so a lost message only delays"
)
"""The parameter's documentation line (``metadata={"doc": DOC}``)."""


def check_transport(transport: str) -> None:
    """Raise :class:`ValueError` unless ``transport`` is one of :data:`TRANSPORTS`.

    Examples
    --------
    >>> check_transport("reliable")
    >>> check_transport("tcp")
    Traceback (most recent call last):
    ...
    ValueError: transport must be one of raw, reliable, got 'tcp'
    """
    if transport not in TRANSPORTS:
        raise ValueError(f"transport must be one of {', '.join(TRANSPORTS)}, got {transport!r}")
