"""Subjects, robots and the versioned profiles of a subject on a robot.

A subject's fields are checked by :func:`validate_subject` (the API's schema reads
:data:`BODY_MASS_KG` and :data:`FOOT_LENGTH_M` from here); a profile is checked by
:meth:`estimation.profile.Profile.from_dict` (the profile JSON contract of
docs/design.md) and stored as version 1, 2, ... per subject and robot.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import sqlalchemy as sa
from sqlalchemy.orm import Session as OrmSession

from estimation.errors import ProfileError
from estimation.profile import Profile
from sessions import audit
from sessions.errors import Conflict, NotFound, StoreInputError
from sessions.ids import ROBOT_ID_RE
from sessions.models import SIDES, ProfileVersion, Robot, Subject, utcnow
from sessions.store.base import NAME, StoreBase, check_match, check_range, json_safe, row

#: Plausible ranges (exclusive) of a subject's anthropometrics.
BODY_MASS_KG = (2.0, 400.0)
FOOT_LENGTH_M = (0.1, 0.4)
SUBJECT_FIELDS = ("code", "body_mass_kg", "foot_length_m", "affected_side", "notes")


def validate_subject(fields: Mapping[str, Any], *, partial: bool = False) -> dict[str, Any]:
    """Check subject fields (all required unless ``partial``; ``notes`` optional)."""
    unknown = set(fields) - set(SUBJECT_FIELDS)
    if unknown:
        name = sorted(unknown)[0]
        raise StoreInputError(f"unknown subject field {name!r}", field=name)
    out: dict[str, Any] = {}
    for name in SUBJECT_FIELDS:
        if name not in fields:
            if not partial and name != "notes":
                raise StoreInputError(f"subject field {name!r} is missing", field=name)
            continue
        v = fields[name]
        if name == "code":
            out[name] = check_match(NAME, v, "code")
        elif name == "body_mass_kg":
            out[name] = check_range(v, *BODY_MASS_KG, "body_mass_kg")
        elif name == "foot_length_m":
            out[name] = check_range(v, *FOOT_LENGTH_M, "foot_length_m")
        elif name == "affected_side":
            if v not in SIDES:
                raise StoreInputError(f"affected_side must be one of {SIDES}, got {v!r}",
                                      field="affected_side")
            out[name] = v
        else:
            if not isinstance(v, str) or len(v) > 4000:
                raise StoreInputError("notes must be text of at most 4000 characters",
                                      field="notes")
            out[name] = v
    return out


def _subject(s: Subject) -> dict[str, Any]:
    return {"id": s.id, "code": s.code, "body_mass_kg": s.body_mass_kg,
            "foot_length_m": s.foot_length_m, "affected_side": s.affected_side,
            "notes": s.notes, "created_at": s.created_at, "updated_at": s.updated_at}


def _profile(p: ProfileVersion) -> dict[str, Any]:
    return {"id": p.id, "subject_id": p.subject_id, "robot_id": p.robot_id,
            "version": p.version, "profile": p.profile, "source": p.source,
            "recording": p.recording, "fit_quality": p.fit_quality,
            "created_by": p.created_by, "created_at": p.created_at}


class SubjectsMixin(StoreBase):
    """Subjects, robots and profiles."""

    # -- subjects -------------------------------------------------------------------------

    def create_subject(self, fields: Mapping[str, Any], by: Any = None) -> dict[str, Any]:
        values = validate_subject(fields)
        with self.write() as s:
            if s.scalar(sa.select(Subject.id).where(Subject.code == values["code"])):
                raise Conflict("a subject with this code already exists")
            subj = Subject(**{"notes": "", **values})
            s.add(subj)
            s.flush()
            audit.record(s, by, "create", f"subject:{subj.id}")
            return _subject(subj)

    def get_subject(self, subject_id: int) -> dict[str, Any]:
        with self.read() as s:
            subj = row(s, Subject, subject_id, "subject")
            return _subject(subj)

    def list_subjects(self, limit: int = 1000, offset: int = 0,
                      code: str | None = None) -> list[dict[str, Any]]:
        with self.read() as s:
            q = sa.select(Subject)
            if code is not None:
                q = q.where(Subject.code == code)
            q = q.order_by(Subject.id).limit(limit).offset(offset)
            return [_subject(x) for x in s.scalars(q)]

    def count_subjects(self, code: str | None = None) -> int:
        with self.read() as s:
            q = sa.select(sa.func.count()).select_from(Subject)
            if code is not None:
                q = q.where(Subject.code == code)
            return int(s.scalar(q) or 0)

    def update_subject(self, subject_id: int, changes: Mapping[str, Any],
                       by: Any = None) -> dict[str, Any]:
        values = validate_subject(changes, partial=True)
        with self.write() as s:
            subj = row(s, Subject, subject_id, "subject", lock=True)
            if "code" in values and values["code"] != subj.code and s.scalar(
                    sa.select(Subject.id).where(Subject.code == values["code"])):
                raise Conflict("a subject with this code already exists")
            for k, v in values.items():
                setattr(subj, k, v)
            subj.updated_at = utcnow()
            audit.record(s, by, "update", f"subject:{subject_id}", {"fields": sorted(values)})
            return _subject(subj)

    # -- robots ---------------------------------------------------------------------------

    def ensure_robot(self, robot_id: str, name: str = "") -> dict[str, Any]:
        check_match(ROBOT_ID_RE, robot_id, "robot_id")
        with self.write() as s:
            r = s.get(Robot, robot_id)
            if r is None:
                r = Robot(id=robot_id, name=name)
                s.add(r)
            return {"id": r.id, "name": r.name}

    def list_robots(self) -> list[dict[str, Any]]:
        with self.read() as s:
            rows = s.scalars(sa.select(Robot).order_by(Robot.id))
            return [{"id": r.id, "name": r.name, "created_at": r.created_at} for r in rows]

    # -- profiles -------------------------------------------------------------------------

    def add_profile(self, subject_id: int, robot_id: str, profile: Mapping[str, Any],
                    source: str = "manual", recording: Mapping[str, Any] | None = None,
                    fit_quality: Mapping[str, Any] | None = None,
                    by: Any = None) -> dict[str, Any]:
        """Store a new version (1, 2, ...) of the subject's profile on ``robot_id``."""
        try:
            checked = Profile.from_dict(profile).to_dict()
        except ProfileError as exc:
            raise StoreInputError(str(exc), field="profile") from None
        self.ensure_robot(robot_id)
        with self.write() as s:
            row(s, Subject, subject_id, "subject")
            last = s.scalar(sa.select(sa.func.max(ProfileVersion.version))
                            .where(ProfileVersion.subject_id == subject_id,
                                   ProfileVersion.robot_id == robot_id))
            p = ProfileVersion(subject_id=subject_id, robot_id=robot_id,
                               version=(last or 0) + 1, profile=checked, source=source,
                               recording=json_safe(recording) if recording else None,
                               fit_quality=json_safe(fit_quality) if fit_quality else None,
                               created_by=getattr(by, "id", None))
            s.add(p)
            s.flush()
            audit.record(s, by, "create", f"subject:{subject_id}",
                         {"profile": p.id, "robot_id": robot_id, "version": p.version})
            return _profile(p)

    def list_profiles(self, subject_id: int, robot_id: str | None = None) -> list[dict[str, Any]]:
        with self.read() as s:
            row(s, Subject, subject_id, "subject")
            q = sa.select(ProfileVersion).where(ProfileVersion.subject_id == subject_id)
            if robot_id is not None:
                q = q.where(ProfileVersion.robot_id == robot_id)
            q = q.order_by(ProfileVersion.robot_id, ProfileVersion.version)
            return [_profile(p) for p in s.scalars(q)]

    def get_profile(self, subject_id: int, robot_id: str,
                    version: int | None = None) -> dict[str, Any]:
        """One version, or the latest when ``version`` is None."""
        with self.read() as s:
            p = self._profile_row(s, subject_id, robot_id, version)
            return _profile(p)

    @staticmethod
    def _profile_row(s: OrmSession, subject_id: int, robot_id: str,
                     version: int | None) -> ProfileVersion:
        q = sa.select(ProfileVersion).where(ProfileVersion.subject_id == subject_id,
                                            ProfileVersion.robot_id == robot_id)
        if version is not None:
            q = q.where(ProfileVersion.version == version)
        p = s.scalar(q.order_by(ProfileVersion.version.desc()).limit(1))
        if p is None:
            what = f"version {version}" if version is not None else "any version"
            raise NotFound(f"no profile ({what}) for subject {subject_id} on {robot_id!r}")
        return p
