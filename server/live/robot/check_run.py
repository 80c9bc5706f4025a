"""The daily robot check run on a streaming robot, on command, recorded by the API.

Why the API records it (and not the worker): the API already holds everything a check needs
at once - the user who asked (for the audit), the store (the robot's last check, which sets
the ramp, and where the new version goes), the command client, and a Zenoh identity that
reads the robot's samples and controller (server.live.transport.acl: ``api:*`` reads what the
workers read). The worker would need a new command path, a new store write and a way to report
back; the check is one robot's minute, not the 2 kHz pipeline. So :class:`CheckRun`, a
thread of the API process:

1. subscribes to ``talus/robots/{id}/samples`` and ``.../controller``;
2. sends ``{"v": 1, "protocol": "robot-check", "ramp_nm_per_s": m}`` (the slope from the
   robot's friction, :func:`estimation.sim.protocols.robot_check_ramp`); the answer's
   ``seq`` is the check's first sample;
3. keeps every sample from that seq on, and the controller's states (each names the
   protocol and the phase: ramp-up, ramp-down, sweep ...), until a state leaves the
   protocol (the robot goes back to the subject, idle) or the time runs out;
4. labels each sample with its phase by seq, runs
   :func:`estimation.identify.robot_check.robot_check` and stores a new version with
   source ``robot``.

A run fails, and stores nothing, when: the robot refuses or does not answer; it leaves the
protocol before the sweep's end (a stop mid-check); a sample is missing between the first
and the last (lost samples: seqs must be contiguous); the analysis refuses the data; or it
lasts longer than the protocol plus :data:`MARGIN_S`. ``status`` says which.
"""

from __future__ import annotations

import logging
import threading
import time
from typing import Any

import numpy as np

from server.live import wire
from server.live.robot import controller as wc

log = logging.getLogger("talus.robot-check")

#: Time allowed beyond the protocol's own duration (start-up, frames in flight), s.
MARGIN_S = 20.0
PROTOCOL = wc.ROBOT_CHECK


class CheckRun(threading.Thread):
    """One robot check on a streaming robot (module docstring). ``status`` is one of
    ``starting``, ``running``, ``done``, ``failed``; ``phase`` the robot's phase;
    ``check`` the stored version when done, ``error`` the reason when failed."""

    def __init__(self, session, client, store, robot_id: str, ramp_nm_per_s: float,
                 user=None, profile=None):
        super().__init__(daemon=True, name=f"talus-robot-check-{robot_id}")
        from estimation.identify.robot_check import default_robot_profile
        from estimation.sim.protocols import robot_check_protocol
        self.session, self.client, self.store = session, client, store
        self.robot_id = robot_id
        self.user = user
        self.ramp_nm_per_s = float(ramp_nm_per_s)
        self.profile = profile or default_robot_profile()
        self.duration_s = robot_check_protocol(self.ramp_nm_per_s).duration_s
        self.status = "starting"
        self.phase: str | None = None
        self.error: str | None = None
        self.check: dict[str, Any] | None = None
        self.started = time.time()
        self._lock = threading.Lock()
        self._frames: list[tuple[int, np.ndarray]] = []
        self._states: list[dict[str, Any]] = []
        self._ended = threading.Event()

    # --- subscriptions ----------------------------------------------------------------
    def _on_samples(self, sample) -> None:
        try:
            frame = wire.decode_samples(sample.payload.to_bytes())
        except wire.FrameError:
            return
        with self._lock:
            self._frames.append((int(frame.first_seq), frame.records.copy()))

    def _on_state(self, sample) -> None:
        try:
            fields = wc.parse_controller(sample.payload.to_bytes(), robot_id=self.robot_id)
        except wc.ControllerMessageError:
            return
        self._take_state(fields)

    def _take_state(self, fields: dict[str, Any]) -> None:
        with self._lock:
            self._states.append(fields)
            start = self._start_seq
        if start is not None and fields["seq"] >= start:
            if fields.get("protocol") == PROTOCOL:
                self.phase = fields.get("phase")
            else:       # (the same seq: a command replaced the check before its first sample)
                self._ended.set()

    # --- the run ----------------------------------------------------------------------
    _start_seq: int | None = None

    def progress(self) -> dict[str, Any]:
        elapsed = time.time() - self.started
        return {"robot_id": self.robot_id, "status": self.status, "phase": self.phase,
                "error": self.error, "check": self.check, "ramp_nm_per_s": self.ramp_nm_per_s,
                "duration_s": self.duration_s, "elapsed_s": round(elapsed, 1),
                "fraction": round(min(elapsed / self.duration_s, 1.0), 3)
                if self.status in ("starting", "running") else 1.0}

    def start_on_robot(self) -> tuple[bool, str]:
        """Subscribe, send the command; ``(True, "")`` once the robot took it (then
        :meth:`start` the thread), else ``(False, reason)``."""
        self._subs = [self.session.declare_subscriber(
            wire.key(wire.SAMPLES_KEY, self.robot_id), self._on_samples),
            self.session.declare_subscriber(
            wc.CONTROLLER_KEY.format(robot_id=self.robot_id), self._on_state)]
        cmd = wc.Command("protocol", protocol=PROTOCOL, ramp_nm_per_s=self.ramp_nm_per_s)
        outcome = self.client.command(self.robot_id, cmd.to_json())
        answer = outcome.answer or {}
        if outcome.status != "answered" or not answer.get("ok"):
            self._close()
            self.status = "failed"
            self.error = (answer.get("error") or f"robot {self.robot_id} did not take the "
                          f"command ({outcome.status})")
            return False, self.error
        self._start_seq = int(answer["seq"])
        self.status = "running"
        self._take_state({k: answer[k] for k in wc.STATE_FIELDS if k in answer})
        return True, ""

    def run(self) -> None:
        try:
            ended = self._ended.wait(self.duration_s + MARGIN_S)
            time.sleep(0.5)         # the last frames before the robot's change arrive
            self._close()
            if not ended:
                raise CheckFailed(f"the robot did not end the check within "
                                  f"{self.duration_s + MARGIN_S:.0f} s")
            result = self._analyse()
            result["robot"] = {"streamed": True, "ramp_nm_per_s": self.ramp_nm_per_s,
                               "first_seq": self._start_seq}
            self.check = self.store.add_robot_check(self.robot_id, result, "robot",
                                                    by=self.user)
            self.status = "done"
            log.info("robot %s: robot check version %d stored", self.robot_id,
                     self.check["version"])
        except Exception as exc:  # noqa: BLE001 - a failed run is reported, never half-stored
            self.status = "failed"
            self.error = str(exc)
            log.warning("robot %s: robot check failed: %s", self.robot_id, exc)

    def _close(self) -> None:
        for sub in getattr(self, "_subs", []):
            try:
                sub.undeclare()
            except Exception:  # noqa: BLE001 - closing anyway
                pass
        self._subs = []

    def _analyse(self) -> dict[str, Any]:
        from estimation.identify.robot_check import robot_check
        from estimation.model import SAMPLE_TIME_S
        from estimation.sim.protocols import robot_check_protocol
        with self._lock:
            frames = sorted(self._frames, key=lambda f: f[0])
            states = sorted((s for s in self._states if s["seq"] >= self._start_seq),
                            key=lambda s: s["seq"])
        end = next((s["seq"] for s in states if s.get("protocol") != PROTOCOL), None)
        phases = [(s["seq"], s["phase"]) for s in states if s.get("protocol") == PROTOCOL]
        if end is None or not phases:
            raise CheckFailed("no controller state ended the check")
        sweep = robot_check_protocol(self.ramp_nm_per_s).phases[-1]
        if phases[-1][1] != sweep.label or \
                (end - phases[-1][0]) * SAMPLE_TIME_S < sweep.duration_s - 1.0:
            raise CheckFailed(f"the robot left the check in its {phases[-1][1]!r} phase "
                              f"(stopped mid-check?): nothing stored")
        seqs, recs = [], []
        for seq, r in frames:
            s = seq + np.arange(len(r))
            keep = (s >= self._start_seq) & (s < end)
            seqs.append(s[keep])
            recs.append(r[keep])
        seq = np.concatenate(seqs) if seqs else np.empty(0, int)
        rec = np.concatenate(recs) if recs else np.empty(0, wire.SAMPLE_DTYPE)
        seq, idx = np.unique(seq, return_index=True)
        rec = rec[idx]
        want = end - self._start_seq
        if len(seq) != want:
            raise CheckFailed(f"lost samples: {want - len(seq)} of the check's {want} never "
                              f"arrived: nothing stored")
        starts = np.array([p[0] for p in phases])
        labels = np.array([p[1] for p in phases])
        phase = labels[np.searchsorted(starts, seq, side="right") - 1]
        return robot_check(rec["t_s"], rec["theta_rad"], rec["theta_dot_rad_s"],
                           rec["tau_robot_nm"], phase, self.profile,
                           self._last()).to_dict()

    def _last(self) -> dict[str, Any] | None:
        checks = self.store.list_robot_checks(self.robot_id)
        return checks[-1]["result"] if checks else None


class CheckFailed(RuntimeError):
    """A robot check run that cannot give a result (the message says why)."""
