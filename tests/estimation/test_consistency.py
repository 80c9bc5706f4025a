"""NIS and NEES of the Kalman filters (estimation.consistency) against closed forms.

On a linear-Gaussian simulation drawn from the filter's own model (no friction, no
gravity, the noises of its Q and R) the filter is exact: NIS ~ chi2(m) with mean m, the
measurement's dimension, and the torque state's NEES ~ chi2(1) with mean 1.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from filterpy.kalman import KalmanFilter
from scipy import stats

from estimation import kalman, kalman_momentum
from estimation.bench import BENCH_PROFILE, synthetic_inputs
from estimation.consistency import (
    MEASUREMENT_DIM,
    NisScaler,
    check,
    chi2_band,
    nees,
    run_consistency,
    windowed,
)
from estimation.estimators import estimate_batch, make_estimator, resolve_params
from estimation.model import SAMPLE_TIME_S as DT
from estimation.momentum import model_torque
from estimation.profile import FrictionParams, GravityParams, Profile

#: The filters' model without friction and gravity, so that it is linear and exact.
LINEAR = Profile(inertia_kg_m2=0.03, damping_nm_s_per_rad=0.0,
                 gravity=GravityParams(mass_kg=0.0, com_distance_m=0.0),
                 friction=FrictionParams(0.0, 0.0, 0.0, 0.0))
N = 20_000
RUNS = 8


def _kalman_world(rng, n: int):
    """Truth and measurements drawn from the 4-state filter's model (eq. 2.17-2.26)."""
    c = kalman.constants(LINEAR, DT, resolve_params("kalman", None))
    F = kalman.jacobian(np.zeros(4), c)
    G = kalman.input_matrix(c)
    q = np.sqrt([c.q_theta_dot, c.q_theta, c.q_tau, c.q_int_tau])
    r = np.sqrt([c.r_theta_dot, c.r_theta])
    u = 0.5 * np.sin(2 * np.pi * 0.5 * DT * np.arange(n))
    x = np.array([0.0, 0.0, rng.normal(0, math.sqrt(c.p0_tau)),
                  rng.normal(0, math.sqrt(c.p0_int_tau))])
    xs = np.empty((n, 4))
    for k in range(n):
        if k:
            x = F @ x + G * u[k] + q * rng.standard_normal(4)   # x = F x + G u + w
        xs[k] = x
    z = xs[:, :2] + r * rng.standard_normal((n, 2))               # z = H x + v
    return z[:, 1], z[:, 0], u, -xs[:, 2]


def _momentum_world(rng, n: int):
    """Truth and measurements drawn from the [p, tau_d] filter's model (eq. 2.30-2.35)."""
    c = kalman_momentum.constants(LINEAR, DT, resolve_params("kalman-momentum", None))
    F, G = kalman_momentum.transition(c)
    q = np.sqrt([c.q_p, c.q_tau])
    u = 0.5 * np.sin(2 * np.pi * 0.5 * DT * np.arange(n))
    x = np.array([0.0, rng.normal(0, math.sqrt(c.p0_tau))])
    xs = np.empty((n, 2))
    for k in range(n):
        if k:
            x = F @ x + G * u[k] + q * rng.standard_normal(2)
        xs[k] = x
    z = xs[:, 0] + math.sqrt(c.r_p) * rng.standard_normal(n)
    return np.zeros(n), z / LINEAR.inertia_kg_m2, u, -xs[:, 1]


WORLDS = {"kalman": _kalman_world, "kalman-momentum": _momentum_world}


@pytest.fixture(scope="module", params=list(WORLDS))
def exact(request):
    name = request.param
    rng = np.random.default_rng(11)
    nis, nees_v = [], []
    for _ in range(RUNS):
        theta, theta_dot, u, tau = WORLDS[name](rng, N)
        out = estimate_batch(name, LINEAR, theta, theta_dot, u, intervals=False)
        nis.append(out.extra["nis"])
        nees_v.append(nees(out.tau_ankle_nm, out.tau_ankle_std_nm, tau))
    return name, np.array(nis), np.array(nees_v)


def test_nis_mean_is_the_measurement_dimension_when_the_model_is_exact(exact):
    name, nis, _ = exact
    m = MEASUREMENT_DIM[name]
    assert m == {"kalman": 2, "kalman-momentum": 1}[name]
    assert np.isnan(nis[:, 0]).all()            # a run's first sample has no prediction
    v = nis[:, 1:].ravel()
    # innovations of an exact filter are white: the mean of n chi2(m) has sd sqrt(2 m / n)
    assert abs(v.mean() - m) < 5.0 * math.sqrt(2.0 * m / v.size)
    # and its distribution is chi2(m): the 95 % quantile
    assert abs(np.quantile(v, 0.95) - stats.chi2.ppf(0.95, m)) < 0.05 * stats.chi2.ppf(0.95, m)
    verdict = check(nis[0], m)
    assert verdict.verdict == "consistent" and verdict.share_in_band > 0.9


def test_nees_mean_is_one_when_the_model_is_exact(exact):
    _, _, e = exact
    # the errors are correlated in time: the runs are the independent draws
    per_run = e[:, N // 10:].mean(axis=1)       # past the start-up transient
    sd = per_run.std(ddof=1) / math.sqrt(RUNS)
    assert abs(per_run.mean() - 1.0) < max(4.0 * sd, 0.03)
    assert abs(per_run.mean() - 1.0) < 0.15


def test_a_mis_scaled_filter_is_called_so():
    rng = np.random.default_rng(5)
    theta, theta_dot, u, _ = _kalman_world(rng, N)
    # S = H P- H' + R is mostly the process noise of theta_dot and theta: scale it
    for q_scale, verdict in ((10.0, "pessimistic"), (0.1, "optimistic")):
        params = {"q_theta_dot": 0.01 * q_scale, "q_theta": 0.01 * q_scale}
        out = estimate_batch("kalman", LINEAR, theta, theta_dot, u, params=params,
                             intervals=False)
        assert check(out.extra["nis"], 2).verdict == verdict


def test_chi2_band_closed_form():
    lo, hi = chi2_band(2, 200)
    assert lo == pytest.approx(stats.chi2.ppf(0.025, 400) / 200)
    assert hi == pytest.approx(stats.chi2.ppf(0.975, 400) / 200)
    assert lo < 2.0 < hi
    np.testing.assert_allclose(windowed(np.arange(7.0), 3), [1.0, 4.0])


def test_kalman_momentum_nis_matches_filterpy():
    theta, theta_dot, tau_robot = synthetic_inputs(3000, seed=4)
    c = kalman_momentum.constants(BENCH_PROFILE, DT, resolve_params("kalman-momentum", None))
    kf = KalmanFilter(dim_x=2, dim_z=1, dim_u=1)
    F, G = kalman_momentum.transition(c)
    kf.F, kf.B = F, G.reshape(2, 1)
    kf.Q = np.diag([c.q_p, c.q_tau])
    kf.R = np.array([[c.r_p]])
    kf.H = kalman_momentum.H.copy()
    inertia = BENCH_PROFILE.inertia_kg_m2
    kf.x = np.array([[inertia * theta_dot[0]], [0.0]])
    kf.P = np.diag([c.r_p, c.p0_tau])
    ref = [math.nan]
    kf.update(inertia * theta_dot[0])
    for k in range(1, theta.size):
        kf.predict(u=model_torque(theta[k], theta_dot[k], tau_robot[k], -kf.x[1, 0], c))
        kf.update(inertia * theta_dot[k])
        ref.append(kf.mahalanobis ** 2)                  # y' S^-1 y
    out = estimate_batch("kalman-momentum", BENCH_PROFILE, theta, theta_dot, tau_robot,
                         intervals=False)
    np.testing.assert_allclose(out.extra["nis"][1:], ref[1:], rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("name", list(MEASUREMENT_DIM))
def test_nis_stream_equals_batch_and_compiled_equals_reference(name):
    inputs = synthetic_inputs(2000, seed=9)
    batch = estimate_batch(name, BENCH_PROFILE, *inputs).extra["nis"]
    est = make_estimator(name, BENCH_PROFILE)
    cuts = [0, 1, 7, 500, 1333, 2000]
    stream = np.concatenate([est.process(*(a[i:j] for a in inputs)).extra["nis"]
                             for i, j in zip(cuts, cuts[1:], strict=False)])
    np.testing.assert_array_equal(stream, batch)
    ref = estimate_batch(name, BENCH_PROFILE, *(a[:300] for a in inputs), compiled=False)
    np.testing.assert_allclose(ref.extra["nis"], batch[:300], rtol=1e-7, atol=1e-12)


def test_run_consistency_reports_nis_and_nees():
    inputs = synthetic_inputs(4000, seed=2)
    out = estimate_batch("kalman", BENCH_PROFILE, *inputs)
    res = run_consistency("kalman", out, out.tau_ankle_nm)
    assert set(res) == {"nis", "nees"} and res["nis"]["dof"] == 2 and res["nees"]["dof"] == 1
    assert run_consistency("momentum", estimate_batch("momentum", BENCH_PROFILE, *inputs)) \
        is None


def test_nis_scaler_widens_moving_and_never_narrows_held():
    n = 1000
    point = np.zeros(n)
    lo, hi = -np.ones(n), 2.0 * np.ones(n)
    held = np.arange(n) >= n // 2
    sc = NisScaler("kalman", params={"window_s": 0.01, "max_scale": 4.0})
    a_lo, a_hi, s = sc.process(point, lo, hi, held, np.full(n, 0.02))   # NIS 100x too small
    assert s[n // 2 - 1] == pytest.approx(0.25) and (s[held] == 1.0).all()
    assert a_lo[n // 2 - 1] == pytest.approx(-0.25) and a_hi[n // 2 - 1] == pytest.approx(0.5)
    assert (a_lo <= point).all() and (point <= a_hi).all()
    # stream = batch
    sc2 = NisScaler("kalman", params={"window_s": 0.01, "max_scale": 4.0})
    nis = np.abs(np.random.default_rng(1).normal(0, 3, n))
    whole = sc2.process(point, lo, hi, held, nis)
    sc2.reset()
    parts = [sc2.process(point[i:j], lo[i:j], hi[i:j], held[i:j], nis[i:j])
             for i, j in ((0, 3), (3, 600), (600, n))]
    for k in range(3):
        np.testing.assert_array_equal(np.concatenate([p[k] for p in parts]), whole[k])
