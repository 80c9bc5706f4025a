"""One robot's state in the worker, and the per-frame hot path (:meth:`RobotPipeline.handle`).

Per sample frame: decode it as a numpy structured view (:func:`server.live.wire.decode_samples`),
track its sequence (:mod:`server.live.frames.sequence`), run the estimator once over the frame's
columns, publish the estimate frames (kind 2 on ``estimates``, kind 6 with the 95 %
intervals, the held flag and the proven band on ``estimates2``, from
:func:`server.live.frames.intervals_adapter.interval_fields`), check the alert limits, hand both
to the store thread. The owning :class:`server.live.worker.Worker` gives the transport,
the estimator factory, the defaults and the rate-limited log; this module does not import it.
"""

from __future__ import annotations

import logging
import math
import struct
import time
from collections import Counter
from typing import Any

import numpy as np

from server.live import wire
from server.live.frames import frame_path as _frame_path
from server.live.frames import fused as _fused
from server.live.frames import online_id as _online_id
from server.live.frames import profile_watch
from server.live.frames.alerts import AlertChecker
from server.live.frames.controller_watch import for_pipeline as _controller_watch
from server.live.frames.intervals_adapter import IntervalSource
from server.live.frames.sequence import GAP, OVERLAP, RESTART, SequenceTracker
from server.live.store_link import LiveSession

log = logging.getLogger("talus.worker")

_F8 = struct.Struct("<d")
_SAMPLE_SIZE = wire.SAMPLE_DTYPE.itemsize

#: A robot's token gone, its session is interrupted this much later (at a tick): the frames
#: it sent just before its token went come through the samples channel, which the worker
#: may read after the liveliness message, and they are recorded first.
GONE_GRACE_S = 0.1

#: A new robot's first frames wait this long at most for its live-session lookup, so a
#: session started before the robot is recorded (and estimated as it says) from sample 0.
LOOKUP_HOLD_S = 1.0


class _Muted:
    """A publisher that drops what it is given (frames replayed by a handover)."""

    @staticmethod
    def put(_payload) -> None:
        pass


_MUTED = _Muted()


class RobotPipeline:
    """One robot's state in the worker: tracker, estimator, alerts, counters."""

    def __init__(self, robot_id: str, worker):
        self.robot_id = robot_id
        self.worker = worker
        t = worker.transport
        self.pub_estimates = t.publisher(wire.key(wire.ESTIMATES_KEY, robot_id))
        self.pub_estimates2 = t.publisher(wire.key(wire.ESTIMATES2_KEY, robot_id))
        self.pub_alerts = t.publisher(wire.key(wire.ALERTS_KEY, robot_id), priority="high")
        self.pub_status = t.publisher(wire.key(wire.STATUS_KEY, robot_id), priority="low")
        self.tracker = SequenceTracker()
        self.alerts = AlertChecker(robot_id)
        self.controller = _controller_watch(self)     # controller state, phases
        self.online = _online_id.for_pipeline(self)   # tracked K, B, or None
        # does the robot still fit the session's profile? (friction, gravity)
        self.profile_watch = profile_watch.for_pipeline(self)
        self.session: LiveSession | None = None
        self.record_offset_s = 0.0
        self.estimator = None
        self.estimator_name = ""
        self.stiffness_nm_per_rad = 0.0
        self.intervals: IntervalSource | None = None
        #: The interval recalibrated online against the load cell (``--conformal``).
        self.recal = None
        #: The compiled per-frame path for the estimator (frames/frame_path.py), or None.
        self.fast: _frame_path.FramePath | None = None
        #: Whether an in-order frame may take the fused step (:meth:`_one_call`): nothing
        #: configured changes the estimator or the split between two frames.
        self._plain = False
        #: Frames that took the fused step (server/live/frames/fused.py).
        self.one_call_frames = 0
        self._config: tuple | None = None
        self.configure(None)
        self.samples = 0
        self.frames = 0
        self.rejected: Counter = Counter()
        self.errors = 0
        self.alive = False
        self.state = "waiting"       # waiting | streaming | stalled | gone
        self.last_rx = time.monotonic()
        self.last_t_s: float | None = None
        self._rate_samples = 0
        self._rate_time = time.monotonic()
        self.samples_per_s = 0.0
        self._held: list[tuple[bytes, float]] | None = None
        self._outage: tuple[float, float] | None = None   # (last rx, back): see _note_outage
        self._hold_until = 0.0
        self._gone_due: float | None = None   # when the store hears that the token went
        self.handover = None         # server.live.failover.membership.Handover while taking over

    def hold_until_looked_up(self, now: float) -> None:
        """Buffer frames until the store has said whether this robot has a live session."""
        self._held = []
        self._hold_until = now + LOOKUP_HOLD_S

    def release(self) -> None:
        """Process the frames held while the session lookup was under way, in order."""
        held, self._held = self._held, None
        for payload, t_rx in held or ():
            self.handle(payload, t_rx)

    # -- configuration ---------------------------------------------------------------------
    def configure(self, session: LiveSession | None) -> None:
        """Pick the estimator and profile of ``session`` (or the worker's defaults)."""
        w = self.worker
        if (session.id if session else None) != (self.session.id if self.session else None):
            self.record_offset_s = 0.0
        self.session = session
        name = session.estimator if session else w.estimator_name
        params = session.params if session else w.params
        profile = (session.profile if session and session.profile else w.profile)
        self.alerts.session_id = session.id if session else None
        self.alerts.set_active_limit(session.active_torque_limit_nm if session else None)
        self.controller.set_session(session.id if session else None,
                                    session.kv_limit_nm_per_rad if session else None)
        if self.online is not None:
            self.online.set_session(session.id if session else None, profile)
        self.profile_watch.set_session(session.id if session else None, profile)
        config = (name, tuple(sorted(params.items())), profile)
        if config == self._config:
            return
        try:
            est = w.estimator_factory(name, profile, params)
        except Exception as exc:
            log.error("robot %s: cannot make estimator %r (%s); keeping %r", self.robot_id,
                      name, exc, self.estimator_name)
            if self.estimator is not None:
                return
            name, profile = w.estimator_name, w.profile
            est = w.estimator_factory(name, profile, w.params)
        self.estimator, self.estimator_name, self._config = est, name, config
        self.stiffness_nm_per_rad = profile.stiffness_nm_per_rad
        self.intervals = IntervalSource(profile, w.dt_s)
        self.fast = _frame_path.for_estimator(est)
        if getattr(w, "conformal", False):
            from estimation.conformal import ConformalRecalibrator
            self.recal = ConformalRecalibrator(w.dt_s)
        self._plain = (self.recal is None and not getattr(w, "online_id_split", False)
                       and not getattr(w, "online_id_estimator", False))

    # -- the hot path ------------------------------------------------------------------------
    def handle(self, payload: bytes, now: float, publish: bool = True,
               record: bool = True, scanned=None) -> None:
        """One sample frame. A handover (server/live/failover/membership.py) replays frames with
        ``publish=False`` (another worker may have published them) and warms the
        estimator with ``record=False`` too. ``scanned``: ``(path, path.scan(payload))``
        when the intake already scanned a joined frame (used while ``path`` is ours)."""
        fast = self.fast
        if (fast is not None and fast.fused is not None and scanned is None and publish
                and record and self._plain and self._one_call(fast, payload, now)):
            return
        if self._held is not None:
            if now < self._hold_until:
                self._held.append((payload, now))
                return
            self.release()
        w = self.worker
        # a well-formed kind-1 frame takes the compiled path (server/live/frames/frame_path.py)
        if fast is None:
            scanned = None
        elif scanned is not None and scanned[0] is fast:
            scanned = scanned[1]
        else:
            scanned = fast.scan(payload)
        if scanned is not None:
            frame_seq, count, cols = scanned
            all_records = np.frombuffer(payload, wire.SAMPLE_DTYPE, count, wire.HEADER_SIZE)
        else:
            try:
                frame = wire.decode_samples(payload, w.geometry)
            except wire.FrameError as exc:
                self.rejected[exc.reason] += 1
                w.rejected_total += 1
                w.rlog.warning((self.robot_id, exc.reason), "robot %s: frame rejected: %s",
                               self.robot_id, exc)
                return
            frame_seq, all_records = frame.first_seq, frame.records
            count = len(all_records)
        self.last_rx = now
        if self.state != "streaming" and (self.alive or self.state != "gone"):
            self._set_state("streaming", now)
        verdict = self.tracker.accept(frame_seq, count)
        if not verdict.process:
            return
        records = all_records[verdict.skip:] if verdict.skip else all_records
        first_seq = frame_seq + verdict.skip
        t_s = records["t_s"]
        if self._outage is not None:
            self._note_outage(verdict, first_seq, float(t_s[0]))
        if verdict.kind == RESTART:
            self.estimator.reset()
            self.intervals.reset()
            if self.recal is not None:
                self.recal.reset()
            if self.last_t_s is not None and self.session is not None:
                # Keep the session's time axis increasing across a publisher restart.
                self.record_offset_s = self.last_t_s + self.record_offset_s \
                    + w.dt_s - float(t_s[0])
            self._event("restart", float(t_s[0]) + self.record_offset_s,
                        {"seq": first_seq, "record_time_offset_s": self.record_offset_s})
        if self.online is not None and verdict.kind in (RESTART, GAP):
            self.online.on_break()
        if verdict.kind == GAP:
            self._event("gap", float(t_s[0]), {"first_missing_seq": verdict.first_missing,
                                                "missing": verdict.missing})
        elif verdict.kind == OVERLAP:
            w.rlog.warning((self.robot_id, "overlap"), "robot %s: overlapping frame at seq %d",
                           self.robot_id, frame_seq)
        if self.online is not None and getattr(w, "online_id_split", False):
            tracked = self.online.split_stiffness()   # K of the frames before (causal)
            if tracked is not None:
                (self.intervals.stiffness_nm_per_rad,
                 self.intervals.stiffness_se_nm_per_rad) = tracked
        if self.online is not None and getattr(w, "online_id_estimator", False):
            # the tracked I and B from this frame on (estimator and compiled path alike)
            self.online.retune_estimator(self.estimator, self.intervals,
                                         float(t_s[0]) + self.record_offset_s)
        done = None
        if scanned is not None and self.recal is None:
            done = self._fast_frames(cols, verdict.skip, first_seq)
            if done is None:
                return
        if done:
            payload_v1, payload_v2, iv, stats = done
            # the signals only where alerts walk the frame or identification reads it
            walk = publish and not self.alerts.quiet(stats)
            theta = tau_robot = None
            if walk or self.online is not None:
                theta, tau_robot = records["theta_rad"], records["tau_robot_nm"]
        else:
            walk = publish
            theta, tau_robot, payload_v1, payload_v2, iv = self._frames(
                records, first_seq, t_s)
            if iv is None:
                return
        (self.pub_estimates if publish else _MUTED).put(payload_v1)
        (self.pub_estimates2 if publish else _MUTED).put(payload_v2)
        alerts = () if not walk else self.alerts.check(
            first_seq, t_s, theta, tau_robot, iv["tau_active_nm"], iv["tau_active_lo_nm"],
            iv["tau_active_hi_nm"])
        self._after(records, first_seq, t_s, theta, tau_robot, iv, alerts, record)

    def _one_call(self, fast, payload: bytes, now: float) -> bool:
        """The common frame in one compiled call (server/live/frames/fused.py): well formed, next in
        seq, the robot streaming, nothing held or pending. What :meth:`handle` does with it,
        in the same order, with the same bytes out; False (nothing done) for any other frame,
        or one the fused step hands back (a non-finite value), for the full path."""
        if self._held is not None or self._outage is not None or self.state != "streaming":
            return False
        head = _frame_path._header(payload)
        tracker = self.tracker
        if head is None or head[0] != tracker.expected or tracker._restart_hint:
            return False
        first_seq, count = head
        iv = self.intervals
        alerts = self.alerts
        rc, v1, v2 = fast.step(payload, first_seq, count, iv.stiffness_nm_per_rad,
                               iv.stiffness_se_nm_per_rad, alerts.bounds)
        if rc > _fused.WALK:
            return False
        tracker.expected = first_seq + count         # SequenceTracker.accept: in order
        self.one_call_frames += 1
        self.last_rx = now
        self.pub_estimates.put(v1)
        self.pub_estimates2.put(v2)
        online = self.online
        if rc == _fused.QUIET and self.session is None and (
                online is None or online.idle(self.controller.state_at(first_seq))):
            # no alert, nothing recorded or learnt: :meth:`_after` without the columns
            t_last = _F8.unpack_from(payload, len(payload) - _SAMPLE_SIZE)[0]   # its t_s
            self.samples += count
            self.frames += 1
            self._rate_samples += count
            self.last_t_s = t_last
            self.controller.on_unrecorded_frame(first_seq, count)
            if online is not None:
                online.on_idle_frame(t_last + self.record_offset_s)
            return True
        records = np.frombuffer(payload, wire.SAMPLE_DTYPE, count, wire.HEADER_SIZE)
        estimates = np.frombuffer(v2, wire.ESTIMATE_V3_DTYPE, offset=wire.HEADER_SIZE)
        estimates.flags.writeable = False
        t_s = records["t_s"]
        theta = tau_robot = None
        if rc == _fused.WALK or self.online is not None:
            theta, tau_robot = records["theta_rad"], records["tau_robot_nm"]
        messages = () if rc == _fused.QUIET else alerts.check(
            first_seq, t_s, theta, tau_robot, estimates["tau_active_nm"],
            estimates["tau_active_lo_nm"], estimates["tau_active_hi_nm"])
        self._after(records, first_seq, t_s, theta, tau_robot, estimates, messages, True)
        return True

    def _fast_frames(self, cols, skip: int, first_seq: int):
        """The compiled path's payloads, or False if it failed (the readable path goes on
        with the frame, and with the next ones), or None if the estimator refused it."""
        try:
            done = self.fast.frames(cols, skip, first_seq,
                                    self.intervals.stiffness_nm_per_rad,
                                    self.intervals.stiffness_se_nm_per_rad)
        except Exception as exc:   # noqa: BLE001 - e.g. a kernel changed its signature
            log.warning("robot %s: compiled frame path failed (%r): the readable path "
                        "from now on", self.robot_id, exc)
            self.fast = None
            return False
        if done is None:
            self.errors += 1
            self.worker.rlog.warning((self.robot_id, "estimator"), "robot %s: estimator "
                                     "refused a frame", self.robot_id)
        return done

    def _frames(self, records, first_seq: int, t_s):
        """The readable path: ``(theta, tau_robot, kind-2, kind-6, kind-6 records)``;
        the last is None if the estimator failed."""
        w = self.worker
        # Contiguous copies of the estimator's inputs, by name from the structured view.
        theta = records["theta_rad"].copy()
        theta_dot = records["theta_dot_rad_s"].copy()
        tau_robot = records["tau_robot_nm"].copy()
        try:
            out = self.estimator.process(theta, theta_dot, tau_robot)
        except Exception as exc:
            self.errors += 1
            w.rlog.warning((self.robot_id, "estimator"), "robot %s: estimator failed: %r",
                           self.robot_id, exc)
            return theta, tau_robot, None, None, None
        if self.recal is not None and out.tau_ankle_lo_nm is not None:
            # with a load cell (tau_ext_nm; NaN without one: nothing learnt), the interval
            # recalibrated online, only widened while held (estimation/conformal.py); the
            # proven band stays the tracker's, widened where the interval outgrew it
            try:
                r = self.recal.process(out.tau_ankle_nm, out.tau_ankle_lo_nm,
                                       out.tau_ankle_hi_nm, out.held, records["tau_ext_nm"])
                out.tau_ankle_lo_nm, out.tau_ankle_hi_nm = r.tau_ankle_lo_nm, r.tau_ankle_hi_nm
            except Exception as exc:   # noqa: BLE001 - an addition: never block estimates
                w.rlog.warning((self.robot_id, "conformal"), "robot %s: recalibration "
                               "failed: %r", self.robot_id, exc)
        # kind 2 as before: the estimator's own point; kind 6: the point in its interval
        payload_v1, payload_v2, iv = self.intervals.frames(first_seq, t_s, out, theta,
                                                            theta_dot, tau_robot)
        return theta, tau_robot, payload_v1, payload_v2, iv

    def _after(self, records, first_seq: int, t_s, theta, tau_robot, iv, alerts,
               record: bool) -> None:
        """Alerts, counters, the store, the controller and identification, per frame."""
        w = self.worker
        for msg in alerts:
            self.pub_alerts.put(msg)
            if self.session is not None:
                body = wire.decode_json(msg)
                self._event("alert", body["t_s"], body)
        n = len(records)
        self.samples += n
        self.frames += 1
        self._rate_samples += n
        self.last_t_s = float(t_s[-1])
        if record and self.session is not None and w.store_link is not None:
            estimates = iv
            if self.record_offset_s:
                records = records.copy()
                records["t_s"] += self.record_offset_s
            w.store_link.record(self.robot_id, self.session.id, records, estimates, first_seq)
        self.controller.on_frame(first_seq, t_s, self.record_offset_s)
        watching = self.profile_watch.session_id is not None
        if self.online is None and not watching:
            return
        state = self.controller.state_at(first_seq)
        if self.online is not None:
            self.online.on_frame(t_s + self.record_offset_s, theta, tau_robot, state)
        if watching:
            self.profile_watch.on_frame(t_s + self.record_offset_s, theta,
                                        records["theta_dot_rad_s"], tau_robot,
                                        records["tau_ext_nm"],
                                        state.mode if state is not None else None)

    def _note_outage(self, verdict, first_seq: int, t_s: float) -> None:
        """The first frame after the robot's token came back: unless the publisher restarted,
        the robot was cut off (a router outage), and the session gets an ``outage`` event
        saying how long and how many samples are missing (0 once recovery delivered them,
        in order: :mod:`server.live.transport.reliable`)."""
        last_rx, back = self._outage
        self._outage = None
        if verdict.kind == RESTART:
            return
        self._event("outage", t_s, {"silent_s": round(back - last_rx, 3), "first_seq": first_seq,
                                    "missing": verdict.missing if verdict.kind == GAP else 0})

    # -- state, status ----------------------------------------------------------------------
    def _event(self, kind: str, t_s: float | None, payload: dict) -> None:
        if self.session is not None and self.worker.store_link is not None:
            self.worker.store_link.event(self.robot_id, kind, t_s, payload)

    def _set_state(self, state: str, now: float) -> None:
        old, self.state = self.state, state
        if old == state:
            return
        if state == "stalled":
            silent = now - self.last_rx
            log.warning("robot %s: no samples for %.0f ms: stalled", self.robot_id,
                        silent * 1e3)
            self.pub_alerts.put(wire.alert_message(
                self.robot_id, "stalled", "raised", self.tracker.expected or 0,
                self.last_t_s if self.last_t_s is not None else math.nan, silent,
                self.worker.stall_s, "s", self.alerts.session_id,
                f"no samples for {silent * 1e3:.0f} ms"))
            self._event("stalled", self.last_t_s, {"silent_s": silent})
        elif old == "stalled" and state == "streaming":
            self.pub_alerts.put(wire.alert_message(
                self.robot_id, "stalled", "cleared", self.tracker.expected or 0,
                self.last_t_s if self.last_t_s is not None else math.nan, now - self.last_rx,
                self.worker.stall_s, "s", self.alerts.session_id, "samples again"))
            self._event("stall_ended", self.last_t_s, {})
        self.publish_status(now)

    def tick(self, now: float) -> None:
        if self._gone_due is not None and now >= self._gone_due:
            self.flush_gone()
        if self._held is not None and now >= self._hold_until:
            self.release()   # the store is slow to answer: go on with the defaults
        if self.state == "streaming" and now - self.last_rx > self.worker.stall_s:
            self._set_state("stalled", now)

    def set_alive(self, alive: bool, now: float) -> None:
        if alive == self.alive:
            return
        self.alive = alive
        w = self.worker
        if not alive:
            log.warning("robot %s: liveliness token gone", self.robot_id)
            if w.store_link is not None:
                self._gone_due = now + GONE_GRACE_S      # its last frames may still come
            self._set_state("gone", now)
        else:
            log.info("robot %s: alive", self.robot_id)
            self._gone_due = None    # back within the grace: nothing to interrupt
            if self.state == "gone":
                self.tracker.expect_restart()
                self._outage = (self.last_rx, now)
            if w.store_link is not None:
                w.store_link.robot_back(self.robot_id)
            if self.state == "gone":
                self._set_state("waiting", now)
            else:
                self.publish_status(now)

    def flush_gone(self) -> None:
        """Tell the store now that the robot's token went, if it has not been told yet (the
        session is interrupted after the frames read meanwhile)."""
        if self._gone_due is None:
            return
        self._gone_due = None
        if self.worker.store_link is not None:
            self.worker.store_link.robot_gone(self.robot_id, self.last_t_s, "robot gone")

    def status(self, now: float) -> dict[str, Any]:
        elapsed = now - self._rate_time
        if elapsed >= 0.5:
            self.samples_per_s = self._rate_samples / elapsed
            self._rate_samples = 0
            self._rate_time = now
        return {"state": self.state, "alive": self.alive,
                "samples_per_s": round(self.samples_per_s, 1), "samples": self.samples,
                "frames": self.frames, **self.tracker.counters(),
                "rejected": dict(self.rejected), "estimator_errors": self.errors,
                "estimator": self.estimator_name,
                "session_id": self.session.id if self.session else None,
                "recording": self.session is not None and self.worker.store_link is not None,
                "alerts_active": self.alerts.active_kinds(),
                "controller": self.controller.status(),
                "identification": self.online.status() if self.online is not None else None,
                "profile_check": self.profile_watch.status(),
                "queue_depth": self.worker.queue_depth(), "worker_id": self.worker.worker_id,
                "wall_time": round(time.time(), 3)}

    def publish_status(self, now: float) -> None:
        self.pub_status.put(wire.status_message(self.robot_id, **self.status(now)))
