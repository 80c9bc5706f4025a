"""Estimators against closed forms and against a plant their model matches."""

from __future__ import annotations

import math

import numpy as np
import pytest

from estimation.estimators import estimate_batch
from estimation.metrics import rmse, time_lag_s
from estimation.model import gravity_torque_nm
from estimation.profile import FrictionParams, GravityParams, Profile
from tests.estimation.plant_helpers import simulate

DT = 5e-4
MOCKUP = Profile(inertia_kg_m2=0.0281, damping_nm_s_per_rad=0.761,
                 gravity=GravityParams(0.272, 0.047),
                 friction=FrictionParams(0.388, 0.376, 0.61, 0.05))
W = 2 * math.pi * 0.25


@pytest.mark.parametrize("k_i", [4.0, 0.85, 2.0])
def test_momentum_residual_is_first_order_lowpass(k_i):
    """At rest, tau_ankle = tau_G - tau_robot exactly; r lags by atan(w/k_i)/w (eq. 2.9)."""
    profile = MOCKUP.without_friction()
    t = np.arange(int(60 / DT)) * DT
    tau_true = 2.0 * np.sin(W * t)
    theta = np.zeros_like(t)
    tau_robot = gravity_torque_nm(theta, profile.gravity) - tau_true
    out = estimate_batch("momentum", profile, theta, np.zeros_like(t), tau_robot,
                         params={"k_i": k_i})
    keep = t > 20.0
    lag = time_lag_s(out.tau_ankle_nm[keep], tau_true[keep], DT)
    assert lag == pytest.approx(math.atan(W / k_i) / W, abs=1.5e-3)
    gain = np.std(out.tau_ankle_nm[keep]) / np.std(tau_true[keep])
    assert gain == pytest.approx(k_i / math.hypot(k_i, W), rel=2e-3)
    # the unfiltered estimate of eq. 2.8 is the torque itself
    np.testing.assert_allclose(out.extra["tau_unfiltered_nm"][1:], tau_true[1:], atol=2e-3)


@pytest.fixture(scope="module", params=["frictionless", "model-friction"])
def matched_plant(request):
    profile = MOCKUP.without_friction() if request.param == "frictionless" else MOCKUP
    sine = simulate(profile, 16.0, tau_known=lambda t: 2.0 * np.sin(W * t + 0.5))
    const = simulate(profile, 16.0, tau_known=lambda t: 1.5 + 0.0 * t)
    return profile, sine, const


def _run(name, profile, s, params=None):
    # the estimator alone (the plant is eq. 3.7's own, whose stick band lets a joint creep
    # with the applied torque balanced: the intervals' slow-slip friction is not its own)
    return estimate_batch(name, profile, s["theta_rad"], s["theta_dot_rad_s"],
                          s["tau_robot_nm"], params=params, intervals=False)


def test_kalman_recovers_sinusoidal_torque(matched_plant):
    """The disturbance model of eq. 2.13-2.16 holds: the EKF and the linear filter recover it."""
    profile, sine, _ = matched_plant
    keep = sine["t_s"] > 4.0
    out = _run("kalman", profile, sine)
    assert rmse(out.tau_ankle_nm[keep], sine["tau_ankle_nm"][keep]) < 0.005
    # the thesis's linear propagation misses the gravity torque M g l cos(theta) itself:
    # the estimate comes out low by about M g l (less, as the sinusoidal disturbance
    # model cannot hold a constant)
    lin = _run("kalman", profile, sine, {"propagation": "linear"})
    bias = np.mean(lin.tau_ankle_nm[keep] - sine["tau_ankle_nm"][keep])
    mgl = profile.gravity.mass_kg * profile.gravity.com_distance_m * 9.81
    assert -1.1 * mgl < bias < -0.5 * mgl


def test_momentum_and_kalman_momentum_recover_constant_torque(matched_plant):
    profile, sine, const = matched_plant
    keep = const["t_s"] > 8.0
    for name in ("momentum", "kalman-momentum"):
        out = _run(name, profile, const)
        assert np.max(np.abs(out.tau_ankle_nm[keep] - 1.5)) < 0.005, name
    # on the sine, r is the torque through k_i/(s + k_i) and eq. 2.8 is the torque
    out = _run("momentum", profile, sine)
    k_i = 4.0
    expected = np.empty_like(sine["tau_ankle_nm"])
    r = 0.0
    for k, tau in enumerate(sine["tau_ankle_nm"]):   # exact discretization of the low-pass
        r = tau + (r - tau) * math.exp(-k_i * DT) if k else 0.0
        expected[k] = r
    keep = sine["t_s"] > 4.0
    # with friction the model is matched only up to the stick test, which uses the
    # lagging r as the ankle torque in the net applied torque
    frictionless = profile.friction.coulomb_nm == 0
    assert rmse(out.tau_ankle_nm[keep], expected[keep]) < (0.01 if frictionless else 0.1)
    assert rmse(out.extra["tau_unfiltered_nm"][keep], sine["tau_ankle_nm"][keep]) < \
        (0.01 if frictionless else 0.2)


@pytest.fixture(scope="module")
def mockup_test2():
    """Mock-up Test 2 (sec. 4.3): K_v 30/60/90 for 12 s each, B_v 5, a 20 N m/rad spring."""
    n = int(12 / DT)
    s = simulate(MOCKUP, 36.0, kv=np.repeat([30.0, 60.0, 90.0], n), bv=5.0, k_spring=20.0,
                 noise_std=(1.5e-4, 0.01, 0.05), substeps=10, friction="stick-slip", seed=5)
    s["phase"] = np.repeat([1, 2, 3], n)
    return s


def test_kalman_on_simulated_mockup_test2(mockup_test2):
    s = mockup_test2
    out = _run("kalman", MOCKUP, s)
    per_phase = [rmse(out.tau_ankle_nm[s["phase"] == p], s["tau_ankle_nm"][s["phase"] == p])
                 for p in (1, 2, 3)]
    assert max(per_phase) <= 0.15, per_phase
    # the filter's own standard deviation is of the size of its error
    std = np.median(out.tau_ankle_std_nm[s["t_s"] > 1.0])
    assert 0.005 < std < 0.5


def test_kalman_beats_the_lagging_estimators_as_in_table3(mockup_test2):
    """Table 3's ranking: Kalman < Kalman-momentum and momentum (both lag)."""
    s = mockup_test2
    err = {name: rmse(_run(name, MOCKUP, s).tau_ankle_nm, s["tau_ankle_nm"])
           for name in ("momentum", "kalman", "kalman-momentum")}
    assert err["kalman"] < err["momentum"] and err["kalman"] < err["kalman-momentum"]
