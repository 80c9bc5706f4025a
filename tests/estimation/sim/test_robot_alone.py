"""A robot with a subject runs the daily robot check alone (the subject's foot off the
plate) and goes back to the subject, idle, when it ends; the check then reads the robot's
own friction each way and the foot-plate's gravity torque."""

from __future__ import annotations

import numpy as np
import pytest

from estimation.identify.robot_check import default_robot_profile, gravity_of, robot_check
from estimation.sim import Simulation
from estimation.sim.controller import ControllerError
from estimation.sim.protocols import (
    ROBOT_CHECK_RAMP_NM_PER_S,
    ProtocolError,
    robot_check_protocol,
    robot_check_ramp,
)

SCALE = 0.1        # the stack's robot: a tenth of the thesis's friction


def _robot(seed=0):
    sim = Simulation("ankle-test3", loop=True, friction_scale=SCALE, seed=seed)
    sim.step(3000)
    sim.pop_controller_changes()
    return sim


def test_the_ramp_suits_the_robots_friction():
    grav = gravity_of(default_robot_profile())
    assert robot_check_ramp(3.88, grav) == pytest.approx(ROBOT_CHECK_RAMP_NM_PER_S, rel=0.01)
    assert robot_check_ramp(0.388, grav) == pytest.approx(0.64, abs=0.01)


@pytest.mark.parametrize("seed", [0, 1])
def test_the_check_runs_alone_and_reads_the_robots_friction(seed):
    sim = _robot(seed)
    true = sim.plant.friction
    proto = robot_check_protocol(robot_check_ramp(true.static_nm,
                                                  gravity_of(default_robot_profile())))
    start = sim.start_protocol(proto)
    assert (start.protocol, start.phase) == ("robot-check", "park-low")
    n = int(round(proto.duration_s / sim.dt_s))
    b = sim.step(n + 2000)
    changes = sim.pop_controller_changes()
    phases = [(c.protocol, c.phase) for c in changes]
    assert phases[:6] == [("robot-check", p) for p in
                          ("park-low", "ramp-up", "park-high", "ramp-down", "park-mid",
                           "sweep")]
    # it ends on time, the robot back with its subject, idle
    assert (changes[6].seq - start.seq, changes[6].mode, changes[6].protocol) == (n, "idle",
                                                                                  None)
    assert sim.subject is not None and sim.protocol.name == "ankle-test3"
    inside = slice(0, n)
    assert np.all(b["tau_ext_nm"][inside] == 0.0)          # no subject torque on the plate
    assert np.any(b["tau_ext_nm"][n:] != 0.0)              # the subject's ankle again
    res = robot_check(b["t_s"][inside], b["theta_rad"][inside],
                      b["theta_dot_rad_s"][inside], b["tau_robot_nm"][inside],
                      b["phase"][inside], default_robot_profile())
    for way in ("+", "-"):
        assert res.friction[way].static_nm == pytest.approx(true.static_nm, rel=0.05)
        assert res.friction[way].coulomb_nm == pytest.approx(true.coulomb_nm, rel=0.05)
    assert res.gravity_torque_nm == pytest.approx(gravity_of(default_robot_profile()),
                                                  abs=0.1)


def test_a_stop_mid_check_goes_back_to_the_subject():
    sim = _robot()
    sim.start_protocol("robot-check")
    sim.step(8000)
    state = sim.stop()
    assert (state.mode, state.protocol) == ("idle", None)
    assert sim.subject is not None and sim.protocol.name == "ankle-test3"
    b = sim.step(2000)
    assert np.any(b["tau_ext_nm"] != 0.0)


def test_other_set_ups_protocols_are_still_refused():
    sim = _robot()
    with pytest.raises(ControllerError, match="mockup set-up"):
        sim.start_protocol("mockup-test2")
    with pytest.raises(ProtocolError, match="ramp_nm_per_s must be in"):
        robot_check_protocol(50.0)
