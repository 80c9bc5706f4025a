"""Robot checks: the daily check's results, versioned per robot (1, 2, ...), each with the
difference from the one before (:mod:`estimation.identify.robot_check`)."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import sqlalchemy as sa

from sessions import audit
from sessions.errors import NotFound, StoreInputError
from sessions.ids import ROBOT_ID_RE
from sessions.models import ProfileVersion, RobotCheckVersion
from sessions.store.base import StoreBase, check_match, json_safe

#: Where a check's data came from.
SOURCES = ("simulated", "recording", "robot")


def _check(r: RobotCheckVersion) -> dict[str, Any]:
    return {"id": r.id, "robot_id": r.robot_id, "version": r.version, "result": r.result,
            "source": r.source, "created_by": r.created_by, "created_at": r.created_at}


class RobotChecksMixin(StoreBase):
    """The robot checks of every robot."""

    def add_robot_check(self, robot_id: str, result: Mapping[str, Any], source: str,
                        by: Any = None) -> dict[str, Any]:
        """Store a new check of ``robot_id`` (``result``: ``RobotCheck.to_dict()``), its
        ``difference`` from the last one computed here."""
        from estimation.identify.robot_check import differences
        check_match(ROBOT_ID_RE, robot_id, "robot_id")
        if source not in SOURCES:
            raise StoreInputError(f"source must be one of {', '.join(SOURCES)}", field="source")
        if not isinstance(result.get("friction"), Mapping) or \
                set(result["friction"]) != {"+", "-"}:
            raise StoreInputError("a robot check has friction both ways ('+' and '-')",
                                  field="result")
        self.ensure_robot(robot_id)
        with self.write() as s:
            last = s.scalars(sa.select(RobotCheckVersion)
                             .where(RobotCheckVersion.robot_id == robot_id)
                             .order_by(RobotCheckVersion.version.desc()).limit(1)).first()
            body = dict(json_safe(result))
            body["difference"] = differences(body, last.result) if last else {}
            r = RobotCheckVersion(robot_id=robot_id, version=(last.version if last else 0) + 1,
                                  result=body, source=source,
                                  created_by=getattr(by, "id", None))
            s.add(r)
            s.flush()
            audit.record(s, by, "create", f"robot:{robot_id}",
                         {"robot_check": r.id, "version": r.version, "source": source})
            return _check(r)

    def list_robot_checks(self, robot_id: str) -> list[dict[str, Any]]:
        """Every check of the robot, oldest first."""
        check_match(ROBOT_ID_RE, robot_id, "robot_id")
        with self.read() as s:
            rows = s.scalars(sa.select(RobotCheckVersion)
                             .where(RobotCheckVersion.robot_id == robot_id)
                             .order_by(RobotCheckVersion.version))
            return [_check(r) for r in rows]

    def latest_robot_check(self, robot_id: str) -> dict[str, Any]:
        """The robot's last check (:class:`NotFound` if it has none)."""
        checks = self.list_robot_checks(robot_id)
        if not checks:
            raise NotFound(f"robot {robot_id} has no robot check yet")
        return checks[-1]

    def latest_robot_profile(self, robot_id: str) -> dict[str, Any] | None:
        """The newest profile stored on the robot, any subject (``id``, ``profile``), or
        None: its friction is the robot's best guess before a first check."""
        check_match(ROBOT_ID_RE, robot_id, "robot_id")
        with self.read() as s:
            p = s.scalars(sa.select(ProfileVersion).where(ProfileVersion.robot_id == robot_id)
                          .order_by(ProfileVersion.id.desc()).limit(1)).first()
            return {"id": p.id, "profile": p.profile} if p is not None else None
