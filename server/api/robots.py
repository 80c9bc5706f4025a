"""Robots' controllers: their last state and commands to them.

``POST /api/v1/robots/{robot_id}/command`` forwards a command (docs/protocol.md, "Commands")
to the robot's Zenoh queryable and answers with the robot's acknowledged state:

======  ===================================================================================
200     the robot took it: ``{"ok": true, ...controller state from seq}``
409     the robot takes no commands (its state says so, or no robot answers for this id;
        never for a stop because of a state message: a stop always goes to the robot), or
        the robot refused this one (the torque limit at its reference, a protocol for
        another set-up): ``detail`` says why in the robot's words, naming the field. The
        request was valid; the robot's state refused it. Also protocol ``robot-check``
        while a session records on the robot
422     refused by the schema, ``detail[0].loc`` naming the field (K_v outside 0..150
        N m/rad, B_v outside 0..20 N m s/rad, an unknown mode, extra fields)
504     the robot did not answer within 1 s
======  ===================================================================================

Therapists and admins only (``session:run``); every command, taken or not, is in the audit
log (``command``: who, ``robot:{id}``, the command, the outcome and the robot's answer).
``GET /api/v1/robots/{robot_id}/controller`` and
``GET /api/v1/robots/controllers`` give the last state messages (any role).
"""

from __future__ import annotations

import json
from typing import Annotated, Any, Literal

from fastapi import APIRouter, HTTPException, Request, status
from fastapi.responses import JSONResponse
from pydantic import ConfigDict, Discriminator, Field, Tag, model_validator

from estimation.sim.controller import BV_MAX_NM_S_PER_RAD, KV_MAX_NM_PER_RAD, MODES
from server.api.schemas import LOGIN_RESPONSES, In, Message, Out, RobotId
from server.deps import RobotReader, SessionRunner, StoreDep
from server.live.robot.command_client import client_for_app as controller_client
from server.live.robot.controller import ROBOT_CHECK

router = APIRouter(prefix="/robots", tags=["robots"], responses=LOGIN_RESPONSES)


class SetCommand(In):
    """Mode and/or gains: any of them, at least one; what is left out keeps its value."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, json_schema_extra={
        "anyOf": [{"required": ["mode"]}, {"required": ["k_v_nm_per_rad"]},
                  {"required": ["b_v_nm_s_per_rad"]}]})
    v: Literal[1] = 1
    mode: Literal[MODES] = Field(None, description="operation mode")  # type: ignore[valid-type]
    k_v_nm_per_rad: float = Field(None, ge=0, le=KV_MAX_NM_PER_RAD, description="K_v, N m/rad")
    b_v_nm_s_per_rad: float = Field(None, ge=0, le=BV_MAX_NM_S_PER_RAD,
                                    description="B_v, N m s/rad")

    @model_validator(mode="after")
    def _something(self) -> SetCommand:
        if not {"mode", "k_v_nm_per_rad", "b_v_nm_s_per_rad"} & self.model_fields_set:
            raise ValueError("give mode, k_v_nm_per_rad or b_v_nm_s_per_rad (or protocol, "
                             "or stop)")
        return self


class ProtocolCommand(In):
    """Run a protocol of the robot's set-up from its start."""

    v: Literal[1] = 1
    protocol: Annotated[str, Field(min_length=1, max_length=64)]


class StopCommand(In):
    """Controller off (mode idle) at the robot's next sample."""

    v: Literal[1] = 1
    stop: Literal[True]


def _kind(body: Any) -> str:
    if isinstance(body, dict):
        return "protocol" if "protocol" in body else "stop" if "stop" in body else "set"
    return "protocol" if isinstance(body, ProtocolCommand) else \
        "stop" if isinstance(body, StopCommand) else "set"


#: A command (docs/protocol.md "Commands"): the keys say which kind.
RobotCommand = Annotated[Annotated[SetCommand, Tag("set")]
                         | Annotated[ProtocolCommand, Tag("protocol")]
                         | Annotated[StopCommand, Tag("stop")], Discriminator(_kind)]


def _payload(body: SetCommand | ProtocolCommand | StopCommand) -> bytes:
    return json.dumps(body.model_dump(exclude_none=True), separators=(",", ":")).encode()


class ControllerPublic(Out):
    """A controller state message (docs/protocol.md), ``received`` when the service got it."""

    v: Literal[1]
    type: Literal["controller"]
    robot_id: str
    seq: int
    t_s: float
    mode: str
    k_v_nm_per_rad: float
    b_v_nm_s_per_rad: float
    protocol: str | None
    phase: str
    accepts_commands: bool
    received: float | None = None


class CommandAnswer(ControllerPublic):
    """The robot took the command: its state from ``seq`` on."""

    ok: Literal[True]


@router.post("/{robot_id}/command", response_model=CommandAnswer, responses={
    409: {"model": Message}, 504: {"model": Message}})
def command(robot_id: RobotId, body: RobotCommand, user: SessionRunner, store: StoreDep,
            request: Request) -> JSONResponse:
    """Send a command to the robot's controller; answer its acknowledged state (see the
    module docstring for the error codes)."""
    if isinstance(body, ProtocolCommand) and body.protocol == ROBOT_CHECK:
        live = store.live_session_for_robot(robot_id)
        if live is not None:    # the check moves the robot on its own: never under a session
            store.audit(user, "command", f"robot:{robot_id}",
                        {"command": body.model_dump(exclude_none=True), "outcome": "refused",
                         "error": f"session {live['id']} is recording"})
            raise HTTPException(status.HTTP_409_CONFLICT,
                                detail=f"robot {robot_id} is recording session {live['id']}: "
                                       "the robot check moves the robot on its own; end the "
                                       "session first")
    client = controller_client(request.app)
    outcome = client.command(robot_id, _payload(body))
    sent = body.model_dump(exclude_none=True)
    detail: dict[str, Any] = {"command": sent, "outcome": outcome.status}
    if outcome.answer is not None:
        detail["ok"] = bool(outcome.answer.get("ok"))
        if outcome.answer.get("ok"):
            detail["seq"] = outcome.answer.get("seq")
            detail["mode"] = outcome.answer.get("mode")
        else:
            detail["error"] = outcome.answer.get("error")
    store.audit(user, "command", f"robot:{robot_id}", detail)
    if outcome.status == "no_robot":
        raise HTTPException(status.HTTP_409_CONFLICT,
                            detail=f"robot {robot_id} takes no commands (no controller "
                                   "answers for it, or it says it accepts none)")
    if outcome.status == "timeout":
        raise HTTPException(status.HTTP_504_GATEWAY_TIMEOUT,
                            detail=f"robot {robot_id} did not answer within "
                                   f"{client.timeout_s:g} s")
    answer = outcome.answer or {}
    if not answer.get("ok"):
        field = answer.get("field") or "body"
        raise HTTPException(status.HTTP_409_CONFLICT, detail=(
            f"robot {robot_id} refused the command: "
            f"{answer.get('error') or 'no reason given'} (field {field})"))
    return JSONResponse(status_code=200, content=answer)


@router.get("/controllers", response_model=dict[str, ControllerPublic])
def controllers(user: RobotReader, request: Request) -> dict[str, Any]:
    """Every robot's last controller state message (``received``: wall clock, s)."""
    return controller_client(request.app).states()


@router.get("/{robot_id}/controller", response_model=ControllerPublic,
            responses={404: {"model": Message}})
def controller_state(robot_id: RobotId, user: RobotReader, request: Request) -> dict[str, Any]:
    """The robot's last controller state message (404 if it has sent none)."""
    got = controller_client(request.app).latest(robot_id)
    if got is None:
        raise HTTPException(status.HTTP_404_NOT_FOUND,
                            detail=f"robot {robot_id} has sent no controller state")
    return got
