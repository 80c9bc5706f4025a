"""Generalized-momentum disturbance observer (thesis sec. 2.1, tuned in sec. 4.2.1).

For the 1-DoF ankle the generalized momentum is ``p = I theta_dot`` (eq. 2.3) and,
in the convention of docs/design.md (``tau_ankle = -tau_d``), eq. 2.5 reads::

    p_dot = tau_bar + tau_ankle,   tau_bar = tau_robot - B theta_dot - tau_G(theta)
                                             - tau_fric(theta_dot, tau_app)

The observer (eq. 2.6) integrates the model and feeds back the residual
``r = k_i (p - p_hat)``::

    p_hat_dot = tau_bar + r           =>   r_dot = k_i (tau_ankle - r)      (eq. 2.7)
    r(s) = k_i / (s + k_i) tau_ankle(s)                                     (eq. 2.9)

so ``r`` is a first-order low-pass of the ankle torque: its lag on a sine of angular
frequency ``w`` is ``atan(w / k_i) / w``. The unfiltered estimate is eq. 2.8::

    tau_hat = r_dot / k_i + r

Discretely (sample time ``Ts``, explicit Euler on the observer's integral)::

    S_k = S_{k-1} + Ts (tau_bar_k + r_{k-1}),    r_k = k_i (p_k - p_0 - S_k)
    tau_hat_k = (r_k - r_{k-1}) / (Ts k_i) + r_k

with ``r_0 = S_0 = 0`` at the first sample. The estimate returned is ``tau_ankle = r``
(the thesis compares ``r`` with the load cell); ``extra`` carries ``r_nm`` and the
unfiltered ``tau_unfiltered_nm``. There is no covariance: the standard deviation is NaN.

Gain: sec. 4.2.1 tried ``K_I = 4`` and ``K_I = 0.85``; the default is 4, the one whose
``r`` is close in phase with the load cell (0.24 s lag at 0.25 Hz against 0.69 s).

Friction: as in :mod:`estimation.kalman` (``friction_load``), the net applied torque
uses the last residual ``r`` as the ankle torque estimate.
"""

from __future__ import annotations

import numpy as np

from estimation.base import (
    FRICTION_LOAD,
    EstimateOutput,
    Estimator,
    ParamSpec,
    constants_type,
    model_constants,
)
from estimation.model import friction_torque, gravity_torque

NAME = "momentum"

PARAMS = {
    "k_i": ParamSpec(4.0, "1/s", "observer gain K_I (eq. 2.6; sec. 4.2.1 tried 4 and 0.85)",
                     strictly_positive=True),
    "friction_load": FRICTION_LOAD,
}


#: The observer's constants: the model's fields, then ``k_i`` (``M_KI`` in the kernels).
MomentumConstants = constants_type("MomentumConstants", ("k_i",))


def constants(profile, dt_s: float, params: dict[str, float]) -> MomentumConstants:
    """The observer's constants (flat, they are the kernel's array, :mod:`estimation._kernels`)."""
    return MomentumConstants(*model_constants(profile, dt_s, params), params["k_i"])


def model_torque(theta_rad: float, theta_dot_rad_s: float, tau_robot_nm: float,
                 tau_ankle_hat_nm: float, c) -> float:
    """``tau_bar = tau_robot - B theta_dot - tau_G(theta) - tau_fric`` (eq. 2.5, 2.30).

    The friction's applied torque is ``tau_robot`` (``friction_load`` 0) or the net
    ``tau_robot + tau_ankle_hat - tau_G - B theta_dot`` (1), see :mod:`estimation.kalman`.
    ``c`` is any estimator's constants (all start with
    :data:`~estimation.base.MODEL_FIELDS`).
    """
    tau_gb = (gravity_torque(theta_rad, c.mass_kg, c.com_distance_m)
              + c.damping_nm_s_per_rad * theta_dot_rad_s)
    tau_app = (tau_robot_nm + (tau_ankle_hat_nm - tau_gb) if c.friction_load != 0.0
               else tau_robot_nm)
    return (tau_robot_nm - friction_torque(theta_dot_rad_s, tau_app, c.static_nm, c.coulomb_nm,
                                           c.viscous_nm_s_per_rad, c.stick_velocity_rad_s)
            - tau_gb)


def step(state: tuple[float, float, float] | None, theta_rad: float, theta_dot_rad_s: float,
         tau_robot_nm: float, c: MomentumConstants
         ) -> tuple[tuple[float, float, float], float, float]:
    """One sample; ``state = (p0, S, r)`` (``None`` at the first sample).

    Returns ``(state, r, tau_unfiltered)``.
    """
    dt, inertia, k_i = c.dt_s, c.inertia_kg_m2, c.k_i
    p = inertia * theta_dot_rad_s                                   # p = I theta_dot (2.3)
    if state is None:
        return (p, 0.0, 0.0), 0.0, 0.0
    p0, integral, r_prev = state
    tau_bar = model_torque(theta_rad, theta_dot_rad_s, tau_robot_nm, r_prev, c)
    integral = integral + dt * (tau_bar + r_prev)                   # p_hat - p_0   (2.6)
    r = k_i * (p - p0 - integral)                                   # r = K_I e
    tau_hat = (r - r_prev) / (dt * k_i) + r                         # (2.8)
    return (p0, integral, r), r, tau_hat


class MomentumEstimator(Estimator):
    """Keeps the observer state ``s = [started, p0, S, r]`` between frames."""

    name = NAME
    has_std = False
    PARAMS = PARAMS
    kernel_name = "momentum_run"
    n_outputs = 2            # r, tau_unfiltered
    make_constants = staticmethod(constants)

    def _reset_state(self) -> None:
        self.s = np.zeros(4)   # [started, p0, S, r]
        self.kernel_state = (self.s,)

    @property
    def r_nm(self) -> float:
        return float(self.s[3])

    def _retune_state(self, old_inertia: float, new_inertia: float) -> None:
        """``p_hat = p0 + S`` follows the new ``I``: the last sample's ``p = p0 + S + r / k_i``
        gives its velocity, and ``p0`` moves by ``(I_new - I_old) theta_dot`` so that ``r`` goes
        on without a step."""
        if self.s[0]:
            theta_dot = (self.s[1] + self.s[2] + self.s[3] / self.constants.k_i) / old_inertia
            self.s[1] += (new_inertia - old_inertia) * theta_dot

    def _load_state(self):
        return tuple(self.s[1:]) if self.s[0] else None

    def _store_state(self, state) -> None:
        self.s[0] = 1.0
        self.s[1:] = state

    def _reference_sample(self, state, theta_rad, theta_dot_rad_s, tau_robot_nm):
        state, r, tau_hat = step(state, theta_rad, theta_dot_rad_s, tau_robot_nm,
                                 self.constants)
        return state, (r, tau_hat)

    def _output(self, r, unfiltered) -> EstimateOutput:
        return EstimateOutput(r, np.full(r.size, np.nan),
                              {"r_nm": r.copy(), "tau_unfiltered_nm": unfiltered})


ESTIMATOR_CLASS = MomentumEstimator

#: Batch entry point: the observer over whole arrays (:meth:`Estimator.estimate`).
estimate = MomentumEstimator.estimate
