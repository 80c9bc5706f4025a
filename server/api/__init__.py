"""REST routes under /api/v1 (thin: the storage logic is in :mod:`sessions`)."""

from __future__ import annotations

from fastapi import APIRouter

from server.api import auth, jobs, reports, robot_checks, robots, sessions, subjects, users

router = APIRouter(prefix="/api/v1")
for _module in (auth, users, subjects, jobs, sessions, robots, robot_checks):
    router.include_router(_module.router)
router.include_router(reports.router)
