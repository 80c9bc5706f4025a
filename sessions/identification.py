"""Identification from an uploaded recording, for the API (the numerics are in
:mod:`estimation.identify`; this module reads the upload and shapes the provenance)."""

from __future__ import annotations

import csv
import hashlib
from collections.abc import Callable, Mapping
from typing import Any

from estimation.errors import TalusInputError
from estimation.profile import Profile
from sessions.errors import StoreInputError
from sessions.inflate import InflateError, open_text
from sessions.recording_csv import read_recording_stream
from sessions.store import json_safe

#: ``method`` of an impedance upload: ``auto`` is the friction-aware fit when the base
#: profile holds friction, else the plain one; ``plain`` is eq. 3.14 as if the robot had no
#: friction (the old fit, for comparison); the others are the friction-aware fit's methods
#: (:func:`estimation.identify.identify_impedance_friction_aware`).
IMPEDANCE_METHODS = ("auto", "time-domain", "joint", "frequency", "plain")


def has_friction(profile: Profile | None) -> bool:
    """Whether ``profile`` states any friction (static, Coulomb or viscous)."""
    if profile is None:
        return False
    fr = profile.friction
    return fr.static_nm > 0 or fr.coulomb_nm > 0 or fr.viscous_nm_s_per_rad > 0


def friction_warnings(fit: Any) -> list[str]:
    """What a therapist should know about a friction-aware fit, in words (may be empty).

    The one case so far: the recording's Coulomb level disagrees with the base profile's
    (``auto`` then fitted it, :attr:`FrictionAwareFit.coulomb_check`). The profile's
    viscous friction cannot be told from B and is still taken out, so B is the subject's
    only if the profile's viscous friction is the robot's."""
    check = getattr(fit, "coulomb_check", None) or {}
    if check.get("agrees", True):
        return []
    fr = fit.friction
    return [f"the recording's Coulomb friction ({check.get('fitted_nm', float('nan')):.3g} "
            f"N m) disagrees with the base profile's ({check.get('profile_nm', fr.coulomb_nm):.3g}"
            f" N m): the fitted level was used; the profile's viscous friction "
            f"({fr.viscous_nm_s_per_rad:.3g} N m s/rad) is still taken out of B. Check that "
            f"the base profile is this robot's (re-identify its friction from a ramp)"]


def identify_upload(raw: bytes, filename: str, kind: str, kv_nm_per_rad: float,
                    bv_nm_s_per_rad: float, base: Mapping[str, Any] | None, *,
                    method: str = "auto",
                    max_inflated_bytes: int = 512 * 1024 * 1024,
                    max_inflate_ratio: float = 100.0,
                    max_rows: int | None = None,
                    progress: Callable[[float, str], None] | None = None
                    ) -> tuple[dict[str, Any], dict[str, Any], dict[str, Any]]:
    """(profile JSON, recording provenance, fit quality) of one upload, or StoreInputError.

    ``kind="impedance"`` uses the friction-aware fit whenever the base profile
    holds friction and ``method`` is not ``"plain"``. Its quality is ``fit``
    ("friction-aware" or "plain"), the fit's summary (values, standard errors, method,
    moving share, Coulomb check, the plain fit beside it and ``friction_bias``),
    ``bode`` (the plain fit's Bode data with the friction-aware model) and ``warnings``
    (:func:`friction_warnings`). A friction-aware ``method`` without a base profile
    holding friction is a StoreInputError on ``method``.

    A gzipped upload is inflated as it is read, in chunks, under ``max_inflated_bytes`` and
    ``max_inflate_ratio`` (:func:`sessions.inflate.open_text`), and its rows are parsed
    into float64 arrays as they come (:func:`sessions.recording_csv.read_recording_stream`),
    at most ``max_rows`` of them: the job's memory is bounded by the rows it may read, not
    by what the file inflates to (a file well under both inflate limits once made a job
    take 1.7 GB). An over-long CSV field is a StoreInputError too (the csv module's
    ``field larger than field limit``).

    ``progress(fraction, stage)``, if given, hears the stages: decoding the upload (0.05),
    fitting (0.3, once the recording is read) and fitted (0.85)."""
    from estimation.identify import (
        identify_friction,
        identify_impedance,
        identify_impedance_friction_aware,
        robot_profile,
        subject_profile,
    )
    if method not in IMPEDANCE_METHODS:
        raise StoreInputError(f"method: must be one of {', '.join(IMPEDANCE_METHODS)}",
                              field="method")
    base_profile = Profile.from_dict(base) if base is not None else None
    aware = kind == "impedance" and method != "plain" and has_friction(base_profile)
    if kind == "impedance" and method not in ("auto", "plain") and not aware:
        raise StoreInputError(f"method: {method} takes the base profile's friction out, "
                              f"and the subject has no profile with friction on this robot "
                              f"(identify the robot's friction first, or use auto/plain)",
                              field="method")
    report = progress or (lambda _fraction, _stage: None)
    source = {"filename": filename[:200], "sha256": hashlib.sha256(raw).hexdigest(),
              "bytes": len(raw)}
    report(0.05, "decoding the recording")
    try:
        rec = read_recording_stream(
            lambda: open_text(raw, max_inflated_bytes, max_inflate_ratio),
            sample_rate_hz=None, max_rows=max_rows)
    except InflateError as exc:
        raise StoreInputError(f"file: {exc}", field="file") from None
    except csv.Error as exc:
        raise StoreInputError(f"file: not a readable CSV recording ({exc}; a field may "
                              f"have at most {csv.field_size_limit()} characters)",
                              field="file") from None
    except (OSError, EOFError, UnicodeDecodeError) as exc:
        raise StoreInputError(f"file: not a readable CSV recording ({exc})", field="file") from None
    except TalusInputError as exc:
        raise StoreInputError(f"file: {exc}", field="file") from None
    source.update({"samples": len(rec), "duration_s": float(rec.t_s[-1] - rec.t_s[0]),
                   "sample_rate_hz": rec.sample_rate_hz})
    report(0.3, f"fitting ({kind}, {len(rec)} samples, {source['duration_s']:.1f} s)")
    try:
        if aware:
            assert base_profile is not None
            grav = base_profile.gravity if base_profile.gravity.mass_kg > 0 else None
            fit = identify_impedance_friction_aware(
                rec.t_s, rec.theta_rad, rec.tau_robot_nm, friction=base_profile.friction,
                kv_nm_per_rad=kv_nm_per_rad, bv_nm_s_per_rad=bv_nm_s_per_rad, gravity=grav,
                method=method, theta_dot_rad_s=rec.theta_dot_rad_s,
                theta_ref_rad=rec.theta_ref_rad,
                tau_perturbation_nm=rec.extra.get("tau_perturbation_nm"),
                subject_inertia_kg_m2=base_profile.inertia_kg_m2)
            profile = subject_profile(fit, base=base_profile, source=source)
            quality = {**fit.summary(), "fit": "friction-aware",
                       "bode": fit.bode_data(), "warnings": friction_warnings(fit)}
        elif kind == "impedance":
            fit = identify_impedance(
                rec.t_s, rec.theta_rad, rec.theta_dot_rad_s, rec.tau_robot_nm,
                kv_nm_per_rad=kv_nm_per_rad, bv_nm_s_per_rad=bv_nm_s_per_rad,
                theta_ref_rad=rec.theta_ref_rad,
                tau_perturbation_nm=rec.extra.get("tau_perturbation_nm"))
            profile = subject_profile(fit, base=base_profile, source=source)
            quality = {**fit.summary(), "fit": "plain", "bode": fit.bode_data(),
                       "warnings": []}
        else:
            inertia = base_profile.inertia_kg_m2 if base_profile is not None else None
            fit = identify_friction(rec.t_s, rec.theta_rad, rec.theta_dot_rad_s,
                                    rec.tau_robot_nm, inertia_kg_m2=inertia,
                                    inertia_source="base profile" if inertia else "given")
            profile = robot_profile(fit, base=base_profile, source=source)
            quality = fit.summary()
    except TalusInputError as exc:
        raise StoreInputError(f"file: {exc}", field="file") from None
    report(0.85, "fitted")
    return json_safe(profile.to_dict()), source, json_safe(quality)


def accept_online_fit(store: Any, session_id: int, by: Any = None) -> dict[str, Any]:
    """A new profile version from a session's accepted online fit.

    The worker stores ``identification`` events per phase (server/live/frames/online_id.py);
    the last one holding an ``accepted`` estimate (standard errors under 5 % in K and 10 %
    in B after 10 s of rows, :meth:`estimation.identify.SessionTracker.accepted`) gives
    ``I, B, K``. The rest of the profile is the session's own profile, or the subject's
    latest on the session's robot. The version's provenance is "online, session N,
    phases ..." (:func:`estimation.identify.online_profile`), its source
    ``identification:online``, its fit quality the event's payload. Conflict (the session's
    state, not the request, is in the way: the API's 409) when the session has no accepted
    fit, no profile to start from, or an unreadable stored fit."""
    from estimation.identify import TrackedImpedance, online_profile
    from sessions.errors import Conflict, NotFound
    sess = store.get_session(session_id, compute_stale=False)
    found = [e for e in sess.get("events", [])
             if e["kind"] == "identification" and (e["payload"] or {}).get("accepted")]
    if not found:
        raise Conflict("this session has no accepted online fit (the worker's tracker needs "
                       "about 10 s of passive movement with K known within 5 % and B within "
                       "10 %)")
    event = max(found, key=lambda e: e["id"])
    payload = event["payload"]
    base = sess.get("profile")
    if base is None:
        try:
            base = store.get_profile(sess["subject_id"], sess["robot_id"])["profile"]
        except NotFound:
            raise Conflict("no profile to start from (the session has none and the subject "
                           "has none on its robot)") from None
    fields = set(TrackedImpedance.__dataclass_fields__)
    try:
        tracked = TrackedImpedance(**{k: payload["accepted"][k] for k in fields})
    except (KeyError, TypeError) as exc:
        raise Conflict(f"the stored online fit is unreadable ({exc})") from None
    phases = [str(p) for p in payload.get("passive_phases") or [payload.get("phase", "")]]
    profile = online_profile(tracked, base=Profile.from_dict(base), session=session_id,
                             phases=phases)
    out = store.add_profile(sess["subject_id"], sess["robot_id"], json_safe(profile.to_dict()),
                            source="identification:online",
                            recording={"session_id": session_id, "event_id": event["id"],
                                       "t_s": event["t_s"]},
                            fit_quality=json_safe(payload), by=by)
    store.audit(by, "accept", f"session:{session_id}",
                {"online_fit_event": event["id"], "profile_version": out["version"],
                 "robot_id": sess["robot_id"]})
    return out
