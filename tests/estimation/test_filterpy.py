"""Our Kalman filters against filterpy's KalmanFilter driven with the same matrices."""

from __future__ import annotations

import numpy as np
import pytest
from filterpy.kalman import KalmanFilter

from estimation import _kernels as kn
from estimation import kalman, kalman_momentum
from estimation.bench import BENCH_PROFILE, synthetic_inputs
from estimation.estimators import make_estimator, resolve_params
from estimation.model import gravity_torque
from estimation.momentum import model_torque

N = 3000
DT = 5e-4


@pytest.fixture(scope="module")
def inputs():
    return synthetic_inputs(N, seed=3)


def _filterpy_kalman(inputs, params):
    """filterpy with F = I + Ts A_c(x) per step, B u, H, Q, R; the EKF overwrites x."""
    theta, theta_dot, tau_robot = inputs
    c = kalman.constants(BENCH_PROFILE, DT, resolve_params("kalman", params))
    kf = KalmanFilter(dim_x=4, dim_z=2, dim_u=1)
    kf.Q = np.diag(c[kn.K_Q0:kn.K_Q3 + 1])
    kf.R = np.diag(c[kn.K_R0:kn.K_R1 + 1])
    kf.H = kalman.H.copy()
    B = kalman.input_matrix(c).reshape(4, 1)
    x0, P0 = kalman.initial_state(theta[0], theta_dot[0], c)
    kf.x, kf.P = x0.reshape(4, 1), P0
    tau, std, Ps, Ks = [], [], [], []
    for k in range(N):
        if k:
            xk = kf.x[:, 0].copy()
            tau_gb = gravity_torque(xk[1], c[kn.C_M], c[kn.C_L]) + c[kn.C_B] * xk[0]
            u = kalman.input_torque(theta_dot[k], tau_robot[k], -xk[2] - tau_gb, c)
            kf.predict(u=u, B=B, F=kalman.jacobian(xk, c))
            if c[kn.K_PROP]:
                # extended: the state follows the nonlinear model, P the Jacobian
                kf.x = (xk + DT * kalman.dynamics(xk, u, c)).reshape(4, 1)
        kf.update(np.array([[theta_dot[k]], [theta[k]]]))
        tau.append(-kf.x[2, 0])
        std.append(np.sqrt(kf.P[2, 2]))
        Ps.append(kf.P.copy())
        Ks.append(kf.K.copy())
    return np.array(tau), np.array(std), Ps, Ks


@pytest.mark.parametrize("propagation", ["linear", "extended"])
@pytest.mark.parametrize("friction_load", [0, 1])
def test_kalman_matches_filterpy(inputs, propagation, friction_load):
    params = {"propagation": propagation, "friction_load": friction_load}
    tau_ref, std_ref, Ps, Ks = _filterpy_kalman(inputs, params)
    est = make_estimator("kalman", BENCH_PROFILE, DT, params, intervals=False)
    out = est.process(*inputs)
    np.testing.assert_allclose(out.tau_ankle_nm, tau_ref, rtol=0, atol=1e-9)
    np.testing.assert_allclose(out.tau_ankle_std_nm, std_ref, rtol=0, atol=1e-9)
    np.testing.assert_allclose(est.P, Ps[-1], rtol=0, atol=1e-12)
    np.testing.assert_allclose(est.K, Ks[-1], rtol=0, atol=1e-9)
    # the covariance and gain path, step by step, through the Python reference
    ref = make_estimator("kalman", BENCH_PROFILE, DT, params, compiled=False,
                         intervals=False)
    for k in (0, 1, 2, 500, N - 1):
        if k == 0:
            ref.process(*(a[:1] for a in inputs))
        else:
            ref.process(*(a[ref.samples_seen:k + 1] for a in inputs))
        np.testing.assert_allclose(ref.P, Ps[k], rtol=0, atol=1e-12)
        np.testing.assert_allclose(ref.K, Ks[k], rtol=0, atol=1e-9)


def test_kalman_momentum_matches_filterpy(inputs):
    theta, theta_dot, tau_robot = inputs
    params = {"a_d": -0.5}
    c = kalman_momentum.constants(BENCH_PROFILE, DT, resolve_params("kalman-momentum", params))
    kf = KalmanFilter(dim_x=2, dim_z=1, dim_u=1)
    F, G = kalman_momentum.transition(c)
    kf.F, kf.B = F, G.reshape(2, 1)
    kf.Q = np.diag([c[kn.KM_QP], c[kn.KM_QTAU]])
    kf.R = np.array([[c[kn.KM_RP]]])
    kf.H = np.array([[1.0, 0.0]])
    inertia = BENCH_PROFILE.inertia_kg_m2
    kf.x = np.array([[inertia * theta_dot[0]], [0.0]])
    kf.P = np.diag([c[kn.KM_RP], c[kn.KM_P0_TAU]])
    tau, std, p = [], [], []
    for k in range(N):
        if k:
            kf.predict(u=model_torque(theta[k], theta_dot[k], tau_robot[k], -kf.x[1, 0], c))
        kf.update(inertia * theta_dot[k])
        tau.append(-kf.x[1, 0])
        std.append(np.sqrt(kf.P[1, 1]))
        p.append(kf.x[0, 0])
    est = make_estimator("kalman-momentum", BENCH_PROFILE, DT, params, intervals=False)
    out = est.process(*inputs)
    np.testing.assert_allclose(out.tau_ankle_nm, tau, rtol=0, atol=1e-9)
    np.testing.assert_allclose(out.tau_ankle_std_nm, std, rtol=0, atol=1e-9)
    np.testing.assert_allclose(out.extra["p_nm_s"], p, rtol=0, atol=1e-9)
    np.testing.assert_allclose(est.P, kf.P, rtol=0, atol=1e-12)
    np.testing.assert_allclose(est.K, kf.K[:, 0], rtol=0, atol=1e-9)
