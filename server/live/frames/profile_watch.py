"""The profile check while a session runs: does the robot still fit its profile?

The worker keeps, per robot and session, the samples where the ankle torque is known: the
load cell's, or the passive phases' (the controller's mode says which; the profile's
impedance gives ``-K theta`` there). Every :data:`CHECK_EVERY_S` of such samples it runs
:func:`estimation.profile_check.check` over the last :data:`WINDOW_S` of them. When the
findings change (a parameter named or cleared) the session gets a ``profile_check`` event
with the result (the first check's too, found or not: the session's record says it was
checked), the intervals are built from the profile widened by what it measured (or from the
session's profile again once the robot fits it), and the robot's status JSON carries
``profile_check`` (``ok``, the findings, one plain line for the therapist): the live page
and the overview tile show it.

The check runs on the worker's thread but only every ten seconds of data and over a bounded
window (a few tens of milliseconds); it never touches the estimate of the frame at hand.
"""

from __future__ import annotations

import logging
from typing import Any

import numpy as np

from estimation.profile import Profile
from estimation.profile_check import ProfileCheck, check, observed, widened, with_impedance

log = logging.getLogger("talus.worker")

#: Seconds of known-torque samples between two checks.
CHECK_EVERY_S = 10.0
#: The check looks at the last this many seconds of known-torque samples.
WINDOW_S = 240.0


class ProfileWatch:
    """The profile check of one robot's live session."""

    def __init__(self, robot_id: str, dt_s: float, event, widen=None, impedance=None,
                 retune=None):
        self.robot_id = robot_id
        self.dt_s = dt_s
        self._event = event
        #: ``widen(profile)``: the intervals from now on use this profile (the session's,
        #: widened by what the check measured, or the session's again once it fits)
        self._widen = widen
        #: ``impedance()``: the online tracker's values and standard errors (or None)
        self._impedance = impedance
        #: ``retune(profile)``: the estimator runs on the observed friction and gravity
        #: from now on (``--online-id-estimator``; None: the estimator keeps the profile)
        self._retune = retune
        #: whether a finding changed the intervals or the estimator in this session
        self._moved = False
        self.session_id: int | None = None
        self.profile: Profile | None = None
        self.result: ProfileCheck | None = None
        self._cap = int(round(WINDOW_S / dt_s))
        # a ring of the last WINDOW_S of known-torque samples (t, theta, theta_dot,
        # tau_robot, known), allocated when a session first gives one: a frame writes its
        # few columns in place, only the check every CHECK_EVERY_S reads the whole window
        self._ring: np.ndarray | None = None
        self._write = 0
        self._filled = 0
        self._since = 0

    def set_session(self, session_id: int | None, profile: Profile | None) -> None:
        """A new session (or profile) starts a new check."""
        if session_id == self.session_id and profile == self.profile:
            return
        self.session_id, self.profile = session_id, profile
        if self._moved and profile is not None:
            # what the last session's findings changed, back to this session's profile (the
            # estimator may be kept across sessions of the same profile)
            for back in (self._widen, self._retune):
                if back is not None:
                    try:
                        back(profile)
                    except Exception as exc:
                        log.warning("robot %s: profile not restored (%s)", self.robot_id, exc)
        self._moved = False
        self.result = None
        self._write = self._filled = self._since = 0

    def on_frame(self, t_s, theta, theta_dot, tau_robot, tau_ext, mode: str | None) -> None:
        """One frame of samples (``tau_ext``: the load cell's, NaN where none) under the
        controller's ``mode`` (None: unknown)."""
        if self.session_id is None or self.profile is None or len(t_s) == 0:
            return
        known = np.asarray(tau_ext, dtype=float)
        if mode == "passive":
            known = np.where(np.isfinite(known), known,
                             -self.profile.stiffness_nm_per_rad * np.asarray(theta))
        if not np.isfinite(known).any():
            return
        self._append((t_s, theta, theta_dot, tau_robot, known))
        self._since += int(np.isfinite(known).sum())
        if self._since * self.dt_s >= CHECK_EVERY_S:
            self._since = 0
            self._run()

    def _append(self, columns) -> None:
        if self._ring is None:
            self._ring = np.empty((5, self._cap))
        n = len(columns[0])
        if n > self._cap:
            columns, n = [np.asarray(c)[-self._cap:] for c in columns], self._cap
        i = self._write
        first = min(n, self._cap - i)                # up to the ring's end, then from 0
        for row, col in enumerate(columns):
            self._ring[row, i:i + first] = col[:first]
            self._ring[row, :n - first] = col[first:]
        self._write = (i + n) % self._cap
        self._filled = min(self._filled + n, self._cap)

    def window(self) -> np.ndarray:
        """The samples kept, oldest first (5 rows: t, theta, theta_dot, tau_robot, known)."""
        if self._ring is None or self._filled == 0:
            return np.empty((5, 0))
        if self._filled < self._cap:
            return self._ring[:, :self._filled]
        return np.concatenate([self._ring[:, self._write:], self._ring[:, :self._write]],
                              axis=1)

    def _run(self) -> None:
        b = self.window()
        try:
            result = check(self.profile, b[1], b[2], b[3], b[4], self.dt_s)
            if self._impedance is not None:
                result = with_impedance(result, self.profile, self._impedance())
        except Exception as exc:          # a check must never stop the worker
            log.warning("robot %s: profile check failed (%s)", self.robot_id, exc)
            return
        first = self.result is None
        before = _named(self.result)
        self.result = result
        if first or _named(result) != before:
            self._event("profile_check", float(b[0, -1]), {
                "ok": result.ok, "summary": result.summary(),
                "findings": [f.to_dict() for f in result.findings]})
            if self._widen is not None and (not result.ok or not first):
                self._moved = True
                try:
                    self._widen(widened(self.profile, result))
                except Exception as exc:      # the intervals keep what they had
                    log.warning("robot %s: intervals not widened (%s)", self.robot_id, exc)
            if self._retune is not None and (not result.ok or not first):
                self._moved = True
                try:
                    changed = self._retune(observed(self.profile, result))
                except Exception as exc:      # the estimator keeps what it had
                    log.warning("robot %s: estimator not retuned (%s)", self.robot_id, exc)
                else:
                    if changed:
                        self._event("estimator_retune", float(b[0, -1]),
                                    {"source": "profile_check", **changed})

    def status(self) -> dict[str, Any] | None:
        """The ``profile_check`` field of the robot's status JSON (None before the first)."""
        r = self.result
        if r is None:
            return None
        return {"ok": r.ok, "summary": r.summary(),
                "findings": [f.to_dict() for f in r.findings]}


def for_pipeline(pipe) -> ProfileWatch:
    """The watch of a worker's robot pipeline: findings widen the live intervals (the
    estimator's tracker and the split's), and with ``--online-id-estimator`` also move the
    estimator onto the observed friction and gravity."""
    dt_s = pipe.worker.dt_s
    retune = None
    if getattr(pipe.worker, "online_id_estimator", False):
        def retune(profile: Profile):
            est = pipe.estimator
            return est.retune_plant(profile) if est is not None else None
    return ProfileWatch(
        pipe.robot_id, dt_s, pipe._event,
        widen=lambda profile: use_interval_profile(
            (getattr(pipe.estimator, "intervals", None),
             getattr(pipe.intervals, "tracker", None)), profile, dt_s),
        impedance=lambda: pipe.online.status() if pipe.online is not None else None,
        retune=retune)


def use_interval_profile(trackers, profile: Profile, dt_s: float) -> None:
    """The interval trackers use ``profile`` from the next sample on (the profile check's
    widened one; the estimator keeps the session's). Their constants change in place, so the
    compiled frame paths see them, and keep the inertia and damping a retune set."""
    from estimation.intervals import P_B, P_I, interval_constants
    for tr in trackers:
        if tr is None:
            continue
        c = interval_constants(profile, dt_s)
        c[P_I], c[P_B] = tr.c[P_I], tr.c[P_B]
        tr.c[:] = c


def _named(result: ProfileCheck | None) -> frozenset:
    if result is None:
        return frozenset()
    return frozenset((f.parameter, f.direction) for f in result.findings)
