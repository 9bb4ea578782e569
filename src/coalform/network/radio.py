"""The radio model that turns message counts into the time a real collective would need.

Spec grammar: ``latency=L,rate=R`` (either or both), ``L`` with a unit ``s``, ``ms`` or ``us``,
``R`` with a unit ``bps``, ``kbps`` or ``Mbps`` (bit/s; ``k`` = 1,000). Defaults: 2 ms per hop
and 250 kbit/s (an IEEE 802.15.4-class radio).

Formula (:func:`round_time`): a round lasts as long as its busiest robot needs to transmit what
it sends, plus the latency of the longest route used in it::

    t_round = max_i(8 * bytes_i / rate) + latency * max_hops
    network_time_s = sum of t_round over the run's rounds

``bytes_i`` is what robot ``i`` transmits itself in the round: the messages of every agent it
hosts that go on the air (with custody transfer, its own copies on the first hop) and the
custody acknowledgements it sends as a message's destination; relaying, and the relays'
acknowledgements, are not attributed to the relays; a message between two agents on one robot
goes on no air. ``max_hops`` is the largest number of transmissions one after another along a
route in the round: a unicast's hops (with custody transfer, every attempt and every
acknowledgement along the route, the destination's included: ``2 h`` over ``h`` hops on the
perfect network), 1 for a single-hop broadcast, and for a flood (an ``all`` broadcast on a
multi-hop network) the network's double-sweep diameter estimate. A round where nothing is
transmitted takes no time.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from coalform.errors import InvalidParameterError
from coalform.network.channel import parse_pairs

__all__ = ["RadioSpec", "parse_radio", "round_time"]

MAX_LATENCY_S = 3600.0
"""The longest per-hop latency a radio spec accepts (an hour)."""
MIN_RATE_BPS, MAX_RATE_BPS = 1.0, 1e15
"""The slowest and fastest link rate (bit/s) a radio spec accepts: beyond them a network time
overflows or underflows a float."""

_LATENCY_UNITS = {"s": 1.0, "ms": 1e-3, "us": 1e-6}
_RATE_UNITS = {"bps": 1.0, "kbps": 1e3, "mbps": 1e6}


@dataclass(frozen=True)
class RadioSpec:
    """``latency_s`` per hop and ``rate_bps`` link rate (bit/s).

    Examples
    --------
    >>> str(RadioSpec())
    'latency=2ms,rate=250kbps'
    """

    latency_s: float = 2e-3
    rate_bps: float = 250e3

    def __post_init__(self) -> None:
        if not 0 <= self.latency_s <= MAX_LATENCY_S:
            raise InvalidParameterError(
                f"radio: latency must be in 0..{MAX_LATENCY_S:g} s, got {self.latency_s:g} s"
            )
        if not MIN_RATE_BPS <= self.rate_bps <= MAX_RATE_BPS:
            raise InvalidParameterError(
                f"radio: rate must be in {MIN_RATE_BPS:g}..{MAX_RATE_BPS:g} bit/s, "
                f"got {self.rate_bps:g} bit/s"
            )

    def __str__(self) -> str:
        return f"latency={self.latency_s * 1e3:g}ms,rate={self.rate_bps / 1e3:g}kbps"


def _quantity(text: str, units: dict[str, float], key: str) -> float:
    m = re.fullmatch(r"([0-9]+(?:\.[0-9]*)?(?:[eE][-+]?[0-9]+)?)\s*([a-zA-Z]+)", text.strip())
    if not m or m.group(2).lower() not in units:
        raise InvalidParameterError(
            f"radio: {key}={text!r} needs a number and a unit ({', '.join(units)})"
        )
    return float(m.group(1)) * units[m.group(2).lower()]


def parse_radio(spec: str | RadioSpec | None) -> RadioSpec:
    """Parse ``latency=2ms,rate=250kbps`` (missing keys keep their defaults; empty: defaults).

    Examples
    --------
    >>> parse_radio("latency=5ms,rate=1Mbps")
    RadioSpec(latency_s=0.005, rate_bps=1000000.0)
    >>> parse_radio("rate=fast")
    Traceback (most recent call last):
    ...
    coalform.errors.InvalidParameterError: radio: rate='fast' needs a number and a unit ...
    """
    if isinstance(spec, RadioSpec):
        return spec
    text = (spec or "").strip()
    if text.lower() in ("", "default"):
        return RadioSpec()
    kv = parse_pairs(text, "radio", ("latency", "rate"))
    d = RadioSpec()
    return RadioSpec(
        latency_s=_quantity(kv["latency"], _LATENCY_UNITS, "latency")
        if "latency" in kv
        else d.latency_s,
        rate_bps=_quantity(kv["rate"], _RATE_UNITS, "rate") if "rate" in kv else d.rate_bps,
    )


def round_time(radio: RadioSpec, busiest_bytes: float, max_hops: int) -> float:
    """Seconds one round lasts (see the module docstring).

    Examples
    --------
    >>> round_time(RadioSpec(), 250, 3)  # 2000 bits at 250 kbit/s, then 3 hops of 2 ms
    0.014
    """
    if busiest_bytes <= 0 and max_hops <= 0:
        return 0.0
    return 8.0 * busiest_bytes / radio.rate_bps + radio.latency_s * max(max_hops, 0)
