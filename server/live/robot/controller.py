"""The robot's controller on the wire: state messages and commands (docs/protocol.md).

Controller state, UTF-8 JSON on ``talus/robots/{id}/controller``, on every change and about
once a second::

    {"v": 1, "type": "controller", "robot_id": "r1", "seq": 48000, "t_s": 24.0,
     "mode": "active-2", "k_v_nm_per_rad": 60.0, "b_v_nm_s_per_rad": 5.0,
     "protocol": null, "phase": "active-2", "accepts_commands": true}

``seq`` is the first sample under this state (a state message may arrive before or after
that sample; the seq, not the arrival, says where it begins), ``mode`` one of
:data:`MODES`, ``protocol`` the running protocol's name or null under commands.

Commands, a JSON query payload on the queryable ``talus/robots/{id}/command``::

    {"v": 1, "mode": "active-2", "k_v_nm_per_rad": 60, "b_v_nm_s_per_rad": 5}   (any subset)
    {"v": 1, "protocol": "ankle-test1"}
    {"v": 1, "protocol": "robot-check", "ramp_nm_per_s": 0.64}   (the ramp: robot-check only)
    {"v": 1, "stop": true}

answered by ``{"ok": true, ...the state message's fields}`` (the state in force from its
``seq``) or ``{"ok": false, "field": F, "error": "F ..."}`` naming the field for anything
refused (:class:`CommandError`): not JSON or not UTF-8 (field ``payload``), not an object,
``v`` not 1, unknown fields, K_v outside 0..150 N m/rad, B_v outside 0..20 N m s/rad, an
unknown mode or protocol, or a command the robot cannot take (the torque limit, a protocol
for another set-up). :func:`answer_command` wraps a robot's ``apply`` so that nothing a
client sends can raise.

Exception tree::

    TalusInputError (ValueError)
     +-- estimation.sim.controller.ControllerError   .field: the wire field at fault
          +-- CommandError                           a command refused at parsing
          +-- ControllerMessageError                 a controller message that cannot be used
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from typing import Any

from estimation.sim.controller import (
    FIELD_BV,
    FIELD_KV,
    FIELD_MODE,
    FIELD_PROTOCOL,
    MODES,
    ControllerError,
    ControllerState,
    check_bv,
    check_kv,
    check_mode,
)
from server.live import wire

VERSION = 1
CONTROLLER_KEY = "talus/robots/{robot_id}/controller"
COMMAND_KEY = "talus/robots/{robot_id}/command"
ALL_CONTROLLER = "talus/robots/*/controller"
#: The state is re-published at least this often, s, even without a change.
REPEAT_PERIOD_S = 1.0
#: How long a client waits for a command's answer, s (the REST API answers 504 after it).
COMMAND_TIMEOUT_S = 1.0
FIELD_PAYLOAD = "payload"
FIELD_V = "v"
FIELD_STOP = "stop"
STATE_FIELDS = ("v", "type", "robot_id", "seq", "t_s", "mode", "k_v_nm_per_rad",
                "b_v_nm_s_per_rad", "protocol", "phase", "accepts_commands")


class CommandError(ControllerError):
    """A command refused before it reaches the robot (``field`` names the culprit)."""


class ControllerMessageError(ControllerError):
    """A controller state message that cannot be used (``field`` names the culprit)."""


# --- state messages -----------------------------------------------------------------------

def state_fields(robot_id: str, state: ControllerState | Mapping[str, Any],
                 accepts_commands: bool) -> dict[str, Any]:
    """The state message as a dict (``state``: a ControllerState or its wire dict)."""
    if isinstance(state, ControllerState):
        seq, t_s, mode = state.seq, state.t_s, state.mode
        kv, bv = state.kv_nm_per_rad, state.bv_nm_s_per_rad
        protocol, phase = state.protocol, state.phase
    else:
        seq, t_s, mode = state["seq"], state["t_s"], state["mode"]
        kv, bv = state["k_v_nm_per_rad"], state["b_v_nm_s_per_rad"]
        protocol, phase = state.get("protocol"), state.get("phase", mode)
    return {"v": VERSION, "type": "controller", "robot_id": wire.check_robot_id(robot_id),
            "seq": int(seq), "t_s": float(t_s), "mode": check_mode(mode),
            "k_v_nm_per_rad": float(kv), "b_v_nm_s_per_rad": float(bv),
            "protocol": protocol, "phase": str(phase if phase is not None else mode),
            "accepts_commands": bool(accepts_commands)}


def controller_message(robot_id: str, state: ControllerState | Mapping[str, Any],
                       accepts_commands: bool) -> bytes:
    """The UTF-8 JSON state message (module docstring)."""
    return _dumps(state_fields(robot_id, state, accepts_commands))


def parse_controller(payload: bytes | bytearray | memoryview | str,
                     robot_id: str | None = None) -> dict[str, Any]:
    """A controller state message, checked; ControllerMessageError naming the field.

    Gains are checked finite and >= 0 only (a hardware controller may have its own range);
    ``robot_id`` (optional) must match the message's.
    """
    obj = _loads(payload, ControllerMessageError)
    if obj.get("v") != VERSION:
        raise ControllerMessageError(FIELD_V, f"v must be {VERSION}, got {obj.get('v')!r}")
    if obj.get("type") != "controller":
        raise ControllerMessageError("type", f"type must be 'controller', got "
                                             f"{obj.get('type')!r}")
    rid = obj.get("robot_id")
    try:
        wire.check_robot_id(rid)
    except wire.FrameError:
        raise ControllerMessageError("robot_id", f"robot_id {rid!r} does not match "
                                                 "[A-Za-z0-9_-]{1,64}") from None
    if robot_id is not None and rid != robot_id:
        raise ControllerMessageError("robot_id", f"robot_id {rid!r} is not {robot_id!r}")
    seq = obj.get("seq")
    if isinstance(seq, bool) or not isinstance(seq, int) or not 0 <= seq < 2**64:
        raise ControllerMessageError("seq", f"seq must be an integer in 0..2^64-1, got {seq!r}")
    t_s = _finite(obj.get("t_s"), "t_s", ControllerMessageError)
    try:
        mode = check_mode(obj.get("mode"))
    except ControllerError as exc:
        raise ControllerMessageError(FIELD_MODE, str(exc)) from None
    kv = _finite(obj.get(FIELD_KV), FIELD_KV, ControllerMessageError, lo=0.0)
    bv = _finite(obj.get(FIELD_BV), FIELD_BV, ControllerMessageError, lo=0.0)
    protocol = obj.get("protocol")
    if protocol is not None and not isinstance(protocol, str):
        raise ControllerMessageError("protocol", f"protocol must be a text or null, got "
                                                 f"{protocol!r}")
    phase = obj.get("phase", mode)
    if phase is None:
        phase = mode
    if not isinstance(phase, str) or len(phase) > 200:
        raise ControllerMessageError("phase", f"phase must be a text, got {phase!r}")
    accepts = obj.get("accepts_commands", False)
    if not isinstance(accepts, bool):
        raise ControllerMessageError("accepts_commands", f"accepts_commands must be true or "
                                                         f"false, got {accepts!r}")
    return {"v": VERSION, "type": "controller", "robot_id": rid, "seq": seq, "t_s": t_s,
            "mode": mode, FIELD_KV: kv, FIELD_BV: bv, "protocol": protocol, "phase": phase,
            "accepts_commands": accepts}


def driver_state(payload: bytes | bytearray | memoryview | str, robot_id: str) -> dict[str, Any]:
    """A hardware driver's controller datagram (``talus robot-bridge``, docs/protocol.md) ->
    the state message's fields for ``robot_id``.

    The driver sends ``{"v": 1, "type": "controller", "seq", "t_s", "mode",
    "k_v_nm_per_rad", "b_v_nm_s_per_rad"}`` with ``protocol``, ``phase`` and ``robot_id``
    optional (the last must then be the bridge's robot); ``accepts_commands`` is always
    false (the bridge passes no commands on). ControllerMessageError naming the field.
    """
    obj = _loads(payload, ControllerMessageError)
    if obj.get("robot_id", robot_id) != robot_id:
        raise ControllerMessageError("robot_id", f"robot_id {obj.get('robot_id')!r} is not the "
                                                 f"bridge's robot {robot_id!r}")
    obj = {"type": "controller", "protocol": None, **obj, "robot_id": robot_id,
           "accepts_commands": False}
    return parse_controller(_dumps(obj), robot_id=robot_id)


def state_from_fields(fields: Mapping[str, Any]) -> ControllerState:
    """A parsed state message -> ControllerState."""
    return ControllerState(int(fields["seq"]), float(fields["t_s"]), fields["mode"],
                           float(fields[FIELD_KV]), float(fields[FIELD_BV]),
                           fields.get("protocol"), fields.get("phase") or fields["mode"])


# --- commands -----------------------------------------------------------------------------

@dataclass(frozen=True)
class Command:
    """A parsed command: ``kind`` is ``set`` (mode/gains, None where left out), ``protocol``
    or ``stop``."""

    kind: str
    mode: str | None = None
    kv_nm_per_rad: float | None = None
    bv_nm_s_per_rad: float | None = None
    protocol: str | None = None
    #: The robot check's ramp slope, N m/s (protocol ``robot-check`` only; None: 5).
    ramp_nm_per_s: float | None = None

    def to_json(self) -> bytes:
        body: dict[str, Any] = {"v": VERSION}
        if self.kind == "stop":
            body["stop"] = True
        elif self.kind == "protocol":
            body["protocol"] = self.protocol
            if self.ramp_nm_per_s is not None:
                body[FIELD_RAMP] = self.ramp_nm_per_s
        else:
            for name, value in ((FIELD_MODE, self.mode), (FIELD_KV, self.kv_nm_per_rad),
                                (FIELD_BV, self.bv_nm_s_per_rad)):
                if value is not None:
                    body[name] = value
        return _dumps(body)


_SET_FIELDS = (FIELD_MODE, FIELD_KV, FIELD_BV)
#: The robot check's ramp slope (with ``protocol: robot-check`` only).
FIELD_RAMP = "ramp_nm_per_s"
ROBOT_CHECK = "robot-check"


def parse_command(payload: bytes | bytearray | memoryview | str | Mapping[str, Any],
                  protocols: Iterable[str] | None = None) -> Command:
    """Check a command (module docstring); CommandError naming the field.

    ``protocols``: the names the robot knows (None: any text is passed on for the robot to
    judge).
    """
    obj = dict(payload) if isinstance(payload, Mapping) else _loads(payload, CommandError)
    if FIELD_V not in obj:
        raise CommandError(FIELD_V, "v is missing (send {\"v\": 1, ...})")
    if obj[FIELD_V] != VERSION or isinstance(obj[FIELD_V], bool):
        raise CommandError(FIELD_V, f"v must be {VERSION}, got {obj[FIELD_V]!r}")
    keys = set(obj) - {FIELD_V}
    unknown = sorted(keys - set(_SET_FIELDS) - {FIELD_PROTOCOL, FIELD_STOP, FIELD_RAMP})
    if unknown:
        raise CommandError(unknown[0], f"unknown field {unknown[0]!r} (a command has "
                                       f"{', '.join(_SET_FIELDS)}; or protocol; or stop)")
    if not keys:
        raise CommandError(FIELD_PAYLOAD, "empty command: give mode, k_v_nm_per_rad, "
                                          "b_v_nm_s_per_rad, protocol or stop")
    if FIELD_STOP in keys:
        if obj[FIELD_STOP] is not True:
            raise CommandError(FIELD_STOP, f"stop must be true, got {obj[FIELD_STOP]!r}")
        if keys != {FIELD_STOP}:
            other = sorted(keys - {FIELD_STOP})[0]
            raise CommandError(other, f"{other} cannot go with stop")
        return Command("stop")
    if FIELD_RAMP in keys and obj.get(FIELD_PROTOCOL) != ROBOT_CHECK:
        raise CommandError(FIELD_RAMP, f"{FIELD_RAMP} goes with protocol {ROBOT_CHECK!r} only")
    if FIELD_PROTOCOL in keys:
        if keys - {FIELD_RAMP} != {FIELD_PROTOCOL}:
            other = sorted(keys - {FIELD_PROTOCOL, FIELD_RAMP})[0]
            raise CommandError(other, f"{other} cannot go with protocol (the protocol sets "
                                      "mode and gains)")
        name = obj[FIELD_PROTOCOL]
        if not isinstance(name, str) or not name:
            raise CommandError(FIELD_PROTOCOL, f"protocol must be a name, got {name!r}")
        known = list(protocols) if protocols is not None else None
        if known is not None and name not in known:
            raise CommandError(FIELD_PROTOCOL, f"unknown protocol {name!r}; known: "
                                               f"{', '.join(known)}")
        ramp = None
        if FIELD_RAMP in keys:
            from estimation.sim.protocols import ROBOT_CHECK_RAMP_RANGE_NM_PER_S as RANGE
            ramp = _finite(obj[FIELD_RAMP], FIELD_RAMP, CommandError)
            if not RANGE[0] <= ramp <= RANGE[1]:
                raise CommandError(FIELD_RAMP, f"{FIELD_RAMP} must be in {RANGE[0]:g}.."
                                               f"{RANGE[1]:g} N m/s, got {ramp!r}")
        return Command("protocol", protocol=name, ramp_nm_per_s=ramp)
    try:
        mode = check_mode(obj[FIELD_MODE]) if FIELD_MODE in obj else None
        kv = check_kv(obj[FIELD_KV]) if FIELD_KV in obj else None
        bv = check_bv(obj[FIELD_BV]) if FIELD_BV in obj else None
    except ControllerError as exc:
        raise CommandError(exc.field, str(exc)) from None
    return Command("set", mode, kv, bv)


def ok_answer(robot_id: str, state: ControllerState | Mapping[str, Any],
              accepts_commands: bool = True) -> bytes:
    """``{"ok": true, ...state message fields}``."""
    return _dumps({"ok": True, **state_fields(robot_id, state, accepts_commands)})


def error_answer(field: str, message: str) -> bytes:
    """``{"ok": false, "field": field, "error": message}`` (the message names the field)."""
    if field not in message:
        message = f"{field}: {message}"
    return _dumps({"ok": False, "field": field, "error": message})


def is_stop(payload) -> bool:
    """Whether ``payload`` is the stop command ``{"v": 1, "stop": true}`` (nothing else in it).

    Cheap and never raising, so a robot and the service can put a stop ahead of everything
    else without the full check.
    """
    try:
        obj = _loads(payload, CommandError)
    except CommandError:
        return False
    return obj.get(FIELD_STOP) is True and obj.get(FIELD_V) == VERSION \
        and not isinstance(obj.get(FIELD_V), bool) and set(obj) == {FIELD_V, FIELD_STOP}


def answer_command(robot_id: str, payload, apply: Callable[[Command], ControllerState],
                   protocols: Iterable[str] | None = None) -> tuple[bytes, ControllerState | None]:
    """Parse ``payload``, run ``apply`` (the robot: returns the new state or raises
    ControllerError), and return ``(answer, new state or None)``; never raises.

    A stop is taken first, before the other checks (the protocols the robot knows)."""
    try:
        cmd = Command("stop") if is_stop(payload) else parse_command(payload, protocols)
        state = apply(cmd)
        return ok_answer(robot_id, state, True), state
    except ControllerError as exc:
        return error_answer(exc.field, str(exc)), None
    except Exception as exc:  # noqa: BLE001 - a command must never take the robot down
        return error_answer(FIELD_PAYLOAD, f"the robot could not take this command "
                                           f"({type(exc).__name__}: {exc})"), None


def parse_answer(payload: bytes | bytearray | memoryview | str) -> dict[str, Any]:
    """A command's answer as a dict (``ok`` always present); ControllerMessageError if it
    is not one."""
    obj = _loads(payload, ControllerMessageError)
    if not isinstance(obj.get("ok"), bool):
        raise ControllerMessageError("ok", f"an answer has ok true or false, got "
                                           f"{obj.get('ok')!r}")
    if not obj["ok"] and not isinstance(obj.get("error"), str):
        raise ControllerMessageError("error", "a refusal carries an error text")
    return obj


# --- helpers ------------------------------------------------------------------------------

def _dumps(obj: Mapping[str, Any]) -> bytes:
    return json.dumps(obj, separators=(",", ":"), allow_nan=False).encode()


def _loads(payload, error: type[ControllerError]) -> dict[str, Any]:
    if isinstance(payload, str):
        text = payload
    else:
        try:
            text = bytes(payload).decode("utf-8")
        except UnicodeDecodeError as exc:
            raise error(FIELD_PAYLOAD, f"payload is not UTF-8 JSON: {exc}") from None
    try:
        obj = json.loads(text, parse_constant=_no_constant)
    except (json.JSONDecodeError, ValueError) as exc:
        raise error(FIELD_PAYLOAD, f"payload is not JSON: {exc}") from None
    if not isinstance(obj, dict):
        raise error(FIELD_PAYLOAD, f"payload must be a JSON object, got "
                                   f"{type(obj).__name__}")
    return obj


def _no_constant(name: str):
    raise ValueError(f"{name} is not a JSON number")


def _finite(value: Any, field: str, error: type[ControllerError], lo: float | None = None
            ) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) \
            or not math.isfinite(float(value)):
        raise error(field, f"{field} must be a finite number, got {value!r}")
    if lo is not None and value < lo:
        raise error(field, f"{field} must be >= {lo:g}, got {value!r}")
    return float(value)


__all__ = ["ALL_CONTROLLER", "COMMAND_KEY", "COMMAND_TIMEOUT_S", "CONTROLLER_KEY", "MODES",
           "REPEAT_PERIOD_S", "STATE_FIELDS", "Command", "CommandError",
           "ControllerMessageError", "answer_command", "controller_message", "error_answer",
           "is_stop", "ok_answer", "parse_answer", "parse_command", "parse_controller",
           "state_fields", "state_from_fields"]
