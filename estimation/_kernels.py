"""Compiled (numba) loops of the three estimators: one frame or a whole recording.

Each kernel runs the same equations as the readable reference step in its module
(:mod:`estimation.momentum`, :mod:`estimation.kalman`, :mod:`estimation.kalman_momentum`),
sample after sample, updating the state arrays in place, so that a streaming frame
and a whole batch go through the same code. Tests compare them to 1e-12.

The model's scalar functions are those of :mod:`estimation.model`, wrapped with
``numba.njit``, not copied. Constants come in one float64 array ``c`` whose layout
is given by the ``C_*`` indices below (the profile's model first, see
:func:`estimation.estimators.profile_constants`).
"""

from __future__ import annotations

import math

import numpy as np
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
def momentum_run(theta, theta_dot, tau_robot, c, s, out_r, out_unfiltered):
    """Generalized-momentum observer over a frame; ``s = [started, p0, integral, r]``."""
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
        tau_gb = gravity_torque(theta[k], c[C_M], c[C_L]) + c[C_B] * theta_dot[k]
        tau_bar = _input_torque(c, theta_dot[k], tau_robot[k], r_prev - tau_gb) - tau_gb
        s[2] = s[2] + dt * (tau_bar + r_prev)
        r = k_i * (p - s[1] - s[2])
        out_r[k] = r
        out_unfiltered[k] = (r - r_prev) / (dt * k_i) + r
        s[3] = r


@njit(cache=True)
def kalman_run(theta, theta_dot, tau_robot, c, st, x, P, K, out_tau, out_std):
    """The 4-state Kalman filter over a frame (``st[0]``: started flag).

    ``x = [theta_dot, theta, tau_d, int tau_d]``, ``P`` 4x4, ``K`` 4x2 (last gain).
    """
    dt = c[C_DT]
    inv_i = 1.0 / c[C_I]
    extended = c[K_PROP] != 0.0
    F = np.zeros((4, 4))
    FP = np.empty((4, 4))
    A = np.empty((4, 4))
    AP = np.empty((4, 4))
    F[1, 0] = dt
    F[1, 1] = 1.0
    F[2, 2] = 1.0
    F[2, 3] = -dt * c[K_W0SQ]
    F[3, 2] = dt
    F[3, 3] = 1.0
    F[0, 0] = 1.0 - dt * c[C_B] * inv_i
    F[0, 2] = -dt * inv_i
    for k in range(theta.size):
        if st[0] == 0.0:
            st[0] = 1.0
            x[0] = theta_dot[k]
            x[1] = theta[k]
            x[2] = 0.0
            x[3] = 0.0
            for i in range(4):
                for j in range(4):
                    P[i, j] = 0.0
            P[0, 0] = c[K_R0]
            P[1, 1] = c[K_R1]
            P[2, 2] = c[K_P0_TAU]
            P[3, 3] = c[K_P0_INT]
        else:
            # --- time update (eq. 2.25-2.26, relinearized at the last estimate, eq. 4.7)
            x0, x1, x2, x3 = x[0], x[1], x[2], x[3]
            tau_gb = gravity_torque(x1, c[C_M], c[C_L]) + c[C_B] * x0
            u = _input_torque(c, theta_dot[k], tau_robot[k], -x2 - tau_gb)
            F[0, 1] = -dt * gravity_torque_slope(x1, c[C_M], c[C_L]) * inv_i
            if extended:
                # x = x + Ts f(x, u): the nonlinear model (Euler)
                x[0] = x0 + dt * (u - tau_gb - x2) * inv_i
            else:
                # x = A x + B u (eq. 2.25 with eq. 4.5, erratum of row 2 applied)
                x[0] = F[0, 0] * x0 + F[0, 1] * x1 + F[0, 2] * x2 + dt * inv_i * u
            x[1] = x1 + dt * x0
            x[2] = x2 + F[2, 3] * x3
            x[3] = x3 + dt * x2
            # P = F P F' + Q
            for i in range(4):
                for j in range(4):
                    acc = 0.0
                    for m in range(4):
                        acc += F[i, m] * P[m, j]
                    FP[i, j] = acc
            for i in range(4):
                for j in range(4):
                    acc = 0.0
                    for m in range(4):
                        acc += FP[i, m] * F[j, m]
                    P[i, j] = acc
            P[0, 0] += c[K_Q0]
            P[1, 1] += c[K_Q1]
            P[2, 2] += c[K_Q2]
            P[3, 3] += c[K_Q3]
        # --- measurement update (eq. 2.27-2.29), z = [theta_dot, theta], H = [I2 0]
        y0 = theta_dot[k] - x[0]
        y1 = theta[k] - x[1]
        s00 = P[0, 0] + c[K_R0]
        s01 = P[0, 1]
        s10 = P[1, 0]
        s11 = P[1, 1] + c[K_R1]
        det = s00 * s11 - s01 * s10
        i00 = s11 / det
        i01 = -s01 / det
        i10 = -s10 / det
        i11 = s00 / det
        for i in range(4):
            K[i, 0] = P[i, 0] * i00 + P[i, 1] * i10   # K = P H' S^-1
            K[i, 1] = P[i, 0] * i01 + P[i, 1] * i11
        for i in range(4):
            x[i] += K[i, 0] * y0 + K[i, 1] * y1       # x = x + K (z - H x)
        # Joseph form: P = (I - K H) P (I - K H)' + K R K'
        for i in range(4):
            for j in range(4):
                A[i, j] = 1.0 if i == j else 0.0
            A[i, 0] -= K[i, 0]
            A[i, 1] -= K[i, 1]
        for i in range(4):
            for j in range(4):
                acc = 0.0
                for m in range(4):
                    acc += A[i, m] * P[m, j]
                AP[i, j] = acc
        for i in range(4):
            for j in range(4):
                acc = 0.0
                for m in range(4):
                    acc += AP[i, m] * A[j, m]
                P[i, j] = acc + K[i, 0] * c[K_R0] * K[j, 0] + K[i, 1] * c[K_R1] * K[j, 1]
        out_tau[k] = -x[2]
        out_std[k] = math.sqrt(max(P[2, 2], 0.0))


@njit(cache=True)
def kalman_momentum_run(theta, theta_dot, tau_robot, c, st, x, P, K, out_tau, out_std,
                        out_p):
    """The combined [p, tau_d] filter over a frame (``st[0]``: started flag), ``K`` 2-vector."""
    dt = c[C_DT]
    inertia = c[C_I]
    f11 = 1.0 + dt * c[KM_AD]
    r = c[KM_RP]
    for k in range(theta.size):
        z = inertia * theta_dot[k]
        if st[0] == 0.0:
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
            tau_gb = gravity_torque(theta[k], c[C_M], c[C_L]) + c[C_B] * theta_dot[k]
            u = _input_torque(c, theta_dot[k], tau_robot[k], -x1 - tau_gb) - tau_gb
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
