"""The robot's controller with real processes on loopback: a router, ``talus
robot-sim`` as started by hand, a worker with a store, and a Zenoh probe.

References: eq. 3.5 in closed form on the samples the robot sent, the seq the robot names,
and the store's own samples for "the phase starts at this sample".
"""

from __future__ import annotations

import json
import time

import numpy as np
import pytest

from tests.server.live.conftest import command, free_port, last_status, recording_stack

pytestmark = pytest.mark.integration   # processes, Zenoh or a real server

B_V = 5.0


def _controller(messages, robot_id):
    return [json.loads(p) for _, p in messages.get(f"talus/robots/{robot_id}/controller", [])]


def _samples(messages, robot_id):
    from server.live.wire import decode_samples
    frames = [decode_samples(p) for _, p in messages.get(f"talus/robots/{robot_id}/samples", [])]
    seqs = np.concatenate([np.arange(f.first_seq, f.end_seq) for f in frames])
    rec = np.concatenate([f.records for f in frames])
    return seqs, rec


def _router(components):
    ep = f"tcp/127.0.0.1:{free_port()}"
    components("router", "--listen", ep).wait_for("talus router: listening")
    return ep


def test_a_command_changes_the_robots_gains_at_the_sample_it_names(components, probes):
    ep = _router(components)
    probe = probes("client", connect=[ep])
    probe.subscribe("talus/robots/c1/samples")
    probe.subscribe("talus/robots/c1/controller")
    robot = components("robot-sim", "--robot-id", "c1", "--zenoh-mode", "client",
                       "--zenoh-connect", ep)
    robot.wait_for("talus robot-sim: publishing")
    probe.wait(lambda m: _controller(m, "c1"), what="the first controller message")
    first = _controller(probe.messages, "c1")[0]
    assert first["protocol"] == "mockup-test2" and first["accepts_commands"] is True
    assert first["k_v_nm_per_rad"] == 30.0 and first["seq"] == 0

    acks = []
    for kv in (60.0, 0.0):
        probe.wait(lambda m: len(m.get("talus/robots/c1/samples", [])) > 100 * (len(acks) + 1),
                   what="samples")
        ack = command(probe, "c1", json.dumps({"v": 1, "k_v_nm_per_rad": kv}).encode())
        assert ack["ok"] is True and ack["k_v_nm_per_rad"] == kv and isinstance(ack["seq"], int)
        acks.append(ack)
        probe.wait(lambda m, s=ack["seq"], kv=kv: any(
            c["seq"] == s and c["k_v_nm_per_rad"] == kv for c in _controller(m, "c1")),
            what=f"controller message with K_v {kv}")
        probe.wait(lambda m, s=ack["seq"]: _samples(m, "c1")[0][-1] > s + 6000,
                   timeout=20, what="3 s of samples under the new K_v")

    seqs, rec = _samples(probe.messages, "c1")
    assert np.array_equal(seqs, np.arange(seqs[0], seqs[0] + len(seqs)))    # no gap

    def law(kv, sl):
        return kv * (rec["theta_ref_rad"][sl] - rec["theta_rad"][sl]) \
            - B_V * rec["theta_dot_rad_s"][sl]

    bounds = [(30.0, 0, acks[0]["seq"]), (60.0, acks[0]["seq"], acks[1]["seq"]),
              (0.0, acks[1]["seq"], int(seqs[-1]) + 1)]
    for kv, s0, s1 in bounds:
        sl = slice(s0 - int(seqs[0]), s1 - int(seqs[0]))
        residual = rec["tau_robot_nm"][sl] - law(kv, sl)
        # eq. 3.5 with this K_v from exactly its first sample (the rest: 0.05 N m noise)
        assert np.max(np.abs(residual)) < 0.35, (kv, np.max(np.abs(residual)))
    # the sample before each change still ran under the old gain
    for (kv_old, _, s), _next in zip(bounds[:-1], bounds[1:], strict=True):
        i = s - 1 - int(seqs[0])
        assert abs(rec["tau_robot_nm"][i] - law(kv_old, slice(i, i + 1))[0]) < 0.35
    rms = {kv: float(np.sqrt(np.mean(rec["tau_robot_nm"][s0 - int(seqs[0]) + 1000:
                                                         s0 - int(seqs[0]) + 7000] ** 2)))
           for kv, s0, _ in bounds[1:]}
    print(f"RMS tau_robot: K_v 60 {rms[60.0]:.3f} N m, K_v 0 {rms[0.0]:.3f} N m")
    assert rms[0.0] <= rms[60.0] / 5

    # bad commands: refused by name, and the robot keeps publishing
    neg = command(probe, "c1", b'{"v": 1, "k_v_nm_per_rad": -5}')
    assert neg["ok"] is False and "k_v" in neg["error"] and neg["field"] == "k_v_nm_per_rad"
    for payload, field in ((b"not json at all", "payload"), (b'{"v": 1, "mode": "run"}', "mode"),
                           (b'{"v": 1, "b_v_nm_s_per_rad": 99}', "b_v_nm_s_per_rad"),
                           (b'{"v": 1, "protocol": "nope"}', "protocol"), (b"\xff\x00", "payload"),
                           (b"", "payload"), (b"[]", "payload")):
        got = command(probe, "c1", payload)
        assert got["ok"] is False and got["field"] == field and field in got["error"], got
    n = len(probe.messages["talus/robots/c1/samples"])
    probe.wait(lambda m: len(m["talus/robots/c1/samples"]) > n + 100, what="still publishing")
    assert robot.proc.poll() is None


def test_a_sessions_phases_are_the_robots_state_changes_to_the_sample(components, probes,
                                                                       tmp_path):
    store, subject, probe = recording_stack(
        components, probes, tmp_path, "p1", "S14", status_period=0.2,
        topics=("controller", "alerts", "status"))
    probe.wait(lambda m: _controller(m, "p1"), what="controller state")
    # a mode change with nobody recording raises an alert
    ack0 = command(probe, "p1", b'{"v": 1, "mode": "active-1"}')
    assert ack0["ok"]
    probe.wait(lambda m: any(json.loads(p)["kind"] == "mode_change"
                             for _, p in m.get("talus/robots/p1/alerts", [])),
               what="mode_change alert")
    # the session starts at the first frame the worker takes after it learns of it: wait
    # until the worker is past the command's sample (a loaded worker may still hold older
    # frames, whose state, passive, would then rightly open the session)
    probe.wait(lambda m: (s := last_status(m, "p1")) and s["last_seq"] >= ack0["seq"],
               what="the worker past the command's sample")

    sess = store.start_session(subject["id"], "p1", "kalman", {"max_kv_nm_per_rad": 50.0})
    deadline = time.monotonic() + 20
    while store.session_info(sess["id"])["n_samples"] < 4000:
        assert time.monotonic() < deadline, "the session records nothing"
        time.sleep(0.1)
    ack = command(probe, "p1", b'{"v": 1, "mode": "active-2", "k_v_nm_per_rad": 60}')
    assert ack["ok"] and ack["mode"] == "active-2" and ack["k_v_nm_per_rad"] == 60.0
    # K_v 60 is above the session's limit for the subject (50): an alert
    probe.wait(lambda m: any(json.loads(p)["kind"] == "kv_limit"
                             and json.loads(p)["state"] == "raised"
                             for _, p in m.get("talus/robots/p1/alerts", [])),
               what="kv_limit alert")
    while store.session_info(sess["id"])["last_sample_t_s"] < ack["t_s"] + 1.0:
        assert time.monotonic() < deadline + 30, "the session stopped recording"
        time.sleep(0.1)
    ack2 = command(probe, "p1", b'{"v": 1, "k_v_nm_per_rad": 40}')
    assert ack2["ok"] and ack2["seq"] > ack["seq"]
    while store.session_info(sess["id"])["last_sample_t_s"] < ack2["t_s"] + 1.0:
        assert time.monotonic() < deadline + 30, "the session stopped recording"
        time.sleep(0.1)
    store.stop_session(sess["id"])
    phases = store.get_session(sess["id"])["phases"]
    tail = [(p["mode"], p["k_v"], p["b_v"]) for p in phases[-2:]]
    assert tail == [("active-2", 60.0, 5.0), ("active-2", 40.0, 5.0)], phases
    assert phases[0]["mode"] == "active-1", phases  # in force when the session started
    data = store.read_samples(sess["id"])
    for p, a in zip(phases[-2:], (ack, ack2), strict=True):
        i = int(np.flatnonzero(data["seq"] == a["seq"])[0])
        assert p["t_start_s"] == data["t_s"][i]       # the phase starts at the named sample
        assert data["phase"][i] == "active-2" and data["phase"][i - 1] != ""
    i0 = int(np.flatnonzero(data["seq"] == ack["seq"])[0])
    assert data["phase"][i0 - 1] == "active-1" and data["phase"][i0] == "active-2"
    events = [e for e in store.get_session(sess["id"])["events"] if e["kind"] == "controller"]
    assert [e["payload"]["seq"] for e in events][-2:] == [ack["seq"], ack2["seq"]]


def test_a_robot_without_commands_says_so_and_answers_nothing(components, probes):
    ep = _router(components)
    probe = probes("client", connect=[ep])
    probe.subscribe("talus/robots/nc/controller")
    components("robot-sim", "--robot-id", "nc", "--no-commands", "--zenoh-mode", "client",
               "--zenoh-connect", ep).wait_for("talus robot-sim: publishing")
    probe.wait(lambda m: _controller(m, "nc"), what="controller state")
    assert _controller(probe.messages, "nc")[0]["accepts_commands"] is False
    replies = list(probe.session.get("talus/robots/nc/command",
                                     payload=b'{"v": 1, "k_v_nm_per_rad": 60}', timeout=1.0))
    assert replies == []
    # the state is repeated about once a second, unchanged
    probe.wait(lambda m: len(_controller(m, "nc")) >= 3, what="repeated controller state")
    assert {c["k_v_nm_per_rad"] for c in _controller(probe.messages, "nc")} == {30.0}
