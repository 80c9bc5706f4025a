"""Identified profiles: robot (friction), subject (impedance, gravity), and their union.

Every profile is a complete :class:`estimation.profile.Profile` (so any of them loads
where a profile is expected), and says in ``provenance`` which of its parts were
identified, how, from what, and how well::

    {"kind": "robot" | "subject" | "estimator",
     "identified": {"friction" | "impedance" | "gravity":
                    {"method": ..., "source": {"path": ..., "sha256": ...}, "date": ...,
                     "fit": {...}, "uncertainties": {...}}},
     "uncertainties": {"friction.coulomb_nm": 0.01, "inertia_kg_m2": 0.0003, ...}}

- a **robot profile** carries the friction from a ramp (and the inertia that ramp saw);
- a **subject profile** carries ``I, B, K`` from a perturbation run and the gravity from
  anthropometrics;
- :func:`combine_profiles` takes the model (inertia, damping, stiffness, gravity) from
  the subject and the friction from the robot: the estimator profile of docs/design.md.

Parts not identified come from a ``base`` profile when one is given, else from neutral
defaults (no gravity, no friction) that the provenance lists under ``defaulted``.
"""

from __future__ import annotations

import datetime as _dt
from collections.abc import Mapping
from typing import Any

from estimation.errors import IdentificationError
from estimation.identify.friction import FrictionFit
from estimation.identify.gravity import GravityFit
from estimation.identify.impedance import ImpedanceFit
from estimation.profile import NO_FRICTION, Profile

_DEFAULT = {
    "inertia_kg_m2": None, "damping_nm_s_per_rad": 0.0, "stiffness_nm_per_rad": 0.0,
    "gravity": {"mass_kg": 0.0, "com_distance_m": 0.0},
    "friction": NO_FRICTION.to_dict(),
}


def _now() -> str:
    return _dt.datetime.now(_dt.UTC).replace(microsecond=0).isoformat()


def _record(method: str, fit: Mapping[str, Any], uncertainties: Mapping[str, float],
            source: Mapping[str, Any] | None, date: str | None) -> dict[str, Any]:
    return {"method": method, "source": dict(source) if source else None,
            "date": date or _now(), "fit": dict(fit), "uncertainties": dict(uncertainties)}


def _start(base: Profile | None, kind: str) -> tuple[dict[str, Any], dict[str, Any]]:
    if base is not None:
        body = base.to_dict()
        prov = dict(base.provenance or {})
        prov.setdefault("identified", {})
        prov["identified"] = dict(prov["identified"])
        prov["uncertainties"] = dict(prov.get("uncertainties", {}))
        prov["kind"] = kind
        prov.pop("defaulted", None)
        return body, prov
    body = {k: (dict(v) if isinstance(v, dict) else v) for k, v in _DEFAULT.items()}
    return body, {"kind": kind, "identified": {}, "uncertainties": {}, "defaulted": []}


def _finish(body: dict[str, Any], prov: dict[str, Any]) -> Profile:
    if "defaulted" in prov:
        identified = set(prov["identified"])
        covered = set()
        if "impedance" in identified:
            covered |= {"inertia_kg_m2", "damping_nm_s_per_rad", "stiffness_nm_per_rad"}
        if "friction" in identified:
            covered |= {"friction", "inertia_kg_m2"}
        if "gravity" in identified:
            covered.add("gravity")
        prov["defaulted"] = sorted(set(_DEFAULT) - covered)
        if body["inertia_kg_m2"] is None:
            raise IdentificationError("a profile needs an inertia: identify impedance or "
                                      "friction, or give a base profile")
    body["provenance"] = prov
    return Profile.from_dict(body)


def robot_profile(friction: FrictionFit, *, base: Profile | None = None,
                  source: Mapping[str, Any] | None = None, date: str | None = None) -> Profile:
    """A profile whose friction (eq. 3.7) comes from a ramp; the rest from ``base``."""
    body, prov = _start(base, "robot")
    body["friction"] = friction.friction_dict()
    if base is None:
        body["inertia_kg_m2"] = friction.inertia_kg_m2
    prov["identified"]["friction"] = _record(
        f"torque ramp (eq. 3.8-3.11), {friction.method}, inertia-corrected eq. 3.10",
        friction.summary(), friction.uncertainties(), source, date)
    prov["uncertainties"].update(friction.uncertainties())
    return _finish(body, prov)


def subject_profile(impedance: ImpedanceFit | None = None, gravity: GravityFit | None = None,
                    *, base: Profile | None = None, source: Mapping[str, Any] | None = None,
                    date: str | None = None) -> Profile:
    """A profile with ``I, B, K`` from a perturbation run and/or gravity from anthropometrics."""
    if impedance is None and gravity is None and base is None:
        raise IdentificationError("a subject profile needs an impedance fit, a gravity, or a base")
    body, prov = _start(base, "subject")
    if impedance is not None:
        body.update(impedance.values())
        prov["identified"]["impedance"] = _record(
            getattr(impedance, "method_description",
                    "closed-loop frequency response (eq. 3.12-3.14), Welch H1, weighted LS"),
            impedance.summary(), impedance.uncertainties(), source, date)
        prov["uncertainties"].update(impedance.uncertainties())
    if gravity is not None:
        body["gravity"] = gravity.gravity_dict()
        prov["identified"]["gravity"] = _record(gravity.method, gravity.summary(), {},
                                                None, date)
    if body["inertia_kg_m2"] is None:
        raise IdentificationError("a subject profile from gravity alone needs a base profile "
                                  "with an inertia (identify impedance first, or pass base=)")
    return _finish(body, prov)


def combine_profiles(robot: Profile, subject: Profile) -> Profile:
    """The estimator profile: the subject's model with the robot's friction."""
    body = subject.to_dict()
    body["friction"] = robot.friction.to_dict()
    r_prov = dict(robot.provenance or {})
    s_prov = dict(subject.provenance or {})
    identified = dict(s_prov.get("identified", {}))
    identified.pop("friction", None)
    if "friction" in r_prov.get("identified", {}):
        identified["friction"] = r_prov["identified"]["friction"]
    unc = {k: v for k, v in s_prov.get("uncertainties", {}).items()
           if not k.startswith("friction.")}
    unc.update({k: v for k, v in r_prov.get("uncertainties", {}).items()
                if k.startswith("friction.")})
    body["provenance"] = {"kind": "estimator", "identified": identified, "uncertainties": unc,
                          "combined_from": {"robot": r_prov.get("kind"),
                                            "subject": s_prov.get("kind")},
                          "date": _now()}
    return Profile.from_dict(body)


def online_profile(tracked: Any, *, base: Profile, session: int | str,
                   phases: list[str] | tuple[str, ...], date: str | None = None) -> Profile:
    """A profile version from an accepted online fit: ``base`` with the tracked
    ``I, B, K``; provenance ``"online, session N, phases ..."``.

    ``tracked`` is a :class:`~estimation.identify.online.TrackedImpedance` (anything with
    ``values()``, ``uncertainties()`` and ``to_dict()``).
    """
    body, prov = _start(base, "subject")
    body.update(tracked.values())
    label = f"online, session {session}, phases {', '.join(str(p) for p in phases)}"
    prov["identified"]["impedance"] = _record(
        label, tracked.to_dict(), tracked.uncertainties(),
        {"session": session, "phases": [str(p) for p in phases]}, date)
    prov["uncertainties"].update(tracked.uncertainties())
    prov["online"] = {"session": session, "phases": [str(p) for p in phases]}
    return _finish(body, prov)
