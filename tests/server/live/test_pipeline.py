"""End to end on loopback: simulator -> worker -> subscriber, each in its own process.

The worker's estimates must cover every sample once, in order, and equal the same
estimator run offline over the same simulated samples. Malformed frames mixed in with
good ones must be counted by reason and must not disturb the estimates of the good ones.
"""

from __future__ import annotations

import json
import math
import struct

import numpy as np
import pytest

from estimation.estimators import estimate_batch
from estimation.sim import Simulation
from server.live import wire
from tests.server.live.conftest import estimates, free_port, statuses

pytestmark = pytest.mark.integration   # processes, Zenoh or a real server

N_SAMPLES = 3000


def _offline(n: int, seed: int):
    sim = Simulation(protocol="mockup-test2", seed=seed, friction=True, loop=True)
    block = sim.step(n)
    return sim.profile, block


def test_every_estimate_arrives_once_in_order_and_equals_offline(components, probes, tmp_path):
    profile, block = _offline(N_SAMPLES, seed=3)
    prof_path = tmp_path / "profile.json"
    prof_path.write_text(profile.to_json())
    ep = f"tcp/127.0.0.1:{free_port()}"
    worker = components("worker", "--zenoh-listen", ep, "--profile", str(prof_path),
                        "--estimator", "kalman", "--no-store")
    worker.wait_for("talus worker: ready")
    probe = probes("peer", connect=[ep])
    probe.subscribe("talus/robots/e2e/estimates")
    robot = components("robot-sim", "--robot-id", "e2e", "--zenoh-connect", ep,
                       "--samples-per-frame", "7", "--seed", "3",
                       "--max-samples", str(N_SAMPLES))
    probe.wait(lambda m: sum(f.count for f in estimates(m, "e2e")) >= N_SAMPLES, timeout=60,
               what=f"{N_SAMPLES} estimates")
    assert robot.proc.wait(20) == 0
    frames = estimates(probe.messages, "e2e")
    seqs = np.concatenate([np.arange(f.first_seq, f.end_seq) for f in frames])
    np.testing.assert_array_equal(seqs, np.arange(N_SAMPLES))        # once, in order
    got = np.concatenate([f.records for f in frames])
    np.testing.assert_array_equal(got["t_s"], block["t_s"])          # the same samples
    ref = estimate_batch("kalman", profile, block["theta_rad"], block["theta_dot_rad_s"],
                         block["tau_robot_nm"], dt_s=sim_dt())
    np.testing.assert_allclose(got["tau_ankle_nm"], ref.tau_ankle_nm, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(got["tau_ankle_std_nm"], ref.tau_ankle_std_nm, rtol=1e-12,
                               atol=1e-12)
    passive = -profile.stiffness_nm_per_rad * block["theta_rad"]
    np.testing.assert_allclose(got["tau_passive_nm"], passive, atol=1e-12)
    np.testing.assert_allclose(got["tau_active_nm"], ref.tau_ankle_nm - passive, atol=1e-12)
    # The estimator tracks the simulated truth (a sanity check that this is not noise).
    err = got["tau_ankle_nm"][1000:] - block["tau_ext_nm"][1000:]
    assert math.sqrt(np.mean(err ** 2)) < 1.0


def sim_dt() -> float:
    return 0.0005


def _bad_frames(good: bytes) -> dict[str, bytes]:
    def tamper(offset, fmt, value):
        out = bytearray(good)
        struct.pack_into(fmt, out, offset, value)
        return bytes(out)
    return {
        "short": good[:10],
        "version": tamper(0, "<B", 7),
        "kind": tamper(1, "<B", 2),
        "count": tamper(2, "<H", 0),
        "length": good + b"\x00\x00",
        "flags": tamper(4, "<I", 3),
        "non_finite": tamper(16 + 8, "<d", math.nan),
    }


def test_malformed_frames_are_counted_and_do_not_disturb_good_ones(components, probes,
                                                                    tmp_path):
    profile, block = _offline(400, seed=5)
    prof_path = tmp_path / "profile.json"
    prof_path.write_text(profile.to_json())
    ep = f"tcp/127.0.0.1:{free_port()}"
    worker = components("worker", "--zenoh-listen", ep, "--profile", str(prof_path),
                        "--estimator", "momentum", "--no-store", "--status-period", "0.2")
    worker.wait_for("talus worker: ready")
    probe = probes("peer", connect=[ep])
    probe.subscribe("talus/robots/**")
    probe.subscribe("talus/workers/*/status")
    pub = probe.session.declare_publisher("talus/robots/mal/samples")
    bad_key = probe.session.declare_publisher("talus/robots/not.valid/samples")
    records = np.empty(400, wire.SAMPLE_DTYPE)
    for name in wire.SAMPLE_FIELDS:
        records[name] = block[name]
    expected_rejects = {}
    for i in range(0, 400, 10):
        good = wire.encode_records(wire.KIND_SAMPLES, i, records[i:i + 10])
        pub.put(good)
        for reason, bad in _bad_frames(good).items():
            if (i // 10) % 3 == 0:
                pub.put(bad)
                expected_rejects[reason] = expected_rejects.get(reason, 0) + 1
        bad_key.put(good)
    probe.wait(lambda m: any(s["samples"] == 400 and s["rejected"] == expected_rejects
                             for s in statuses(m, "mal")), timeout=20,
               what="status with 400 samples and the rejections")
    frames = estimates(probe.messages, "mal")
    seqs = np.concatenate([np.arange(f.first_seq, f.end_seq) for f in frames])
    np.testing.assert_array_equal(seqs, np.arange(400))
    got = np.concatenate([f.records for f in frames])
    ref = estimate_batch("momentum", profile, block["theta_rad"], block["theta_dot_rad_s"],
                         block["tau_robot_nm"])
    np.testing.assert_allclose(got["tau_ankle_nm"], ref.tau_ankle_nm, rtol=1e-12, atol=1e-12)
    assert np.isnan(got["tau_ankle_std_nm"]).all()
    last = statuses(probe.messages, "mal")[-1]
    assert last["gaps"] == 0 and last["duplicates"] == 0
    # The robot with the invalid id got no pipeline at all.
    assert not statuses(probe.messages, "not.valid")
    assert "talus/robots/not.valid/estimates" not in probe.messages
    probe.wait(lambda m: any(wire.decode_json(p).get("rejected_bad_key") == 40
                             for k, v in m.items() if k.startswith("talus/workers/")
                             for _, p in v), timeout=10, what="worker status")
    json.dumps(last)
