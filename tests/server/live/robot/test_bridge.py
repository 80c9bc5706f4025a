"""The robot bridge: stream framing, conversion of raw-actuator frames, and end to end over
UDP and stdin (bridge and worker in their own processes)."""

from __future__ import annotations

import io
import json
import socket
import struct
from collections import Counter

import numpy as np
import pytest

from estimation.estimators import estimate_batch
from server.live import wire
from server.live.robot.bridge import Bridge, parse_host_port, stream_frames
from server.live.worker import DEFAULT_PROFILE
from tests.server.live.conftest import estimates, free_port, statuses

pytestmark = pytest.mark.integration   # processes, Zenoh or a real server

GEOMETRY = {"x_length_m": 0.12, "theta_offset_rad": 0.01}


def _raw_actuator(n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    raw = np.empty(n, wire.RAW_ACTUATOR_DTYPE)
    t = np.arange(n) * 0.0005
    raw["t_s"] = t
    raw["x_left_m"] = 0.01 * np.sin(2 * np.pi * 0.5 * t)
    raw["x_right_m"] = raw["x_left_m"] + rng.normal(0, 1e-5, n)
    raw["v_left_m_s"] = 0.01 * 2 * np.pi * 0.5 * np.cos(2 * np.pi * 0.5 * t)
    raw["v_right_m_s"] = raw["v_left_m_s"]
    raw["f_left_n"] = rng.normal(10, 1, n)
    raw["f_right_n"] = rng.normal(10, 1, n)
    raw["theta_ref_rad"] = np.nan
    raw["tau_ext_nm"] = np.nan
    return raw


class _Pub:
    def __init__(self):
        self.sent = []

    def put(self, payload):
        self.sent.append(payload)


def test_stream_framing_resyncs_after_garbage():
    good = [wire.encode_samples(i * 3, np.arange(3) * 1.0, 0.0, 0.0, 0.0) for i in range(4)]
    data = b"\xff" * 7 + good[0] + good[1] + b"\x01\x09garbage" + good[2] + good[3] + good[0][:20]
    counts = Counter()
    frames = list(stream_frames(io.BytesIO(data), counts))
    assert frames == good
    assert counts == {"resync": 2, "truncated": 1}


def test_bridge_converts_raw_actuator_frames_and_counts_rejects():
    geometry = wire.RobotGeometry.from_dict(GEOMETRY)
    pub = _Pub()
    bridge = Bridge(pub, "b1", geometry)
    raw = _raw_actuator(5)
    assert bridge.handle(wire.encode_records(wire.KIND_RAW_ACTUATOR, 10, raw))
    v1 = wire.encode_samples(15, 0.1, 0.2, 0.3, 0.4)
    assert bridge.handle(v1)
    assert not bridge.handle(v1[:-1])
    assert not bridge.handle(wire.encode_estimates(0, 0.0, 1.0, 2.0, 3.0))
    frame = wire.decode_samples(pub.sent[0])
    assert frame.kind == wire.KIND_SAMPLES and frame.first_seq == 10
    np.testing.assert_allclose(frame.records["tau_robot_nm"],
                               (raw["f_left_n"] + raw["f_right_n"]) * 0.12)
    np.testing.assert_allclose(frame.records["theta_rad"],
                               0.01 + np.arctan((raw["x_left_m"] + raw["x_right_m"]) / 0.12))
    assert pub.sent[1] == v1                                  # kind 1 passes byte for byte
    assert bridge.stats() == {"frames": 2, "samples": 6, "rejected": {"length": 1, "kind": 1}}
    assert parse_host_port("127.0.0.1:9870") == ("127.0.0.1", 9870)


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_udp_bridge_to_worker_end_to_end(components, probes, tmp_path):
    from estimation.profile import Profile
    geometry_path = tmp_path / "geometry.json"
    geometry_path.write_text(json.dumps(GEOMETRY))
    ep = f"tcp/127.0.0.1:{free_port()}"
    worker = components("worker", "--zenoh-listen", ep, "--estimator", "momentum",
                        "--no-store", "--status-period", "0.2")
    worker.wait_for("talus worker: ready")
    probe = probes("peer", connect=[ep])
    probe.subscribe("talus/robots/udp1/*")
    port = _free_udp_port()
    bridge = components("robot-bridge", "--robot-id", "udp1", "--udp", f"127.0.0.1:{port}",
                        "--geometry", str(geometry_path), "--zenoh-connect", ep)
    bridge.wait_for("talus robot-bridge: udp")
    probe.wait(lambda m: any(s["alive"] for s in statuses(m, "udp1")), timeout=20,
               what="bridge's liveliness token seen by the worker")
    raw = _raw_actuator(500, seed=1)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        for i in range(0, 500, 20):
            good = wire.encode_records(wire.KIND_RAW_ACTUATOR, i, raw[i:i + 20])
            s.sendto(good, ("127.0.0.1", port))
            s.sendto(good[:-8], ("127.0.0.1", port))                  # rejected by the bridge
            s.sendto(struct.pack("<BBHIQ", 1, 1, 1, 0, 0), ("127.0.0.1", port))
    probe.wait(lambda m: sum(f.count for f in estimates(m, "udp1")) >= 500, timeout=20,
               what="500 estimates")
    frames = estimates(probe.messages, "udp1")
    got = np.concatenate([f.records for f in frames])
    # every sample once, in order (a burst's frames may share one estimate frame)
    seqs = np.concatenate([np.arange(f.first_seq, f.end_seq) for f in frames])
    np.testing.assert_array_equal(seqs, np.arange(500))
    samples = wire.actuator_to_samples(raw, wire.RobotGeometry.from_dict(GEOMETRY))
    ref = estimate_batch("momentum", Profile.from_dict(DEFAULT_PROFILE), samples["theta_rad"],
                         samples["theta_dot_rad_s"], samples["tau_robot_nm"])
    np.testing.assert_allclose(got["tau_ankle_nm"], ref.tau_ankle_nm, rtol=1e-12, atol=1e-12)
    bridge.stop()
    assert "'rejected': {'length': 50}" in bridge.wait_for("talus robot-bridge: done")
    last = statuses(probe.messages, "udp1")[-1]
    assert last["rejected"] == {} and last["gaps"] == 0


def test_stdin_bridge_end_to_end(components, probes):
    ep = f"tcp/127.0.0.1:{free_port()}"
    worker = components("worker", "--zenoh-listen", ep, "--estimator", "kalman", "--no-store")
    worker.wait_for("talus worker: ready")
    probe = probes("peer", connect=[ep])
    probe.subscribe("talus/robots/pipe1/estimates")
    bridge = components("robot-bridge", "--robot-id", "pipe1", "--stdin", "--zenoh-connect", ep,
                        stdin=True)
    bridge.wait_for("talus robot-bridge: stdin")
    t = np.arange(300) * 0.0005
    theta = 0.1 * np.sin(2 * np.pi * t)
    data = b"".join(wire.encode_samples(i, t[i:i + 30], theta[i:i + 30], 0.0, 0.5)
                    + (b"\x00\x01" if i == 60 else b"") for i in range(0, 300, 30))
    bridge.proc.stdin.buffer.write(data)
    bridge.proc.stdin.close()
    assert "'resync': 1" in bridge.wait_for("talus robot-bridge: done", timeout=20)
    probe.wait(lambda m: sum(f.count for f in estimates(m, "pipe1")) >= 300, timeout=20,
               what="300 estimates")
    got = np.concatenate([f.records for f in estimates(probe.messages, "pipe1")])
    np.testing.assert_array_equal(got["t_s"], t)
