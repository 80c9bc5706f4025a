"""Combined Kalman filter and generalized momentum (thesis sec. 2.3, tuned in sec. 4.2.3).

The momentum ``p = I theta_dot`` obeys eq. 2.30-2.32 and the disturbance gets the
first-order model of eq. 2.33 (``tau_d = -tau_ankle``)::

    p_dot     = tau_bar - tau_d + w_p,     tau_bar = tau_robot - B theta_dot - tau_G(theta)
                                                     - tau_fric(theta_dot, tau_app)
    tau_d_dot = A_d tau_d + w_d

so that (eq. 2.34-2.35, 4.10)::

    x = [p, tau_d],   A_c = [[0, -1], [0, A_d]],   B_c = [1, 0]',   u = tau_bar
    z = p_measured = I theta_dot = H x + v,   H = [1, 0]

discretized as ``F = I + A_c Ts``, ``G = Ts B_c`` (sec. 4.2.3; the model is linear, no
relinearization), then the Kalman cycle of eq. 2.25-2.29 with P updated in Joseph form.
The estimate is ``tau_ankle = -x[1]`` with standard deviation ``sqrt(P[1, 1])``;
``extra["p_nm_s"]`` is the filtered momentum, ``extra["nis"]`` the normalized innovation
squared (:mod:`estimation.consistency`).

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

from estimation.base import (
    FRICTION_LOAD,
    EstimateOutput,
    Estimator,
    ParamSpec,
    constants_type,
    model_constants,
)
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


#: The filter's constants: the model's fields, then ``A_d``, the diagonal of Q, R and the
#: initial variance of ``tau_d`` (the ``KM_*`` indices of the kernels).
KalmanMomentumConstants = constants_type("KalmanMomentumConstants",
                                         ("a_d", "q_p", "q_tau", "r_p", "p0_tau"))


def constants(profile, dt_s: float, params: dict[str, float]) -> KalmanMomentumConstants:
    """The filter's constants (flat, they are the kernel's array, :mod:`estimation._kernels`)."""
    return KalmanMomentumConstants(*model_constants(profile, dt_s, params), params["a_d"],
                                   params["q_p"], params["q_tau"], params["r_p"],
                                   params["p0_tau"])


# --- the readable reference: pure functions ------------------------------------------------

H = np.array([[1.0, 0.0]])


def transition(c: KalmanMomentumConstants) -> tuple[np.ndarray, np.ndarray]:
    """``F = I + Ts A_c`` and ``G = Ts B_c`` (eq. 4.10 discretized)."""
    dt = c.dt_s
    A_c = np.array([[0.0, -1.0], [0.0, c.a_d]])
    return np.eye(2) + dt * A_c, np.array([dt, 0.0])


def predict(x, P, u: float, c: KalmanMomentumConstants) -> tuple[np.ndarray, np.ndarray]:
    F, G = transition(c)
    Q = np.diag([c.q_p, c.q_tau])
    return F @ x + G * u, F @ P @ F.T + Q                   # (2.25), (2.26)


def update(x, P, z: float, r: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    R = np.array([[r]])
    S = H @ P @ H.T + R
    K = P @ H.T @ np.linalg.inv(S)                          # (2.27)
    x = x + (K @ (np.array([z]) - H @ x))                   # (2.28)
    I_KH = np.eye(2) - K @ H
    P = I_KH @ P @ I_KH.T + K @ R @ K.T                     # (2.29), Joseph form
    return x, P, K[:, 0]


def nis(x_prior, P_prior, z: float, r: float) -> float:
    """The normalized innovation squared ``y^2 / S``, ``y = z - H x-``, ``S = H P- H' + r``
    (chi-square with 1 degree of freedom when the filter's model is exact)."""
    y = z - x_prior[0]
    return float(y * y / (P_prior[0, 0] + r))


def step(x, P, theta_rad: float, theta_dot_rad_s: float, tau_robot_nm: float,
         c: KalmanMomentumConstants) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """One sample (``x is None``: the first); returns ``(x, P, K, nis)`` (``nis`` NaN on the
    first sample, which has no prediction)."""
    z = c.inertia_kg_m2 * theta_dot_rad_s                   # p measured = I theta_dot
    first = x is None
    if first:
        x = np.array([z, 0.0])
        P = np.diag([c.r_p, c.p0_tau])
    else:
        u = model_torque(theta_rad, theta_dot_rad_s, tau_robot_nm, -x[1], c)
        x, P = predict(x, P, u, c)
    return (*update(x, P, z, c.r_p), math.nan if first else nis(x, P, z, c.r_p))


class KalmanMomentumEstimator(Estimator):
    """Keeps ``x`` (2), ``P`` (2x2) and the last gain ``K`` (2) between frames."""

    name = NAME
    has_std = True
    PARAMS = PARAMS
    kernel_name = "kalman_momentum_run"
    n_outputs = 4            # tau_ankle, its std, the filtered momentum p, the NIS
    make_constants = staticmethod(constants)

    def _reset_state(self) -> None:
        self._started = np.zeros(1)
        self.x = np.zeros(2)
        self.P = np.zeros((2, 2))
        self.K = np.zeros(2)
        self.kernel_state = (self._started, self.x, self.P, self.K)

    def _retune_state(self, old_inertia: float, new_inertia: float) -> None:
        """The momentum ``p = I theta_dot`` scales with ``I``: ``x[0]`` and its row and
        column of ``P`` by ``I_new / I_old`` (the same velocity, the same disturbance)."""
        if self._started[0]:
            g = new_inertia / old_inertia
            self.x[0] *= g
            self.P[0, :] *= g
            self.P[:, 0] *= g

    def _load_state(self):
        return (self.x if self._started[0] else None), self.P, self.K

    def _store_state(self, state) -> None:
        self.x[:], self.P[:], self.K[:] = state
        self._started[0] = 1.0

    def _reference_sample(self, state, theta_rad, theta_dot_rad_s, tau_robot_nm):
        x, P, K, q = step(state[0], state[1], theta_rad, theta_dot_rad_s, tau_robot_nm,
                          self.constants)
        return (x, P, K), (-x[1], math.sqrt(max(P[1, 1], 0.0)), x[0], q)

    def _output(self, tau, std, p, nis) -> EstimateOutput:
        return EstimateOutput(tau, std, {"p_nm_s": p, "nis": nis})


ESTIMATOR_CLASS = KalmanMomentumEstimator

#: Batch entry point: the filter over whole arrays (:meth:`Estimator.estimate`).
estimate = KalmanMomentumEstimator.estimate
