"""The service's side of robot controllers: the latest state of each, and commands to them.

:class:`ControllerClient` subscribes to ``talus/robots/*/controller`` on a Zenoh session and
keeps each robot's last state message; :meth:`ControllerClient.command` sends a command to
``talus/robots/{id}/command`` and waits at most
:data:`server.live.robot.controller.COMMAND_TIMEOUT_S` for the answer. The outcome is one of
:class:`CommandOutcome`'s ``status``:

=============  ===========================================================================
``answered``   the robot answered (``answer``: its JSON, ``ok`` true or false)
``no_robot``   nobody takes commands for this robot: its last state says
               ``accepts_commands: false`` (never for a stop), or no queryable answered
               at all before the timeout (Zenoh ends the query at once when no
               queryable matches)
``timeout``    a queryable exists but did not answer within the timeout
=============  ===========================================================================

A stop is always sent to the robot, whatever state was last heard: a state message is only
as trustworthy as whoever published it, and a forged ``accepts_commands: false`` must not
keep a therapist's stop from the robot. Other commands are not sent to a robot that says
it takes none (the robot would refuse them anyway).

The class is the small interface the REST API uses (``latest``, ``states``, ``command``), so
API tests can put a fake in its place; the live tests use the real one.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass
from typing import Any

from server.live import wire
from server.live.robot import controller as wc


@dataclass(frozen=True)
class CommandOutcome:
    status: str                       # answered | no_robot | timeout
    answer: dict[str, Any] | None = None
    elapsed_s: float = 0.0


class ControllerClient:
    """See the module docstring."""

    def __init__(self, session, *, timeout_s: float = wc.COMMAND_TIMEOUT_S, admit=None):
        self.session = session
        #: Robots whose state messages are kept (``robot_id in admit``, a
        #: :class:`server.live.roster.Roster`); None: any.
        self.admit = admit
        self.timeout_s = float(timeout_s)
        self._lock = threading.Lock()
        self._states: dict[str, tuple[float, dict[str, Any]]] = {}
        self.rejected = 0
        self._sub = session.declare_subscriber(wc.ALL_CONTROLLER, self._on_state) \
            if session is not None else None

    def _on_state(self, sample) -> None:
        try:
            rid = wire.robot_id_from_key(str(sample.key_expr))
            fields = wc.parse_controller(sample.payload.to_bytes(), robot_id=rid)
        except (wire.FrameError, wc.ControllerMessageError):
            self.rejected += 1
            return
        if self.admit is not None and rid not in self._states and rid not in self.admit:
            self.rejected += 1
            return
        self.ingest(rid, fields)

    def ingest(self, robot_id: str, fields: dict[str, Any]) -> None:
        """Take a parsed state message (the subscriber, tests)."""
        with self._lock:
            self._states[robot_id] = (time.time(), fields)

    def latest(self, robot_id: str) -> dict[str, Any] | None:
        """The robot's last state message with ``received`` (wall clock, s), or None."""
        with self._lock:
            got = self._states.get(robot_id)
        return {**got[1], "received": got[0]} if got else None

    def states(self) -> dict[str, dict[str, Any]]:
        with self._lock:
            return {rid: {**f, "received": t} for rid, (t, f) in self._states.items()}

    def command(self, robot_id: str, payload: bytes) -> CommandOutcome:
        """Send ``payload`` (a command's JSON) and wait for the answer (module docstring)."""
        wire.check_robot_id(robot_id)
        if self.session is None:        # no authenticated Zenoh session: no robot reached
            return CommandOutcome("no_robot")
        if not wc.is_stop(payload):
            last = self.latest(robot_id)
            if last is not None and not last.get("accepts_commands", False):
                return CommandOutcome("no_robot")
        t0 = time.monotonic()
        answer = None
        replies = self.session.get(wc.COMMAND_KEY.format(robot_id=robot_id), payload=payload,
                                   timeout=self.timeout_s)
        for reply in replies:
            if reply.ok is not None:
                try:
                    answer = wc.parse_answer(reply.ok.payload.to_bytes())
                except wc.ControllerMessageError:
                    continue
                break
        elapsed = time.monotonic() - t0
        if answer is not None:
            if answer.get("ok"):
                fields = {k: answer[k] for k in wc.STATE_FIELDS if k in answer}
                try:
                    self.ingest(robot_id, wc.parse_controller(
                        wc.controller_message(robot_id, fields, True), robot_id=robot_id))
                except (KeyError, wc.ControllerMessageError):
                    pass
            return CommandOutcome("answered", answer, elapsed)
        # No queryable: Zenoh closes the query at once; a silent one runs into the timeout.
        status = "timeout" if elapsed >= 0.9 * self.timeout_s else "no_robot"
        return CommandOutcome(status, None, elapsed)

    def close(self) -> None:
        if self._sub is not None:
            try:
                self._sub.undeclare()
            except Exception:  # noqa: BLE001 - closing anyway
                pass


_app_lock = threading.Lock()


def client_for_app(app) -> ControllerClient:
    """The app's ControllerClient (``app.state.talus_controller_client``), made on first use
    on the live hub's Zenoh session, or on one opened from ``TALUS_ZENOH_*``."""
    with _app_lock:
        client = getattr(app.state, "talus_controller_client", None)
        if client is None:
            hub = getattr(app.state, "talus_live_hub", None)
            session = getattr(hub, "session", None) if hub is not None else None
            if session is None:
                session = getattr(app.state, "talus_zenoh_session", None) or _open_from_env()
                app.state.talus_zenoh_session = session
            client = ControllerClient(session,
                                      admit=getattr(app.state, "talus_robot_roster", None))
            app.state.talus_controller_client = client
        return client


def _open_from_env():
    from server.live.transport import zenoh_config
    return zenoh_config.open_from_env("robot commands")
