"""The live path, in the order the data takes it: robot -> wire -> worker -> store.

- :mod:`server.live.robot`: the robot side. The simulator published in real time, the bridge
  that republishes a hardware driver's UDP/stdin frames, the controller a robot runs, and the
  API's command client and robot check that talk to it.
- :mod:`server.live.wire`: the frame format every component shares (docs/protocol.md).
- :mod:`server.live.transport`: the Zenoh plumbing. Session configuration, mutual TLS with
  Talus's own certificate authority, the router's access rules, publication that survives
  a router outage, and the process runtime of every live command.
- :mod:`server.live.worker`: the 2 kHz estimation worker, one estimator state per robot;
  :mod:`server.live.frames` is its per-frame path (intake, sequence tracking, the compiled
  estimator step, intervals, alerts, the controller and profile watches, online
  identification).
- :mod:`server.live.failover`: workers sharing robots and handing them over when one dies,
  and the watch that says when no worker estimates a robot.
- :mod:`server.live.store_link`: the worker's recording into the session store.
- :mod:`server.live.roster`: the robots the clinic has registered (who may publish).
- :mod:`server.live.bench`: ``python -m server.live.bench`` (latency, robots per worker, CPU).
"""
