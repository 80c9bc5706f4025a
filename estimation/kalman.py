"""Kalman filter on the ankle model augmented with a sinusoidal disturbance (thesis sec. 2.2).

State, input and measurement (eq. 2.17-2.18, 4.5-4.6)::

    x = [theta_dot, theta, tau_d, int tau_d],   u = tau_robot - tau_fric(theta_dot, tau_app)
    z = [theta_dot, theta] = H x,               H = [[1, 0, 0, 0], [0, 1, 0, 0]]

``tau_d = -tau_ankle`` is the disturbance of the thesis; the estimate returned is
``tau_ankle = -x[2]`` with standard deviation ``sqrt(P[2, 2])``; ``extra["nis"]`` is the
normalized innovation squared ``y' S^-1 y`` (:mod:`estimation.consistency`).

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
form is the default because it has no such bias: on the independent reference recording
of mock-up test 2 (light friction) its RMSE per phase against the truth is 0.072 / 0.031 /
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

from estimation.base import (
    FRICTION_LOAD,
    EstimateOutput,
    Estimator,
    ParamSpec,
    constants_type,
    model_constants,
)
from estimation.model import friction_torque, gravity_torque, gravity_torque_slope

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


#: The filter's constants: the model's fields, then ``w0^2``, the diagonals of Q and R,
#: ``propagation`` and the initial variances (the ``K_*`` indices of the kernels).
KalmanConstants = constants_type("KalmanConstants", (
    "w0_sq", "q_theta_dot", "q_theta", "q_tau", "q_int_tau", "r_theta_dot", "r_theta",
    "propagation", "p0_tau", "p0_int_tau"))


def constants(profile, dt_s: float, params: dict[str, float]) -> KalmanConstants:
    """The filter's constants (flat, they are the kernel's array, :mod:`estimation._kernels`)."""
    w0 = 2.0 * math.pi * params["disturbance_hz"]
    return KalmanConstants(*model_constants(profile, dt_s, params), w0 * w0,
                           params["q_theta_dot"], params["q_theta"], params["q_tau"],
                           params["q_int_tau"], params["r_theta_dot"], params["r_theta"],
                           params["propagation"], params["p0_tau"], params["p0_int_tau"])


# --- the readable reference: pure functions ------------------------------------------------

def jacobian(x: np.ndarray, c: KalmanConstants) -> np.ndarray:
    """``F = I + Ts A_c`` at the estimate ``x`` (eq. 4.5 with eq. 2.17's row 2, eq. 4.7)."""
    inertia = c.inertia_kg_m2
    A_c = np.array([
        [-c.damping_nm_s_per_rad / inertia,
         -gravity_torque_slope(x[1], c.mass_kg, c.com_distance_m) / inertia, -1.0 / inertia, 0.0],
        [1.0, 0.0, 0.0, 0.0],
        [0.0, 0.0, 0.0, -c.w0_sq],
        [0.0, 0.0, 1.0, 0.0],
    ])
    return np.eye(4) + c.dt_s * A_c


def input_matrix(c: KalmanConstants) -> np.ndarray:
    """``G = Ts B_c``, ``B_c = [1/I, 0, 0, 0]'``."""
    return np.array([c.dt_s / c.inertia_kg_m2, 0.0, 0.0, 0.0])


def input_torque(theta_dot_rad_s: float, tau_robot_nm: float, tau_rest_nm: float,
                 c: KalmanConstants) -> float:
    """``u = tau_robot - tau_fric(theta_dot, tau_app)``, ``tau_app`` per ``friction_load``.

    ``tau_rest_nm = tau_ankle_hat - tau_G - B theta_dot`` is added to the robot's torque
    when ``friction_load`` is 1 ("net").
    """
    tau_app = tau_robot_nm + tau_rest_nm if c.friction_load != 0.0 else tau_robot_nm
    return tau_robot_nm - friction_torque(theta_dot_rad_s, tau_app, c.static_nm, c.coulomb_nm,
                                          c.viscous_nm_s_per_rad, c.stick_velocity_rad_s)


def dynamics(x: np.ndarray, u: float, c: KalmanConstants) -> np.ndarray:
    """The nonlinear model ``f(x, u)`` (eq. 2.10-2.17)."""
    tau_gb = (gravity_torque(x[1], c.mass_kg, c.com_distance_m)
              + c.damping_nm_s_per_rad * x[0])
    return np.array([(u - tau_gb - x[2]) / c.inertia_kg_m2, x[0], -c.w0_sq * x[3], x[2]])


def predict(x: np.ndarray, P: np.ndarray, u: float, c: KalmanConstants
            ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Time update; returns ``(x-, P-, F)``."""
    F = jacobian(x, c)
    if c.propagation != 0.0:
        x_prior = x + c.dt_s * dynamics(x, u, c)             # x- = x + Ts f(x, u)
    else:
        x_prior = F @ x + input_matrix(c) * u                # x- = A x + B u  (2.25)
    Q = np.diag([c.q_theta_dot, c.q_theta, c.q_tau, c.q_int_tau])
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


def initial_state(theta_rad: float, theta_dot_rad_s: float, c: KalmanConstants
                  ) -> tuple[np.ndarray, np.ndarray]:
    x = np.array([theta_dot_rad_s, theta_rad, 0.0, 0.0])
    P = np.diag([c.r_theta_dot, c.r_theta, c.p0_tau, c.p0_int_tau])
    return x, P


def nis(x_prior: np.ndarray, P_prior: np.ndarray, z: np.ndarray, R: np.ndarray) -> float:
    """The normalized innovation squared ``y' S^-1 y``, ``y = z - H x-``, ``S = H P- H' + R``
    (chi-square with 2 degrees of freedom when the filter's model is exact)."""
    y = z - H @ x_prior
    return float(y @ np.linalg.solve(H @ P_prior @ H.T + R, y))


def step(x: np.ndarray | None, P: np.ndarray | None, theta_rad: float,
         theta_dot_rad_s: float, tau_robot_nm: float, c: KalmanConstants
         ) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """One sample (``x is None``: the first); returns ``(x, P, K, nis)`` (``nis`` NaN on the
    first sample, which has no prediction)."""
    first = x is None
    if first:
        x, P = initial_state(theta_rad, theta_dot_rad_s, c)
    else:
        tau_gb = (gravity_torque(x[1], c.mass_kg, c.com_distance_m)
                  + c.damping_nm_s_per_rad * x[0])
        x, P, _ = predict(x, P, input_torque(theta_dot_rad_s, tau_robot_nm, -x[2] - tau_gb, c),
                          c)
    R = np.diag([c.r_theta_dot, c.r_theta])
    z = np.array([theta_dot_rad_s, theta_rad])
    return (*update(x, P, z, R), math.nan if first else nis(x, P, z, R))


# --- the stateful filter -------------------------------------------------------------------

class KalmanEstimator(Estimator):
    """Keeps ``x`` (4), ``P`` (4x4) and the last gain ``K`` (4x2) between frames."""

    name = NAME
    has_std = True
    PARAMS = PARAMS
    kernel_name = "kalman_run"
    n_outputs = 3            # tau_ankle, its std, the NIS
    make_constants = staticmethod(constants)

    def _reset_state(self) -> None:
        self._started = np.zeros(1)
        self.x = np.zeros(4)
        self.P = np.zeros((4, 4))
        self.K = np.zeros((4, 2))
        self.kernel_state = (self._started, self.x, self.P, self.K)

    def _load_state(self):
        return (self.x if self._started[0] else None), self.P, self.K

    def _store_state(self, state) -> None:
        self.x[:], self.P[:], self.K[:] = state
        self._started[0] = 1.0

    def _reference_sample(self, state, theta_rad, theta_dot_rad_s, tau_robot_nm):
        x, P, K, q = step(state[0], state[1], theta_rad, theta_dot_rad_s, tau_robot_nm,
                          self.constants)
        return (x, P, K), (-x[2], math.sqrt(max(P[2, 2], 0.0)), q)

    def _output(self, tau, std, nis) -> EstimateOutput:
        return EstimateOutput(tau, std, {"nis": nis})


ESTIMATOR_CLASS = KalmanEstimator

#: Batch entry point: the filter over whole arrays (:meth:`Estimator.estimate`).
estimate = KalmanEstimator.estimate
