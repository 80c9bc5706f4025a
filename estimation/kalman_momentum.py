"""Combined Kalman filter and generalized momentum (thesis sec. 2.3, tuned in sec. 4.2.3).

The momentum ``p = I theta_dot`` obeys eq. 2.30-2.32 and the disturbance gets the
first-order model of eq. 2.33 (``tau_d = -tau_ankle``)::

    p_dot     = tau_bar - tau_d + w_p,     tau_bar = tau_robot - B theta_dot - tau_G(theta)
                                                     - tau_fric(theta_dot, tau_robot)
    tau_d_dot = A_d tau_d + w_d

so that (eq. 2.34-2.35, 4.10)::

    x = [p, tau_d],   A_c = [[0, -1], [0, A_d]],   B_c = [1, 0]',   u = tau_bar
    z = p_measured = I theta_dot = H x + v,   H = [1, 0]

discretized as ``F = I + A_c Ts``, ``G = Ts B_c`` (sec. 4.2.3; the model is linear, no
relinearization), then the Kalman cycle of eq. 2.25-2.29 with P updated in Joseph form.
The estimate is ``tau_ankle = -x[1]`` with standard deviation ``sqrt(P[1, 1])``;
``extra["p_nm_s"]`` is the filtered momentum.

Defaults: ``Q = diag(2.5e-5, 4.5e-5)`` (eq. 4.11). Eq. 4.12 prints ``R = diag(2e-7,
2e-5)`` for a scalar measurement; the default takes the first value, 2e-7 (N m s)^2,
the one of the size a momentum measurement has: ``(I sigma_theta_dot)^2`` is 7.9e-8
for the mock-up's inertia and a 0.01 rad/s velocity noise. The thesis does not print
``A_d``; the default 0 is its "constant disturbance" case (sec. 2.3). ``A_d`` must be
<= 0 (a positive one makes the model unstable).

Friction: as in :mod:`estimation.kalman` (``friction_load``), the net applied torque
uses the last estimate ``-x[1]`` as the ankle torque.

The first sample initializes ``x = [I theta_dot, 0]``, ``P = diag(r_p, p0_tau)`` and is
a measurement update only.
"""

from __future__ import annotations

import math

import numpy as np

from estimation import _kernels
from estimation.estimators import (
    FRICTION_LOAD,
    EstimateOutput,
    Estimator,
    ParamSpec,
    estimate_batch,
    kernel_constants,
    refuse_non_finite,
    resolve_params,
)
from estimation.model import SAMPLE_TIME_S
from estimation.momentum import model_torque

NAME = "kalman-momentum"

PARAMS = {
    "q_p": ParamSpec(2.5e-5, "(N m s)^2", "process noise of p per sample (eq. 4.11)",
                     minimum=0.0),
    "q_tau": ParamSpec(4.5e-5, "(N m)^2", "process noise of tau_d per sample (eq. 4.11)",
                       minimum=0.0),
    "r_p": ParamSpec(2e-7, "(N m s)^2", "measurement noise of p (eq. 4.12, first value)",
                     strictly_positive=True),
    "a_d": ParamSpec(0.0, "1/s", "disturbance dynamics A_d (eq. 2.33), <= 0", minimum=-1e6,
                     maximum=0.0),
    "friction_load": FRICTION_LOAD,
    "p0_tau": ParamSpec(1.0, "(N m)^2", "initial variance of tau_d", strictly_positive=True),
}


def constants(profile, dt_s: float, params: dict[str, float]) -> np.ndarray:
    """The kernel's constant array (layout: :mod:`estimation._kernels`)."""
    return kernel_constants(profile, dt_s, params, params["a_d"],
                            params["q_p"], params["q_tau"], params["r_p"], params["p0_tau"])


# --- the readable reference: pure functions ------------------------------------------------

H = np.array([[1.0, 0.0]])


def transition(c: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``F = I + Ts A_c`` and ``G = Ts B_c`` (eq. 4.10 discretized)."""
    dt = c[_kernels.C_DT]
    A_c = np.array([[0.0, -1.0], [0.0, c[_kernels.KM_AD]]])
    return np.eye(2) + dt * A_c, np.array([dt, 0.0])


def predict(x, P, u: float, c: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    F, G = transition(c)
    Q = np.diag([c[_kernels.KM_QP], c[_kernels.KM_QTAU]])
    return F @ x + G * u, F @ P @ F.T + Q                   # (2.25), (2.26)


def update(x, P, z: float, r: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    R = np.array([[r]])
    S = H @ P @ H.T + R
    K = P @ H.T @ np.linalg.inv(S)                          # (2.27)
    x = x + (K @ (np.array([z]) - H @ x))                   # (2.28)
    I_KH = np.eye(2) - K @ H
    P = I_KH @ P @ I_KH.T + K @ R @ K.T                     # (2.29), Joseph form
    return x, P, K[:, 0]


def step(x, P, theta_rad: float, theta_dot_rad_s: float, tau_robot_nm: float,
         c: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One sample (``x is None``: the first); returns ``(x, P, K)``."""
    z = c[_kernels.C_I] * theta_dot_rad_s
    if x is None:
        x = np.array([z, 0.0])
        P = np.diag([c[_kernels.KM_RP], c[_kernels.KM_P0_TAU]])
    else:
        u = model_torque(theta_rad, theta_dot_rad_s, tau_robot_nm, -x[1], c)
        x, P = predict(x, P, u, c)
    return update(x, P, z, c[_kernels.KM_RP])


class KalmanMomentumEstimator(Estimator):
    """Keeps ``x`` (2), ``P`` (2x2) and the last gain ``K`` (2) between frames."""

    name = NAME
    has_std = True

    def _reset_state(self) -> None:
        self.c = constants(self.profile, self.dt_s, self.params)
        self._started = np.zeros(1)
        self.x = np.zeros(2)
        self.P = np.zeros((2, 2))
        self.K = np.zeros(2)

    def _run(self, theta, theta_dot, tau_robot) -> EstimateOutput:
        n = theta.size
        tau = np.empty(n)
        std = np.empty(n)
        p = np.empty(n)
        if self.compiled:
            bad = _kernels.kalman_momentum_run(theta, theta_dot, tau_robot, self.c, self._started,
                                               self.x, self.P, self.K, tau, std, p)
            if bad >= 0:
                refuse_non_finite((theta, theta_dot, tau_robot), bad)
        else:
            x = self.x if self._started[0] else None
            P = self.P
            for k in range(n):
                x, P, K = step(x, P, theta[k], theta_dot[k], tau_robot[k], self.c)
                tau[k] = -x[1]
                std[k] = math.sqrt(max(P[1, 1], 0.0))
                p[k] = x[0]
            self.x[:], self.P[:], self.K[:] = x, P, K
            self._started[0] = 1.0
        return EstimateOutput(tau, std, {"p_nm_s": p})


ESTIMATOR_CLASS = KalmanMomentumEstimator


def estimate(profile, theta_rad, theta_dot_rad_s, tau_robot_nm, dt_s: float = SAMPLE_TIME_S,
             params=None, progress=None) -> EstimateOutput:
    """Batch entry point: the filter over whole arrays."""
    resolve_params(NAME, params)
    return estimate_batch(NAME, profile, theta_rad, theta_dot_rad_s, tau_robot_nm, dt_s,
                          params, progress)
