"""Compiled (numba) loops of the three estimators: one frame or a whole recording.

Each kernel runs the same equations as the readable reference step in its module
(:mod:`estimation.momentum`, :mod:`estimation.kalman`, :mod:`estimation.kalman_momentum`),
sample after sample, updating the state arrays in place, so that a streaming frame
and a whole batch go through the same code. Tests compare them to 1e-12.

The model's scalar functions are those of :mod:`estimation.model`, wrapped with
``numba.njit``, not copied. Constants come in one float64 array ``c`` whose layout
is given by the ``C_*`` indices below: the fields of the estimator's constants
NamedTuple in order (:data:`estimation.base.MODEL_FIELDS`, then its own fields, e.g.
:data:`estimation.kalman.KalmanConstants`), which the readable reference reads by name.
"""

from __future__ import annotations

import math

from numba import njit

from estimation import model

gravity_torque = njit(cache=True)(model.gravity_torque)
gravity_torque_slope = njit(cache=True)(model.gravity_torque_slope)
friction_torque = njit(cache=True)(model.friction_torque)

# model constants shared by every kernel
C_DT, C_I, C_B, C_M, C_L, C_FS, C_FC, C_FV, C_DELTA = range(9)
#: friction load: 0 = the robot's torque (thesis), 1 = the net torque with the estimate
C_FLOAD = 9
#: kalman: w0^2, Q diag (4), R diag (2), propagation (0 linear, 1 extended), P0 diag (2)
K_W0SQ, K_Q0, K_Q1, K_Q2, K_Q3, K_R0, K_R1, K_PROP, K_P0_TAU, K_P0_INT = range(10, 20)
#: momentum: observer gain
M_KI = 10
#: kalman-momentum: A_d, Q diag (2), R, P0 of tau_d
KM_AD, KM_QP, KM_QTAU, KM_RP, KM_P0_TAU = range(10, 15)


@njit(cache=True)
def _input_torque(c, theta_dot, tau_robot, tau_rest):
    """``u = tau_robot - tau_fric(theta_dot, tau_app)`` (eq. 2.17, 4.5).

    ``tau_app`` is ``tau_robot`` (``C_FLOAD = 0``) or ``tau_robot + tau_rest``, where
    ``tau_rest = tau_ankle_hat - tau_G - B theta_dot`` (``C_FLOAD = 1``).
    """
    tau_app = tau_robot + tau_rest if c[C_FLOAD] != 0.0 else tau_robot
    return tau_robot - friction_torque(theta_dot, tau_app, c[C_FS], c[C_FC], c[C_FV],
                                       c[C_DELTA])


@njit(cache=True)
def _model_torque(c, theta, theta_dot, tau_robot, tau_ankle_hat):
    """``tau_bar = tau_robot - B theta_dot - tau_G(theta) - tau_fric`` (eq. 2.5, 2.30), as
    :func:`estimation.momentum.model_torque`; ``tau_ankle_hat`` enters the friction's
    applied torque when ``C_FLOAD = 1``."""
    tau_gb = gravity_torque(theta, c[C_M], c[C_L]) + c[C_B] * theta_dot
    return _input_torque(c, theta_dot, tau_robot, tau_ankle_hat - tau_gb) - tau_gb


@njit(cache=True)
def first_non_finite(a, b, c):
    """Index of the first sample where one of the three inputs is not finite, else -1."""
    for k in range(a.size):
        if not (math.isfinite(a[k]) and math.isfinite(b[k]) and math.isfinite(c[k])):
            return k
    return -1


@njit(cache=True)
def momentum_run(theta, theta_dot, tau_robot, c, s, out_r, out_unfiltered):
    """Generalized-momentum observer over a frame; ``s = [started, p0, integral, r]``.

    Returns -1, or the index of a non-finite input (then nothing is changed).
    """
    bad = first_non_finite(theta, theta_dot, tau_robot)
    if bad >= 0:
        return bad
    dt = c[C_DT]
    inertia = c[C_I]
    k_i = c[M_KI]
    for k in range(theta.size):
        p = inertia * theta_dot[k]
        if s[0] == 0.0:
            s[0] = 1.0
            s[1] = p
            s[2] = 0.0
            s[3] = 0.0
            out_r[k] = 0.0
            out_unfiltered[k] = 0.0
            continue
        r_prev = s[3]
        tau_bar = _model_torque(c, theta[k], theta_dot[k], tau_robot[k], r_prev)
        s[2] = s[2] + dt * (tau_bar + r_prev)
        r = k_i * (p - s[1] - s[2])
        out_r[k] = r
        out_unfiltered[k] = (r - r_prev) / (dt * k_i) + r
        s[3] = r
    return -1


@njit(cache=True)
def kalman_run(theta, theta_dot, tau_robot, c, st, x, P, K, out_tau, out_std, out_nis):
    """The 4-state Kalman filter over a frame (``st[0]``: started flag).

    ``x = [theta_dot, theta, tau_d, int tau_d]``, ``P`` 4x4, ``K`` 4x2 (last gain);
    ``out_nis`` the normalized innovation squared ``y' S^-1 y`` (NaN on a run's first
    sample, which has no prediction; :mod:`estimation.consistency`).
    The state lives in local scalars during the loop (``P`` by its upper triangle);
    the products are those of :func:`estimation.kalman.predict` and
    :func:`estimation.kalman.update` with the zeros and ones of ``F`` and ``I - K H``
    written out. Returns -1, or the index of a non-finite input (nothing changed).
    """
    bad = first_non_finite(theta, theta_dot, tau_robot)
    if bad >= 0:
        return bad
    dt = c[C_DT]
    inv_i = 1.0 / c[C_I]
    damping, mass, com = c[C_B], c[C_M], c[C_L]
    fs, fc, fv, delta, load = c[C_FS], c[C_FC], c[C_FV], c[C_DELTA], c[C_FLOAD] != 0.0
    q0, q1, q2, q3, r0, r1 = c[K_Q0], c[K_Q1], c[K_Q2], c[K_Q3], c[K_R0], c[K_R1]
    extended = c[K_PROP] != 0.0
    f00 = 1.0 - dt * damping * inv_i
    f02 = -dt * inv_i
    f23 = -dt * c[K_W0SQ]
    x0, x1, x2, x3 = x[0], x[1], x[2], x[3]
    p00, p01, p02, p03 = P[0, 0], P[0, 1], P[0, 2], P[0, 3]
    p11, p12, p13, p22, p23, p33 = P[1, 1], P[1, 2], P[1, 3], P[2, 2], P[2, 3], P[3, 3]
    k00 = k01 = k10 = k11 = k20 = k21 = k30 = k31 = 0.0
    for k in range(theta.size):
        started = st[0] != 0.0
        if not started:
            st[0] = 1.0
            x0, x1, x2, x3 = theta_dot[k], theta[k], 0.0, 0.0
            p00, p11, p22, p33 = r0, r1, c[K_P0_TAU], c[K_P0_INT]
            p01 = p02 = p03 = p12 = p13 = p23 = 0.0
        else:
            # --- time update (eq. 2.25-2.26, relinearized at the last estimate, eq. 4.7)
            tau_gb = gravity_torque(x1, mass, com) + damping * x0
            tau_app = tau_robot[k] - x2 - tau_gb if load else tau_robot[k]
            u = tau_robot[k] - friction_torque(theta_dot[k], tau_app, fs, fc, fv, delta)
            f01 = -dt * gravity_torque_slope(x1, mass, com) * inv_i
            if extended:
                n0 = x0 + dt * (u - tau_gb - x2) * inv_i        # x = x + Ts f(x, u)
            else:
                n0 = f00 * x0 + f01 * x1 + f02 * x2 + dt * inv_i * u   # x = A x + B u
            x0, x1, x2, x3 = n0, x1 + dt * x0, x2 + f23 * x3, x3 + dt * x2
            # P = F P F' + Q, F = [[f00, f01, f02, 0], [dt, 1, 0, 0], [0, 0, 1, f23],
            #                      [0, 0, dt, 1]]
            a00 = f00 * p00 + f01 * p01 + f02 * p02
            a01 = f00 * p01 + f01 * p11 + f02 * p12
            a02 = f00 * p02 + f01 * p12 + f02 * p22
            a03 = f00 * p03 + f01 * p13 + f02 * p23
            a10 = dt * p00 + p01
            a11 = dt * p01 + p11
            a12 = dt * p02 + p12
            a13 = dt * p03 + p13
            a22 = p22 + f23 * p23
            a23 = p23 + f23 * p33
            a32 = dt * p22 + p23
            a33 = dt * p23 + p33
            p00 = f00 * a00 + f01 * a01 + f02 * a02 + q0
            p01 = dt * a00 + a01
            p02 = a02 + f23 * a03
            p03 = dt * a02 + a03
            p11 = dt * a10 + a11 + q1
            p12 = a12 + f23 * a13
            p13 = dt * a12 + a13
            p22 = a22 + f23 * a23 + q2
            p23 = dt * a22 + a23
            p33 = dt * a32 + a33 + q3
        # --- measurement update (eq. 2.27-2.29), z = [theta_dot, theta], H = [I2 0]
        y0 = theta_dot[k] - x0
        y1 = theta[k] - x1
        s00 = p00 + r0
        s11 = p11 + r1
        det = s00 * s11 - p01 * p01
        i00 = s11 / det
        i01 = -p01 / det
        i11 = s00 / det
        out_nis[k] = (y0 * y0 * i00 + 2.0 * y0 * y1 * i01 + y1 * y1 * i11 if started
                      else math.nan)                # NIS = y' S^-1 y
        k00 = p00 * i00 + p01 * i01                 # K = P H' S^-1
        k01 = p00 * i01 + p01 * i11
        k10 = p01 * i00 + p11 * i01
        k11 = p01 * i01 + p11 * i11
        k20 = p02 * i00 + p12 * i01
        k21 = p02 * i01 + p12 * i11
        k30 = p03 * i00 + p13 * i01
        k31 = p03 * i01 + p13 * i11
        x0 += k00 * y0 + k01 * y1                   # x = x + K (z - H x)
        x1 += k10 * y0 + k11 * y1
        x2 += k20 * y0 + k21 * y1
        x3 += k30 * y0 + k31 * y1
        # Joseph form P = A P A' + K R K', A = I - K H = [[1 - k00, -k01, 0, 0],
        #   [-k10, 1 - k11, 0, 0], [-k20, -k21, 1, 0], [-k30, -k31, 0, 1]]
        g00 = 1.0 - k00
        g11 = 1.0 - k11
        b00 = g00 * p00 - k01 * p01                 # B = A P (the rows needed)
        b01 = g00 * p01 - k01 * p11
        b02 = g00 * p02 - k01 * p12
        b03 = g00 * p03 - k01 * p13
        b10 = -k10 * p00 + g11 * p01
        b11 = -k10 * p01 + g11 * p11
        b12 = -k10 * p02 + g11 * p12
        b13 = -k10 * p03 + g11 * p13
        b20 = -k20 * p00 - k21 * p01 + p02
        b21 = -k20 * p01 - k21 * p11 + p12
        b22 = -k20 * p02 - k21 * p12 + p22
        b23 = -k20 * p03 - k21 * p13 + p23
        b30 = -k30 * p00 - k31 * p01 + p03
        b31 = -k30 * p01 - k31 * p11 + p13
        b33 = -k30 * p03 - k31 * p13 + p33
        p00 = b00 * g00 - b01 * k01 + k00 * r0 * k00 + k01 * r1 * k01
        p01 = -b00 * k10 + b01 * g11 + k00 * r0 * k10 + k01 * r1 * k11
        p02 = -b00 * k20 - b01 * k21 + b02 + k00 * r0 * k20 + k01 * r1 * k21
        p03 = -b00 * k30 - b01 * k31 + b03 + k00 * r0 * k30 + k01 * r1 * k31
        p11 = -b10 * k10 + b11 * g11 + k10 * r0 * k10 + k11 * r1 * k11
        p12 = -b10 * k20 - b11 * k21 + b12 + k10 * r0 * k20 + k11 * r1 * k21
        p13 = -b10 * k30 - b11 * k31 + b13 + k10 * r0 * k30 + k11 * r1 * k31
        p22 = -b20 * k20 - b21 * k21 + b22 + k20 * r0 * k20 + k21 * r1 * k21
        p23 = -b20 * k30 - b21 * k31 + b23 + k20 * r0 * k30 + k21 * r1 * k31
        p33 = -b30 * k30 - b31 * k31 + b33 + k30 * r0 * k30 + k31 * r1 * k31
        out_tau[k] = -x2
        out_std[k] = math.sqrt(max(p22, 0.0))
    x[0], x[1], x[2], x[3] = x0, x1, x2, x3
    P[0, 0], P[1, 1], P[2, 2], P[3, 3] = p00, p11, p22, p33
    P[0, 1] = P[1, 0] = p01
    P[0, 2] = P[2, 0] = p02
    P[0, 3] = P[3, 0] = p03
    P[1, 2] = P[2, 1] = p12
    P[1, 3] = P[3, 1] = p13
    P[2, 3] = P[3, 2] = p23
    K[0, 0], K[0, 1], K[1, 0], K[1, 1] = k00, k01, k10, k11
    K[2, 0], K[2, 1], K[3, 0], K[3, 1] = k20, k21, k30, k31
    return -1


@njit(cache=True)
def kalman_momentum_run(theta, theta_dot, tau_robot, c, st, x, P, K, out_tau, out_std,
                        out_p, out_nis):
    """The combined [p, tau_d] filter over a frame (``st[0]``: started flag), ``K`` 2-vector;
    ``out_nis`` the normalized innovation squared ``y^2 / S`` (NaN on a run's first sample).

    Returns -1, or the index of a non-finite input (then nothing is changed).
    """
    bad = first_non_finite(theta, theta_dot, tau_robot)
    if bad >= 0:
        return bad
    dt = c[C_DT]
    inertia = c[C_I]
    f11 = 1.0 + dt * c[KM_AD]
    r = c[KM_RP]
    for k in range(theta.size):
        z = inertia * theta_dot[k]
        started = st[0] != 0.0
        if not started:
            st[0] = 1.0
            x[0] = z
            x[1] = 0.0
            P[0, 0] = r
            P[0, 1] = 0.0
            P[1, 0] = 0.0
            P[1, 1] = c[KM_P0_TAU]
        else:
            # time update: x = A x + B u with A = [[1, -Ts], [0, 1 + A_d Ts]], u = tau_bar
            x0, x1 = x[0], x[1]
            u = _model_torque(c, theta[k], theta_dot[k], tau_robot[k], -x1)
            x[0] = x0 - dt * x1 + dt * u
            x[1] = f11 * x1
            # P = F P F' + Q
            p00, p01, p10, p11 = P[0, 0], P[0, 1], P[1, 0], P[1, 1]
            a00 = p00 - dt * p10
            a01 = p01 - dt * p11
            a10 = f11 * p10
            a11 = f11 * p11
            P[0, 0] = a00 - dt * a01 + c[KM_QP]
            P[0, 1] = f11 * a01
            P[1, 0] = a10 - dt * a11
            P[1, 1] = f11 * a11 + c[KM_QTAU]
        # measurement update, z = p = I theta_dot, H = [1 0]
        s = P[0, 0] + r
        K[0] = P[0, 0] / s
        K[1] = P[1, 0] / s
        y = z - x[0]
        out_nis[k] = y * y / s if started else math.nan   # NIS = y^2 / S
        x[0] += K[0] * y
        x[1] += K[1] * y
        # Joseph form with A = I - K H = [[1 - K0, 0], [-K1, 1]]
        p00, p01, p10, p11 = P[0, 0], P[0, 1], P[1, 0], P[1, 1]
        g0 = 1.0 - K[0]
        b00 = g0 * p00
        b01 = g0 * p01
        b10 = -K[1] * p00 + p10
        b11 = -K[1] * p01 + p11
        P[0, 0] = b00 * g0 + K[0] * r * K[0]
        P[0, 1] = b00 * (-K[1]) + b01 + K[0] * r * K[1]
        P[1, 0] = b10 * g0 + K[1] * r * K[0]
        P[1, 1] = b10 * (-K[1]) + b11 + K[1] * r * K[1]
        out_tau[k] = -x[1]
        out_std[k] = math.sqrt(max(P[1, 1], 0.0))
        out_p[k] = x[0]
    return -1
