"""Friction from a torque ramp (eq. 3.8-3.11): thesis arithmetic, the reference ramp,
closed-form plants, and refusals."""

from __future__ import annotations

import numpy as np
import pytest

from estimation.errors import IdentificationError
from estimation.identify import identify_friction, thesis_arithmetic
from sessions.recording_csv import read_recording
from tests.estimation.identify import plants

TRUTH = {"static_nm": 3.88, "coulomb_nm": 3.76, "viscous_nm_s_per_rad": 0.61}


def _fields(fit):
    return {"static_nm": (fit.static_nm, fit.static_se_nm),
            "coulomb_nm": (fit.coulomb_nm, fit.coulomb_se_nm),
            "viscous_nm_s_per_rad": (fit.viscous_nm_s_per_rad, fit.viscous_se_nm_s_per_rad)}


def test_thesis_arithmetic_eq_3_9_3_10():
    out = thesis_arithmetic(inertia_kg_m2=0.0281)
    # eq. 3.9: 10 / 16.36 = 0.611; eq. 3.10: 6.158 / 16.36 * 10 = 3.764
    assert out["viscous_nm_s_per_rad"] == pytest.approx(10 / 16.36, rel=1e-12)
    assert out["viscous_nm_s_per_rad"] == pytest.approx(0.61, abs=0.0015)
    assert out["coulomb_nm"] == pytest.approx(3.76, abs=0.005)
    # the inertia lag I a = 0.0281 * 16.36 = 0.4597 N m comes off
    assert out["coulomb_corrected_nm"] == pytest.approx(3.764059 - 0.0281 * 16.36, abs=1e-5)


@pytest.fixture(scope="module")
def reference_ramp(recordings_dir):
    return read_recording(recordings_dir / "friction-ramp-10nm-per-s.csv.gz")


@pytest.mark.parametrize("inertia", [None, 0.0281])
def test_reference_ramp_is_unbiased(reference_ramp, inertia):
    r = reference_ramp
    fit = identify_friction(r.t_s, r.theta_rad, r.theta_dot_rad_s, r.tau_robot_nm,
                            inertia_kg_m2=inertia)
    # eq. 3.10 as printed reads the inertia's lag as Coulomb friction (README: ~4.2)
    assert fit.coulomb_naive_nm == pytest.approx(4.2, abs=0.05)
    assert fit.coulomb_naive_nm - fit.coulomb_nm == pytest.approx(
        fit.inertia_kg_m2 * fit.line_slope_rad_per_s2, rel=1e-9)
    for name, (value, se) in _fields(fit).items():
        assert value == pytest.approx(TRUTH[name], rel=0.05), name
        assert abs(value - TRUTH[name]) <= 2 * se + 1e-12, (name, value, se)
    assert fit.inertia_kg_m2 == pytest.approx(0.0281, rel=0.05)
    assert fit.stick_velocity_rad_s > 0


def test_ode_route_agrees_on_reference(reference_ramp):
    r = reference_ramp
    a = identify_friction(r.t_s, r.theta_rad, r.theta_dot_rad_s, r.tau_robot_nm)
    b = identify_friction(r.t_s, r.theta_rad, r.theta_dot_rad_s, r.tau_robot_nm, method="ode")
    assert b.method == "ode"
    assert b.coulomb_nm == pytest.approx(a.coulomb_nm, rel=0.01)
    assert b.viscous_nm_s_per_rad == pytest.approx(a.viscous_nm_s_per_rad, rel=0.01)


@pytest.mark.parametrize("kw", [
    dict(m=5.0, inertia=0.05, static=2.3, coulomb=2.0, viscous=0.4, duration_s=2.5),
    dict(m=-10.0, duration_s=1.6),                       # a falling ramp, mirrored
    dict(m=8.0, offset_nm=0.5, static=3.0, coulomb=3.0, viscous=0.8, inertia=0.03),
])
def test_closed_form_plants(kw):
    t, th, v, tau = plants.ramp(**kw)
    full = dict(inertia=0.0281, static=3.88, coulomb=3.76, viscous=0.61)
    full.update({k: kw[k] for k in full if k in kw})
    fit = identify_friction(t, th, v, tau)
    assert fit.static_nm == pytest.approx(full["static"], rel=0.02)
    assert fit.coulomb_nm == pytest.approx(full["coulomb"], rel=0.02)
    assert fit.viscous_nm_s_per_rad == pytest.approx(full["viscous"], rel=0.01)
    assert fit.inertia_kg_m2 == pytest.approx(full["inertia"], rel=0.05)
    assert np.sign(fit.ramp_slope_nm_per_s) == np.sign(kw["m"])


def test_refuses_too_short():
    t, th, v, tau = plants.ramp(duration_s=0.05)
    with pytest.raises(IdentificationError, match="too short"):
        identify_friction(t, th, v, tau)


def test_refuses_no_excitation():
    t, th, v, _ = plants.ramp()
    with pytest.raises(IdentificationError, match="no excitation"):
        identify_friction(t, np.zeros_like(th), v * 0, np.zeros_like(t))


def test_refuses_a_torque_that_is_not_a_ramp():
    t, th, v, tau = plants.ramp()
    sine = 5 * np.sin(2 * np.pi * 0.25 * t * 4)
    with pytest.raises(IdentificationError, match="not a torque ramp"):
        identify_friction(t, th, v, sine)


def test_refuses_a_ramp_below_breakaway():
    # the ramp ends at 3 N m, under the 3.88 N m static friction: the joint never moves
    t, th, v, tau = plants.ramp(duration_s=0.3)
    with pytest.raises(IdentificationError, match="never breaks away"):
        identify_friction(t, th, v, tau)
