"""The Zenoh plumbing every live component shares.

- :mod:`~server.live.transport.zenoh_config`: one place that builds a component's Zenoh
  configuration (mode, endpoints, TLS, the lab-bench exception) and opens its session.
- :mod:`~server.live.transport.pki`, :mod:`~server.live.transport.zenoh_tls`,
  :mod:`~server.live.transport.acl`: the clinic's certificate authority and identities,
  mutual TLS, and the router's access rules generated from those identities.
- :mod:`~server.live.transport.reliable`: publication and subscription that recover what a
  router outage dropped.
- :mod:`~server.live.transport._runtime`: logging, stop signals, CPU pinning and the
  session's lifetime for every live command.
"""
