"""Simulated subjects: passive ankle impedance plus a voluntary torque per operation mode.

The ankle (+ Anklebot) of sec. 3.4 is a second-order impedance about 0 rad::

    tau_ankle = -K_eff(a) * theta - dB(a) * theta_d + tau_vol          (total, eq. 3.6's tau_ankle)
    tau_passive = -K * theta                                           (docs/design.md's passive)
    tau_active  = tau_ankle - tau_passive = tau_vol - (K_eff - K) theta - dB theta_d

The combined inertia and damping (I 0.04, B 1.992 for the case study) are the plant's
and appear in the profile; the stiffness K (29.78) is the subject's passive stiffness.

Voluntary torque (operation modes of sec. 5.1). The subject tracks a target angle
``theta_T`` -- 0 (``active-1``: holds the ankle at 0 rad), ``-theta_ref``
(``active-2``: moves opposite to the robot) or ``theta_ref`` (``active-3``: cooperates) --
with an anticipatory feedforward from an internal model of the passive limb and of the
robot's impedance law, and a delayed feedback::

    u_ff = g(t) * [I th_T'' + B th_T' + K th_T + tau_G(th_T) - (K_v (theta_ref - th_T) - B_v th_T')]
    u    = u_ff + K_h e(t - T_d) + B_h e'(t - T_d),     e = th_T - theta     (neuromuscular delay)
    a' = (u (1 + n(t)) - a) / tau_act                                      (activation)
    tau_vol = clip(a, -S_plantar, +S_dorsi)                                (limited strength)

``g(t)`` varies slowly about a per-run draw (variability), ``n(t)`` is a low-passed motor
noise. With effort ``a = |tau_vol| / S`` the ankle stiffens and damps more (co-contraction)::

    K_eff = K (1 + r_K a),   dB = B_ankle r_B a

which the estimators' fixed profile does not know: the thesis blames exactly this for
its chapter 5 errors (sec. 5.6). ``passive`` mode has ``u = 0``.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import asdict, dataclass, fields, replace
from pathlib import Path
from typing import Any

from estimation.errors import TalusInputError
from estimation.model import anthropometric_gravity

MODES = ("passive", "active-1", "active-2", "active-3")


class SubjectError(TalusInputError):
    """An unknown subject preset or a bad subject file (the field is named)."""


@dataclass(frozen=True)
class SubjectParams:
    name: str
    #: Combined ankle + Anklebot inertia and damping (sec. 3.4.1).
    inertia_kg_m2: float = 0.04
    damping_nm_s_per_rad: float = 1.992
    #: Passive ankle stiffness K_ankle.
    stiffness_nm_per_rad: float = 29.78
    #: Anthropometrics for gravity (eq. 3.15-3.16, Table 1).
    body_mass_kg: float = 68.0
    foot_length_m: float = 0.253
    #: Neuromuscular delay of the feedback, s, and activation time constant, s.
    delay_s: float = 0.08
    activation_tau_s: float = 0.04
    #: Strength: largest dorsiflexion / plantarflexion torque, N m.
    max_dorsiflexion_nm: float = 40.0
    max_plantarflexion_nm: float = 80.0
    #: Feedforward gain (internal-model accuracy), its run-to-run spread and slow variation.
    feedforward_gain: float = 0.9
    feedforward_gain_sd: float = 0.05
    feedforward_variation: float = 0.1
    #: Delayed feedback gains on the tracking error.
    feedback_stiffness_nm_per_rad: float = 20.0
    feedback_damping_nm_s_per_rad: float = 0.5
    #: Relative motor noise (low-passed at 5 Hz).
    motor_noise: float = 0.03
    #: Impedance rise at full effort: K * (1 + r_K), damping + B * r_B.
    stiffness_rise: float = 1.0
    damping_rise: float = 0.5
    #: Target amplitude of active-2 relative to the robot's reference.
    opposite_amplitude: float = 1.0

    @property
    def gravity(self) -> tuple[float, float]:
        """``(M, l)`` of the foot + foot-plate (eq. 3.16; l = 0.1093 m for Table 1's inputs)."""
        g = anthropometric_gravity(self.body_mass_kg, self.foot_length_m)
        return g["mass_kg"], g["com_distance_m"]

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, obj: Any, *, name: str | None = None) -> SubjectParams:
        """A subject from a JSON object; unknown or non-physical fields are refused by name."""
        if not isinstance(obj, dict):
            raise SubjectError(f"a subject must be a JSON object, got {type(obj).__name__}")
        base_name = obj.get("preset", "healthy-adult")
        base = preset(base_name) if isinstance(base_name, str) else None
        if base is None:
            raise SubjectError(f"subject field 'preset' must be a preset name, got {base_name!r}")
        known = {f.name for f in fields(cls)}
        changes: dict[str, Any] = {}
        for key, value in obj.items():
            if key == "preset":
                continue
            if key not in known:
                raise SubjectError(f"unknown subject field {key!r} "
                                   f"(known: {', '.join(sorted(known))})")
            if key == "name":
                if not isinstance(value, str) or not value:
                    raise SubjectError(f"subject field 'name' must be a text, got {value!r}")
                changes[key] = value
                continue
            if isinstance(value, bool) or not isinstance(value, (int, float)) \
                    or not math.isfinite(float(value)):
                raise SubjectError(f"subject field {key!r} must be a finite number, got {value!r}")
            value = float(value)
            if value < 0.0 or (key in _POSITIVE and value <= 0.0):
                raise SubjectError(f"subject field {key!r} must be "
                                   f"{'> 0' if key in _POSITIVE else '>= 0'}, got {value!r}")
            changes[key] = value
        if name is not None and "name" not in changes:
            changes["name"] = name
        return replace(base, **changes)


_POSITIVE = {"inertia_kg_m2", "body_mass_kg", "foot_length_m", "activation_tau_s",
             "max_dorsiflexion_nm", "max_plantarflexion_nm"}

PRESETS: dict[str, SubjectParams] = {
    # The thesis's case study (sec. 3.4): a subject without neuromuscular disorders.
    "healthy-adult": SubjectParams(name="healthy-adult"),
    # Post-stroke: raised passive stiffness (spastic calf), weak plantarflexion, slower
    # and less accurate voluntary control, stronger co-contraction.
    "stroke-weak-plantarflexors": SubjectParams(
        name="stroke-weak-plantarflexors", inertia_kg_m2=0.045, damping_nm_s_per_rad=3.0,
        stiffness_nm_per_rad=55.0, body_mass_kg=75.0, foot_length_m=0.26, delay_s=0.12,
        activation_tau_s=0.07, max_dorsiflexion_nm=12.0, max_plantarflexion_nm=6.0,
        feedforward_gain=0.7, feedforward_gain_sd=0.1, feedforward_variation=0.25,
        feedback_stiffness_nm_per_rad=10.0, motor_noise=0.08, stiffness_rise=1.5,
        damping_rise=1.0),
    # Older adult: somewhat stiffer, weaker, slower.
    "elderly": SubjectParams(
        name="elderly", inertia_kg_m2=0.042, damping_nm_s_per_rad=2.3,
        stiffness_nm_per_rad=35.0, body_mass_kg=72.0, foot_length_m=0.255, delay_s=0.1,
        activation_tau_s=0.05, max_dorsiflexion_nm=22.0, max_plantarflexion_nm=45.0,
        feedforward_gain=0.85, feedforward_variation=0.15, motor_noise=0.05),
}

DEFAULT_SUBJECT = "healthy-adult"


def list_subjects() -> list[str]:
    return list(PRESETS)


def preset(name: str) -> SubjectParams | None:
    return PRESETS.get(name)


def load_subject(spec: str | os.PathLike | SubjectParams | dict | None) -> SubjectParams:
    """A preset name, a subject JSON file (fields of :class:`SubjectParams`, optional
    ``"preset"`` to start from), a dict, or a :class:`SubjectParams`."""
    if spec is None:
        return PRESETS[DEFAULT_SUBJECT]
    if isinstance(spec, SubjectParams):
        return spec
    if isinstance(spec, dict):
        return SubjectParams.from_dict(spec)
    text = os.fspath(spec)
    if text in PRESETS:
        return PRESETS[text]
    path = Path(text)
    if not path.is_file():
        raise SubjectError(f"unknown subject {text!r}: not a preset "
                           f"({', '.join(PRESETS)}) nor a JSON file")
    try:
        obj = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError) as exc:
        raise SubjectError(f"cannot read subject file {text!r}: {exc}") from None
    return SubjectParams.from_dict(obj, name=path.stem)
