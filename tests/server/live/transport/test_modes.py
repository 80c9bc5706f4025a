"""Zenoh modes, each component in its own process: peers attached to a router, and a peer
connecting straight to another peer's listener.

A Zenoh 1.9+ router does not forward data between two peers attached to it: it introduces
them to each other by gossip, and they connect directly to the locators they listen on
(``server.live.transport.zenoh_config.peer_listeners``). On loopback every locator is reachable, so
``test_peers_across_network_namespaces`` (root only, opt-in) checks the case that failed:
peers on different hosts, whose loopback-only listeners the others could not reach.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import uuid

import numpy as np
import pytest

from server.live.transport import zenoh_config
from tests.server.live import conftest
from tests.server.live.conftest import Component, estimates, free_port, received_samples, statuses

pytestmark = pytest.mark.integration   # processes, Zenoh or a real server


def _in_order(messages, robot_id: str) -> np.ndarray:
    frames = estimates(messages, robot_id)
    seqs = np.concatenate([np.arange(f.first_seq, f.end_seq) for f in frames])
    assert np.all(np.diff(seqs) >= 1), "estimates out of order or duplicated"
    return seqs


def test_peers_behind_a_router_exchange_data(components, probes):
    ep = f"tcp/127.0.0.1:{free_port()}"
    router = components("router", "--listen", ep)
    router.wait_for("talus router: listening")
    peer = ("--zenoh-mode", "peer", "--zenoh-connect", ep)
    worker = components("worker", *peer, "--no-store", "--status-period", "0.2")
    worker.wait_for("talus worker: ready")
    probe = probes("peer", connect=[ep])
    probe.subscribe("talus/robots/rp/*")
    robot = components("robot-sim", "--robot-id", "rp", *peer, "--loop")
    robot.wait_for("talus robot-sim: publishing")
    probe.wait(lambda m: received_samples(m, "rp") > 2000, timeout=15, what="estimates")
    seqs = _in_order(probe.messages, "rp")
    assert seqs.size > 2000
    assert statuses(probe.messages, "rp")[-1]["state"] == "streaming"
    # The data went over the direct links the router's gossip set up, not through it.
    info = probe.session.info
    assert len(list(info.routers_zid())) == 1
    assert len(list(info.peers_zid())) >= 2          # the worker and the robot


def test_peer_connects_to_another_peers_listener(components, probes):
    ep = f"tcp/127.0.0.1:{free_port()}"
    worker = components("worker", "--zenoh-mode", "peer", "--zenoh-listen", ep,
                        "--no-store", "--status-period", "0.2")
    worker.wait_for("talus worker: ready")
    probe = probes("peer", connect=[ep])
    probe.subscribe("talus/robots/rd/*")
    components("robot-sim", "--robot-id", "rd", "--zenoh-mode", "peer", "--zenoh-connect", ep,
               "--loop")
    probe.wait(lambda m: received_samples(m, "rd") > 2000, timeout=15, what="estimates")
    _in_order(probe.messages, "rd")


def test_peer_listens_where_it_reaches_its_endpoints_multicast_off():
    import json

    c = zenoh_config.build_config("peer", ["tcp/127.0.0.1:7447"])
    assert json.loads(c.get_json("listen/endpoints")) == ["tcp/127.0.0.1:0"]
    assert json.loads(c.get_json("scouting/multicast/enabled")) is False
    c = zenoh_config.build_config("peer", ["tcp/127.0.0.1:7447"], ["tcp/127.0.0.1:9"])
    assert json.loads(c.get_json("listen/endpoints")) == ["tcp/127.0.0.1:9"]
    assert zenoh_config.peer_listeners([]) == ["tcp/127.0.0.1:0"]
    assert zenoh_config.peer_listeners(["tcp/no-such-host.invalid:7447"]) == ["tcp/127.0.0.1:0"]
    assert zenoh_config.peer_listeners(["tcp/127.0.0.1:1", "tls/127.0.0.1:2#x=y"]) == [
        "tcp/127.0.0.1:0"]


def _in_netns(monkeypatch, ns: str, *args: str) -> Component:
    """A :class:`conftest.Component` started under ``ip netns exec NS``."""
    popen = subprocess.Popen
    with monkeypatch.context() as m:
        m.setattr(conftest.subprocess, "Popen",
                  lambda cmd, **kw: popen(["ip", "netns", "exec", ns, *cmd], **kw))
        return Component(*args)


@pytest.mark.skipif(os.environ.get("TALUS_NETNS_TESTS") != "1" or os.geteuid() != 0
                    or shutil.which("ip") is None,
                    reason="needs root, `ip netns` and TALUS_NETNS_TESTS=1 (makes namespaces)")
def test_peers_across_network_namespaces(probes, monkeypatch):
    """Router in this namespace, worker and robot each in a namespace of its own (its own
    loopback), joined by a bridge: like three machines."""
    tag = uuid.uuid4().hex[:6]
    bridge, spaces = f"tb{tag}", {i: f"tn{tag}{i}" for i in (2, 3)}

    def sh(*cmd: str) -> None:
        subprocess.run(["ip", *cmd], check=True)

    started: list[Component] = []
    try:
        sh("link", "add", bridge, "type", "bridge")
        sh("addr", "add", "10.213.7.1/24", "dev", bridge)
        sh("link", "set", bridge, "up")
        for i, ns in spaces.items():
            sh("netns", "add", ns)
            sh("link", "add", f"{bridge}v{i}", "type", "veth", "peer", "name", f"{bridge}p{i}")
            sh("link", "set", f"{bridge}p{i}", "netns", ns)
            sh("link", "set", f"{bridge}v{i}", "master", bridge, "up")
            sh("-n", ns, "addr", "add", f"10.213.7.{i}/24", "dev", f"{bridge}p{i}")
            sh("-n", ns, "link", "set", f"{bridge}p{i}", "up")
            sh("-n", ns, "link", "set", "lo", "up")
        ep = f"tcp/10.213.7.1:{free_port()}"
        peer = ("--zenoh-mode", "peer", "--zenoh-connect", ep)
        started.append(router := Component("router", "--listen", ep))
        router.wait_for("talus router: listening")
        started.append(worker := _in_netns(monkeypatch, spaces[2], "worker", *peer,
                                           "--no-store"))
        worker.wait_for("talus worker: ready")
        probe = probes("peer", connect=[ep])
        probe.subscribe("talus/robots/rn/*")
        started.append(_in_netns(monkeypatch, spaces[3], "robot-sim", "--robot-id", "rn",
                                 *peer, "--loop"))
        probe.wait(lambda m: received_samples(m, "rn") > 2000, timeout=15, what="estimates")
        _in_order(probe.messages, "rn")
    finally:
        for c in reversed(started):
            c.stop()
        for ns in spaces.values():
            subprocess.run(["ip", "netns", "del", ns], check=False)
        subprocess.run(["ip", "link", "del", bridge], check=False)
