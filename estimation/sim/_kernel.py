"""The compiled inner loop: sensors, controller, subject and the 20 kHz integrator.

Per 0.5 ms sample ``k`` (the control period):

1. sensors: encoder quantisation of the true angle, backward difference, a biquad
   low-pass (2nd-order Butterworth) for the velocity;
2. control (eq. 3.5 with the sign of docs/design.md) on the measured signals, plus the open-loop
   torque, saturated at ``tau_max``;
3. subject: delayed feedback on the tracking error (ring buffer), activation low-pass,
   strength limits, impedance rise with effort (:mod:`estimation.sim.subject`);
4. the outputs of instant ``t_k``;
5. ``nsub`` semi-implicit Euler substeps, velocity-proportional terms implicit, with
   stick-slip friction (:mod:`estimation.sim.friction`) and one-sided hard stops.

Parameters travel in one float array ``p`` (indices ``P_*``), the persistent state in
``state`` (``S_*``) and the subject's delay line in ``hist`` (2 x L), so a run can be cut
into blocks of any size and continue seamlessly.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from estimation.sim.friction import slip_direction as _direction_py
from estimation.sim.friction import stribeck_slip_torque as _slip_py

_slip = numba.njit(cache=True)(_slip_py)
_direction = numba.njit(cache=True)(_direction_py)


@numba.njit(cache=True)
def _friction_truth(v, stuck, f_other, ts, tc, tv, vs, asym=0.0):
    """Same numbers as :func:`estimation.sim.friction.friction_truth` (``asym``: static and
    Coulomb friction that share stronger in dorsiflexion, weaker in plantarflexion)."""
    if stuck:
        return min(max(f_other, -ts * (1.0 - asym)), ts * (1.0 + asym))
    d = _direction(v, f_other)
    k = 1.0 + asym * d
    return _slip(v, d, ts * k, tc * k, tv, vs) + tv * v

(P_I, P_B, P_MGL, P_TS, P_TC, P_TV, P_VS, P_K, P_TMAX, P_STOPS, P_THMAX, P_THMIN, P_KSTOP,
 P_BSTOP, P_Q, P_DT, P_NSUB, P_F_B0, P_F_B1, P_F_B2, P_F_A1, P_F_A2, P_KH, P_BH, P_ALPHA,
 P_SD, P_SP, P_RK, P_RB, P_BANK, P_FRIC, P_SUBJECT, P_ASYM) = range(33)
N_PARAMS = 33

(S_THETA, S_W, S_STUCK, S_PREV, S_Z1, S_Z2, S_ACT, S_RING, S_INIT) = range(9)
N_STATE = 9

(O_THETA, O_W, O_THETA_M, O_W_M, O_TAU_R, O_TAU_EXT, O_TAU_PASSIVE, O_TAU_ACTIVE, O_FRIC,
 O_GRAV, O_STOP, O_VOL, O_KEFF) = range(13)
N_OUT = 13


@numba.njit(cache=True)
def _stop_torque(th, w, p):
    if p[P_STOPS] == 0.0:
        return 0.0
    if th > p[P_THMAX]:
        t = -p[P_KSTOP] * (th - p[P_THMAX]) - p[P_BSTOP] * w
        return t if t < 0.0 else 0.0
    if th < p[P_THMIN]:
        t = -p[P_KSTOP] * (th - p[P_THMIN]) - p[P_BSTOP] * w
        return t if t > 0.0 else 0.0
    return 0.0


@numba.njit(cache=True)
def run_block(p, state, hist, kv, bv, ref, pert, active, ff, tgt, tgt_d, mnoise, out):
    """Simulate ``len(kv)`` samples from ``state``; write them into ``out`` (n x N_OUT)."""
    n = kv.shape[0]
    dt = p[P_DT]
    nsub = int(p[P_NSUB])
    h = dt / nsub
    inertia = p[P_I]
    q = p[P_Q]
    ring_len = hist.shape[1]
    theta = state[S_THETA]
    w = state[S_W]
    stuck = state[S_STUCK] != 0.0
    prev = state[S_PREV]
    z1 = state[S_Z1]
    z2 = state[S_Z2]
    act = state[S_ACT]
    ring = int(state[S_RING])
    fric_on = p[P_FRIC] != 0.0
    ts, tc, tv, vs = p[P_TS], p[P_TC], p[P_TV], p[P_VS]
    asym = p[P_ASYM]
    ts_up, ts_dn = ts * (1.0 + asym), ts * (1.0 - asym)
    for k in range(n):
        # 1. sensors
        th_m = theta
        if q > 0.0:
            th_m = math.floor(theta / q + 0.5) * q
        if state[S_INIT] == 0.0:
            prev = th_m
            state[S_INIT] = 1.0
        d = (th_m - prev) / dt
        prev = th_m
        y = p[P_F_B0] * d + z1
        z1 = p[P_F_B1] * d - p[P_F_A1] * y + z2
        z2 = p[P_F_B2] * d - p[P_F_A2] * y
        w_m = y
        # 2. impedance control + open-loop torque, saturated
        tau_r = kv[k] * (ref[k] - th_m) - bv[k] * w_m + pert[k]
        if tau_r > p[P_TMAX]:
            tau_r = p[P_TMAX]
        elif tau_r < -p[P_TMAX]:
            tau_r = -p[P_TMAX]
        # 3. subject
        tau_v = 0.0
        keff = p[P_K]
        dB = 0.0
        if p[P_SUBJECT] != 0.0:
            hist[0, ring] = tgt[k] - theta
            hist[1, ring] = tgt_d[k] - w
            old = (ring + 1) % ring_len
            ring = old
            u = active[k] * (ff[k] + p[P_KH] * hist[0, old] + p[P_BH] * hist[1, old])
            u = u * (1.0 + mnoise[k])
            act += p[P_ALPHA] * (u - act)
            tau_v = act
            if tau_v > p[P_SD]:
                tau_v = p[P_SD]
            elif tau_v < -p[P_SP]:
                tau_v = -p[P_SP]
            effort = tau_v / p[P_SD] if tau_v > 0.0 else -tau_v / p[P_SP]
            keff = p[P_K] * (1.0 + p[P_RK] * effort)
            dB = p[P_BANK] * p[P_RB] * effort
        # 4. outputs at t_k
        grav = p[P_MGL] * math.cos(theta)
        stop = _stop_torque(theta, w, p)
        ext = -keff * theta - dB * w + tau_v
        f_other = tau_r + ext + stop - grav - p[P_B] * w
        fr = 0.0
        if fric_on:
            fr = _friction_truth(w, stuck, f_other, ts, tc, tv, vs, asym)
        out[k, O_THETA] = theta
        out[k, O_W] = w
        out[k, O_THETA_M] = th_m
        out[k, O_W_M] = w_m
        out[k, O_TAU_R] = tau_r
        out[k, O_TAU_EXT] = ext
        out[k, O_TAU_PASSIVE] = -p[P_K] * theta + 0.0
        out[k, O_TAU_ACTIVE] = ext + p[P_K] * theta
        out[k, O_FRIC] = fr
        out[k, O_GRAV] = grav
        out[k, O_STOP] = stop
        out[k, O_VOL] = tau_v
        out[k, O_KEFF] = keff
        # 5. integrate
        bsum = p[P_B] + dB + (tv if fric_on else 0.0)
        u0 = tau_r + tau_v
        for _ in range(nsub):
            fx = u0 - keff * theta - p[P_MGL] * math.cos(theta) + _stop_torque(theta, w, p)
            if fric_on:
                if stuck:
                    if -ts_dn <= fx <= ts_up:
                        continue
                    stuck = False
                    direction = 1.0 if fx > 0.0 else -1.0
                    fc = ts_up if fx > 0.0 else -ts_dn
                    w_new = (w + h / inertia * (fx - fc)) / (1.0 + h * bsum / inertia)
                else:
                    direction = _direction(w, fx)
                    kd = 1.0 + asym * direction
                    fc = _slip(w, direction, ts * kd, tc * kd, tv, vs)
                    w_new = (w + h / inertia * (fx - fc)) / (1.0 + h * bsum / inertia)
                    if w_new * direction <= 0.0 and -ts_dn <= fx <= ts_up:
                        w_new = 0.0
                        stuck = True
            else:
                w_new = (w + h / inertia * fx) / (1.0 + h * bsum / inertia)
            w = w_new
            theta += h * w
    state[S_THETA] = theta
    state[S_W] = w
    state[S_STUCK] = 1.0 if stuck else 0.0
    state[S_PREV] = prev
    state[S_Z1] = z1
    state[S_Z2] = z2
    state[S_ACT] = act
    state[S_RING] = ring


def new_state(theta_rad: float, theta_dot_rad_s: float, delay_samples: int):
    state = np.zeros(N_STATE)
    state[S_THETA] = theta_rad
    state[S_W] = theta_dot_rad_s
    state[S_STUCK] = 1.0 if theta_dot_rad_s == 0.0 else 0.0
    hist = np.zeros((2, max(int(delay_samples), 0) + 1))
    return state, hist
