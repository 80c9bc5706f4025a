"""A robot's controller on Zenoh: its state on ``talus/robots/{id}/controller`` and its command
queryable on ``talus/robots/{id}/command`` (messages: :mod:`server.live.robot.controller`).

::

    Zenoh query thread                     publisher thread (publish_paced's on_frame)
    talus/robots/{id}/command                  every frame: changes the simulator made
      -> answer_command(payload, apply)          (phase boundaries) -> controller message
           apply: lock; sim.command(...)       every second: the last state again
      -> reply {"ok": ...}
      -> the new state's controller message at once

:class:`SimController` puts a lock around a :class:`server.live.robot.robot_sim.SimSource`, so the
query thread can change the simulation between two of the publisher's blocks: a command
takes effect at the first sample not yet simulated (``seq`` of the answer), at most one
simulator block (:data:`server.live.robot.robot_sim.SIM_BLOCK` samples) after the last one
published. :class:`ControllerEndpoint` does the Zenoh side and never lets a payload raise.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable

import numpy as np

from estimation.sim.controller import ControllerState
from server.live.robot import controller as wc

log = logging.getLogger("talus.robot-sim")


class SimController:
    """A SimSource whose simulation takes commands between blocks (thread-safe)."""

    def __init__(self, source, seq_offset: int = 0):
        self.source = source
        #: Added to the simulator's sample count: the seq of its first published sample.
        self.seq_offset = int(seq_offset)
        self.sim = source.sim
        if not self.sim.loop:
            self.sim.hold = True      # a commanded robot keeps running after its protocol
        self.dt_s = source.dt_s
        self._lock = threading.Lock()
        setup = self.sim.protocol.setup
        from estimation.sim.protocols import PROTOCOLS
        from estimation.sim.simulation import robot_alone

        #: The protocols this robot can run (its set-up's, and with a subject the robot-alone
        #: ones: the daily robot check).
        self.protocols = [name for name, p in PROTOCOLS.items() if p.setup == setup
                          or (robot_alone(p) and self.sim.subject is not None)]

    # the publisher's side (SimSource's interface)
    def prime(self) -> None:
        with self._lock:
            self.source.prime()

    def take(self, n: int) -> np.ndarray:
        with self._lock:
            return self.source.take(n)

    # the controller
    def apply(self, cmd: wc.Command) -> ControllerState:
        """Run a parsed command (ControllerError if the robot refuses it)."""
        with self._lock:
            if cmd.kind == "stop":
                return self._seq(self.sim.stop())
            if cmd.kind == "protocol":
                proto = cmd.protocol
                if cmd.ramp_nm_per_s is not None:
                    from estimation.sim.protocols import robot_check_protocol
                    proto = robot_check_protocol(cmd.ramp_nm_per_s)
                return self._seq(self.sim.start_protocol(proto))
            return self._seq(self.sim.command(cmd.mode, cmd.kv_nm_per_rad,
                                              cmd.bv_nm_s_per_rad))

    def pop_changes(self) -> list[ControllerState]:
        with self._lock:
            return [self._seq(s) for s in self.sim.pop_controller_changes()]

    def current(self) -> ControllerState:
        with self._lock:
            return self._seq(self.sim.controller)

    def _seq(self, state: ControllerState) -> ControllerState:
        return state.at(state.seq + self.seq_offset, state.t_s) if self.seq_offset else state


class ControllerEndpoint:
    """The controller publisher and (with ``accepts_commands``) the command queryable."""

    def __init__(self, session, robot_id: str, controller: SimController, *,
                 accepts_commands: bool = True, repeat_s: float = wc.REPEAT_PERIOD_S,
                 clock: Callable[[], float] = time.monotonic):
        import zenoh
        self.robot_id = robot_id
        self.controller = controller
        self.accepts_commands = bool(accepts_commands)
        self.repeat_s = float(repeat_s)
        self.clock = clock
        self._pub_lock = threading.Lock()
        self._last: ControllerState | None = None
        self._last_put = -1e18
        self.published = 0
        self.commands = 0
        self.refused = 0
        self.publisher = session.declare_publisher(
            wc.CONTROLLER_KEY.format(robot_id=robot_id),
            congestion_control=zenoh.CongestionControl.BLOCK,
            priority=zenoh.Priority.INTERACTIVE_HIGH)
        self.queryable = (session.declare_queryable(wc.COMMAND_KEY.format(robot_id=robot_id),
                                                    self._on_query)
                          if self.accepts_commands else None)

    def _on_query(self, query) -> None:
        try:
            payload = query.payload.to_bytes() if query.payload is not None else b""
            if wc.is_stop(payload):     # a stop first: taken and answered before anything else
                try:
                    state = self.controller.apply(wc.Command("stop"))
                except Exception:   # noqa: BLE001 - answered by the full path below
                    state = None
                if state is not None:
                    query.reply(query.key_expr, wc.ok_answer(self.robot_id, state, True))
                    self.commands += 1
                    log.info("robot %s: stop taken from seq %d", self.robot_id, state.seq)
                    self.flush(force=True)
                    return
            answer, state = wc.answer_command(self.robot_id, payload, self.controller.apply,
                                              self.controller.protocols)
            self.commands += 1
            if state is None:
                self.refused += 1
                log.info("robot %s: command refused: %s", self.robot_id, answer.decode())
            query.reply(query.key_expr, answer)
            if state is not None:
                log.info("robot %s: command taken: %s from seq %d", self.robot_id,
                         state.mode, state.seq)
                self.flush(force=True)
        except Exception:   # a query must never take the robot down
            log.exception("robot %s: answering a command failed", self.robot_id)

    def flush(self, force: bool = False) -> None:
        """Publish the simulator's new states, or the last one again once a second."""
        with self._pub_lock:
            changes = self.controller.pop_changes()
            now = self.clock()
            if not changes and (self._last is None or now - self._last_put < self.repeat_s) \
                    and not force:
                return
            if not changes:
                changes = [self._last if self._last is not None else self.controller.current()]
            for state in changes:
                self.publisher.put(wc.controller_message(self.robot_id, state,
                                                         self.accepts_commands))
                self.published += 1
            self._last = changes[-1]
            self._last_put = now

    def on_frame(self, _seq: int, _records) -> None:
        """publish_paced's per-frame hook."""
        self.flush()

    def close(self) -> None:
        if self.queryable is not None:
            self.queryable.undeclare()
        self.publisher.undeclare()
