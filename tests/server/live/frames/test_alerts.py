"""Safety alerts that do not flap: a signal held at a limit (noise around it) raises one
alert that stays raised; the alert clears only after its signal stays inside the clear
level for CLEAR_HOLD_S, and never sooner than MIN_ON_S after it was raised; raising is
not delayed; the messages say in plain words what happened and what to do."""

from __future__ import annotations

import numpy as np
import pytest

from server.live import wire
from server.live.frames.alerts import CLEAR_HOLD_S, MIN_ON_S, AlertChecker

DT = 0.0005
FRAME = 20


def _run(chk: AlertChecker, tau_active: np.ndarray) -> list[dict]:
    """The alerts of a 2 kHz stream of active torque, in frames of 20 samples."""
    n = tau_active.size
    t = np.arange(n) * DT
    z = np.zeros(n)
    out = []
    for i in range(0, n, FRAME):
        s = slice(i, i + FRAME)
        out += [wire.decode_json(m) for m in chk.check(i, t[s], z[s], z[s], tau_active[s])]
    return out


def test_a_signal_held_at_the_limit_raises_once_and_stays_raised():
    rng = np.random.default_rng(3)
    limit = 2.0
    # 20 s sitting on the limit: noise of 0.1 N m and a slow 0.5 Hz sway of 0.15 N m cross
    # both the limit and the clear level (0.95 limit) again and again
    n = int(20.0 / DT)
    t = np.arange(n) * DT
    tau = limit + 0.15 * np.sin(2 * np.pi * 0.5 * t) + 0.1 * rng.standard_normal(n)
    flapping = _run(AlertChecker("f0", limit, min_on_s=0.0, clear_hold_s=0.0), tau)
    assert len(flapping) > 100            # the hysteresis levels alone: it flaps
    held = _run(AlertChecker("f1", limit), tau)
    assert [(a["kind"], a["state"]) for a in held] == [("active_torque", "raised")]
    assert held[0]["priority"] == "high"
    assert held[0]["message"].startswith("Active torque ")
    assert "ask the subject to ease off" in held[0]["message"]
    assert "active_torque" not in held[0]["message"]


def test_clears_after_the_hold_and_not_before_the_minimum_on_time():
    limit = 2.0
    dip_s = CLEAR_HOLD_S + 1.0
    # a short crossing (10 ms), then well inside the limit: cleared at MIN_ON_S after the
    # raise (the hold ends sooner)
    n = int((MIN_ON_S + 1.0) / DT)
    tau = np.zeros(n)
    tau[100:120] = 3.0
    msgs = _run(AlertChecker("c1", limit), tau)
    assert [m["state"] for m in msgs] == ["raised", "cleared"]
    on_s = msgs[1]["t_s"] - msgs[0]["t_s"]
    assert on_s == pytest.approx(MIN_ON_S, abs=DT)
    # a long crossing, then a dip inside: cleared CLEAR_HOLD_S into the dip
    n = int((MIN_ON_S + 5.0 + dip_s) / DT)
    tau = np.full(n, 3.0)
    start = int((MIN_ON_S + 5.0) / DT)
    tau[start:] = 0.0
    msgs = _run(AlertChecker("c2", limit), tau)
    assert [m["state"] for m in msgs] == ["raised", "cleared"]
    assert msgs[1]["t_s"] - start * DT == pytest.approx(CLEAR_HOLD_S, abs=DT)
    assert msgs[1]["message"] == "Active torque back under the subject's 2 N·m limit."


def test_a_return_to_the_limit_restarts_the_clear_wait_and_raising_is_at_once():
    limit = 2.0
    n = int(12.0 / DT)
    tau = np.full(n, 3.0)
    a, b = int(5.0 / DT), int((5.0 + CLEAR_HOLD_S - 0.5) / DT)
    tau[a:b] = 0.0                          # inside, but not for CLEAR_HOLD_S
    tau[b:b + 10] = 1.95                    # between the clear level and the limit
    tau[b + 10:] = 0.0
    msgs = _run(AlertChecker("r1", limit), tau)
    assert [m["state"] for m in msgs] == ["raised", "cleared"]
    assert msgs[1]["t_s"] == pytest.approx((b + 10) * DT + CLEAR_HOLD_S, abs=DT)
    # the very first sample over the limit raises (no delay)
    tau = np.zeros(400)
    tau[237] = 2.5
    msgs = _run(AlertChecker("r2", limit), tau)
    assert [(m["state"], m["seq"]) for m in msgs] == [("raised", 237)]


def test_the_angle_and_robot_torque_messages_say_what_to_do():
    chk = AlertChecker("m1", min_on_s=0.0, clear_hold_s=0.0)
    t = np.arange(4) * DT
    theta = np.radians([0.0, 26.0, 0.0, -46.0])
    tau_robot = np.array([0.0, 0.0, 24.0, 0.0])
    msgs = [wire.decode_json(m) for m in chk.check(0, t, theta, tau_robot, np.zeros(4))]
    text = {(m["kind"], m["state"]): m["message"] for m in msgs}
    assert text[("rom_dorsiflexion", "raised")] == (
        "Ankle angle 26.0° is past the dorsiflexion limit (25°): check the foot and the "
        "reference; stop the robot if it does not come back.")
    assert text[("robot_torque", "raised")].endswith("stop the robot if it stays there.")
    assert text[("rom_plantarflexion", "raised")].startswith("Ankle angle -46.0° is past the "
                                                             "plantarflexion limit (-45°)")
    assert all(m["priority"] == "high" for m in msgs)
