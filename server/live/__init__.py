"""The live pipeline: robot publishers, the Zenoh bridge, the 2 kHz estimation worker.

- :mod:`server.live.worker`: samples in, estimates, alerts and status out, one estimator
  state per robot (:mod:`server.live.pipeline`, the per-frame hot path); recording
  through :mod:`server.live.store_link`.
- :mod:`server.live.robot_sim`: the simulator published in real time.
- :mod:`server.live.bridge`: raw frames from UDP or stdin republished with a liveliness token.
- :mod:`server.live.sequence`, :mod:`server.live.alerts`: gap/duplicate tracking, safety limits.
- :mod:`server.live.bench`: ``python -m server.live.bench`` (latency, robots per worker, CPU).

The wire format is :mod:`server.live.wire` (docs/protocol.md); Zenoh configuration is
:mod:`server.live.zenoh_config` (docs/deployment.md).
"""
