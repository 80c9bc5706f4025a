"""Several workers, one set of robots: :mod:`~server.live.failover.membership` decides which
worker estimates which robot and hands a robot over when its worker dies;
:mod:`~server.live.failover.watch` says when no worker estimates a robot at all."""
