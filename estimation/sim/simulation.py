"""Running a protocol: the streaming :class:`Simulation` and the whole-run :func:`run_protocol`.

Each pass through the protocol builds its input schedule with numpy (reference, gains,
open-loop torque, the subject's feedforward and variability, sensor noise), all drawn
from one ``numpy.random.default_rng(seed)`` stream in a fixed order, then the compiled
kernel (:mod:`estimation.sim._kernel`) integrates it block by block. A run cut into
blocks of any size is therefore identical to the same run in one piece, and a seed
fixes the recording exactly.

Columns of a block (the recording CSV contract of docs/design.md first)::

    t_s, theta_rad, theta_dot_rad_s, tau_robot_nm, theta_ref_rad, tau_ext_nm, phase,
    theta_true_rad, theta_dot_true_rad_s, tau_robot_true_nm, tau_passive_true_nm,
    tau_active_true_nm, tau_voluntary_true_nm, tau_friction_true_nm, tau_gravity_true_nm,
    tau_stop_true_nm, stiffness_true_nm_per_rad, tau_perturbation_nm, kv_nm_per_rad,
    bv_nm_s_per_rad [, load_cell_v (mock-up)]

``theta_rad`` is the quantised encoder angle, ``theta_dot_rad_s`` the filtered
difference, ``tau_robot_nm`` the measured total actuator torque (control plus open-loop
torque, saturated, plus noise); ``tau_ext_nm`` is the truth to estimate: the mock-up
spring's torque, or the subject's total ankle torque (passive + active).

The controller obeys commands between blocks (:mod:`estimation.sim.controller`):
``command(mode=, kv_nm_per_rad=, bv_nm_s_per_rad=)``, ``start_protocol(name)`` and
``stop()`` take effect at the next sample. A command leaves the protocol for *manual*
control: the schedule from the next sample on is rebuilt for the commanded state in
segments of :data:`MANUAL_SEGMENT_S` (the thesis sine continuing the reference's phase,
identification's random torque, the subject in the commanded mode), from a second
generator seeded by the run's seed, so a run without commands is unchanged and a run with
the same commands at the same samples is the same. The controller's state changes (phase
boundaries, passes, commands) are stamped with the seq of the first sample under them and
collected for :meth:`Simulation.pop_controller_changes`.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from estimation.model import SAMPLE_TIME_S
from estimation.profile import Profile
from estimation.sim import _kernel as K
from estimation.sim import controller as C
from estimation.sim.controller import ControllerError, ControllerState
from estimation.sim.plant import (
    PlantParams,
    actuator_plant,
    load_cell_volts,
    mockup_plant,
)
from estimation.sim.protocols import (
    REF_AMPLITUDE_RAD,
    REF_FREQUENCY_HZ,
    Protocol,
    ProtocolError,
    load_protocol,
)
from estimation.sim.schedule import (
    kernel_params,
    manual_schedule,
    phase_mode,
    protocol_schedule,
    state_of,
)
from estimation.sim.subject import SubjectParams, load_subject

CONTRACT_COLUMNS = ("t_s", "theta_rad", "theta_dot_rad_s", "tau_robot_nm", "theta_ref_rad",
                    "tau_ext_nm", "phase")
TRUTH_COLUMNS = ("theta_true_rad", "theta_dot_true_rad_s", "tau_robot_true_nm",
                 "tau_passive_true_nm", "tau_active_true_nm", "tau_voluntary_true_nm",
                 "tau_friction_true_nm", "tau_gravity_true_nm", "tau_stop_true_nm",
                 "stiffness_true_nm_per_rad", "tau_perturbation_nm", "kv_nm_per_rad",
                 "bv_nm_s_per_rad")
#: Length of one schedule segment under manual (commanded) control, s.
MANUAL_SEGMENT_S = 20.0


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
    the protocol starts over when it ends (time keeps increasing, new random draws); with
    ``hold=True`` the robot stays in the last phase's mode and gains under manual control
    (a robot that keeps running); else the last block is shorter and later ones are empty
    (``done`` is then true). Commands: see the module docstring.
    """

    def __init__(self, protocol: str | Protocol | dict = "mockup-test2",
                 subject: str | SubjectParams | dict | None = None, seed: int = 0,
                 friction: bool = True, loop: bool = False, *, friction_scale: float = 1.0,
                 spring_stiffness_nm_per_rad: float | None = None,
                 plant: PlantParams | None = None, dt_s: float = SAMPLE_TIME_S,
                 hold: bool = False):
        self.protocol = load_protocol(protocol)
        self.subject = load_subject(subject) if self.protocol.setup == "ankle" else None
        base = plant if plant is not None else plant_for(self.protocol, self.subject,
                                                         spring_stiffness_nm_per_rad)
        self.plant = base.with_friction(friction, friction_scale)
        self.loop = bool(loop)
        self.hold = bool(hold)
        self.seed = int(seed)
        self.dt_s = float(dt_s)
        self._rng = np.random.default_rng(self.seed)
        self._n_protocol = int(round(self.protocol.duration_s / self.dt_s))
        if self._n_protocol < 1:
            raise ValueError("the protocol is shorter than one sample")
        self._p = self._params()
        delay = int(round(self.subject.delay_s / self.dt_s)) if self.subject else 0
        self._state, self._hist = K.new_state(self.plant.initial_theta_rad,
                                              self.plant.initial_theta_dot_rad_s, delay)
        self._k = 0          # samples produced so far
        self._pos = 0        # position inside the current pass
        self._pass = 0
        self._manual = False          # under commanded (manual) control
        self._ref_origin = 0          # sample at which the reference's time is 0
        self._manual_rng = np.random.default_rng([self.seed, 14])
        #: While a robot-alone protocol runs: (protocol, subject, plant, kernel params) of
        #: the subject to go back to.
        self._home: tuple | None = None
        self._ff_gain0: float | None = None
        self._n_seg = self._n_protocol
        self._sched = self._schedule()
        self._current = self._scheduled_state(0)
        self._changes: list[ControllerState] = [self._current]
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
        return (not self.loop and not self.hold and not self._manual
                and self._pos >= self._n_seg)

    @property
    def samples_produced(self) -> int:
        """Samples produced so far: the seq of the next sample."""
        return self._k

    @property
    def controller(self) -> ControllerState:
        """The controller state the next sample runs under (its ``seq`` is when it began)."""
        if not self._manual and self._pos < self._n_seg:
            nxt = self._scheduled_state(self._pos)
            if not nxt.same_control(self._current):
                return nxt.at(self._k, self._k * self.dt_s)
        return self._current

    def pop_controller_changes(self) -> list[ControllerState]:
        """The controller states that began since the last call, in order of ``seq``
        (a command makes one at once, for the next sample; two with the same seq: the
        later replaced the earlier before any sample ran under it)."""
        out, self._changes = self._changes, []
        return out

    def command(self, mode: str | None = None, kv_nm_per_rad: float | None = None,
                bv_nm_s_per_rad: float | None = None) -> ControllerState:
        """Set any of mode, K_v, B_v from the next sample on (manual control); what is left
        out keeps its value. Raise :class:`ControllerError` naming the field if refused."""
        cur = self.controller
        new_mode = cur.mode if mode is None else C.check_mode(mode)
        kv = cur.kv_nm_per_rad if kv_nm_per_rad is None else C.check_kv(kv_nm_per_rad)
        bv = cur.bv_nm_s_per_rad if bv_nm_s_per_rad is None else C.check_bv(bv_nm_s_per_rad)
        if cur.mode == "idle" and mode is None:
            raise ControllerError(C.FIELD_MODE, "the controller is idle: send a mode with the "
                                                "gains to start it")
        if new_mode == "idle":
            if (kv_nm_per_rad or 0.0) != 0.0 or (bv_nm_s_per_rad or 0.0) != 0.0:
                field = C.FIELD_KV if (kv_nm_per_rad or 0.0) != 0.0 else C.FIELD_BV
                raise ControllerError(field, f"{field}: the controller has no gains in idle "
                                             "(send a mode with the gains)")
            kv = bv = 0.0
        new = ControllerState(self._k, self._k * self.dt_s, new_mode, kv, bv, None, new_mode)
        C.check_torque_limit(new_mode, kv, bv, self._manual_ref_rad(new_mode),
                             *self._present_motion(), limit_nm=self.plant.max_torque_nm)
        if self._home is not None:
            self._go_home()
        self._begin_manual(new)
        return self._set_current(new)

    def stop(self) -> ControllerState:
        """Controller off (mode ``idle``, no torque) from the next sample on; always taken."""
        new = ControllerState(self._k, self._k * self.dt_s, "idle", 0.0, 0.0, None, "idle")
        if self._home is not None:
            self._go_home()
        self._begin_manual(new)
        return self._set_current(new)

    def start_protocol(self, protocol: str | Protocol | dict) -> ControllerState:
        """Run ``protocol`` from its start at the next sample (same set-up only: the plant
        stays); ControllerError naming ``protocol`` or the gains if refused."""
        try:
            proto = load_protocol(protocol)
        except ProtocolError as exc:
            raise ControllerError(C.FIELD_PROTOCOL, f"{C.FIELD_PROTOCOL}: {exc}") from None
        home = self._home[0] if self._home is not None else self.protocol
        subject = self._home[1] if self._home is not None else self.subject
        alone = robot_alone(proto) and subject is not None
        if proto.setup != home.setup and not alone:
            raise ControllerError(C.FIELD_PROTOCOL,
                                  f"{C.FIELD_PROTOCOL} {proto.name!r} is for the {proto.setup} "
                                  f"set-up; this robot is the {home.setup}")
        n = int(round(proto.duration_s / self.dt_s))
        if n < 1:
            raise ControllerError(C.FIELD_PROTOCOL, "the protocol is shorter than one sample")
        ph = proto.phases[0]
        mode = phase_mode(ph)
        kv, bv = (ph.kv_nm_per_rad, ph.bv_nm_s_per_rad) if ph.controller else (0.0, 0.0)
        if not alone:
            # (the robot alone parks the bare foot-plate near a stop, saturating as the
            # offline check does: no subject is on the plate to be hurt by it)
            C.check_torque_limit(mode, kv, bv, ph.reference.offset_rad,
                                 *self._present_motion(), limit_nm=self.plant.max_torque_nm)
        if self._home is not None:
            self._go_home()
        if alone:
            self._leave_subject()
        self.protocol = proto
        self._n_protocol = n
        self._pass = 0
        self._begin_pass()
        return self._set_current(self._scheduled_state(0))

    def step(self, n: int) -> dict[str, np.ndarray]:
        n = int(n)
        if n < 0:
            raise ValueError(f"n must be >= 0, got {n}")
        parts = []
        while n > 0:
            if self._pos >= self._n_seg:
                if self._home is not None and not self._manual:
                    self.stop()         # the robot-alone protocol ended: the subject, idle
                    continue
                if self._manual:
                    self._begin_manual(self._current)
                elif self.loop:
                    self._pass += 1
                    self._begin_pass()
                elif self.hold:
                    last = self._current
                    held = ControllerState(self._k, self._k * self.dt_s, last.mode,
                                           last.kv_nm_per_rad, last.bv_nm_s_per_rad, None,
                                           last.mode)
                    self._begin_manual(held)
                    self._set_current(held)
                else:
                    break
            m = min(n, self._n_seg - self._pos)
            parts.append(self._run(m))
            n -= m
        if not parts:
            return self._run(0)
        if len(parts) == 1:
            return parts[0]
        return {c: np.concatenate([p[c] for p in parts]) for c in self.columns}

    def run_all(self) -> dict[str, np.ndarray]:
        """The rest of the current pass (the whole protocol for a fresh simulation)."""
        return self.step(self._n_seg - self._pos)

    # --- internals: the robot alone (the daily robot check) ----------------------------
    def _leave_subject(self) -> None:
        """The subject's foot off the plate: the bare foot-plate's inertia, damping and
        gravity with this robot's own friction, no subject torque, until :meth:`_go_home`."""
        self._home = (self.protocol, self.subject, self.plant, self._p)
        bare = replace(mockup_plant(0.0), friction=self.plant.friction,
                       friction_asymmetry=self.plant.friction_asymmetry,
                       stribeck_velocity_rad_s=self.plant.stribeck_velocity_rad_s,
                       max_torque_nm=self.plant.max_torque_nm)
        self.subject, self.plant = None, bare
        self._p = self._params()

    def _go_home(self) -> None:
        """Back to the subject (the protocol it ran, its plant) after the robot alone."""
        self.protocol, self.subject, self.plant, self._p = self._home
        self._n_protocol = int(round(self.protocol.duration_s / self.dt_s))
        self._home = None

    # --- internals: controller --------------------------------------------------------
    def _set_current(self, state: ControllerState) -> ControllerState:
        self._current = state
        self._changes.append(state)
        return state

    def _present_motion(self) -> tuple[float, float]:
        """(theta, theta_dot) at the next sample (the integrator's state)."""
        return float(self._state[K.S_THETA]), float(self._state[K.S_W])

    def _manual_ref_rad(self, mode: str, k: int | None = None) -> float:
        """The manual reference of ``mode`` at sample ``k`` (default: the next)."""
        if mode in ("idle", "identification"):
            return 0.0
        k = self._k if k is None else k
        t = (k - self._ref_origin) * self.dt_s
        return REF_AMPLITUDE_RAD * math.sin(2.0 * math.pi * REF_FREQUENCY_HZ * t)

    def _scheduled_state(self, pos: int) -> ControllerState:
        """The protocol's state at position ``pos`` of the current pass (seq: its phase's
        start in this pass)."""
        s = self._sched
        i = int(s["phase_idx"][pos])
        start = int(np.searchsorted(s["phase_idx"], i))
        k = self._k - self._pos + start
        return state_of(s["states"][i], k, k * self.dt_s)

    def _begin_pass(self) -> None:
        self._pos = 0
        self._manual = False
        self._ref_origin = self._k
        self._n_seg = self._n_protocol
        self._sched = self._schedule()

    def _begin_manual(self, state: ControllerState) -> None:
        self._manual = True
        self._pos = 0
        self._n_seg = int(round(MANUAL_SEGMENT_S / self.dt_s))
        self._sched = self._manual_schedule(state, self._n_seg)

    def _manual_schedule(self, state: ControllerState, n: int) -> dict[str, np.ndarray]:
        """Inputs of ``n`` samples under ``state`` from the next sample on."""
        s, self._ff_gain0 = manual_schedule(state, n, self._k - self._ref_origin, self.dt_s,
                                            self._manual_rng, self.subject, self.plant,
                                            self._ff_gain0)
        return s

    def _record_changes(self, idx: np.ndarray) -> None:
        """Controller changes inside the block whose phase indices are ``idx``."""
        if len(idx) == 0:
            return
        states = self._sched["states"]
        cuts = np.concatenate([[0], np.flatnonzero(np.diff(idx)) + 1])
        for j in cuts:
            k = self._k + int(j)
            st = state_of(states[int(idx[j])], k, k * self.dt_s)
            if not st.same_control(self._current):
                self._set_current(st)

    # --- internals: plant and schedule -------------------------------------------------
    def _params(self) -> np.ndarray:
        return kernel_params(self.plant, self.subject, self.dt_s)

    def _schedule(self) -> dict[str, np.ndarray]:
        """Inputs of one pass, drawn from the run's generator in a fixed order."""
        return protocol_schedule(self.protocol, self.subject, self.plant, self._n_protocol,
                                 self.dt_s, self._rng)

    def _run(self, m: int) -> dict[str, np.ndarray]:
        a, b = self._pos, self._pos + m
        s = self._sched
        out = np.empty((m, K.N_OUT))
        self._record_changes(s["phase_idx"][a:b])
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
            "phase": s["labels"][s["phase_idx"][a:b]].astype(str),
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


def robot_alone(protocol: Protocol) -> bool:
    """Whether ``protocol`` runs the robot alone (the bare foot-plate, no spring: the
    daily robot check), which a robot with a subject can run too, before the patient is
    strapped in."""
    return protocol.setup == "mockup" and protocol.spring_stiffness_nm_per_rad == 0.0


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
