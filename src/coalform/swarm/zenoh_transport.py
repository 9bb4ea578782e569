"""The Zenoh transport: one session per OS process, peer mode on explicit TCP endpoints of
this machine's loopback, multicast scouting off. Robot ``i`` is the key expression
``coalform/<run>/robot/<i>``; broadcasts to the robots go to ``coalform/<run>/all``, multicasts
to every service agent to ``coalform/<run>/services``. Zenoh keeps the order of one session's
puts on one key expression, not across keys, so a multicast to named robots
(:meth:`~coalform.swarm.runtime.Transport.multicast_to`) is put on each of their keys: it
keeps its order with the unicasts to each, as one radio transmission would."""

from __future__ import annotations

import json
import time
from typing import Any

from coalform.swarm.runtime import Runtime, Transport

__all__ = ["ZenohTransport", "zenoh_config"]

_BCAST_DST = -1
_MCAST_DST = -2


def zenoh_config(listen: list[str], connect: list[str]) -> str:
    """The JSON5 configuration of a peer session on explicit endpoints, without scouting."""
    return json.dumps(
        {
            "mode": "peer",
            "listen": {"endpoints": listen},
            "connect": {"endpoints": connect},
            "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
        }
    )


class ZenohTransport(Transport):
    """Frames to robots of other processes go through one Zenoh session; to robots of this
    process, straight into the runtime's queue. ``prefix`` roots every key expression (a ROS 2
    namespace, say: ``0/fleet/coalform``)."""

    def __init__(
        self, run: str, listen: list[str], connect: list[str], *, prefix: str = "coalform"
    ) -> None:
        import zenoh

        self.prefix = f"{prefix}/{run}"
        self.session: Any = zenoh.open(zenoh.Config.from_json5(zenoh_config(listen, connect)))
        self._subs: list[Any] = []
        self._pubs: dict[int, Any] = {}
        self.bytes_out = 0
        self.rendezvous_bytes = 0
        """What the greetings of :meth:`rendezvous` put (before the start, not in any run)."""

    def attach(self, runtime: Runtime) -> None:
        super().attach(runtime)

    def subscribe(self, hosts: list[int]) -> None:
        """Receive the frames for ``hosts`` (the robots of this process) and the broadcasts."""
        put = self.runtime.inbox.put
        local = set(hosts)
        for h in hosts:
            self._subs.append(
                self.session.declare_subscriber(
                    f"{self.prefix}/robot/{h}",
                    lambda s, h=h: put((h, s.payload.to_bytes())),
                )
            )

        def bcast(sample: Any) -> None:
            frame = sample.payload.to_bytes()
            if int.from_bytes(frame[1:5], "little") not in local:  # our own broadcasts are in
                put((_BCAST_DST, frame))

        def mcast(sample: Any) -> None:
            frame = sample.payload.to_bytes()
            if int.from_bytes(frame[1:5], "little") not in local:
                put((_MCAST_DST, frame))

        self._subs.append(self.session.declare_subscriber(f"{self.prefix}/all", bcast))
        self._subs.append(self.session.declare_subscriber(f"{self.prefix}/services", mcast))
        self._local = local

    def rendezvous(self, index: int, processes: int, timeout: float) -> tuple[bool, Any]:
        """Greet every other process on ``coalform/<run>/ready/<k>`` until each has been
        heard from (their puts reach this session's subscriptions); the greeting goes on
        (for the others) until the returned stop event is set."""
        import threading

        heard: set[int] = set()
        sub = self.session.declare_subscriber(
            f"{self.prefix}/ready/{index}", lambda s: heard.add(int(s.payload.to_bytes()))
        )
        self._subs.append(sub)
        stop = threading.Event()
        me = str(index).encode()
        others = [k for k in range(processes) if k != index]

        def greet() -> None:
            while not stop.is_set():
                for k in others:
                    self.session.put(f"{self.prefix}/ready/{k}", me)
                    self.rendezvous_bytes += len(me)
                stop.wait(0.05)

        threading.Thread(target=greet, daemon=True).start()
        end = time.monotonic() + timeout
        while len(heard) < len(others) and time.monotonic() < end:
            time.sleep(0.01)
        return len(heard) >= len(others), stop

    def peers(self) -> int:
        """How many other sessions this one is connected to."""
        return len(list(self.session.info.peers_zid()))

    def send(self, dst: int, frame: bytes) -> None:
        if dst in self._local:
            self.runtime.inbox.put((dst, frame))
            return
        pub = self._pubs.get(dst)
        if pub is None:
            pub = self._pubs[dst] = self.session.declare_publisher(f"{self.prefix}/robot/{dst}")
        self.bytes_out += len(frame)
        self.runtime.counters.transport_bytes += len(frame)
        pub.put(frame)

    def broadcast(self, frame: bytes) -> None:
        self.runtime.inbox.put((_BCAST_DST, frame))
        self.runtime.counters.transport_bytes += len(frame)
        self.session.put(f"{self.prefix}/all", frame)

    def multicast(self, frame: bytes) -> None:
        self.runtime.inbox.put((_MCAST_DST, frame))
        self.runtime.counters.transport_bytes += len(frame)
        self.session.put(f"{self.prefix}/services", frame)

    def close(self) -> None:
        for s in self._subs:
            s.undeclare()
        self.session.close()
