"""The input schedules of a simulated run, and the kernel's parameters.

:class:`estimation.sim.simulation.Simulation` builds, for each pass through a protocol
(:func:`protocol_schedule`) or each segment under manual control (:func:`manual_schedule`),
the inputs the compiled kernel (:mod:`estimation.sim._kernel`) integrates: the controller's
gains ``kv, bv``, the reference and its derivatives, the open-loop torque ``pert``, the
subject's activity, target, feedforward ``ff`` (its inverse model of limb and robot,
:func:`inverse_model`, times a gain that drifts) and motor noise, and the sensor noise.
All of it is drawn from the generator passed in, in a fixed order, so a seed fixes a run.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from scipy import signal

from estimation.sim import _kernel as K
from estimation.sim import controller as C
from estimation.sim.controller import ControllerState
from estimation.sim.plant import PlantParams
from estimation.sim.protocols import REF_AMPLITUDE_RAD, REF_FREQUENCY_HZ, Phase, Protocol
from estimation.sim.sensors import lowpass_noise, velocity_filter
from estimation.sim.subject import SubjectParams

_G = 9.81

__all__ = ["control_of", "inverse_model", "kernel_params", "manual_schedule", "phase_mode",
           "protocol_schedule", "state_of"]


def kernel_params(pl: PlantParams, sj: SubjectParams | None, dt_s: float) -> np.ndarray:
    """The compiled kernel's parameter vector (:mod:`estimation.sim._kernel`'s ``P_*``)."""
    p = np.zeros(K.N_PARAMS)
    p[K.P_I] = pl.inertia_kg_m2
    p[K.P_B] = pl.damping_nm_s_per_rad
    p[K.P_MGL] = pl.gravity_mass_kg * pl.gravity_com_m * _G
    f = pl.friction
    p[K.P_FRIC] = 1.0 if pl.has_friction else 0.0
    p[K.P_TS], p[K.P_TC], p[K.P_TV] = f.static_nm, f.coulomb_nm, f.viscous_nm_s_per_rad
    p[K.P_VS] = pl.stribeck_velocity_rad_s
    p[K.P_ASYM] = pl.friction_asymmetry
    p[K.P_K] = sj.stiffness_nm_per_rad if sj else pl.spring_stiffness_nm_per_rad
    p[K.P_TMAX] = pl.max_torque_nm
    p[K.P_STOPS] = 1.0 if pl.hard_stops else 0.0
    p[K.P_THMAX] = pl.dorsiflexion_limit_rad
    p[K.P_THMIN] = -pl.plantarflexion_limit_rad
    p[K.P_KSTOP] = pl.stop_stiffness_nm_per_rad
    p[K.P_BSTOP] = pl.stop_damping_nm_s_per_rad
    p[K.P_Q] = pl.encoder_resolution_rad
    p[K.P_DT] = dt_s
    p[K.P_NSUB] = max(int(pl.substeps), 1)
    (p[K.P_F_B0], p[K.P_F_B1], p[K.P_F_B2], p[K.P_F_A1],
     p[K.P_F_A2]) = velocity_filter(pl.velocity_cutoff_hz, dt_s)
    if sj is not None:
        p[K.P_SUBJECT] = 1.0
        p[K.P_KH] = sj.feedback_stiffness_nm_per_rad
        p[K.P_BH] = sj.feedback_damping_nm_s_per_rad
        p[K.P_ALPHA] = 1.0 - math.exp(-dt_s / sj.activation_tau_s)
        p[K.P_SD] = sj.max_dorsiflexion_nm
        p[K.P_SP] = sj.max_plantarflexion_nm
        p[K.P_RK] = sj.stiffness_rise
        p[K.P_RB] = sj.damping_rise
        p[K.P_BANK] = sj.damping_nm_s_per_rad
    return p


def protocol_schedule(protocol: Protocol, subject: SubjectParams | None, plant: PlantParams,
                      n: int, dt: float, rng: np.random.Generator) -> dict[str, Any]:
    """Inputs of one pass of ``n`` samples, drawn from ``rng`` in a fixed order."""
    t = np.arange(n) * dt
    s = {name: np.zeros(n) for name in
         ("kv", "bv", "ref", "ref_d", "ref_dd", "pert", "active", "tgt", "tgt_d",
          "tgt_dd", "ff", "mnoise")}
    phase_idx = np.zeros(n, dtype=np.int64)
    s_states = [(phase_mode(ph), ph.kv_nm_per_rad if ph.controller else 0.0,
                 ph.bv_nm_s_per_rad if ph.controller else 0.0, protocol.name,
                 ph.label) for ph in protocol.phases]
    start = 0
    t_start = 0.0
    for i, ph in enumerate(protocol.phases):
        t_end = t_start + ph.duration_s
        stop = n if i == len(protocol.phases) - 1 else int(round(t_end / dt))
        sl = slice(start, stop)
        tt = t[sl]
        phase_idx[sl] = i
        s["kv"][sl] = ph.kv_nm_per_rad if ph.controller else 0.0
        s["bv"][sl] = ph.bv_nm_s_per_rad if ph.controller else 0.0
        r = ph.reference
        if r.kind == "sine":
            wr = 2.0 * math.pi * r.frequency_hz
            s["ref"][sl] = r.offset_rad + r.amplitude_rad * np.sin(wr * tt)
            s["ref_d"][sl] = r.amplitude_rad * wr * np.cos(wr * tt)
            s["ref_dd"][sl] = -r.amplitude_rad * wr * wr * np.sin(wr * tt)
        else:
            s["ref"][sl] = r.offset_rad
        pt = ph.perturbation
        m = stop - start
        if pt.kind == "ramp":
            s["pert"][sl] = pt.slope_nm_per_s * (tt - t_start)
        elif pt.kind == "constant":
            s["pert"][sl] = pt.amplitude_nm
        elif pt.kind == "random" and m > 0:
            x = rng.standard_normal(m)
            b, a = signal.butter(pt.order, pt.bandwidth_hz * 2.0 * dt)
            y = signal.lfilter(b, a, x)
            peak = float(np.max(np.abs(y)))
            s["pert"][sl] = y * (pt.amplitude_nm / peak) if peak > 0 else 0.0
        if subject is not None and ph.mode != "passive":
            s["active"][sl] = 1.0
            sign = {"active-1": 0.0, "active-2": -subject.opposite_amplitude,
                    "active-3": 1.0}[ph.mode]
            for a_, b_ in (("tgt", "ref"), ("tgt_d", "ref_d"), ("tgt_dd", "ref_dd")):
                s[a_][sl] = sign * s[b_][sl]
        start, t_start = stop, t_end
    sj = subject
    if sj is not None:
        gain0 = sj.feedforward_gain + sj.feedforward_gain_sd * rng.standard_normal()
        gain = gain0 * (1.0 + lowpass_noise(rng, n, 0.3, dt, sj.feedforward_variation))
        s["ff"] = s["active"] * gain * inverse_model(sj, s)
        s["mnoise"] = lowpass_noise(rng, n, 5.0, dt, sj.motor_noise)
    s["torque_noise"] = plant.torque_noise_nm * rng.standard_normal(n)
    s["load_cell_noise"] = plant.load_cell_noise_v * rng.standard_normal(n)
    s["phase_idx"] = phase_idx
    s["labels"] = np.array([ph.label for ph in protocol.phases], dtype=object)
    s["states"] = s_states
    return s


def manual_schedule(state: ControllerState, n: int, k_ref: int, dt: float,
                    rng: np.random.Generator, sj: SubjectParams | None, plant: PlantParams,
                    ff_gain0: float | None) -> tuple[dict[str, Any], float | None]:
    """Inputs of ``n`` samples under ``state``, the first ``k_ref`` samples after the
    reference's time 0, and the subject's feedforward gain (drawn on first use: pass the
    returned one back)."""
    t = (k_ref + np.arange(n)) * dt
    s = {name: np.zeros(n) for name in
         ("kv", "bv", "ref", "ref_d", "ref_dd", "pert", "active", "tgt", "tgt_d",
          "tgt_dd", "ff", "mnoise")}
    mode = state.mode
    if mode != "idle":
        s["kv"][:] = state.kv_nm_per_rad
        s["bv"][:] = state.bv_nm_s_per_rad
    if mode == "identification":
        x = rng.standard_normal(n)
        b, a = signal.butter(4, C.IDENTIFICATION_BANDWIDTH_HZ * 2.0 * dt)
        y = signal.lfilter(b, a, x)
        peak = float(np.max(np.abs(y)))
        s["pert"] = y * (C.IDENTIFICATION_TORQUE_NM / peak) if peak > 0 else s["pert"]
    elif mode != "idle":
        wr = 2.0 * math.pi * REF_FREQUENCY_HZ
        s["ref"] = REF_AMPLITUDE_RAD * np.sin(wr * t)
        s["ref_d"] = REF_AMPLITUDE_RAD * wr * np.cos(wr * t)
        s["ref_dd"] = -REF_AMPLITUDE_RAD * wr * wr * np.sin(wr * t)
    if sj is not None:
        if mode in C.SUBJECT_MODES:
            s["active"][:] = 1.0
            sign = {"active-1": 0.0, "active-2": -sj.opposite_amplitude,
                    "active-3": 1.0}[mode]
            for a_, b_ in (("tgt", "ref"), ("tgt_d", "ref_d"), ("tgt_dd", "ref_dd")):
                s[a_] = sign * s[b_]
        if ff_gain0 is None:
            ff_gain0 = sj.feedforward_gain + sj.feedforward_gain_sd * \
                rng.standard_normal()
        gain = ff_gain0 * (1.0 + lowpass_noise(rng, n, 0.3, dt,
                                                     sj.feedforward_variation))
        s["ff"] = s["active"] * gain * inverse_model(sj, s)
        s["mnoise"] = lowpass_noise(rng, n, 5.0, dt, sj.motor_noise)
    s["torque_noise"] = plant.torque_noise_nm * rng.standard_normal(n)
    s["load_cell_noise"] = plant.load_cell_noise_v * rng.standard_normal(n)
    s["phase_idx"] = np.zeros(n, dtype=np.int64)
    s["labels"] = np.array([state.phase], dtype=object)
    s["states"] = [control_of(state)]
    return s, ff_gain0


def inverse_model(sj: SubjectParams, s: dict[str, np.ndarray]) -> np.ndarray:
    """The subject's internal model of the limb and the robot's law (subject.py's u_ff
    without the gain): ``I th_T'' + B th_T' + K th_T + tau_G(th_T) - (K_v (theta_ref - th_T)
    - B_v th_T')``."""
    mass, com = sj.gravity
    tgt = s["tgt"]
    return (sj.inertia_kg_m2 * s["tgt_dd"] + sj.damping_nm_s_per_rad * s["tgt_d"]
            + sj.stiffness_nm_per_rad * tgt + mass * com * _G * np.cos(tgt)
            - (s["kv"] * (s["ref"] - tgt) - s["bv"] * s["tgt_d"]))


def phase_mode(ph: Phase) -> str:
    """The controller mode a protocol phase runs in (open loop: idle; random torque:
    identification; else the phase's mode)."""
    if not ph.controller:
        return "idle"
    if ph.perturbation.kind == "random":
        return "identification"
    return ph.mode


def control_of(state: ControllerState) -> tuple:
    return (state.mode, state.kv_nm_per_rad, state.bv_nm_s_per_rad, state.protocol,
            state.phase)


def state_of(control: tuple, seq: int, t_s: float) -> ControllerState:
    mode, kv, bv, protocol, phase = control
    return ControllerState(int(seq), float(t_s), mode, float(kv), float(bv), protocol,
                           str(phase))
