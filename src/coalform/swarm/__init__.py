"""The swarm runtime: coalform's protocols as independent agents over a real transport.

* :mod:`~coalform.swarm.agent`: the per-agent protocol API (start, messages, timers);
* :mod:`~coalform.swarm.wire`: the compact binary encoding of messages and frames;
* :mod:`~coalform.swarm.runtime`: one process's event loop, the reliable layer, the loss
  wrapper and the in-process transport; :mod:`~coalform.swarm.zenoh_transport`: Zenoh;
* :mod:`~coalform.swarm.service_flow`: ``service-flow`` per agent; :mod:`~coalform.swarm.grape`:
  GRAPE per agent;
* :mod:`~coalform.swarm.deploy`: each process's part; :mod:`~coalform.swarm.launcher`:
  ``coalform swarm``.

Design note and measured figures: ``docs/guide/deploying.md``.
"""
