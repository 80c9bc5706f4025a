"""The bridge forwards a hardware driver's controller state (UDP JSON datagrams beside the
binary frames, docs/protocol.md) and a worker records it as the session's phases."""

from __future__ import annotations

import json
import socket
import time

import numpy as np
import pytest

from server.live import wire
from server.live.robot.bridge import Bridge
from sessions.store import open_store
from tests.server.live.conftest import free_port

pytestmark = pytest.mark.integration   # processes, Zenoh or a real server


class _Pub:
    def __init__(self):
        self.sent = []

    def put(self, payload):
        self.sent.append(payload)


STATE = {"v": 1, "seq": 40, "t_s": 0.02, "mode": "passive", "k_v_nm_per_rad": 30,
         "b_v_nm_s_per_rad": 5, "protocol": "hw-protocol", "phase": "warm-up"}


def test_bridge_publishes_checked_controller_datagrams_and_repeats_them():
    samples, ctl = _Pub(), _Pub()
    bridge = Bridge(samples, "hw-1", controller_publisher=ctl)
    assert bridge.handle(json.dumps(STATE).encode())
    assert bridge.handle(b"  " + json.dumps({**STATE, "seq": 80}).encode())   # leading blanks
    for bad in (b"{not json", json.dumps({**STATE, "mode": "fly"}).encode(),
                json.dumps({**STATE, "robot_id": "hw-2"}).encode()):
        assert not bridge.handle(bad)
    assert samples.sent == []
    got = [json.loads(m) for m in ctl.sent]
    assert [(m["seq"], m["robot_id"], m["accepts_commands"], m["phase"]) for m in got] == \
        [(40, "hw-1", False, "warm-up"), (80, "hw-1", False, "warm-up")]
    assert bridge.stats()["rejected"] == {"controller": 3}
    assert bridge.stats()["controller_states"] == 2
    t = time.monotonic()
    bridge.tick(t + 0.5)
    assert len(ctl.sent) == 2                      # not yet a second
    bridge.tick(t + 1.5)
    assert ctl.sent[-1] == ctl.sent[1] and len(ctl.sent) == 3
    # binary frames still pass
    frame = wire.encode_samples(0, 0.0, 0.1, 0.0, 1.0)
    assert bridge.handle(frame) and samples.sent == [frame]


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_a_drivers_phases_are_recorded_at_its_samples(components, probes, tmp_path):
    store = open_store(data_dir=tmp_path)
    subject = store.create_subject({"code": "HW1", "body_mass_kg": 70, "foot_length_m": 0.26,
                                    "affected_side": "left"})
    sess = store.start_session(subject["id"], "hw1", "kalman", {})
    ep = f"tcp/127.0.0.1:{free_port()}"
    worker = components("worker", "--zenoh-listen", ep, "--data-dir", str(tmp_path),
                        "--poll", "0.2")
    worker.wait_for("talus worker: ready")
    probe = probes("peer", connect=[ep])
    probe.subscribe("talus/robots/hw1/controller")
    port = _free_udp_port()
    components("robot-bridge", "--robot-id", "hw1", "--udp", f"127.0.0.1:{port}",
               "--zenoh-connect", ep).wait_for("talus robot-bridge: udp")
    t = np.arange(6000) * 0.0005
    theta = 0.1 * np.sin(2 * np.pi * 0.5 * t)
    states = {0: ("passive", 30.0), 2345: ("active-1", 60.0)}
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        deadline = time.monotonic() + 20
        while not probe.messages.get("talus/robots/hw1/controller"):
            s.sendto(json.dumps({**STATE, "seq": 0, "t_s": 0.0, "mode": "passive",
                                 "k_v_nm_per_rad": 30}).encode(), ("127.0.0.1", port))
            assert time.monotonic() < deadline, "no controller state through the bridge"
            time.sleep(0.05)
        for i in range(0, 6000, 20):
            if i == 2340:     # the driver tells its new state before the sample it names
                mode, kv = states[2345]
                s.sendto(json.dumps({**STATE, "seq": 2345, "t_s": float(t[2345]),
                                     "mode": mode, "k_v_nm_per_rad": kv}).encode(),
                         ("127.0.0.1", port))
            s.sendto(wire.encode_samples(i, t[i:i + 20], theta[i:i + 20], 0.0, 0.5),
                     ("127.0.0.1", port))
            time.sleep(0.002)
    deadline = time.monotonic() + 20
    while store.session_info(sess["id"])["n_samples"] < 4000:   # the rest may stay buffered
        assert time.monotonic() < deadline, "samples not recorded"
        time.sleep(0.1)
    phases = store.get_session(sess["id"], compute_stale=False)["phases"]
    assert [(p["mode"], p["k_v"], p["t_start_s"]) for p in phases] == \
        [("passive", 30.0, 0.0), ("active-1", 60.0, float(t[2345]))]
    assert phases[0]["t_end_s"] == float(t[2345]) and phases[1]["t_end_s"] is None
    data = store.read_samples(sess["id"])
    assert list(data["phase"][2344:2346]) == ["passive", "active-1"]
