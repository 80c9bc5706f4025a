"""One robot's controller state in the worker: phases recorded to the sample, and its alerts.

The worker subscribes to ``talus/robots/*/controller`` (:mod:`server.live.robot.controller`) and
gives each robot's messages and sample frames to its :class:`ControllerWatch`:

- **Phases.** While a session is live, every controller state is recorded (the
  ``controller`` event) at the sample its ``seq`` names, at that sample's stored time
  ``t_s``, and opens a new phase of the session when its mode, K_v or B_v differ from the
  phase before (a new protocol label alone does not); the state in force when the session
  starts opens the session's first phase at its first sample. A state message may come
  before its sample (the robot sent it on taking a command) or after it (lost in a queue):
  the watch keeps the recent samples' ``seq -> t_s`` (:data:`CLOCK_SAMPLES`) and records
  each state once, when both are known.
  The therapist's own marks are not touched: they stay events.
- **Alerts** (``alerts`` JSON of docs/protocol.md): ``kv_limit`` while the robot's K_v is
  above the live session's limit for the subject (session param ``max_kv_nm_per_rad``),
  cleared when it is back within it or the session ends; ``mode_change`` when the mode
  changes while no session is live by a command or a new protocol (someone drives the
  robot with nobody recording; a running protocol's own phases are its plan, not a
  change), cleared when a session starts or the robot goes idle.

Callbacks carry the effects, so this module needs no worker and no store to be tested.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable
from typing import Any

import numpy as np

from estimation.sim.controller import ControllerState
from server.live.robot import controller as wc

#: Sample times kept to place late controller messages (4 s at 2 kHz).
CLOCK_SAMPLES = 8000
#: Controller states kept per robot.
MAX_STATES = 64
KV_LIMIT_KEYS = ("max_kv_nm_per_rad", "kv_limit_nm_per_rad")
ALERT_KV = "kv_limit"
ALERT_MODE = "mode_change"


class ControllerWatch:
    """See the module docstring.

    ``alert(kind, state, seq, t_s, value, limit, unit, message)`` publishes an alert;
    ``phase(session_id, state, start_seq, t_start_s, new_phase)`` records a state (and,
    with ``new_phase``, opens a phase).
    """

    def __init__(self, robot_id: str, *,
                 alert: Callable[..., None] | None = None,
                 phase: Callable[[int, ControllerState, int, float, bool], None] | None = None):
        self.robot_id = robot_id
        self._alert = alert or (lambda *a, **k: None)
        self._phase = phase or (lambda *a: None)
        self.states: list[ControllerState] = []
        self.latest: dict[str, Any] | None = None
        self.messages = 0
        self.rejected = 0
        self.session_id: int | None = None
        self.kv_limit_nm_per_rad: float | None = None
        self._session_first_seq: int | None = None
        self._last_start: int | None = None
        self._last_control: tuple | None = None
        self._clock: deque[tuple[int, np.ndarray, float]] = deque()
        self._clock_n = 0
        self._end_seq: int | None = None        # one past the last sample seen
        self.kv_alert = False
        self.mode_alert = False

    # -- inputs -----------------------------------------------------------------------------
    def set_session(self, session_id: int | None, kv_limit_nm_per_rad: float | None) -> None:
        """The robot's live session (None: none) and its K_v limit, from the store."""
        if session_id != self.session_id:
            self.session_id = session_id
            self._session_first_seq = None
            self._last_start = None
            self._last_control = None
            if session_id is not None and self.mode_alert:
                self._mode_alert(False, self.states[-1] if self.states else None)
        self.kv_limit_nm_per_rad = kv_limit_nm_per_rad
        self._check_kv(self.states[-1] if self.states else None)

    def on_message(self, payload: bytes) -> ControllerState | None:
        """A controller message; returns its state (None if refused or a repeat)."""
        try:
            fields = wc.parse_controller(payload, robot_id=self.robot_id)
        except wc.ControllerMessageError:
            self.rejected += 1
            return None
        self.messages += 1
        self.latest = fields
        state = wc.state_from_fields(fields)
        last = self.states[-1] if self.states else None
        if last is not None and state.seq == last.seq and state.same_control(last):
            return None                                   # the once-a-second repeat
        if last is not None and state.seq < last.seq:     # the robot restarted its seq
            self.states.clear()
            self._clock.clear()
            self._clock_n = 0
            self._end_seq = None
            self._last_start = None
            self._session_first_seq = None
            last = None     # the session goes on: its phases continue after the restart
        if last is not None and state.seq == last.seq:
            self.states[-1] = state                       # replaced before it ran
        else:
            self.states.append(state)
            del self.states[:-MAX_STATES]
        driven = last is not None and (state.protocol is None
                                       or state.protocol != last.protocol)
        if last is not None and state.mode != last.mode:
            if self.session_id is None and state.mode != "idle" and driven:
                self._mode_alert(True, state, last.mode)
            elif self.mode_alert and state.mode == "idle":
                self._mode_alert(False, state)
        self._check_kv(state)
        self._record_due()
        return state

    def on_frame(self, first_seq: int, t_s: np.ndarray, offset_s: float = 0.0) -> None:
        """A frame of samples the worker took (``t_s`` as the robot sent them; ``offset_s``
        the session's time offset after a publisher restart)."""
        n = len(t_s)
        if n == 0:
            return
        if self.session_id is None:
            self.on_unrecorded_frame(first_seq, n)
            return
        if self._end_seq is not None and first_seq < self._end_seq - CLOCK_SAMPLES:
            self._clock.clear()
            self._clock_n = 0
        t_s = np.asarray(t_s, dtype=float)
        if t_s.flags.writeable:      # a read-only view of a frame's bytes is kept as it is
            t_s = t_s.copy()
        self._clock.append((int(first_seq), t_s, float(offset_s)))
        self._clock_n += n
        while self._clock_n - len(self._clock[0][1]) >= CLOCK_SAMPLES:
            self._clock_n -= len(self._clock.popleft()[1])
        self._end_seq = int(first_seq) + n
        if self.session_id is not None and self._session_first_seq is None:
            self._session_first_seq = int(first_seq)
        self._record_due()

    def on_unrecorded_frame(self, first_seq: int, n: int) -> None:
        """A frame of ``n`` samples while no session records: its times are not kept (they
        place states within a session only: :meth:`_record_due` looks up seqs from the
        session's first frame on, which :meth:`on_frame` keeps)."""
        if self._end_seq is not None and first_seq < self._end_seq - CLOCK_SAMPLES:
            self._clock.clear()
            self._clock_n = 0
        self._end_seq = int(first_seq) + n

    # -- queries ----------------------------------------------------------------------------
    def state_at(self, seq: int) -> ControllerState | None:
        """The state in force at sample ``seq`` (the last one that began at or before it)."""
        found = None
        for st in self.states:
            if st.seq <= seq:
                found = st
            else:
                break
        return found

    def time_of(self, seq: int) -> float | None:
        """The recorded time (``t_s + offset``) of sample ``seq`` if it is still known."""
        for first, t, offset in reversed(self._clock):
            if first <= seq < first + len(t):
                return float(t[seq - first]) + offset
        return None

    def status(self) -> dict[str, Any] | None:
        """The latest state for the robot's status message (None before any)."""
        if self.latest is None:
            return None
        keep = ("seq", "mode", "k_v_nm_per_rad", "b_v_nm_s_per_rad", "protocol", "phase",
                "accepts_commands")
        return {k: self.latest[k] for k in keep}

    # -- internals --------------------------------------------------------------------------
    def _record_due(self) -> None:
        """Record, once each, the states whose first sample in the session has been seen."""
        sid, first = self.session_id, self._session_first_seq
        if sid is None or first is None or self._end_seq is None:
            return
        for i, st in enumerate(self.states):
            start = max(st.seq, first)
            if self._last_start is not None and start <= self._last_start:
                continue
            nxt = self.states[i + 1] if i + 1 < len(self.states) else None
            if nxt is not None and nxt.seq <= start:
                continue                  # superseded before the session's first sample
            if start >= self._end_seq:
                return                    # its sample has not come yet
            t = self.time_of(start)
            if t is None:                 # older than the clock keeps: the robot's time
                t = st.t_s if st.seq >= first else None
                if t is None:
                    continue
            control = (st.mode, st.kv_nm_per_rad, st.bv_nm_s_per_rad)
            self._phase(sid, st, start, t, control != self._last_control)
            self._last_start = start
            self._last_control = control

    def _check_kv(self, state: ControllerState | None) -> None:
        limit = self.kv_limit_nm_per_rad if self.session_id is not None else None
        over = (state is not None and limit is not None
                and state.kv_nm_per_rad > limit)
        if over and not self.kv_alert:
            self.kv_alert = True
            self._alert(ALERT_KV, "raised", state.seq, state.t_s, state.kv_nm_per_rad, limit,
                        "N m/rad", f"K_v {state.kv_nm_per_rad:g} N m/rad is above the "
                                   f"subject's limit of {limit:g} N m/rad")
        elif self.kv_alert and not over:
            self.kv_alert = False
            seq = state.seq if state else 0
            value = state.kv_nm_per_rad if state else float("nan")
            self._alert(ALERT_KV, "cleared", seq, state.t_s if state else float("nan"),
                        value, limit if limit is not None else float("nan"), "N m/rad",
                        "K_v back within the subject's limit" if limit is not None
                        else "no live session: no K_v limit")

    def _mode_alert(self, raised: bool, state: ControllerState | None,
                    old_mode: str | None = None) -> None:
        self.mode_alert = raised
        seq = state.seq if state else 0
        t_s = state.t_s if state else float("nan")
        mode = state.mode if state else ""
        text = (f"mode changed from {old_mode} to {mode} with no session recording"
                if raised else "a session is recording (or the robot is idle)")
        self._alert(ALERT_MODE, "raised" if raised else "cleared", seq, t_s, float("nan"),
                    float("nan"), "", text)


def for_pipeline(pipe) -> ControllerWatch:
    """The watch of a worker's :class:`server.live.frames.pipeline.RobotPipeline`: alerts go out on
    the robot's alert key (and into its live session's events), states to the store link."""
    from server.live import wire

    def alert(kind, state, seq, t_s, value, limit, unit, message) -> None:
        msg = wire.alert_message(pipe.robot_id, kind, state, seq, t_s, value, limit, unit,
                                 pipe.alerts.session_id, message)
        pipe.pub_alerts.put(msg)
        if pipe.session is not None:
            body = wire.decode_json(msg)
            pipe._event("alert", body["t_s"], body)

    def phase(session_id, state, start_seq, t_start_s, new_phase) -> None:
        link = pipe.worker.store_link
        if link is not None:
            link.controller_state(pipe.robot_id, session_id, state, start_seq, t_start_s,
                                  new_phase)

    return ControllerWatch(pipe.robot_id, alert=alert, phase=phase)
