"""Kalman filter on the ankle model augmented with a sinusoidal disturbance (thesis sec. 2.2).

State, input and measurement (eq. 2.17-2.18, 4.5-4.6)::

    x = [theta_dot, theta, tau_d, int tau_d],   u = tau_robot - tau_fric(theta_dot, tau_app)
    z = [theta_dot, theta] = H x,               H = [[1, 0, 0, 0], [0, 1, 0, 0]]

``tau_d = -tau_ankle`` is the disturbance of the thesis; the estimate returned is
``tau_ankle = -x[2]`` with standard deviation ``sqrt(P[2, 2])``.

Continuous model ``x_dot = f(x, u)`` (eq. 2.10-2.17; the disturbance is a sinusoid of
angular frequency ``w0 = 2 pi disturbance_hz``, eq. 2.13-2.16)::

    theta_dd        = (u - B theta_dot - tau_G(theta) - tau_d) / I
    d/dt theta      = theta_dot
    d/dt tau_d      = -w0^2 int tau_d
    d/dt int tau_d  = tau_d

Linearized at the last estimate (eq. 2.20, 4.7; the second row of A_c is
``[1 0 0 0]`` as in eq. 2.17, not the zeros eq. 4.5 prints)::

          [ -B/I   -tau_G'(theta_hat)/I   -1/I    0    ]        [ 1/I ]
    A_c = [  1      0                      0      0    ]  B_c = [  0  ]
          [  0      0                      0    -w0^2  ]        [  0  ]
          [  0      0                      1      0    ]        [  0  ]

    tau_G'(theta) = -M g l sin(theta)       (so A_c[0, 1] = M g l sin(theta) / I, eq. 4.7)

discretized as ``F = I + A_c Ts``, ``G = Ts B_c`` (sec. 4.2.2). Each sample::

    time update    x- = F x + G u                          (linear, eq. 2.25, the thesis)
               or  x- = x + Ts f(x, u)                     (extended: nonlinear model)
                   P- = F P F' + Q                         (eq. 2.26)
    measurement    K  = P- H' (H P- H' + R)^-1             (eq. 2.27)
                   x  = x- + K (z - H x-)                  (eq. 2.28)
                   P  = (I - K H) P- (I - K H)' + K R K'   (eq. 2.29, Joseph form)

The Joseph form equals eq. 2.29's ``(I - K H) P-`` for the optimal gain and keeps P
symmetric positive semi-definite under rounding (filterpy uses it too).

Defaults are the thesis's: ``Q = diag(0.01, 0.01, 0.001, 0.0001)`` (eq. 4.8),
``R = diag(1e-5, 1e-5)`` (eq. 4.9 prints a 4x4 R; the measurement has 2 components, so
its first two entries), 0.25 Hz (the reference's frequency, sec. 4.2).

Propagation: ``propagation = 1`` ("extended", the default) propagates the state with
the nonlinear model and the covariance with the Jacobian ``F``: a proper extended
Kalman filter. ``propagation = 0`` ("linear") is the thesis's ``x = A x + B u`` with
the relinearized ``A``: it treats the Jacobian as if the model were linear, so the
gravity torque ``M g l cos(theta)`` itself never enters the prediction (only its slope
times theta) and shows up as a bias of up to ``M g l`` in the estimate. The extended
form is the default because it has no such bias: on the reference mock-up recording
(shared/reference/recordings) its RMSE per phase against the truth is 0.072 / 0.031 /
0.020 N m, the linear form's 0.173 / 0.140 / 0.132. The linear form is kept as the
faithful one.

Friction enters through ``u`` (eq. 3.7 via :func:`estimation.model.friction_torque`,
evaluated at the measured velocity). Its stick/breakaway test compares an applied
torque with ``tau_s``: ``friction_load = 0`` ("robot") uses the robot's torque as the
thesis does; ``friction_load = 1`` ("net", the default) uses the net torque on the
joint apart from friction and inertia, ``tau_robot + tau_ankle_hat - tau_G - B
theta_dot`` from the last estimate. In the stick band the model returns the applied
torque (sticking) or ``tau_c sgn(tau_app)`` (breakaway); with the robot's torque alone,
a joint passing slowly through zero velocity while a spring or the ankle pushes
against the robot gets the friction of a joint pushed by the robot, wrong in sign or
size. On the reference recording the "robot" reading gives 0.199 / 0.152 / 0.133 N m
per phase, the "net" one the figures above.

The first sample initializes ``x = [theta_dot, theta, 0, 0]``,
``P = diag(r_theta_dot, r_theta, p0_tau, p0_int_tau)`` and is a measurement update only.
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
from estimation.model import SAMPLE_TIME_S, friction_torque, gravity_torque, gravity_torque_slope

NAME = "kalman"

PARAMS = {
    "q_theta_dot": ParamSpec(0.01, "(rad/s)^2", "process noise of theta_dot per sample (eq. 4.8)",
                             minimum=0.0),
    "q_theta": ParamSpec(0.01, "rad^2", "process noise of theta per sample (eq. 4.8)",
                         minimum=0.0),
    "q_tau": ParamSpec(0.001, "(N m)^2", "process noise of tau_d per sample (eq. 4.8)",
                       minimum=0.0),
    "q_int_tau": ParamSpec(0.0001, "(N m s)^2", "process noise of int tau_d (eq. 4.8)",
                           minimum=0.0),
    "r_theta_dot": ParamSpec(1e-5, "(rad/s)^2", "measurement noise of theta_dot (eq. 4.9)",
                             strictly_positive=True),
    "r_theta": ParamSpec(1e-5, "rad^2", "measurement noise of theta (eq. 4.9)",
                         strictly_positive=True),
    "disturbance_hz": ParamSpec(0.25, "Hz", "frequency of the sinusoidal disturbance model "
                                "(eq. 2.13-2.16)", minimum=0.0),
    "propagation": ParamSpec(1.0, "", "0 = linear (thesis, x = A x + B u), 1 = extended "
                             "(nonlinear model, Jacobian for P)",
                             choices={"linear": 0.0, "thesis": 0.0, "extended": 1.0,
                                      "ekf": 1.0}),
    "friction_load": FRICTION_LOAD,
    "p0_tau": ParamSpec(1.0, "(N m)^2", "initial variance of tau_d", strictly_positive=True),
    "p0_int_tau": ParamSpec(1.0, "(N m s)^2", "initial variance of int tau_d",
                            strictly_positive=True),
}


def constants(profile, dt_s: float, params: dict[str, float]) -> np.ndarray:
    """The kernel's constant array (layout: :mod:`estimation._kernels`)."""
    w0 = 2.0 * math.pi * params["disturbance_hz"]
    return kernel_constants(profile, dt_s, params, w0 * w0,
                            params["q_theta_dot"], params["q_theta"], params["q_tau"],
                            params["q_int_tau"], params["r_theta_dot"], params["r_theta"],
                            params["propagation"], params["p0_tau"], params["p0_int_tau"])


# --- the readable reference: pure functions ------------------------------------------------

def jacobian(x: np.ndarray, c: np.ndarray) -> np.ndarray:
    """``F = I + Ts A_c`` at the estimate ``x`` (eq. 4.5 with eq. 2.17's row 2, eq. 4.7)."""
    dt, inertia, damping, mass, com = c[:5]
    w0sq = c[_kernels.K_W0SQ]
    A_c = np.array([
        [-damping / inertia, -gravity_torque_slope(x[1], mass, com) / inertia,
         -1.0 / inertia, 0.0],
        [1.0, 0.0, 0.0, 0.0],
        [0.0, 0.0, 0.0, -w0sq],
        [0.0, 0.0, 1.0, 0.0],
    ])
    return np.eye(4) + dt * A_c


def input_matrix(c: np.ndarray) -> np.ndarray:
    """``G = Ts B_c``, ``B_c = [1/I, 0, 0, 0]'``."""
    return np.array([c[_kernels.C_DT] / c[_kernels.C_I], 0.0, 0.0, 0.0])


def input_torque(theta_dot_rad_s: float, tau_robot_nm: float, tau_rest_nm: float,
                 c: np.ndarray) -> float:
    """``u = tau_robot - tau_fric(theta_dot, tau_app)``, ``tau_app`` per ``friction_load``.

    ``tau_rest_nm = tau_ankle_hat - tau_G - B theta_dot`` is added to the robot's torque
    when ``friction_load`` is 1 ("net").
    """
    tau_app = tau_robot_nm + tau_rest_nm if c[_kernels.C_FLOAD] != 0.0 else tau_robot_nm
    return tau_robot_nm - friction_torque(theta_dot_rad_s, tau_app, *c[5:9])


def dynamics(x: np.ndarray, u: float, c: np.ndarray) -> np.ndarray:
    """The nonlinear model ``f(x, u)`` (eq. 2.10-2.17)."""
    _, inertia, damping, mass, com = c[:5]
    w0sq = c[_kernels.K_W0SQ]
    return np.array([(u - (gravity_torque(x[1], mass, com) + damping * x[0]) - x[2]) / inertia,
                     x[0], -w0sq * x[3], x[2]])


def predict(x: np.ndarray, P: np.ndarray, u: float, c: np.ndarray
            ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Time update; returns ``(x-, P-, F)``."""
    F = jacobian(x, c)
    if c[_kernels.K_PROP] != 0.0:
        x_prior = x + c[_kernels.C_DT] * dynamics(x, u, c)   # x- = x + Ts f(x, u)
    else:
        x_prior = F @ x + input_matrix(c) * u                # x- = A x + B u  (2.25)
    Q = np.diag(c[_kernels.K_Q0:_kernels.K_Q3 + 1])
    P_prior = F @ P @ F.T + Q                                # P- = A P A' + Q  (2.26)
    return x_prior, P_prior, F


H = np.array([[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0]])


def update(x: np.ndarray, P: np.ndarray, z: np.ndarray, R: np.ndarray
           ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Measurement update; returns ``(x, P, K)``."""
    S = H @ P @ H.T + R                                       # S = H P H' + R
    K = P @ H.T @ np.linalg.inv(S)                           # K = P H' S^-1     (2.27)
    x = x + K @ (z - H @ x)                                  # x = x + K (z - Hx) (2.28)
    I_KH = np.eye(4) - K @ H
    P = I_KH @ P @ I_KH.T + K @ R @ K.T                      # (2.29), Joseph form
    return x, P, K


def initial_state(theta_rad: float, theta_dot_rad_s: float, c: np.ndarray
                  ) -> tuple[np.ndarray, np.ndarray]:
    x = np.array([theta_dot_rad_s, theta_rad, 0.0, 0.0])
    P = np.diag([c[_kernels.K_R0], c[_kernels.K_R1], c[_kernels.K_P0_TAU],
                 c[_kernels.K_P0_INT]])
    return x, P


def step(x: np.ndarray | None, P: np.ndarray | None, theta_rad: float,
         theta_dot_rad_s: float, tau_robot_nm: float, c: np.ndarray
         ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One sample (``x is None``: the first); returns ``(x, P, K)``."""
    if x is None:
        x, P = initial_state(theta_rad, theta_dot_rad_s, c)
    else:
        _, _, damping, mass, com = c[:5]
        tau_gb = gravity_torque(x[1], mass, com) + damping * x[0]
        x, P, _ = predict(x, P, input_torque(theta_dot_rad_s, tau_robot_nm, -x[2] - tau_gb, c),
                          c)
    R = np.diag(c[_kernels.K_R0:_kernels.K_R1 + 1])
    return update(x, P, np.array([theta_dot_rad_s, theta_rad]), R)


# --- the stateful filter -------------------------------------------------------------------

class KalmanEstimator(Estimator):
    """Keeps ``x`` (4), ``P`` (4x4) and the last gain ``K`` (4x2) between frames."""

    name = NAME
    has_std = True

    def _reset_state(self) -> None:
        self.c = constants(self.profile, self.dt_s, self.params)
        self._started = np.zeros(1)
        self.x = np.zeros(4)
        self.P = np.zeros((4, 4))
        self.K = np.zeros((4, 2))

    def _run(self, theta, theta_dot, tau_robot) -> EstimateOutput:
        n = theta.size
        tau = np.empty(n)
        std = np.empty(n)
        if self.compiled:
            bad = _kernels.kalman_run(theta, theta_dot, tau_robot, self.c, self._started, self.x,
                                      self.P, self.K, tau, std)
            if bad >= 0:
                refuse_non_finite((theta, theta_dot, tau_robot), bad)
        else:
            x = self.x if self._started[0] else None
            P = self.P
            for k in range(n):
                x, P, K = step(x, P, theta[k], theta_dot[k], tau_robot[k], self.c)
                tau[k] = -x[2]
                std[k] = math.sqrt(max(P[2, 2], 0.0))
            self.x[:], self.P[:], self.K[:] = x, P, K
            self._started[0] = 1.0
        return EstimateOutput(tau, std, {})


ESTIMATOR_CLASS = KalmanEstimator


def estimate(profile, theta_rad, theta_dot_rad_s, tau_robot_nm, dt_s: float = SAMPLE_TIME_S,
             params=None, progress=None) -> EstimateOutput:
    """Batch entry point: the filter over whole arrays."""
    resolve_params(NAME, params)
    return estimate_batch(NAME, profile, theta_rad, theta_dot_rad_s, tau_robot_nm, dt_s,
                          params, progress)
