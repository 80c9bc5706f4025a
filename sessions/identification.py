"""Identification from an uploaded recording, for the API (the numerics are in
:mod:`estimation.identify`; this module reads the upload and shapes the provenance)."""

from __future__ import annotations

import gzip
import hashlib
import io
from collections.abc import Mapping
from typing import Any

from estimation.errors import TalusInputError
from estimation.profile import Profile
from sessions.errors import StoreInputError
from sessions.recording_csv import parse_recording
from sessions.store import json_safe


def identify_upload(raw: bytes, filename: str, kind: str, kv_nm_per_rad: float,
                    bv_nm_s_per_rad: float, base: Mapping[str, Any] | None
                    ) -> tuple[dict[str, Any], dict[str, Any], dict[str, Any]]:
    """(profile JSON, recording provenance, fit quality) of one upload, or StoreInputError."""
    from estimation.identify import (
        identify_friction,
        identify_impedance,
        robot_profile,
        subject_profile,
    )
    source = {"filename": filename[:200], "sha256": hashlib.sha256(raw).hexdigest(),
              "bytes": len(raw)}
    try:
        text = gzip.decompress(raw) if raw[:2] == b"\x1f\x8b" else raw
        rec = parse_recording(io.StringIO(text.decode("utf-8")), sample_rate_hz=None)
    except (OSError, EOFError, UnicodeDecodeError) as exc:
        raise StoreInputError(f"file: not a readable CSV recording ({exc})", field="file") from None
    except TalusInputError as exc:
        raise StoreInputError(f"file: {exc}", field="file") from None
    source.update({"samples": len(rec), "duration_s": float(rec.t_s[-1] - rec.t_s[0]),
                   "sample_rate_hz": rec.sample_rate_hz})
    base_profile = Profile.from_dict(base) if base is not None else None
    try:
        if kind == "impedance":
            fit = identify_impedance(
                rec.t_s, rec.theta_rad, rec.theta_dot_rad_s, rec.tau_robot_nm,
                kv_nm_per_rad=kv_nm_per_rad, bv_nm_s_per_rad=bv_nm_s_per_rad,
                theta_ref_rad=rec.theta_ref_rad,
                tau_perturbation_nm=rec.extra.get("tau_perturbation_nm"))
            profile = subject_profile(fit, base=base_profile, source=source)
            quality = {**fit.summary(), "bode": fit.bode_data()}
        else:
            inertia = base_profile.inertia_kg_m2 if base_profile is not None else None
            fit = identify_friction(rec.t_s, rec.theta_rad, rec.theta_dot_rad_s,
                                    rec.tau_robot_nm, inertia_kg_m2=inertia,
                                    inertia_source="base profile" if inertia else "given")
            profile = robot_profile(fit, base=base_profile, source=source)
            quality = fit.summary()
    except TalusInputError as exc:
        raise StoreInputError(f"file: {exc}", field="file") from None
    return json_safe(profile.to_dict()), source, json_safe(quality)
