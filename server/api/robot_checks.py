"""The daily robot check of each robot: run it, read its history.

``POST /api/v1/robots/{robot_id}/checks`` runs the check (protocol ``robot-check``: friction
ramps both ways and a gravity sweep, the robot alone, before the patient is strapped in):
``{"simulate": {...}}`` on the simulated robot; ``POST .../checks/recording`` from an
uploaded recording of the protocol run on the real robot. Either answers ``201`` with the
new check version: the friction each way with its uncertainty, the gravity torque and the
difference from the last check. ``GET .../checks`` is the robot's history, oldest first.

Running a check is for therapists and admins (``session:run``); reading the history for any
role (``robots:read``: a robot's friction is no patient data). A recording that is not a
robot check (no ramp that breaks away, no sweep) is a 422 naming ``file``.
"""

from __future__ import annotations

import csv
import io
from datetime import datetime
from typing import Annotated, Any, Literal

from fastapi import APIRouter, File, UploadFile, status
from pydantic import Field

from estimation.errors import TalusInputError
from server.api.schemas import LOGIN_RESPONSES, In, Message, Out, RobotId
from server.deps import RobotReader, SessionRunner, SettingsDep, StoreDep
from sessions.errors import StoreInputError

router = APIRouter(prefix="/robots", tags=["robots"], responses=LOGIN_RESPONSES)


class SimulatedRobot(In):
    """The simulated robot's state (for trying the check: a robot whose friction has
    drifted)."""

    seed: Annotated[int, Field(ge=0, le=2**31 - 1)] = 0
    friction_scale: Annotated[float, Field(gt=0.0, le=4.0)] = 1.0
    friction_asymmetry: Annotated[float, Field(gt=-1.0, lt=1.0)] = 0.0


class RobotCheckRun(In):
    """Run the check on the simulated robot."""

    v: Literal[1] = 1
    simulate: SimulatedRobot


class RobotCheckPublic(Out):
    """One check: ``result`` holds ``friction`` (``+`` dorsiflexion, ``-`` plantarflexion:
    static, Coulomb, viscous and their standard errors), ``friction_mean`` (the profile's
    friction object), ``uncertainties``, ``gravity_torque_nm`` and its standard error, and
    ``difference`` (from the check before; empty for the first)."""

    id: int
    robot_id: str
    version: int
    result: dict[str, Any]
    source: str
    created_by: int | None
    created_at: datetime


def _analyse(columns) -> dict[str, Any]:
    from estimation.identify.robot_check import default_robot_profile, robot_check
    c = columns
    return robot_check(c["t_s"], c["theta_rad"], c["theta_dot_rad_s"], c["tau_robot_nm"],
                       c["phase"], default_robot_profile()).to_dict()


@router.post("/{robot_id}/checks", response_model=RobotCheckPublic,
             status_code=status.HTTP_201_CREATED, responses={422: {"model": Message}})
def run_check(robot_id: RobotId, body: RobotCheckRun, user: SessionRunner,
              store: StoreDep) -> dict[str, Any]:
    """Run the robot check on the simulated robot; store and answer the new version."""
    from estimation.identify.robot_check import simulate_robot_check
    sim = body.simulate
    try:
        res = simulate_robot_check(sim.seed, sim.friction_scale, sim.friction_asymmetry)
        result = _analyse(res.columns)
    except TalusInputError as exc:
        raise StoreInputError(f"simulate: {exc}", field="simulate") from None
    result["robot"] = {"simulated": sim.model_dump()}
    return store.add_robot_check(robot_id, result, "simulated", by=user)


@router.post("/{robot_id}/checks/recording", response_model=RobotCheckPublic,
             status_code=status.HTTP_201_CREATED, responses={422: {"model": Message}})
def check_from_recording(robot_id: RobotId, user: SessionRunner, store: StoreDep,
                         settings: SettingsDep,
                         file: Annotated[UploadFile, File(description="recording CSV of the "
                                                                      "robot-check protocol")]
                         ) -> dict[str, Any]:
    """The robot check from a recording of the protocol on the real robot."""
    from sessions.inflate import InflateError, OverLimit, check_limits, inflate, is_gzip
    from sessions.recording_csv import parse_recording
    raw = file.file.read()
    try:
        check_limits(raw, settings.max_inflated_bytes, settings.max_inflate_ratio)
        text = inflate(raw, settings.max_inflated_bytes, settings.max_inflate_ratio) \
            if is_gzip(raw) else raw
        rec = parse_recording(io.StringIO(text.decode("utf-8")), sample_rate_hz=None)
    except (OverLimit, InflateError, csv.Error, UnicodeDecodeError, EOFError, OSError) as exc:
        raise StoreInputError(f"file: not a readable recording ({exc})", field="file") from None
    except TalusInputError as exc:
        raise StoreInputError(f"file: {exc}", field="file") from None
    cols = {"t_s": rec.t_s, "theta_rad": rec.theta_rad,
            "theta_dot_rad_s": rec.theta_dot_rad_s, "tau_robot_nm": rec.tau_robot_nm,
            "phase": rec.phase}
    try:
        result = _analyse(cols)
    except TalusInputError as exc:
        raise StoreInputError(f"file: {exc}", field="file") from None
    result["robot"] = {"recording": (file.filename or "upload.csv")[:200]}
    return store.add_robot_check(robot_id, result, "recording", by=user)


@router.get("/{robot_id}/checks", response_model=list[RobotCheckPublic])
def list_checks(robot_id: RobotId, user: RobotReader, store: StoreDep) -> list[dict[str, Any]]:
    """The robot's checks, oldest first (empty if it has none)."""
    return store.list_robot_checks(robot_id)
