"""Named experiments of the thesis, and user-defined ones from JSON.

A protocol is a set-up (``mockup``, ``ankle`` or ``actuator``, see
:mod:`estimation.sim.plant`) and a list of phases, each with a duration, impedance gains
(eq. 3.5: ``K_v``, ``B_v``), a reference angle, the subject's operation mode (sec. 5.1)
and an optional open-loop torque (the ramp of eq. 3.8, the random perturbation of
sec. 3.4.1, or a constant). The reference is a function of the time since the
protocol's start, so a sine runs on unbroken across phases.

=========================  =========  ============================================  ==========
name                       set-up     phases                                        thesis
=========================  =========  ============================================  ==========
friction-ramp              actuator   open loop tau = 10 N m/s * t, 1.6 s            eq. 3.8, fig. 7
friction-check             mockup*    10 deg 0.25 Hz sine, K_v 90, B_v 5, 12 s      fig. 8
robot-check                mockup*    ramps both ways from near each stop, then a   eq. 3.8
                                      0.05 Hz gravity sweep (the daily robot check)
identification             ankle      hold 0 rad, K_v 5, B_v 0, +/-7.7 N m random    sec. 3.4.1
                                      torque (4th-order 100 Hz band), 60 s
mockup-identification      mockup     the same on the mock-up                        sec. 4.1
identification-friction    ankle      the same with a +/-22.5 N m peak, enough to    - (Talus)
                                      move the joint half the time against friction
mockup-test1               mockup     sine, K_v 90, B_v 5, 12 s                      sec. 4.2
mockup-test2               mockup     sine, B_v 5, K_v 30 / 60 / 90, 12 s each        Table 2
ankle-test1 .. ankle-test4 ankle      Table 4                                        Table 4
=========================  =========  ============================================  ==========

(* the foot-plate without the spring.) User protocols (``--protocol FILE.json``)::

    {"name": "my-session", "setup": "ankle",
     "phases": [{"label": "warm-up", "duration_s": 10, "kv": 30, "bv": 5,
                 "reference": {"kind": "sine", "amplitude_rad": 0.174, "frequency_hz": 0.25},
                 "mode": "passive"},
                {"label": "push", "duration_s": 10, "kv": 60, "bv": 5, "mode": "active-1",
                 "perturbation": {"kind": "random", "amplitude_nm": 2.0, "bandwidth_hz": 20}}]}

``reference.kind`` is ``sine`` (``amplitude_rad``, ``frequency_hz``, ``offset_rad``) or
``constant`` (``offset_rad``); ``perturbation.kind`` is ``none``, ``ramp``
(``slope_nm_per_s``, from the phase's start), ``random`` (``amplitude_nm`` peak,
``bandwidth_hz``, ``order``) or ``constant`` (``amplitude_nm``); ``controller: false``
turns the impedance control off (open loop).
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from estimation.errors import TalusInputError
from estimation.sim.subject import MODES

SETUPS = ("mockup", "ankle", "actuator")
#: The thesis's reference trajectory (sec. 4.2, 5.1): 0.174 rad at 0.25 Hz.
REF_AMPLITUDE_RAD = 0.174
REF_FREQUENCY_HZ = 0.25
#: Peak of ``identification-friction``: :func:`estimation.identify.excitation.
#: sufficient_perturbation` gives 20.5 N m for the case-study ankle behind the thesis's
#: friction (K_v 5); 10 % more, still inside the robot's 23 N m.
IDENTIFICATION_FRICTION_PEAK_NM = 22.5


class ProtocolError(TalusInputError):
    """An unknown protocol name or a bad protocol file (the field is named)."""


@dataclass(frozen=True)
class Reference:
    kind: str = "constant"
    amplitude_rad: float = 0.0
    frequency_hz: float = 0.0
    offset_rad: float = 0.0


@dataclass(frozen=True)
class Perturbation:
    kind: str = "none"
    amplitude_nm: float = 0.0
    slope_nm_per_s: float = 0.0
    bandwidth_hz: float = 100.0
    order: int = 4


@dataclass(frozen=True)
class Phase:
    label: str
    duration_s: float
    kv_nm_per_rad: float
    bv_nm_s_per_rad: float
    reference: Reference = field(default_factory=Reference)
    mode: str = "passive"
    perturbation: Perturbation = field(default_factory=Perturbation)
    controller: bool = True


@dataclass(frozen=True)
class Protocol:
    name: str
    setup: str
    phases: tuple[Phase, ...]
    description: str = ""
    #: Mock-up spring override (None: the plant's default); 0 for the bare foot-plate.
    spring_stiffness_nm_per_rad: float | None = None

    @property
    def duration_s(self) -> float:
        return sum(p.duration_s for p in self.phases)

    def phase_table(self) -> list[dict[str, Any]]:
        """``[{label, start_s, end_s, kv, bv, mode}]`` (Table 2 / Table 4 style)."""
        out, t = [], 0.0
        for p in self.phases:
            out.append({"label": p.label, "start_s": t, "end_s": t + p.duration_s,
                        "kv": p.kv_nm_per_rad, "bv": p.bv_nm_s_per_rad, "mode": p.mode})
            t += p.duration_s
        return out


_SINE = Reference("sine", REF_AMPLITUDE_RAD, REF_FREQUENCY_HZ)
_HOLD = Reference("constant")


def _sine_phases(spec: list[tuple[str, float, float, float, str]]) -> tuple[Phase, ...]:
    return tuple(Phase(label, dur, kv, bv, _SINE, mode) for label, dur, kv, bv, mode in spec)


def _identification(setup: str) -> Protocol:
    return Protocol(
        name="identification" if setup == "ankle" else "mockup-identification", setup=setup,
        description=("closed-loop impedance identification (sec. 3.4.1): K_v 5, B_v 0 "
                     "holding 0 rad, +/-7.7 N m random torque of 100 Hz band, 60 s"),
        phases=(Phase("identification", 60.0, 5.0, 0.0, _HOLD, "passive",
                      Perturbation("random", amplitude_nm=7.7, bandwidth_hz=100.0, order=4)),))


#: The daily robot check's ramps (eq. 3.8 and its mirror, half the thesis's slope: the joint
#: must cross the range slower than on the bare actuator): torque slope, the park angles
#: they start from (a few degrees inside the stops, so the joint crosses the whole range).
ROBOT_CHECK_RAMP_NM_PER_S = 5.0
ROBOT_CHECK_PARK_RAD = (-0.70, 0.35)
ROBOT_CHECK_RAMP_S = 2.2
#: Its gravity sweep: a slow sine over most of the range (quasi-static: the inertial torque
#: stays below 2 mN m).
ROBOT_CHECK_SWEEP = Reference("sine", 0.5, 0.05, -0.17)


#: The ramp's slope suits the robot's friction: the joint breaks away this long into each
#: ramp (5 N m/s on the thesis's 3.88 N m of static friction and the foot-plate's 0.125 N m
#: of gravity), so the velocity line after it is as long on a weak friction as on a strong
#: one; a tenth of the thesis's friction gets 0.64 N m/s, whose 1.4 N m span before the
#: far stop still reads as a ramp through the torque's noise. Slopes allowed in a command:
ROBOT_CHECK_BREAKAWAY_S = 0.8
ROBOT_CHECK_RAMP_RANGE_NM_PER_S = (0.2, 10.0)


def robot_check_ramp(static_nm: float, gravity_nm: float) -> float:
    """The ramp slope, N m/s, for a robot of static friction ``static_nm`` (its last
    check, else its profile) and foot-plate gravity torque ``gravity_nm``."""
    lo, hi = ROBOT_CHECK_RAMP_RANGE_NM_PER_S
    m = (abs(static_nm) + abs(gravity_nm)) / ROBOT_CHECK_BREAKAWAY_S
    return float(min(max(m, lo), hi)) if math.isfinite(m) else ROBOT_CHECK_RAMP_NM_PER_S


def robot_check_protocol(ramp_nm_per_s: float = 5.0) -> Protocol:
    """The daily robot check: the robot alone, before the patient is strapped in (the bare
    foot-plate): a friction ramp each way (``ramp_nm_per_s``, see :func:`robot_check_ramp`)
    from a park angle near each stop, then a slow gravity sweep over the range."""
    lo, hi = ROBOT_CHECK_PARK_RAD
    m = float(ramp_nm_per_s)
    rlo, rhi = ROBOT_CHECK_RAMP_RANGE_NM_PER_S
    if not (math.isfinite(m) and rlo <= m <= rhi):
        raise ProtocolError(f"ramp_nm_per_s must be in {rlo:g}..{rhi:g} N m/s, got "
                            f"{ramp_nm_per_s!r}")
    return Protocol(
        "robot-check", "mockup",
        (Phase("park-low", 1.5, 90.0, 5.0, Reference("constant", offset_rad=lo), "passive"),
         Phase("ramp-up", ROBOT_CHECK_RAMP_S, 0.0, 0.0, _HOLD, "passive",
               Perturbation("ramp", slope_nm_per_s=m), controller=False),
         Phase("park-high", 1.5, 90.0, 5.0, Reference("constant", offset_rad=hi), "passive"),
         Phase("ramp-down", ROBOT_CHECK_RAMP_S, 0.0, 0.0, _HOLD, "passive",
               Perturbation("ramp", slope_nm_per_s=-m), controller=False),
         # (until 10 s, where the sweep's sine passes its offset: no jump of the reference)
         Phase("park-mid", 10.0 - 3 * 1.5 - 2 * ROBOT_CHECK_RAMP_S + 1.5, 90.0, 5.0,
               Reference("constant", offset_rad=-0.17), "passive"),
         Phase("sweep", 40.0, 90.0, 5.0, ROBOT_CHECK_SWEEP, "passive")),
        "daily robot check (no foot): friction ramps both ways (eq. 3.8 and its mirror) "
        "from near each stop, then a 0.05 Hz gravity sweep over most of the range",
        spring_stiffness_nm_per_rad=0.0)


def _builtin() -> dict[str, Protocol]:
    p: dict[str, Protocol] = {}
    p["friction-ramp"] = Protocol(
        "friction-ramp", "actuator",
        (Phase("ramp", 1.6, 0.0, 0.0, _HOLD, "passive",
               Perturbation("ramp", slope_nm_per_s=10.0), controller=False),),
        "friction ramp (eq. 3.8, fig. 7): open-loop tau = m t, m = 10 N m/s")
    p["friction-check"] = Protocol(
        "friction-check", "mockup", _sine_phases([("1", 12.0, 90.0, 5.0, "passive")]),
        "friction check (fig. 8): 10 deg 0.25 Hz sine, K_v 90, B_v 5, foot-plate only",
        spring_stiffness_nm_per_rad=0.0)
    p["robot-check"] = robot_check_protocol(ROBOT_CHECK_RAMP_NM_PER_S)
    p["identification"] = _identification("ankle")
    p["mockup-identification"] = _identification("mockup")
    p["identification-friction"] = Protocol(
        "identification-friction", "ankle",
        (Phase("identification", 60.0, 5.0, 0.0, _HOLD, "passive",
               Perturbation("random", amplitude_nm=IDENTIFICATION_FRICTION_PEAK_NM,
                            bandwidth_hz=100.0, order=4)),),
        f"impedance identification behind the thesis's friction: K_v 5, B_v 0 "
        f"holding 0 rad, +/-{IDENTIFICATION_FRICTION_PEAK_NM:g} N m random torque of 100 Hz "
        f"band, 60 s: moves the joint over half the time against 3.88 N m of static "
        f"friction (estimation.identify.excitation)")
    p["mockup-test1"] = Protocol(
        "mockup-test1", "mockup", _sine_phases([("1", 12.0, 90.0, 5.0, "passive")]),
        "mock-up test 1 (sec. 4.2): sine 0.174 rad 0.25 Hz, K_v 90, B_v 5, 12 s")
    p["mockup-test2"] = Protocol(
        "mockup-test2", "mockup",
        _sine_phases([("1", 12.0, 30.0, 5.0, "passive"), ("2", 12.0, 60.0, 5.0, "passive"),
                      ("3", 12.0, 90.0, 5.0, "passive")]),
        "mock-up test 2 (Table 2): sine, B_v 5, K_v 30 / 60 / 90 for 12 s each")
    table4 = {1: (30.0, "active-1"), 2: (60.0, "active-1"), 3: (30.0, "active-2")}
    for i, (kv, mode) in table4.items():
        p[f"ankle-test{i}"] = Protocol(
            f"ankle-test{i}", "ankle",
            _sine_phases([("passive", 12.0, kv, 5.0, "passive"), (mode, 12.0, kv, 5.0, mode)]),
            f"ankle test {i} (Table 4): K_v {kv:g}, B_v 5, passive then {mode}, 12 s each")
    p["ankle-test4"] = Protocol(
        "ankle-test4", "ankle", _sine_phases([("active-3", 12.0, 0.0, 5.0, "active-3")]),
        "ankle test 4 (Table 4): K_v 0, B_v 5, active-3, 12 s")
    return p


PROTOCOLS: dict[str, Protocol] = _builtin()


def list_protocols() -> list[str]:
    return list(PROTOCOLS)


# --- user protocols -----------------------------------------------------------------------

def _num(obj: dict, key: str, where: str, default: float | None = None, *,
         positive: bool = False, signed: bool = False) -> float:
    if key not in obj:
        if default is None:
            raise ProtocolError(f"protocol field {where}.{key} is missing")
        return default
    v = obj[key]
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(float(v)):
        raise ProtocolError(f"protocol field {where}.{key} must be a finite number, got {v!r}")
    v = float(v)
    if positive and v <= 0.0:
        raise ProtocolError(f"protocol field {where}.{key} must be > 0, got {v!r}")
    if not signed and v < 0.0:
        raise ProtocolError(f"protocol field {where}.{key} must be >= 0, got {v!r}")
    return v


def _obj(value: Any, where: str) -> dict:
    if not isinstance(value, dict):
        raise ProtocolError(f"protocol field {where} must be an object, got {value!r}")
    return value


def protocol_from_dict(obj: Any, *, name: str = "custom") -> Protocol:
    """Build a protocol from the JSON form of the module docstring, refusing bad fields."""
    obj = _obj(obj, "(top level)")
    setup = obj.get("setup", "ankle")
    if setup not in SETUPS:
        raise ProtocolError(f"protocol field setup must be one of {', '.join(SETUPS)}, "
                            f"got {setup!r}")
    raw_phases = obj.get("phases")
    if not isinstance(raw_phases, list) or not raw_phases:
        raise ProtocolError("protocol field phases must be a non-empty list")
    phases = []
    for i, ph in enumerate(raw_phases):
        where = f"phases[{i}]"
        ph = _obj(ph, where)
        ref = _obj(ph.get("reference", {"kind": "constant"}), where + ".reference")
        kind = ref.get("kind", "constant")
        if kind not in ("sine", "constant"):
            raise ProtocolError(f"protocol field {where}.reference.kind must be 'sine' or "
                                f"'constant', got {kind!r}")
        reference = Reference(
            kind, _num(ref, "amplitude_rad", where + ".reference", 0.0, signed=True),
            _num(ref, "frequency_hz", where + ".reference", 0.0),
            _num(ref, "offset_rad", where + ".reference", 0.0, signed=True))
        pert = _obj(ph.get("perturbation", {"kind": "none"}), where + ".perturbation")
        pkind = pert.get("kind", "none")
        if pkind not in ("none", "ramp", "random", "constant"):
            raise ProtocolError(f"protocol field {where}.perturbation.kind must be none, ramp, "
                                f"random or constant, got {pkind!r}")
        order = pert.get("order", 4)
        if isinstance(order, bool) or not isinstance(order, int) or not 1 <= order <= 8:
            raise ProtocolError(f"protocol field {where}.perturbation.order must be an "
                                f"integer 1..8, got {order!r}")
        perturbation = Perturbation(
            pkind, _num(pert, "amplitude_nm", where + ".perturbation", 0.0, signed=True),
            _num(pert, "slope_nm_per_s", where + ".perturbation", 0.0, signed=True),
            _num(pert, "bandwidth_hz", where + ".perturbation", 100.0, positive=True), order)
        if perturbation.bandwidth_hz >= 1000.0:
            raise ProtocolError(f"protocol field {where}.perturbation.bandwidth_hz must be "
                                f"below 1000 (the Nyquist frequency)")
        mode = ph.get("mode", "passive")
        if mode not in MODES:
            raise ProtocolError(f"protocol field {where}.mode must be one of "
                                f"{', '.join(MODES)}, got {mode!r}")
        controller = ph.get("controller", True)
        if not isinstance(controller, bool):
            raise ProtocolError(f"protocol field {where}.controller must be true or false")
        label = ph.get("label", str(i + 1))
        if not isinstance(label, (str, int)) or isinstance(label, bool) or str(label) == "":
            raise ProtocolError(f"protocol field {where}.label must be a text, got {label!r}")
        duration = _num(ph, "duration_s", where, positive=True)
        if duration > 24 * 3600:
            raise ProtocolError(f"protocol field {where}.duration_s is over a day: {duration!r}")
        phases.append(Phase(str(label), duration, _num(ph, "kv", where, 0.0),
                            _num(ph, "bv", where, 0.0), reference, mode, perturbation,
                            controller))
    spring = obj.get("spring_stiffness_nm_per_rad")
    if spring is not None:
        spring = _num(obj, "spring_stiffness_nm_per_rad", "(top level)")
    pname = obj.get("name", name)
    return Protocol(str(pname), setup, tuple(phases), str(obj.get("description", "")), spring)


def load_protocol(spec: str | os.PathLike | Protocol | dict) -> Protocol:
    """A built-in name, a protocol JSON file, a dict, or a :class:`Protocol`."""
    if isinstance(spec, Protocol):
        return spec
    if isinstance(spec, dict):
        return protocol_from_dict(spec)
    text = os.fspath(spec)
    if text in PROTOCOLS:
        return PROTOCOLS[text]
    path = Path(text)
    if text.endswith(".json") or path.is_file():
        try:
            obj = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, json.JSONDecodeError) as exc:
            raise ProtocolError(f"cannot read protocol file {text!r}: {exc}") from None
        return protocol_from_dict(obj, name=path.stem)
    raise ProtocolError(f"unknown protocol {text!r}; known: {', '.join(PROTOCOLS)} "
                        f"(or a JSON file)")
