"""The daily robot check of each robot: run it, read its history.

``POST /api/v1/robots/{robot_id}/checks`` runs the check (protocol ``robot-check``: friction
ramps both ways and a gravity sweep, the robot alone, before the patient is strapped in) on
the simulated robot, ``{"simulate": {...}}``, and answers ``201`` with the new check
version: the friction each way with its uncertainty, the gravity torque and the difference
from the last check. A real robot's recorded run of the protocol is checked and stored by
``talus robot-check REC.csv --robot ID`` on the clinic's server. ``GET .../checks`` is the
robot's history, oldest first.

Running a check is for therapists and admins (``session:run``); reading the history for any
role (``robots:read``: a robot's friction is no patient data).
"""

from __future__ import annotations

from datetime import datetime
from typing import Annotated, Any, Literal

from fastapi import APIRouter, Request, Response, status
from pydantic import Field

from estimation.errors import TalusInputError
from estimation.identify.robot_check import SIMULATED_ASYMMETRY, SIMULATED_FRICTION_SCALE
from server.api.paging import DEFAULT_LIMIT, PAGED, Limit, Offset, page_of
from server.api.schemas import LOGIN_RESPONSES, In, Message, Out, RobotId, body_int
from server.deps import RobotReader, SessionRunner, StoreDep
from sessions.errors import StoreInputError

router = APIRouter(prefix="/robots", tags=["robots"], responses=LOGIN_RESPONSES)


class SimulatedRobot(In):
    """The simulated robot's state (for trying the check: a robot whose friction has
    drifted)."""

    seed: body_int(ge=0, le=2**31 - 1) = 0   # (JSON: 116.0 is an integer too)
    friction_scale: Annotated[float, Field(ge=SIMULATED_FRICTION_SCALE[0],
                                           le=SIMULATED_FRICTION_SCALE[1])] = 1.0
    friction_asymmetry: Annotated[float, Field(ge=-SIMULATED_ASYMMETRY,
                                               le=SIMULATED_ASYMMETRY)] = 0.0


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


@router.get("/{robot_id}/checks", response_model=list[RobotCheckPublic], responses=PAGED)
def list_checks(robot_id: RobotId, user: RobotReader, store: StoreDep, request: Request,
                response: Response, limit: Limit = DEFAULT_LIMIT, offset: Offset = 0
                ) -> list[dict[str, Any]]:
    """The robot's checks, oldest first (empty if it has none)."""
    return page_of(request, response, store.list_robot_checks(robot_id), limit, offset)
