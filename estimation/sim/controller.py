"""The simulated robot's controller state and the checks a command passes.

A robot's controller is in one *mode* at a time, with the impedance gains of eq. 3.5::

    tau_robot = K_v (theta_ref - theta) - B_v theta_dot      (+ open-loop torque)

=================  ==============================================================  ==========
mode               what the robot does (and the simulated subject)                 reference
=================  ==============================================================  ==========
``idle``           controller off, no torque (K_v = B_v = 0); the subject relaxes   none (0)
``passive``        impedance control; the subject relaxes (sec. 5.1)                thesis sine
``active-1``       impedance control; the subject holds the ankle at 0 rad          thesis sine
``active-2``       impedance control; the subject moves opposite to the robot       thesis sine
``active-3``       impedance control; the subject cooperates with the robot         thesis sine
``identification`` K_v, B_v as set, plus a +/-7.7 N m random torque of 100 Hz band  hold 0 rad
                   (sec. 3.4.1); the subject relaxes
=================  ==============================================================  ==========

(the thesis sine: 0.174 rad at 0.25 Hz, sec. 4.2, 5.1, continuing the current reference's
phase.) A command may set any of mode, K_v and B_v; what it leaves out keeps its value.
It is refused, with the field named (:class:`ControllerError`), when K_v is outside
0..150 N m/rad, B_v outside 0..20 N m s/rad, the mode unknown, or when the torque the
controller would apply at the next sample exceeds the actuator's 23 N m (sec. 3.1)::

    |K_v (theta_ref - theta) - B_v theta_dot| + P  >  23 N m

with theta, theta_dot the present angle and velocity, theta_ref the new state's reference at
the next sample and P the peak open-loop torque of the mode (7.7 N m in identification, else 0).

The state travels as :class:`ControllerState`, stamped with ``seq``, the first sample it
governs (the sample count since the robot started).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, replace
from typing import Any

from estimation.errors import TalusInputError
from estimation.model import MAX_TORQUE_NM

MODES = ("idle", "passive", "active-1", "active-2", "active-3", "identification")
#: Modes in which the subject acts (estimation.sim.subject's active modes).
SUBJECT_MODES = ("active-1", "active-2", "active-3")
KV_MAX_NM_PER_RAD = 150.0
BV_MAX_NM_S_PER_RAD = 20.0
#: Peak of the identification mode's random torque (sec. 3.4.1), N m, and its band, Hz.
IDENTIFICATION_TORQUE_NM = 7.7
IDENTIFICATION_BANDWIDTH_HZ = 100.0
#: The field names of the wire (docs/protocol.md), used in error messages.
FIELD_MODE = "mode"
FIELD_KV = "k_v_nm_per_rad"
FIELD_BV = "b_v_nm_s_per_rad"
FIELD_PROTOCOL = "protocol"


class ControllerError(TalusInputError):
    """A refused command; ``field`` is the wire name of the field at fault."""

    def __init__(self, field: str, message: str):
        super().__init__(message)
        self.field = field


@dataclass(frozen=True)
class ControllerState:
    """The controller from sample ``seq`` on (``t_s`` = that sample's time)."""

    seq: int
    t_s: float
    mode: str
    kv_nm_per_rad: float
    bv_nm_s_per_rad: float
    protocol: str | None = None
    phase: str = ""

    def same_control(self, other: ControllerState | None) -> bool:
        """True if ``other`` has the same mode, gains, protocol and phase (any seq)."""
        return other is not None and (
            (self.mode, self.kv_nm_per_rad, self.bv_nm_s_per_rad, self.protocol, self.phase)
            == (other.mode, other.kv_nm_per_rad, other.bv_nm_s_per_rad, other.protocol,
                other.phase))

    def at(self, seq: int, t_s: float) -> ControllerState:
        return replace(self, seq=int(seq), t_s=float(t_s))

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def check_mode(mode: Any) -> str:
    if not isinstance(mode, str) or mode not in MODES:
        raise ControllerError(FIELD_MODE, f"{FIELD_MODE} must be one of {', '.join(MODES)}, "
                                          f"got {mode!r}")
    return mode


def _check_number(value: Any, field: str, hi: float, unit: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) \
            or not math.isfinite(float(value)):
        raise ControllerError(field, f"{field} must be a finite number, got {value!r}")
    value = float(value)
    if not 0.0 <= value <= hi:
        raise ControllerError(field, f"{field} must be in 0..{hi:g} {unit}, got {value:g}")
    return value


def check_kv(kv: Any) -> float:
    """K_v in 0..150 N m/rad, else ControllerError naming ``k_v_nm_per_rad``."""
    return _check_number(kv, FIELD_KV, KV_MAX_NM_PER_RAD, "N m/rad")


def check_bv(bv: Any) -> float:
    """B_v in 0..20 N m s/rad, else ControllerError naming ``b_v_nm_s_per_rad``."""
    return _check_number(bv, FIELD_BV, BV_MAX_NM_S_PER_RAD, "N m s/rad")


def control_torque_nm(kv_nm_per_rad: float, bv_nm_s_per_rad: float, theta_ref_rad: float,
                      theta_rad: float, theta_dot_rad_s: float) -> float:
    """Eq. 3.5: ``K_v (theta_ref - theta) - B_v theta_dot``."""
    return kv_nm_per_rad * (theta_ref_rad - theta_rad) - bv_nm_s_per_rad * theta_dot_rad_s


def open_loop_peak_nm(mode: str) -> float:
    """The peak open-loop torque a mode adds (identification's random torque)."""
    return IDENTIFICATION_TORQUE_NM if mode == "identification" else 0.0


def check_torque_limit(mode: str, kv_nm_per_rad: float, bv_nm_s_per_rad: float,
                       theta_ref_rad: float, theta_rad: float, theta_dot_rad_s: float,
                       limit_nm: float = MAX_TORQUE_NM) -> float:
    """The torque the new state would ask for at the next sample (module docstring);
    ControllerError naming K_v (or the mode, if the gains are 0) when above ``limit_nm``."""
    need = abs(control_torque_nm(kv_nm_per_rad, bv_nm_s_per_rad, theta_ref_rad, theta_rad,
                                 theta_dot_rad_s)) + open_loop_peak_nm(mode)
    if need > limit_nm:
        field = FIELD_KV if kv_nm_per_rad > 0.0 else (FIELD_BV if bv_nm_s_per_rad > 0.0
                                                       else FIELD_MODE)
        raise ControllerError(
            field, f"refused: {mode} with K_v {kv_nm_per_rad:g} N m/rad, B_v "
                   f"{bv_nm_s_per_rad:g} N m s/rad needs {need:.1f} N m at the current "
                   f"reference ({theta_ref_rad:+.3f} rad, angle {theta_rad:+.3f} rad), above "
                   f"the {limit_nm:g} N m torque limit ({field})")
    return need
