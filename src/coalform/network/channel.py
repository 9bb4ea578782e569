"""The radio channel between posting and delivery: loss (independent or in bursts), delay and a
per-robot sending rate. Spec grammar: ``loss=P,burst=L,delay=A-B,rate=BYTES`` (any subset, any
order; ``none`` or ``perfect`` for the lossless channel).

Loss (policy ``per-hop``): every radio hop of a message is lost with probability ``P``, so a
unicast relayed over ``h`` hops arrives with probability ``(1 - P) ** h``; a message between two
agents on one robot (0 hops) is never lost; a broadcast is one transmission (the sender's), heard
by all its receivers or by none. The hop where a unicast is lost is drawn too, so only the hops
it made are counted.

Bursts (``burst=L``, Gilbert-Elliott with a loss-free *good* and a loss-certain *bad* state):
every robot's radio is good or bad, one Markov step per round, with ``P(bad -> good) = 1/L``
(bursts last ``L`` rounds on average) and ``P(good -> bad) = P / (L (1 - P))`` (so a robot is bad
a fraction ``P`` of the time: the mean loss stays ``P``). A sender's first hop is lost exactly
when its radio is bad; relay hops stay independent with probability ``P`` (relays are not
tracked). States start from the stationary distribution.

Delay (``delay=A-B``): every delivered message arrives a uniform whole number of rounds in
``[A, B]`` after the round it was transmitted in (0: the end of that round, as on the perfect
channel), so messages overtake each other.

Rate (``rate=BYTES``): a token bucket per robot. Each round a robot's credit grows by ``BYTES``
(capped at ``BYTES``); it transmits its queued messages in posting order while its credit is
positive, each message costing its size (so one message larger than the budget still goes, and
its excess is paid in the next rounds). The rest waits, in order, for later rounds; a message is
counted when it is transmitted.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from coalform.errors import InvalidParameterError

__all__ = ["ChannelSpec", "GilbertElliott", "parse_channel"]


MAX_ROUNDS = 10**9
"""The most rounds a network spec may name (a delay, a burst length, a crash round, a rejoin
time): far beyond any run's round cap, and small enough that sums of rounds stay in int64."""
MAX_RATE = 10**15
"""The largest ``rate`` (bytes per robot per round) a channel accepts."""


@dataclass(frozen=True)
class ChannelSpec:
    """A channel: ``loss`` in ``[0, 1)``, ``burst`` mean burst length in rounds (``None``:
    independent losses), ``delay`` ``(A, B)`` rounds, ``rate`` bytes per robot per round
    (``None``: unlimited).

    Examples
    --------
    >>> str(ChannelSpec(loss=0.1, delay=(1, 3)))
    'loss=0.1,delay=1-3'
    >>> ChannelSpec().perfect
    True
    """

    loss: float = 0.0
    burst: float | None = None
    delay: tuple[int, int] = (0, 0)
    rate: int | None = None

    def __post_init__(self) -> None:
        if not 0.0 <= self.loss < 1.0:
            raise InvalidParameterError(f"channel: loss must be in [0, 1), got {self.loss}")
        if self.burst is not None:
            if not self.burst >= 1.0:
                raise InvalidParameterError(
                    f"channel: burst (mean burst length in rounds) must be >= 1, got {self.burst}"
                )
            if self.burst > MAX_ROUNDS:
                raise InvalidParameterError(
                    f"channel: burst must be at most {MAX_ROUNDS:,} rounds, got {self.burst}"
                )
            if self.loss / (self.burst * (1.0 - self.loss)) > 1.0:
                raise InvalidParameterError(
                    f"channel: loss={self.loss} needs bursts of at least"
                    f" {self.loss / (1 - self.loss):.3g} rounds, got burst={self.burst:g}"
                )
        a, b = self.delay
        if not (0 <= a <= b):
            raise InvalidParameterError(f"channel: delay needs 0 <= A <= B, got {a}-{b}")
        if b > MAX_ROUNDS:
            raise InvalidParameterError(
                f"channel: delay must be at most {MAX_ROUNDS:,} rounds, got {a}-{b}"
            )
        if self.rate is not None and self.rate <= 0:
            raise InvalidParameterError(f"channel: rate must be > 0 bytes, got {self.rate}")
        if self.rate is not None and self.rate > MAX_RATE:
            raise InvalidParameterError(
                f"channel: rate must be at most {MAX_RATE:,} bytes per round, got {self.rate}"
            )

    @property
    def perfect(self) -> bool:
        """True when this channel changes nothing (no loss, no delay, no rate limit)."""
        return self.loss == 0.0 and self.delay == (0, 0) and self.rate is None

    def __str__(self) -> str:
        parts = []
        if self.loss:
            parts.append(f"loss={self.loss:g}")
        if self.burst is not None:
            parts.append(f"burst={self.burst:g}")
        if self.delay != (0, 0):
            parts.append(f"delay={self.delay[0]}-{self.delay[1]}")
        if self.rate is not None:
            parts.append(f"rate={self.rate}")
        return ",".join(parts) if parts else "none"


_NUM = r"[0-9]+(?:\.[0-9]*)?(?:[eE][-+]?[0-9]+)?"


def parse_pairs(spec: str, what: str, keys: tuple[str, ...]) -> dict[str, str]:
    out: dict[str, str] = {}
    for part in spec.split(","):
        part = part.strip()
        if not part:
            raise InvalidParameterError(f"{what} {spec!r}: empty item")
        key, eq, value = part.partition("=")
        key = key.strip().lower()
        if not eq or not value.strip():
            raise InvalidParameterError(f"{what} {spec!r}: {part!r} is not KEY=VALUE")
        if key not in keys:
            raise InvalidParameterError(
                f"{what} {spec!r}: unknown key {key!r}; use {', '.join(keys)}"
            )
        if key in out:
            raise InvalidParameterError(f"{what} {spec!r}: {key} given twice")
        out[key] = value.strip()
    return out


def parse_float(text: str, what: str, key: str) -> float:
    """A plain non-negative decimal number, else :class:`InvalidParameterError`."""
    if not re.fullmatch(_NUM, text):
        raise InvalidParameterError(f"{what}: {key}={text!r} is not a non-negative number")
    return float(text)


def _whole(text: str, what: str, key: str) -> int:
    # Python refuses to convert more than 4,300 digits; every spec bound is far below 10**30
    digits = text.lstrip("0")
    if len(digits) > 30:
        raise InvalidParameterError(
            f"{what}: {key}={text[:12]}... ({len(digits)} digits) is too large"
        )
    return int(text)


def parse_int(text: str, what: str, key: str) -> int:
    """A non-negative whole number, else :class:`InvalidParameterError`."""
    if not re.fullmatch(r"[0-9]+", text):
        raise InvalidParameterError(f"{what}: {key}={text!r} is not a whole number >= 0")
    return _whole(text, what, key)


def parse_range(text: str, what: str, key: str) -> tuple[int, int]:
    """``A-B`` (or ``A``) whole rounds with ``A <= B``."""
    m = re.fullmatch(r"([0-9]+)(?:-([0-9]+))?", text)
    if not m:
        raise InvalidParameterError(f"{what}: {key}={text!r} is not A-B (whole rounds)")
    a = _whole(m.group(1), what, key)
    b = _whole(m.group(2), what, key) if m.group(2) is not None else a
    if a > b:
        raise InvalidParameterError(f"{what}: {key}={text!r} has A > B")
    return a, b


def parse_channel(spec: str | ChannelSpec | None) -> ChannelSpec:
    """Parse ``loss=P,burst=L,delay=A-B,rate=BYTES`` (``none``/``perfect``/empty: lossless).

    Examples
    --------
    >>> parse_channel("loss=0.1,burst=4,delay=1-3,rate=2000")
    ChannelSpec(loss=0.1, burst=4.0, delay=(1, 3), rate=2000)
    >>> parse_channel("loss=2")
    Traceback (most recent call last):
    ...
    coalform.errors.InvalidParameterError: channel: loss must be in [0, 1), got 2.0
    """
    if isinstance(spec, ChannelSpec):
        return spec
    text = (spec or "").strip()
    if text.lower() in ("", "none", "perfect"):
        return ChannelSpec()
    what = "channel"
    kv = parse_pairs(text, what, ("loss", "burst", "delay", "rate"))
    burst = parse_float(kv["burst"], what, "burst") if "burst" in kv else None
    return ChannelSpec(
        loss=parse_float(kv["loss"], what, "loss") if "loss" in kv else 0.0,
        burst=burst,
        delay=parse_range(kv["delay"], what, "delay") if "delay" in kv else (0, 0),
        rate=parse_int(kv["rate"], what, "rate") if "rate" in kv else None,
    )


class GilbertElliott:
    """Per-robot good/bad radio states (see the module docstring), one step per round.

    Examples
    --------
    >>> ge = GilbertElliott(4, loss=0.2, burst=3.0, rng=np.random.default_rng(0))
    >>> ge.bad.shape, ge.bad.dtype
    ((4,), dtype('bool'))
    """

    def __init__(self, n: int, *, loss: float, burst: float, rng: np.random.Generator) -> None:
        self.to_good = 1.0 / burst
        self.to_bad = loss / (burst * (1.0 - loss))
        self.rng = rng
        self.bad: NDArray[np.bool_] = rng.random(n) < loss

    def step(self) -> None:
        """Advance every robot's state by one round."""
        u = self.rng.random(len(self.bad))
        self.bad = np.where(self.bad, u >= self.to_good, u < self.to_bad)
