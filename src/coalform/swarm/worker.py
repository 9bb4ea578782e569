"""One OS process of a Zenoh swarm: ``python -m coalform.swarm.worker``.

It reads its part (JSON, one line) on stdin, opens its Zenoh session, says ``ready``, builds
its agents on ``start`` and runs them; it answers ``poll`` (its services' phases, frames not
yet acknowledged, the time of its last activity) and ``report`` (its robots' assignments and
its counters) with one JSON line each. It exits on ``stop``, when stdin closes, or when the
launcher dies (Linux ``PR_SET_PDEATHSIG``)."""

from __future__ import annotations

import json
import os
import queue
import signal
import sys
import threading
import time
from typing import Any


def _die_with_parent() -> None:
    try:
        import ctypes

        libc = ctypes.CDLL("libc.so.6", use_errno=True)
        libc.prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    except OSError:
        pass
    if os.getppid() == 1:
        os._exit(1)


def _reply(doc: Any) -> None:
    sys.stdout.write(json.dumps(doc) + "\n")
    sys.stdout.flush()


def main() -> None:
    _die_with_parent()
    from coalform.swarm.deploy import build
    from coalform.swarm.runtime import ReliableSpec, Runtime
    from coalform.swarm.service_flow import ServiceAgent, SwarmParams
    from coalform.swarm.wire import catalogue
    from coalform.swarm.zenoh_transport import ZenohTransport

    spec = json.loads(sys.stdin.readline())
    ctl: queue.SimpleQueue[str] = queue.SimpleQueue()

    def read() -> None:
        for line in sys.stdin:
            ctl.put(line.strip())
        ctl.put("stop")

    threading.Thread(target=read, daemon=True).start()
    part = spec["part"]
    tr = ZenohTransport(spec["run"], spec["listen"], spec["connect"])
    rel = ReliableSpec(**spec["reliable"]) if spec["reliable"] is not None else None
    rt = Runtime(
        tr,
        catalogue((part["S"] + 31) // 32),
        reliable=rel,
        loss=spec["loss"],
        seed=spec["seed"] * 7919 + spec["index"],
    )
    tr.subscribe([i for i, _ in part["robots"]])
    # the leader's selection program needs scipy: imported now, not while peers wait for acks
    # (an import of a second or more would look like a crash to them)
    mine = {i for i, _ in part["robots"]}
    lead = part["primary"][:1]
    takeover = set(part["primary"]) | set(part.get("reserve", []))
    may_lead = bool(set(lead) & mine) or (rel is not None and bool(mine & takeover))
    if may_lead:
        import scipy.optimize  # noqa: F401

    ok, greeting = tr.rendezvous(spec["index"], spec["peers"] + 1, 60.0)
    _reply({"ready": ok})
    params = SwarmParams(**spec["params"])
    started = False
    while True:
        try:
            cmd = ctl.get(timeout=0.05) if not started else ctl.get_nowait()
        except queue.Empty:
            if started:
                rt.run(lambda: not ctl.empty())
            continue
        if cmd == "start":
            greeting.set()
            build(rt, part, params, spec["seed"])
            started = True
        elif cmd == "poll":
            services = [a.report() for _, a in rt.agents() if isinstance(a, ServiceAgent)]
            _reply(
                {
                    "services": services,
                    "pending": rt.pending(),
                    "settled": all(getattr(a, "settled", True) for _, a in rt.agents()),
                    "last": rt.last_activity,
                    "now": time.monotonic(),
                }
            )
        elif cmd == "report":
            robots = [a.report() for _, a in rt.agents() if a.address.kind == 0]
            counters = rt.counters.to_dict()
            counters["rendezvous_bytes"] = tr.rendezvous_bytes
            _reply({"robots": robots, "counters": counters})
        elif cmd == "stop":
            break
    tr.close()


if __name__ == "__main__":
    main()
