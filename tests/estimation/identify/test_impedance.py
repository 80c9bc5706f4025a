"""Impedance from a perturbation run (eq. 3.12-3.14): the reference recording, plants
integrated here, the Bode data, and refusals."""

from __future__ import annotations

import numpy as np
import pytest

from estimation.errors import IdentificationError
from estimation.identify import identify_impedance, perturbation_torque
from sessions.recording_csv import read_recording
from tests.estimation.identify import plants

CASE_STUDY = {"inertia_kg_m2": 0.04, "damping_nm_s_per_rad": 1.992,
              "stiffness_nm_per_rad": 29.78}


def _check(fit, truth, rel=0.05, k_se=2.0):
    values, ses = fit.values(), fit.uncertainties()
    for name, true in truth.items():
        assert values[name] == pytest.approx(true, rel=rel), name
        assert 0 < ses[name] < 0.05 * true, (name, ses[name])
        assert abs(values[name] - true) <= k_se * ses[name], (name, values[name], ses[name])


@pytest.fixture(scope="module")
def reference_run(recordings_dir):
    return read_recording(recordings_dir / "ankle-identification-kv5.csv.gz")


@pytest.fixture(scope="module")
def reference_fit(reference_run):
    r = reference_run
    return identify_impedance(r.t_s, r.theta_rad, r.theta_dot_rad_s, r.tau_robot_nm,
                              kv_nm_per_rad=5.0, bv_nm_s_per_rad=0.0)


def test_reference_recording(reference_fit):
    fit = reference_fit
    # the uncertainty covers the error at one standard error on this recording
    _check(fit, CASE_STUDY, k_se=1.0)
    assert fit.input_source.startswith("tau_robot_nm - control")
    # the thesis's fit band: up to 6 Hz, and coherence well above its 0.81
    assert fit.band_hz[1] <= 6.0 + 1e-9
    assert fit.mean_coherence > 0.81
    assert fit.r2 > 0.99
    # K_v comes off the fitted closed-loop stiffness and the DC reading
    s = fit.summary()
    assert s["closed_loop"]["stiffness_nm_per_rad"] == pytest.approx(
        fit.stiffness_nm_per_rad + 5.0)
    assert fit.stiffness_from_dc_nm_per_rad == pytest.approx(
        fit.dc_impedance_nm_per_rad - 5.0)


def test_bode_data(reference_fit):
    data = reference_fit.bode_data()
    keys = {"frequency_hz", "magnitude_db", "phase_deg", "coherence", "model_magnitude_db",
            "model_phase_deg", "band_hz"}
    assert keys <= set(data)
    n = len(data["frequency_hz"])
    assert n > 100
    assert all(len(data[k]) == n for k in keys - {"band_hz"})
    f = np.asarray(data["frequency_hz"])
    model_db = np.asarray(data["model_magnitude_db"])
    est_db = np.asarray(data["magnitude_db"])
    band = f <= 6.0
    # model and estimate agree to a fraction of a dB over the band; DC level is K + K_v
    assert np.max(np.abs(model_db[band] - est_db[band])) < 0.5
    assert 10 ** (model_db[0] / 20) == pytest.approx(29.78 + 5.0, rel=0.02)


@pytest.mark.parametrize("truth, kv, bv", [
    (dict(inertia=0.04, damping=1.992, stiffness=29.78), 5.0, 0.0),
    (dict(inertia=0.0281, damping=0.761, stiffness=20.0), 5.0, 0.0),   # mock-up + spring
    (dict(inertia=0.045, damping=3.0, stiffness=55.0), 10.0, 1.0),     # stiff subject
])
def test_rk4_plants(truth, kv, bv):
    t, th, thd, tau, pert = plants.perturbation(**truth, kv=kv, bv=bv, duration_s=40.0,
                                                torque_noise=0.05, seed=3)
    fit = identify_impedance(t, th, thd, tau, kv_nm_per_rad=kv, bv_nm_s_per_rad=bv)
    _check(fit, {"inertia_kg_m2": truth["inertia"], "damping_nm_s_per_rad": truth["damping"],
                 "stiffness_nm_per_rad": truth["stiffness"]})


def test_perturbation_column_and_reconstruction_agree():
    t, th, thd, tau, pert = plants.perturbation(duration_s=20.0, seed=1)
    rebuilt = perturbation_torque(th, thd, tau, 5.0, 0.0)
    np.testing.assert_allclose(rebuilt, pert, atol=1e-9)
    a = identify_impedance(t, th, thd, tau, kv_nm_per_rad=5.0)
    b = identify_impedance(t, th, thd, tau, kv_nm_per_rad=5.0, tau_perturbation_nm=pert)
    assert b.input_source == "tau_perturbation_nm"
    assert b.inertia_kg_m2 == pytest.approx(a.inertia_kg_m2, rel=1e-6)


def test_refuses_too_short():
    t, th, thd, tau, _ = plants.perturbation(duration_s=5.0)
    with pytest.raises(IdentificationError, match="too short"):
        identify_impedance(t, th, thd, tau, kv_nm_per_rad=5.0)


def test_refuses_no_excitation():
    # the controller alone holding the joint: only angle noise, no perturbation
    t, th, thd, tau, _ = plants.perturbation(duration_s=20.0, amplitude_nm=1e-9)
    with pytest.raises(IdentificationError, match="no excitation"):
        identify_impedance(t, th, thd, tau, kv_nm_per_rad=5.0)


def test_refuses_low_coherence():
    # the angle drowned in sensor noise: the response does not follow the perturbation
    t, th, thd, tau, pert = plants.perturbation(duration_s=20.0, amplitude_nm=1.0,
                                                theta_noise=0.05)
    with pytest.raises(IdentificationError, match="coherence too low"):
        identify_impedance(t, th, thd, tau, kv_nm_per_rad=5.0, tau_perturbation_nm=pert)


def test_refuses_a_ramp(recordings_dir):
    # a friction ramp is the wrong protocol; it is also far too short
    r = read_recording(recordings_dir / "friction-ramp-10nm-per-s.csv.gz")
    with pytest.raises(IdentificationError, match="too short"):
        identify_impedance(r.t_s, r.theta_rad, r.theta_dot_rad_s, r.tau_robot_nm,
                           kv_nm_per_rad=5.0)
    # a long open-loop ramp: not broadband
    t = np.arange(40000) / 2000.0
    tau = 0.5 * t
    theta = tau / 35.0
    with pytest.raises(IdentificationError, match="wrong protocol"):
        identify_impedance(t, theta, np.gradient(theta, t), tau, kv_nm_per_rad=0.0)


def test_refuses_a_sine_tracking_run(recordings_dir):
    # mock-up Test 2 with K_v 30/60/90 read as if K_v were 30 throughout
    r = read_recording(recordings_dir / "mockup-test2-light-friction.csv.gz")
    with pytest.raises(IdentificationError, match="wrong protocol"):
        identify_impedance(r.t_s, r.theta_rad, r.theta_dot_rad_s, r.tau_robot_nm,
                           kv_nm_per_rad=30.0, bv_nm_s_per_rad=5.0,
                           theta_ref_rad=r.theta_ref_rad)
