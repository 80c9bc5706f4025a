"""The estimator profile: the ankle(+mock-up)/Anklebot model an estimator is given.

The JSON form is the contract of docs/design.md::

    {"inertia_kg_m2": 0.0281, "damping_nm_s_per_rad": 0.761, "stiffness_nm_per_rad": 1.2,
     "gravity": {"mass_kg": 0.272, "com_distance_m": 0.047},
     "friction": {"static_nm": 3.88, "coulomb_nm": 3.76, "viscous_nm_s_per_rad": 0.61,
                  "stick_velocity_rad_s": 0.05}}

``inertia``, ``damping``, ``gravity`` and ``friction`` are required; ``stiffness``
(the subject's passive stiffness K_ankle, used only to split the estimate into
passive and active parts) defaults to 0. An optional ``provenance`` object says
where an identified profile came from; other unknown top-level keys are kept in
``extra`` and otherwise ignored. Every value is checked and a bad one is refused
with a :class:`ProfileError` that names the field.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from typing import Any

from estimation.errors import ProfileError

#: Largest values we accept; beyond these the number is a unit mistake, not an ankle.
_LIMITS = {
    "inertia_kg_m2": 5.0,
    "damping_nm_s_per_rad": 500.0,
    "stiffness_nm_per_rad": 5000.0,
    "gravity.mass_kg": 50.0,
    "gravity.com_distance_m": 0.5,
    "friction.static_nm": 100.0,
    "friction.coulomb_nm": 100.0,
    "friction.viscous_nm_s_per_rad": 100.0,
    "friction.stick_velocity_rad_s": 10.0,
}


def _number(obj: Mapping[str, Any], key: str, path: str, *, positive: bool = False,
            signed: bool = False, default: float | None = None) -> float:
    if key not in obj:
        if default is not None:
            return default
        raise ProfileError(f"profile field {path!r} is missing")
    value = obj[key]
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ProfileError(f"profile field {path!r} must be a number, got {value!r}")
    value = float(value)
    if not math.isfinite(value):
        raise ProfileError(f"profile field {path!r} must be finite, got {value!r}")
    limit = _LIMITS[path]
    if positive and value <= 0.0:
        raise ProfileError(f"profile field {path!r} must be > 0, got {value!r}")
    if not signed and value < 0.0:
        raise ProfileError(f"profile field {path!r} must be >= 0, got {value!r}")
    if abs(value) > limit:
        raise ProfileError(f"profile field {path!r} = {value!r} is beyond the plausible "
                           f"limit of {limit!r}")
    return value


def _section(obj: Mapping[str, Any], key: str) -> Mapping[str, Any]:
    if key not in obj:
        raise ProfileError(f"profile field {key!r} is missing")
    section = obj[key]
    if not isinstance(section, Mapping):
        raise ProfileError(f"profile field {key!r} must be an object, got {section!r}")
    return section


@dataclass(frozen=True)
class GravityParams:
    """Eq. 3.15: ``tau_G = l * M * g * cos(theta)`` with ``M = mass_kg``, ``l = com_distance_m``."""

    mass_kg: float
    com_distance_m: float

    def to_dict(self) -> dict[str, float]:
        return {"mass_kg": self.mass_kg, "com_distance_m": self.com_distance_m}


@dataclass(frozen=True)
class FrictionParams:
    """Eq. 3.7: static ``tau_s``, Coulomb ``tau_c``, viscous ``tau_v``, stick velocity ``delta``."""

    static_nm: float
    coulomb_nm: float
    viscous_nm_s_per_rad: float
    stick_velocity_rad_s: float

    def to_dict(self) -> dict[str, float]:
        return {
            "static_nm": self.static_nm,
            "coulomb_nm": self.coulomb_nm,
            "viscous_nm_s_per_rad": self.viscous_nm_s_per_rad,
            "stick_velocity_rad_s": self.stick_velocity_rad_s,
        }


NO_FRICTION = FrictionParams(0.0, 0.0, 0.0, 1e-3)


@dataclass(frozen=True)
class Profile:
    """Inertia and damping of ankle(+mock-up)+robot, gravity, friction and passive stiffness."""

    inertia_kg_m2: float
    damping_nm_s_per_rad: float
    gravity: GravityParams
    friction: FrictionParams
    stiffness_nm_per_rad: float = 0.0
    provenance: Mapping[str, Any] | None = None
    extra: Mapping[str, Any] = field(default_factory=dict)

    @classmethod
    def from_dict(cls, obj: Any) -> Profile:
        """Build a profile from the JSON contract, refusing bad fields by name."""
        if not isinstance(obj, Mapping):
            raise ProfileError(f"a profile must be a JSON object, got {type(obj).__name__}")
        g = _section(obj, "gravity")
        f = _section(obj, "friction")
        gravity = GravityParams(
            mass_kg=_number(g, "mass_kg", "gravity.mass_kg"),
            com_distance_m=_number(g, "com_distance_m", "gravity.com_distance_m", signed=True),
        )
        friction = FrictionParams(
            static_nm=_number(f, "static_nm", "friction.static_nm"),
            coulomb_nm=_number(f, "coulomb_nm", "friction.coulomb_nm"),
            viscous_nm_s_per_rad=_number(f, "viscous_nm_s_per_rad",
                                         "friction.viscous_nm_s_per_rad"),
            stick_velocity_rad_s=_number(f, "stick_velocity_rad_s",
                                         "friction.stick_velocity_rad_s", positive=True),
        )
        provenance = obj.get("provenance")
        if provenance is not None and not isinstance(provenance, Mapping):
            raise ProfileError(f"profile field 'provenance' must be an object, got {provenance!r}")
        known = {"inertia_kg_m2", "damping_nm_s_per_rad", "stiffness_nm_per_rad", "gravity",
                 "friction", "provenance"}
        return cls(
            inertia_kg_m2=_number(obj, "inertia_kg_m2", "inertia_kg_m2", positive=True),
            damping_nm_s_per_rad=_number(obj, "damping_nm_s_per_rad", "damping_nm_s_per_rad"),
            stiffness_nm_per_rad=_number(obj, "stiffness_nm_per_rad", "stiffness_nm_per_rad",
                                         default=0.0),
            gravity=gravity,
            friction=friction,
            provenance=dict(provenance) if provenance is not None else None,
            extra={k: v for k, v in obj.items() if k not in known},
        )

    @classmethod
    def from_json(cls, text: str) -> Profile:
        try:
            obj = json.loads(text)
        except json.JSONDecodeError as exc:
            raise ProfileError(f"profile is not valid JSON: {exc}") from None
        return cls.from_dict(obj)

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "inertia_kg_m2": self.inertia_kg_m2,
            "damping_nm_s_per_rad": self.damping_nm_s_per_rad,
            "stiffness_nm_per_rad": self.stiffness_nm_per_rad,
            "gravity": self.gravity.to_dict(),
            "friction": self.friction.to_dict(),
        }
        if self.provenance is not None:
            out["provenance"] = dict(self.provenance)
        return out

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=1)

    def with_changes(self, **changes: Any) -> Profile:
        """A copy with some fields replaced (the copy is validated again)."""
        return Profile.from_dict({**self.to_dict(), **changes}) if changes else self

    def without_friction(self) -> Profile:
        return replace(self, friction=NO_FRICTION)


#: The thesis's mock-up + Anklebot (sec. 4.1, fig. 15: inertia, damping and the foot-plate's
#: gravity; the friction of eq. 3.9-3.11; the 1.2 N m/rad of the fitted spring), in the
#: profile JSON form. The one home of these numbers: ``talus bench``
#: (:mod:`estimation.bench`), the simulator's mock-up and actuator plants
#: (:mod:`estimation.sim.plant`), the identification benchmark and the tests' example
#: profile read it.
MOCKUP_PROFILE_JSON: dict[str, Any] = {
    "inertia_kg_m2": 0.0281, "damping_nm_s_per_rad": 0.761, "stiffness_nm_per_rad": 1.2,
    "gravity": {"mass_kg": 0.272, "com_distance_m": 0.047},
    "friction": {"static_nm": 3.88, "coulomb_nm": 3.76, "viscous_nm_s_per_rad": 0.61,
                 "stick_velocity_rad_s": 0.05}}

#: :data:`MOCKUP_PROFILE_JSON` as a :class:`Profile`.
MOCKUP_PROFILE = Profile.from_dict(MOCKUP_PROFILE_JSON)
