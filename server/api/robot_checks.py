"""The daily robot check of each robot: run it, read its history.

``POST /api/v1/robots/{robot_id}/checks`` runs the check (protocol ``robot-check``: friction
ramps both ways and a gravity sweep, the robot alone, before the patient is strapped in) on
the offline simulated robot, ``{"simulate": {...}}``, and answers ``201`` with the new check
version: the friction each way with its uncertainty, the gravity torque and the difference
from the last check. ``{"on_robot": true}`` runs it on the streaming robot itself
(:mod:`server.live.robot.check_run`): ``202`` with the run's progress at once (the check takes
about a minute), to follow on ``GET .../checks/run`` until ``status`` is ``done`` (``check``:
the new version, source ``robot``) or ``failed`` (``error``; nothing stored); ``409`` while
a session is recording on the robot or a check already runs on it, or when no robot
answers; ``422`` if the robot refuses. Every start is audited (``robot_check_start``).
A real robot's recorded run of the protocol is checked and stored by ``talus robot-check
REC.csv --robot ID`` on the clinic's server. ``GET .../checks`` is the robot's history,
oldest first.

Running a check is for therapists and admins (``session:run``); reading the history for any
role (``robots:read``: a robot's friction is no patient data).
"""

from __future__ import annotations

from datetime import datetime
from typing import Annotated, Any, Literal

from fastapi import APIRouter, Request, Response, status
from fastapi.responses import JSONResponse
from pydantic import Discriminator, Field, Tag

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


class SimulateRun(In):
    """Run the check on an offline simulated robot."""

    v: Literal[1] = 1
    simulate: SimulatedRobot


class OnRobotRun(In):
    """Run the check on the streaming robot itself (202: follow ``GET .../checks/run``)."""

    v: Literal[1] = 1
    on_robot: Literal[True]


def _run_kind(body: Any) -> str:
    if isinstance(body, dict):
        return "robot" if "on_robot" in body else "simulate"
    return "robot" if isinstance(body, OnRobotRun) else "simulate"


#: Either kind of run: the key says which.
RobotCheckRun = Annotated[Annotated[SimulateRun, Tag("simulate")]
                          | Annotated[OnRobotRun, Tag("robot")], Discriminator(_run_kind)]


class CheckRunPublic(Out):
    """A robot check running on the robot: ``status`` starting, running, done or failed;
    ``phase`` the robot's; ``check`` the new version once done; ``error`` why it failed."""

    robot_id: str
    status: str
    phase: str | None
    error: str | None
    check: dict[str, Any] | None
    ramp_nm_per_s: float
    duration_s: float
    elapsed_s: float
    fraction: float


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
             status_code=status.HTTP_201_CREATED, responses={
                 202: {"model": CheckRunPublic}, 409: {"model": Message},
                 422: {"model": Message}})
def run_check(robot_id: RobotId, body: RobotCheckRun, user: SessionRunner,
              store: StoreDep, request: Request) -> Any:
    """Run the robot check on the simulated robot (201: the new version) or on the robot
    (202: follow ``GET .../checks/run``)."""
    from estimation.identify.robot_check import simulate_robot_check
    if isinstance(body, OnRobotRun):
        from server.api.check_runs import start_on_robot
        return JSONResponse(status_code=202, content=start_on_robot(request.app, store,
                                                                    robot_id, user))
    sim = body.simulate
    try:
        res = simulate_robot_check(sim.seed, sim.friction_scale, sim.friction_asymmetry)
        result = _analyse(res.columns)
    except TalusInputError as exc:
        raise StoreInputError(f"simulate: {exc}", field="simulate") from None
    result["robot"] = {"simulated": sim.model_dump()}
    return store.add_robot_check(robot_id, result, "simulated", by=user)


@router.get("/{robot_id}/checks/run", response_model=CheckRunPublic,
            responses={404: {"model": Message}})
def check_run(robot_id: RobotId, user: RobotReader, request: Request) -> dict[str, Any]:
    """The robot's last check run on the robot (404 if none since the service started)."""
    from server.api.check_runs import last_run
    return last_run(request.app, robot_id)


@router.get("/{robot_id}/checks", response_model=list[RobotCheckPublic], responses=PAGED)
def list_checks(robot_id: RobotId, user: RobotReader, store: StoreDep, request: Request,
                response: Response, limit: Limit = DEFAULT_LIMIT, offset: Offset = 0
                ) -> list[dict[str, Any]]:
    """The robot's checks, oldest first (empty if it has none)."""
    return page_of(request, response, store.list_robot_checks(robot_id), limit, offset)
