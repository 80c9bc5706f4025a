"""Running a protocol: the streaming :class:`Simulation` and the whole-run :func:`run_protocol`.

Each pass through the protocol builds its input schedule with numpy (reference, gains,
open-loop torque, the subject's feedforward and variability, sensor noise), all drawn
from one ``numpy.random.default_rng(seed)`` stream in a fixed order, then the compiled
kernel (:mod:`estimation.sim._kernel`) integrates it block by block. A run cut into
blocks of any size is therefore identical to the same run in one piece, and a seed
fixes the recording exactly.

Columns of a block (the recording CSV contract of DESIGN.md first)::

    t_s, theta_rad, theta_dot_rad_s, tau_robot_nm, theta_ref_rad, tau_ext_nm, phase,
    theta_true_rad, theta_dot_true_rad_s, tau_robot_true_nm, tau_passive_true_nm,
    tau_active_true_nm, tau_voluntary_true_nm, tau_friction_true_nm, tau_gravity_true_nm,
    tau_stop_true_nm, stiffness_true_nm_per_rad, tau_perturbation_nm, kv_nm_per_rad,
    bv_nm_s_per_rad [, load_cell_v (mock-up)]

``theta_rad`` is the quantised encoder angle, ``theta_dot_rad_s`` the filtered
difference, ``tau_robot_nm`` the measured total actuator torque (control plus open-loop
torque, saturated, plus noise); ``tau_ext_nm`` is the truth to estimate: the mock-up
spring's torque, or the subject's total ankle torque (passive + active).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from scipy import signal

from estimation.model import SAMPLE_TIME_S
from estimation.profile import Profile
from estimation.sim import _kernel as K
from estimation.sim.plant import (
    PlantParams,
    actuator_plant,
    load_cell_volts,
    mockup_plant,
)
from estimation.sim.protocols import Protocol, load_protocol
from estimation.sim.sensors import lowpass_noise, velocity_filter
from estimation.sim.subject import SubjectParams, load_subject

CONTRACT_COLUMNS = ("t_s", "theta_rad", "theta_dot_rad_s", "tau_robot_nm", "theta_ref_rad",
                    "tau_ext_nm", "phase")
TRUTH_COLUMNS = ("theta_true_rad", "theta_dot_true_rad_s", "tau_robot_true_nm",
                 "tau_passive_true_nm", "tau_active_true_nm", "tau_voluntary_true_nm",
                 "tau_friction_true_nm", "tau_gravity_true_nm", "tau_stop_true_nm",
                 "stiffness_true_nm_per_rad", "tau_perturbation_nm", "kv_nm_per_rad",
                 "bv_nm_s_per_rad")
_G = 9.81


def plant_for(protocol: Protocol, subject: SubjectParams | None,
              spring_stiffness_nm_per_rad: float | None = None) -> PlantParams:
    """The default plant of a protocol's set-up (``ankle`` takes I, B, gravity from the subject)."""
    if protocol.setup == "actuator":
        return actuator_plant()
    if protocol.setup == "mockup":
        plant = mockup_plant()
        spring = protocol.spring_stiffness_nm_per_rad
        if spring_stiffness_nm_per_rad is not None and (spring is None or spring > 0.0):
            spring = spring_stiffness_nm_per_rad
        return replace(plant, spring_stiffness_nm_per_rad=spring) if spring is not None else plant
    assert subject is not None
    mass, com = subject.gravity
    return PlantParams(inertia_kg_m2=subject.inertia_kg_m2,
                       damping_nm_s_per_rad=subject.damping_nm_s_per_rad,
                       gravity_mass_kg=mass, gravity_com_m=com, setup="ankle")


class Simulation:
    """A protocol run that yields its samples block by block (see the module docstring).

    ``step(n)`` returns the next ``n`` samples as a dict of 1-D arrays; with ``loop=True``
    the protocol starts over when it ends (time keeps increasing, new random draws), else
    the last block is shorter and later ones are empty (``done`` is then true).
    """

    def __init__(self, protocol: str | Protocol | dict = "mockup-test2",
                 subject: str | SubjectParams | dict | None = None, seed: int = 0,
                 friction: bool = True, loop: bool = False, *, friction_scale: float = 1.0,
                 spring_stiffness_nm_per_rad: float | None = None,
                 plant: PlantParams | None = None, dt_s: float = SAMPLE_TIME_S):
        self.protocol = load_protocol(protocol)
        self.subject = load_subject(subject) if self.protocol.setup == "ankle" else None
        base = plant if plant is not None else plant_for(self.protocol, self.subject,
                                                         spring_stiffness_nm_per_rad)
        self.plant = base.with_friction(friction, friction_scale)
        self.loop = bool(loop)
        self.seed = int(seed)
        self.dt_s = float(dt_s)
        self._rng = np.random.default_rng(self.seed)
        self._n_protocol = int(round(self.protocol.duration_s / self.dt_s))
        if self._n_protocol < 1:
            raise ValueError("the protocol is shorter than one sample")
        self._labels = np.array([ph.label for ph in self.protocol.phases], dtype=object)
        self._p = self._params()
        delay = int(round(self.subject.delay_s / self.dt_s)) if self.subject else 0
        self._state, self._hist = K.new_state(self.plant.initial_theta_rad,
                                              self.plant.initial_theta_dot_rad_s, delay)
        self._k = 0          # samples produced so far
        self._pos = 0        # position inside the current pass
        self._pass = 0
        self._sched = self._schedule()
        self.columns = list(CONTRACT_COLUMNS + TRUTH_COLUMNS) + (
            ["load_cell_v"] if self.protocol.setup == "mockup" else [])

    # --- public -----------------------------------------------------------------------
    @property
    def profile(self) -> Profile:
        """The nominal estimator profile of this plant (stiffness: the subject's K_ankle)."""
        k = self.subject.stiffness_nm_per_rad if self.subject else 0.0
        note = (f"subject {self.subject.name}" if self.subject
                else f"mock-up spring {self.plant.spring_stiffness_nm_per_rad:g} N m/rad is "
                     "the disturbance (stiffness 0)" if self.plant.setup == "mockup" else "")
        prof = self.plant.profile(stiffness_nm_per_rad=k, note=note)
        return replace(prof, provenance={**prof.provenance, "protocol": self.protocol.name,
                                         "seed": self.seed})

    @property
    def n_samples(self) -> int:
        """Samples in one pass of the protocol."""
        return self._n_protocol

    @property
    def done(self) -> bool:
        return not self.loop and self._pos >= self._n_protocol

    def step(self, n: int) -> dict[str, np.ndarray]:
        n = int(n)
        if n < 0:
            raise ValueError(f"n must be >= 0, got {n}")
        parts = []
        while n > 0:
            if self._pos >= self._n_protocol:
                if not self.loop:
                    break
                self._pass += 1
                self._pos = 0
                self._sched = self._schedule()
            m = min(n, self._n_protocol - self._pos)
            parts.append(self._run(m))
            n -= m
        if not parts:
            return self._run(0)
        if len(parts) == 1:
            return parts[0]
        return {c: np.concatenate([p[c] for p in parts]) for c in self.columns}

    def run_all(self) -> dict[str, np.ndarray]:
        """The rest of the current pass (the whole protocol for a fresh simulation)."""
        return self.step(self._n_protocol - self._pos)

    # --- internals --------------------------------------------------------------------
    def _params(self) -> np.ndarray:
        pl, sj = self.plant, self.subject
        p = np.zeros(K.N_PARAMS)
        p[K.P_I] = pl.inertia_kg_m2
        p[K.P_B] = pl.damping_nm_s_per_rad
        p[K.P_MGL] = pl.gravity_mass_kg * pl.gravity_com_m * _G
        f = pl.friction
        p[K.P_FRIC] = 1.0 if pl.has_friction else 0.0
        p[K.P_TS], p[K.P_TC], p[K.P_TV] = f.static_nm, f.coulomb_nm, f.viscous_nm_s_per_rad
        p[K.P_VS] = pl.stribeck_velocity_rad_s
        p[K.P_K] = sj.stiffness_nm_per_rad if sj else pl.spring_stiffness_nm_per_rad
        p[K.P_TMAX] = pl.max_torque_nm
        p[K.P_STOPS] = 1.0 if pl.hard_stops else 0.0
        p[K.P_THMAX] = pl.dorsiflexion_limit_rad
        p[K.P_THMIN] = -pl.plantarflexion_limit_rad
        p[K.P_KSTOP] = pl.stop_stiffness_nm_per_rad
        p[K.P_BSTOP] = pl.stop_damping_nm_s_per_rad
        p[K.P_Q] = pl.encoder_resolution_rad
        p[K.P_DT] = self.dt_s
        p[K.P_NSUB] = max(int(pl.substeps), 1)
        (p[K.P_F_B0], p[K.P_F_B1], p[K.P_F_B2], p[K.P_F_A1],
         p[K.P_F_A2]) = velocity_filter(pl.velocity_cutoff_hz, self.dt_s)
        if sj is not None:
            p[K.P_SUBJECT] = 1.0
            p[K.P_KH] = sj.feedback_stiffness_nm_per_rad
            p[K.P_BH] = sj.feedback_damping_nm_s_per_rad
            p[K.P_ALPHA] = 1.0 - math.exp(-self.dt_s / sj.activation_tau_s)
            p[K.P_SD] = sj.max_dorsiflexion_nm
            p[K.P_SP] = sj.max_plantarflexion_nm
            p[K.P_RK] = sj.stiffness_rise
            p[K.P_RB] = sj.damping_rise
            p[K.P_BANK] = sj.damping_nm_s_per_rad
        return p

    def _schedule(self) -> dict[str, np.ndarray]:
        """Inputs of one pass, drawn from the run's generator in a fixed order."""
        n, dt, rng = self._n_protocol, self.dt_s, self._rng
        t = np.arange(n) * dt
        s = {name: np.zeros(n) for name in
             ("kv", "bv", "ref", "ref_d", "ref_dd", "pert", "active", "tgt", "tgt_d",
              "tgt_dd", "ff", "mnoise")}
        phase_idx = np.zeros(n, dtype=np.int64)
        start = 0
        t_start = 0.0
        for i, ph in enumerate(self.protocol.phases):
            t_end = t_start + ph.duration_s
            stop = n if i == len(self.protocol.phases) - 1 else int(round(t_end / dt))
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
            if self.subject is not None and ph.mode != "passive":
                s["active"][sl] = 1.0
                sign = {"active-1": 0.0, "active-2": -self.subject.opposite_amplitude,
                        "active-3": 1.0}[ph.mode]
                for a_, b_ in (("tgt", "ref"), ("tgt_d", "ref_d"), ("tgt_dd", "ref_dd")):
                    s[a_][sl] = sign * s[b_][sl]
            start, t_start = stop, t_end
        sj = self.subject
        if sj is not None:
            gain0 = sj.feedforward_gain + sj.feedforward_gain_sd * rng.standard_normal()
            gain = gain0 * (1.0 + lowpass_noise(rng, n, 0.3, dt, sj.feedforward_variation))
            mass, com = sj.gravity
            tgt = s["tgt"]
            inverse = (sj.inertia_kg_m2 * s["tgt_dd"] + sj.damping_nm_s_per_rad * s["tgt_d"]
                       + sj.stiffness_nm_per_rad * tgt + mass * com * _G * np.cos(tgt)
                       - (s["kv"] * (s["ref"] - tgt) - s["bv"] * s["tgt_d"]))
            s["ff"] = s["active"] * gain * inverse
            s["mnoise"] = lowpass_noise(rng, n, 5.0, dt, sj.motor_noise)
        s["torque_noise"] = self.plant.torque_noise_nm * rng.standard_normal(n)
        s["load_cell_noise"] = self.plant.load_cell_noise_v * rng.standard_normal(n)
        s["phase_idx"] = phase_idx
        return s

    def _run(self, m: int) -> dict[str, np.ndarray]:
        a, b = self._pos, self._pos + m
        s = self._sched
        out = np.empty((m, K.N_OUT))
        K.run_block(self._p, self._state, self._hist, s["kv"][a:b], s["bv"][a:b],
                    s["ref"][a:b], s["pert"][a:b], s["active"][a:b], s["ff"][a:b],
                    s["tgt"][a:b], s["tgt_d"][a:b], s["mnoise"][a:b], out)
        cols: dict[str, Any] = {
            "t_s": (self._k + np.arange(m)) * self.dt_s,
            "theta_rad": out[:, K.O_THETA_M],
            "theta_dot_rad_s": out[:, K.O_W_M],
            "tau_robot_nm": out[:, K.O_TAU_R] + s["torque_noise"][a:b],
            "theta_ref_rad": s["ref"][a:b].copy(),
            "tau_ext_nm": out[:, K.O_TAU_EXT],
            "phase": self._labels[s["phase_idx"][a:b]].astype(str),
            "theta_true_rad": out[:, K.O_THETA],
            "theta_dot_true_rad_s": out[:, K.O_W],
            "tau_robot_true_nm": out[:, K.O_TAU_R],
            "tau_passive_true_nm": out[:, K.O_TAU_PASSIVE],
            "tau_active_true_nm": out[:, K.O_TAU_ACTIVE],
            "tau_voluntary_true_nm": out[:, K.O_VOL],
            "tau_friction_true_nm": out[:, K.O_FRIC],
            "tau_gravity_true_nm": out[:, K.O_GRAV],
            "tau_stop_true_nm": out[:, K.O_STOP],
            "stiffness_true_nm_per_rad": out[:, K.O_KEFF],
            "tau_perturbation_nm": s["pert"][a:b].copy(),
            "kv_nm_per_rad": s["kv"][a:b].copy(),
            "bv_nm_s_per_rad": s["bv"][a:b].copy(),
        }
        if self.protocol.setup == "mockup":
            cols["load_cell_v"] = (load_cell_volts(out[:, K.O_TAU_EXT])
                                   + s["load_cell_noise"][a:b])
        self._pos = b
        self._k += m
        return cols


@dataclass
class SimResult:
    """A whole protocol run: its columns, nominal profile and what made them."""

    columns: dict[str, np.ndarray]
    profile: Profile
    protocol: Protocol
    plant: PlantParams
    subject: SubjectParams | None
    seed: int
    wall_time_s: float

    @property
    def duration_s(self) -> float:
        return self.protocol.duration_s

    @property
    def realtime_factor(self) -> float:
        return self.duration_s / self.wall_time_s if self.wall_time_s > 0 else math.inf


def run_protocol(protocol: str | Protocol | dict = "mockup-test2",
                 subject: str | SubjectParams | dict | None = None, seed: int = 0,
                 friction: bool = True, **options: Any) -> SimResult:
    """Run one pass of a protocol (options as :class:`Simulation`)."""
    sim = Simulation(protocol, subject=subject, seed=seed, friction=friction, loop=False,
                     **options)
    t0 = time.perf_counter()
    cols = sim.run_all()
    wall = time.perf_counter() - t0
    return SimResult(cols, sim.profile, sim.protocol, sim.plant, sim.subject, sim.seed, wall)
