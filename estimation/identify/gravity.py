"""Gravity torque of foot + foot-plate from anthropometrics (sec. 3.4.2, eq. 3.15-3.16).

::

    tau_G(theta) = l M g cos(theta)                                             (3.15)
    m_foot = 0.0145 m_body,  x_foot = 0.5 l_foot
    M = m_fp + m_foot,       l = (m_fp x_fp + m_foot x_foot) / M                 (3.16)

The arithmetic lives in :func:`estimation.model.anthropometric_gravity`; this module
wraps it as an identification with provenance. Table 1 prints l = 0.0505 m; eq. 3.16
with its own inputs (68 kg, 0.253 m) gives 0.1093 m, which is what we return (docs/errata.md).
For the mock-up only the foot-plate counts (``M = m_fp``, ``l = x_fp``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from estimation import model
from estimation.errors import IdentificationError


@dataclass(frozen=True)
class GravityFit:
    """``M`` and ``l`` of eq. 3.15 (profile field names) and the parts they came from."""

    mass_kg: float
    com_distance_m: float
    m_foot_kg: float
    x_foot_m: float
    body_mass_kg: float | None
    foot_length_m: float | None
    plate_mass_kg: float
    plate_com_m: float
    method: str

    def gravity_dict(self) -> dict[str, float]:
        """The profile's ``gravity`` object."""
        return {"mass_kg": self.mass_kg, "com_distance_m": self.com_distance_m}

    def peak_torque_nm(self) -> float:
        """``l M g``, the gravity torque at theta = 0."""
        return self.com_distance_m * self.mass_kg * model.G_M_S2

    def summary(self) -> dict[str, Any]:
        return dict(self.__dict__, peak_torque_nm=self.peak_torque_nm())


def identify_gravity(body_mass_kg: float | None = None, foot_length_m: float | None = None, *,
                     plate_mass_kg: float = model.FOOT_PLATE_MASS_KG,
                     plate_com_m: float = model.FOOT_PLATE_COM_M,
                     mockup: bool = False) -> GravityFit:
    """Eq. 3.16 for a subject (body mass, foot length), or the foot-plate alone (mock-up)."""
    for name, value in (("plate_mass_kg", plate_mass_kg), ("plate_com_m", plate_com_m)):
        if not (math.isfinite(value) and value >= 0.0):
            raise IdentificationError(f"{name} must be a finite number >= 0, got {value!r}")
    if mockup:
        if plate_mass_kg <= 0:
            raise IdentificationError("plate_mass_kg must be > 0 for the mock-up")
        return GravityFit(plate_mass_kg, plate_com_m, 0.0, 0.0, None, None, plate_mass_kg,
                          plate_com_m, "foot-plate only (mock-up, sec. 3.4.2)")
    if body_mass_kg is None or foot_length_m is None:
        raise IdentificationError("gravity from anthropometrics needs body_mass_kg and "
                                  "foot_length_m (or the mock-up's foot-plate alone)")
    try:
        parts = model.anthropometric_gravity(body_mass_kg, foot_length_m, plate_mass_kg,
                                             plate_com_m)
    except ValueError as exc:
        raise IdentificationError(str(exc)) from None
    return GravityFit(parts["mass_kg"], parts["com_distance_m"], parts["m_foot_kg"],
                      parts["x_foot_m"], float(body_mass_kg), float(foot_length_m),
                      plate_mass_kg, plate_com_m,
                      "anthropometric (eq. 3.15-3.16: m_foot = 0.0145 m_body, "
                      "x_foot = 0.5 l_foot, combined with the foot-plate)")
