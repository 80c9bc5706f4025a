"""The model of chapter 3 against the thesis's numbers and closed forms."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from estimation import model
from estimation.errors import ProfileError
from estimation.profile import Profile

GOOD = {
    "inertia_kg_m2": 0.0281, "damping_nm_s_per_rad": 0.761, "stiffness_nm_per_rad": 1.2,
    "gravity": {"mass_kg": 0.272, "com_distance_m": 0.047},
    "friction": {"static_nm": 3.88, "coulomb_nm": 3.76, "viscous_nm_s_per_rad": 0.61,
                 "stick_velocity_rad_s": 0.05},
}


def test_profile_round_trip():
    p = Profile.from_dict(GOOD)
    assert p.inertia_kg_m2 == 0.0281
    assert p.friction.coulomb_nm == 3.76
    assert Profile.from_json(json.dumps(p.to_dict())) == p


def test_reference_profile_loads(recordings_dir):
    text = (recordings_dir / "mockup-test2-light-friction.profile.json").read_text()
    p = Profile.from_json(text)
    assert p.stiffness_nm_per_rad == 0.0
    assert p.friction.static_nm == pytest.approx(0.388)


@pytest.mark.parametrize("path,value,match", [
    ("inertia_kg_m2", -0.1, "inertia_kg_m2.*> 0"),
    ("inertia_kg_m2", float("nan"), "inertia_kg_m2.*finite"),
    ("damping_nm_s_per_rad", "a lot", "damping_nm_s_per_rad.*number"),
    ("gravity.mass_kg", -1.0, "gravity.mass_kg"),
    ("friction.stick_velocity_rad_s", 0.0, "friction.stick_velocity_rad_s"),
    ("stiffness_nm_per_rad", 1e9, "stiffness_nm_per_rad.*plausible"),
])
def test_profile_refuses_bad_field(path, value, match):
    obj = json.loads(json.dumps(GOOD))
    target = obj
    *parents, leaf = path.split(".")
    for key in parents:
        target = target[key]
    target[leaf] = value
    with pytest.raises(ProfileError, match=match):
        Profile.from_dict(obj)


@pytest.mark.parametrize("missing", ["inertia_kg_m2", "gravity", "friction"])
def test_profile_refuses_missing_field(missing):
    obj = {k: v for k, v in GOOD.items() if k != missing}
    with pytest.raises(ProfileError, match=f"'{missing}' is missing"):
        Profile.from_dict(obj)


def test_profile_refuses_missing_nested_field():
    obj = json.loads(json.dumps(GOOD))
    del obj["friction"]["coulomb_nm"]
    with pytest.raises(ProfileError, match="friction.coulomb_nm"):
        Profile.from_dict(obj)


def test_anthropometrics_reproduce_table1(thesis):
    a = thesis["anthropometrics"]
    t1 = a["case_study"]["table1"]
    got = model.anthropometric_gravity(a["case_study"]["body_mass_kg"],
                                       a["case_study"]["foot_length_m"])
    assert got["m_foot_kg"] == pytest.approx(t1["m_foot_kg"], abs=5e-4)
    assert got["x_foot_m"] == pytest.approx(t1["x_foot_m"], abs=1e-6)
    assert got["mass_kg"] == pytest.approx(t1["M_kg"], abs=5e-4)
    # Table 1's l = 0.0505 m is a misprint: eq. 3.16 with its inputs gives 0.1093 m.
    assert got["com_distance_m"] == pytest.approx(0.1093, abs=5e-5)
    assert got["com_distance_m"] != pytest.approx(t1["l_m"], abs=1e-3)


def test_gravity_torque_and_slope():
    mass, com = 0.272, 0.047
    assert model.gravity_torque(0.0, mass, com) == pytest.approx(com * mass * 9.81)
    th = 0.3
    h = 1e-6
    numeric = (model.gravity_torque(th + h, mass, com) - model.gravity_torque(th - h, mass, com))
    assert model.gravity_torque_slope(th, mass, com) == pytest.approx(numeric / (2 * h), rel=1e-6)


def test_friction_model_branches():
    f = Profile.from_dict(GOOD).friction
    args = (f.static_nm, f.coulomb_nm, f.viscous_nm_s_per_rad, f.stick_velocity_rad_s)
    # Sticking: friction balances the applied torque (erratum of eq. 3.7).
    assert model.friction_torque(0.01, 2.0, *args) == 2.0
    assert model.friction_torque(-0.01, -3.0, *args) == -3.0
    # Breakaway inside the stick band: Coulomb with the sign of the applied torque.
    assert model.friction_torque(-0.01, 4.0, *args) == 3.76
    # Moving: Coulomb plus viscous, for negative velocities too (|theta_d| erratum).
    assert model.friction_torque(1.0, 0.0, *args) == pytest.approx(3.76 + 0.61)
    assert model.friction_torque(-1.0, 0.0, *args) == pytest.approx(-3.76 - 0.61)
    v = np.array([0.01, -0.01, 1.0, -1.0])
    u = np.array([2.0, 4.0, 0.0, 0.0])
    expected = [model.friction_torque(a, b, *args) for a, b in zip(v, u, strict=True)]
    np.testing.assert_allclose(model.friction_torque_nm(v, u, f), expected)


def test_impedance_control_sign():
    # Eq. 3.13's (B + B_v) needs -B_v*theta_d: a moving joint is braked.
    assert model.impedance_torque(0.0, 0.0, 1.0, 30.0, 5.0) == -5.0
    assert model.impedance_torque(0.1, 0.0, 0.0, 30.0, 5.0) == pytest.approx(3.0)


def test_passive_active_split():
    theta = np.array([0.1, -0.2])
    tau = np.array([1.0, 1.0])
    passive, active = model.passive_active_split(tau, theta, 29.78)
    np.testing.assert_allclose(passive, [-2.978, 5.956])
    np.testing.assert_allclose(passive + active, tau)
    assert math.isclose(model.DORSIFLEXION_LIMIT_RAD, math.radians(25))
