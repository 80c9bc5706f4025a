"""Friction-aware impedance identification against simulated truth: Talus's
simulator (stick-slip with a Stribeck term) and a plant integrated here without one."""

from __future__ import annotations

import re

import numpy as np
import pytest

from estimation.errors import IdentificationError
from estimation.identify.excitation import simulated_share, sufficient_perturbation
from estimation.identify.friction_aware import identify_impedance_friction_aware
from estimation.profile import FrictionParams
from estimation.sim import run_protocol
from estimation.sim.plant import THESIS_FRICTION
from tests.estimation.identify import friction_plants

TRUTH = friction_plants.CASE_STUDY


def _friction(scale: float) -> FrictionParams:
    f = THESIS_FRICTION
    return FrictionParams(f.static_nm * scale, f.coulomb_nm * scale,
                          f.viscous_nm_s_per_rad * scale, f.stick_velocity_rad_s)


def _check(fit, rel=0.10, max_se=0.05):
    for name, true in TRUTH.items():
        assert fit.values()[name] == pytest.approx(true, rel=rel), name
        assert 0 < fit.uncertainties()[name] < max_se * true, name


def _sim(scale, peak, seed=1):
    proto = {"name": "id", "setup": "ankle", "phases": [{
        "label": "identification", "duration_s": 60, "kv": 5, "bv": 0,
        "perturbation": {"kind": "random", "amplitude_nm": peak, "bandwidth_hz": 100}}]}
    return run_protocol(proto, seed=seed, friction_scale=scale).columns


@pytest.mark.parametrize("scale, peak", [(1.0, 22.5), (0.5, 15.0), (0.1, 15.0)])
def test_simulator_within_ten_percent(scale, peak):
    c = _sim(scale, peak)
    assert np.mean(np.abs(c["theta_dot_true_rad_s"]) > 0.05) >= 0.45
    fit = identify_impedance_friction_aware(
        c["t_s"], c["theta_rad"], c["tau_robot_nm"], friction=_friction(scale),
        kv_nm_per_rad=5.0, theta_dot_rad_s=c["theta_dot_rad_s"])
    _check(fit)
    # the plain fit sees Coulomb friction as damping: its bias is reported, and large
    bias = fit.friction_bias()
    assert bias is not None and bias["damping_nm_s_per_rad"] > 0.15
    assert 0.3 < fit.moving_share <= 1.0 and 0 < fit.rows_share < fit.moving_share


@pytest.mark.parametrize("scale, peak", [(1.0, 20.0), (1.0, 25.0), (0.25, 15.0), (0.1, 25.0)])
def test_independent_plant_within_ten_percent(scale, peak):
    c = friction_plants.run(scale=scale, amplitude_nm=peak, seed=3)
    f = FrictionParams(*(scale * x for x in friction_plants.THESIS_FRICTION), 0.05)
    fit = identify_impedance_friction_aware(c["t_s"], c["theta_rad"], c["tau_robot_nm"],
                                            friction=f, kv_nm_per_rad=5.0, plain=False)
    _check(fit)


def test_thesis_run_refused_with_a_sufficient_amplitude():
    c = friction_plants.run(scale=1.0, amplitude_nm=7.7, seed=3)
    f = FrictionParams(*friction_plants.THESIS_FRICTION, 0.05)
    with pytest.raises(IdentificationError, match=r"barely moves.*N m peak") as info:
        identify_impedance_friction_aware(c["t_s"], c["theta_rad"], c["tau_robot_nm"],
                                          friction=f, kv_nm_per_rad=5.0,
                                          theta_dot_rad_s=c["theta_dot_rad_s"])
    peak = float(re.search(r"of ([0-9.]+) N m peak", str(info.value)).group(1))
    assert 10.0 < peak < 25.0
    # the amplitude named does what it says: the joint moves about half the time or more,
    # and the fit is then within 10 %
    c = friction_plants.run(scale=1.0, amplitude_nm=peak, seed=4)
    assert np.mean(c["theta_dot_true_rad_s"] != 0) >= 0.45
    fit = identify_impedance_friction_aware(c["t_s"], c["theta_rad"], c["tau_robot_nm"],
                                            friction=f, kv_nm_per_rad=5.0, plain=False)
    _check(fit, max_se=0.08)


def test_sufficient_perturbation_scales_with_friction():
    kw = {"kv_nm_per_rad": 5.0, "stiffness_nm_per_rad": 29.78}
    full = sufficient_perturbation(friction=_friction(1.0), **kw)
    tenth = sufficient_perturbation(friction=_friction(0.1), **kw)
    none = sufficient_perturbation(friction=_friction(0.0), **kw)
    assert none.peak_nm == 0.0
    assert tenth.peak_nm < full.peak_nm
    assert 0.15 < full.rms_nm / full.peak_nm < 0.4
    # at the advised peak the loop moves the target share (bisection to ~2 %)
    share = simulated_share(full.peak_nm, inertia_kg_m2=0.04, damping_nm_s_per_rad=1.992,
                            stiffness_nm_per_rad=29.78, kv_nm_per_rad=5.0,
                            friction=_friction(1.0), seed=11)
    assert share == pytest.approx(full.target_share, abs=0.05)
    assert "N m peak" in full.sentence() and full.within_robot_limit


def test_methods_and_bad_input():
    c = friction_plants.run(scale=0.5, amplitude_nm=15.0, seed=5, duration_s=40.0)
    f = FrictionParams(*(0.5 * x for x in friction_plants.THESIS_FRICTION), 0.05)
    for method in ("joint", "frequency"):
        fit = identify_impedance_friction_aware(c["t_s"], c["theta_rad"], c["tau_robot_nm"],
                                                friction=f, kv_nm_per_rad=5.0, method=method,
                                                plain=False)
        assert fit.values()["stiffness_nm_per_rad"] == pytest.approx(29.78, rel=0.1)
    with pytest.raises(IdentificationError, match="method must be"):
        identify_impedance_friction_aware(c["t_s"], c["theta_rad"], c["tau_robot_nm"],
                                          friction=f, kv_nm_per_rad=5.0, method="magic")
    bad = c["theta_rad"].copy()
    bad[10] = np.nan
    with pytest.raises(IdentificationError, match="non-finite"):
        identify_impedance_friction_aware(c["t_s"], bad, c["tau_robot_nm"], friction=f,
                                          kv_nm_per_rad=5.0)


def test_auto_corrects_a_wrong_coulomb_level():
    # B is sensitive to the Coulomb level (dB ~ dtau_c E|v| / E[v^2]): a ramp 5 % off
    # biases the fixed-friction fit; "auto" sees the joint fit disagree and uses it
    c = friction_plants.run(scale=1.0, amplitude_nm=20.0, seed=13)
    ts, tc, tv = friction_plants.THESIS_FRICTION
    off = FrictionParams(ts, 0.95 * tc, tv, 0.05)
    fixed = identify_impedance_friction_aware(c["t_s"], c["theta_rad"], c["tau_robot_nm"],
                                              friction=off, kv_nm_per_rad=5.0, plain=False,
                                              method="time-domain")
    auto = identify_impedance_friction_aware(c["t_s"], c["theta_rad"], c["tau_robot_nm"],
                                             friction=off, kv_nm_per_rad=5.0, plain=False)
    b = TRUTH["damping_nm_s_per_rad"]
    assert abs(fixed.damping_nm_s_per_rad / b - 1) > 0.10
    assert auto.coulomb_check["used"] == "fitted" and not auto.coulomb_check["agrees"]
    assert auto.coulomb_nm == pytest.approx(tc, rel=0.03)
    _check(auto)
    # with the right level the profile's is kept
    right = identify_impedance_friction_aware(
        c["t_s"], c["theta_rad"], c["tau_robot_nm"], kv_nm_per_rad=5.0, plain=False,
        friction=FrictionParams(ts, tc, tv, 0.05))
    assert right.coulomb_check["used"] == "profile"
    _check(right)


def test_zero_order_hold_correction_on_a_linear_plant():
    # the RK4 plant of tests/estimation/identify/plants.py holds the torque over each step; with
    # the half-sample hold taken into account the fit is within 1 % without friction
    from tests.estimation.identify import plants
    t, th, _, tau, _ = plants.perturbation(amplitude_nm=15.0, duration_s=30.0, seed=3)
    fit = identify_impedance_friction_aware(t, th, tau, kv_nm_per_rad=5.0, plain=False,
                                            friction=FrictionParams(0.0, 0.0, 0.0, 0.05))
    for name, true in TRUTH.items():
        assert fit.values()[name] == pytest.approx(true, rel=0.01), name


def test_reference_recording_without_friction(recordings_dir):
    # the independent simulator's identification run (no friction, 7.7 N m): the
    # friction-aware fit with a frictionless profile agrees with the README's truth
    from sessions.recording_csv import read_recording
    r = read_recording(recordings_dir / "ankle-identification-kv5.csv.gz")
    fit = identify_impedance_friction_aware(r.t_s, r.theta_rad, r.tau_robot_nm,
                                            friction=FrictionParams(0.0, 0.0, 0.0, 0.05),
                                            kv_nm_per_rad=5.0,
                                            theta_dot_rad_s=r.theta_dot_rad_s)
    _check(fit, rel=0.05)
    assert abs(fit.friction_bias()["stiffness_nm_per_rad"]) < 0.05
