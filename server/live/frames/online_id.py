"""Online impedance tracking in the worker: one tracker per robot, once per frame.

The numerics are :class:`estimation.identify.SessionTracker` (recursive least squares with
forgetting on the friction-aware equation, learning only in passive phases). This module
gives it a robot's frames and controller state and says what it found:

- **Status.** :meth:`OnlineIdentification.status` is the ``identification`` field of the
  robot's status JSON (``talus/robots/{id}/status``, once a second; docs/protocol.md):
  tracked ``K``, ``B`` (and ``I``) with standard errors, the phase, whether it is learning
  now, the rows used and whether the fit would be accepted.
- **Storage.** While a session is live, an ``identification`` event holds the current
  phase's record (``phase``, ``mode``, ``t_start_s``, ``t_end_s``, ``rows_used``,
  ``values``, ``uncertainties``) plus ``accepted`` (the estimate if it is precise enough to
  become a profile version, :meth:`SessionTracker.accepted`) and ``passive_phases``. It is
  written when a phase ends and every :data:`EVENT_PERIOD_S` of session time within a
  phase, so the last event of a phase label is that phase's record (times in session
  time; the worker learns of a session's end after the store, so the last few seconds of
  a session's last phase may be missing from its record). The accept route
  (``POST /sessions/{id}/identification/accept``) reads the last accepted one.

A phase is a run of one controller control (mode, K_v, B_v), as the store's phases
(:mod:`server.live.frames.controller_watch`); its label is ``"{n} {mode}"`` with ``n`` counted
from 1 in the session. The tracker learns in ``passive`` mode only, and is fed nothing in the
other modes
(its estimate is held; no event is stored for those phases); without any controller
state it learns nothing (its mode is unknown). The prior is the session's profile
(:func:`~estimation.identify.profile_prior`), or the case-study ankle scaled to 68 kg with
the profile's inertia when the profile holds no subject impedance
(:func:`~estimation.identify.body_mass_prior`).

Frames are gathered for :data:`BATCH_SAMPLES` and fed as one update (the status is at
most 0.5 s behind; phases are cut where the controller changes); the first batch of a
robot is shorter by a per-robot amount, so that robots started together update in
different frames (one update costs 1-5 ms). After a gap or a
publisher restart the next :data:`HOLD_SAMPLES` samples are fed with
learning off, so the rows across the break (in the tracker's filter window) stay out of
the fit.

Options (off by default, docs/identification.md): ``track_active``
(``--online-id-active``) feeds the active phases too, to the active-phase stiffness filter
(:mod:`estimation.identify.active`; the passive fit still learns from passive phases only,
and active phases get their events, with the filter's ``active`` record);
:meth:`OnlineIdentification.split_stiffness` is the K and band that
``--online-id-split`` puts into the robot's passive/active split. ``retune_estimator``
(``--online-id-estimator``): :meth:`OnlineIdentification.retune_estimator` hands the
tracked I and B to the robot's estimator (:meth:`estimation.base.Estimator.retune`, the
state kept; the compiled frame path reads the same constants) when the fit is confident
(:func:`estimation.identify.tracked_estimator.retune_values`), and stores an
``estimator_retune`` event (``t_s``, old and new values, their standard errors, the
phase). Without it the estimator keeps using the stored profile.
"""

from __future__ import annotations

import logging
import zlib
from collections.abc import Callable
from typing import Any

import numpy as np

from estimation.identify import SessionTracker, body_mass_prior, profile_prior
from estimation.identify.tracked_estimator import retune_from
from estimation.profile import Profile

log = logging.getLogger("talus.worker")

#: Session time between two ``identification`` events of one phase, s.
EVENT_PERIOD_S = 10.0
#: Samples gathered before one tracker update (0.5 s at 2 kHz): one vectorised update
#: per batch costs ~1 % of a core per robot; one per 20 samples (the tracker's own
#: batching) cost 11-49 % (measured with 40 and 1 samples per frame).
BATCH_SAMPLES = 1000
#: Samples fed with learning off after a gap or restart (the tracker's window, 2 x 30 ms).
HOLD_SAMPLES = 120
#: Body mass of the default prior when the profile has no subject impedance, kg.
DEFAULT_BODY_MASS_KG = 68.0
LEARN_MODES = ("passive",)


def prior_for(profile: Profile):
    """The tracker's prior for ``profile`` (module docstring)."""
    if profile.stiffness_nm_per_rad > 0 and profile.damping_nm_s_per_rad > 0:
        return profile_prior(profile)
    return body_mass_prior(DEFAULT_BODY_MASS_KG, inertia_kg_m2=profile.inertia_kg_m2 or None)


class OnlineIdentification:
    """One robot's tracker in the worker (module docstring).

    ``event(kind, t_s, payload)`` stores an event in the robot's live session.
    """

    def __init__(self, robot_id: str, *, dt_s: float,
                 event: Callable[[str, float | None, dict], None] | None = None,
                 track_active: bool = False, retune_estimator: bool = False):
        self.robot_id = robot_id
        #: Retune the robot's estimator from the fit (``talus worker --online-id-estimator``).
        self.retune_estimator_on = bool(retune_estimator)
        self.retunes = 0
        self._checked = None            # the estimate last checked for a retune
        #: Also track K through active phases (``talus worker --online-id-active``).
        self.track_active = bool(track_active)
        self.dt_s = float(dt_s)
        self._event = event or (lambda *a: None)
        self.session_id: int | None = None
        self.profile: Profile | None = None
        self.st: SessionTracker | None = None
        self.errors = 0
        self._control: tuple | None = None
        self._n_phase = 0
        self.phase = ""
        self.mode: str | None = None
        self._hold = 0
        self._next_event_t: float | None = None
        self._last_t: float | None = None
        self._phase_t0: float | None = None
        self._buf: list[tuple[np.ndarray, np.ndarray, bool]] = []
        self._buffered = 0
        #: The first batch is cut short by a per-robot amount (a multiple of 40 samples) so
        #: that robots that started together do not all update in the same frame.
        self._first_batch = 40 * (zlib.crc32(robot_id.encode()) % (BATCH_SAMPLES // 40)) + 40
        self._batch = self._first_batch

    # -- inputs -----------------------------------------------------------------------------
    def set_session(self, session_id: int | None, profile: Profile) -> None:
        """The robot's live session (None: none) and the profile it estimates with. A new
        session or profile starts a new tracker from that profile's prior."""
        if session_id == self.session_id and profile == self.profile and self.st is not None:
            return
        self.session_id, self.profile = session_id, profile
        grav = profile.gravity if profile.gravity.mass_kg > 0 else None
        try:
            self.st = SessionTracker(profile.friction, prior_for(profile), dt_s=self.dt_s,
                                     gravity=grav, track_active=self.track_active)
        except Exception as exc:              # a profile the tracker cannot use
            log.warning("robot %s: no online identification (%s)", self.robot_id, exc)
            self.st = None
        self._control, self._n_phase, self.phase = None, 0, ""
        self._checked, self._restore = None, profile    # the estimator starts from it again
        self._buf, self._buffered, self._batch = [], 0, self._first_batch
        self._next_event_t = None

    def on_break(self) -> None:
        """A gap or publisher restart: the next samples do not learn (module docstring)."""
        self._hold = HOLD_SAMPLES

    def idle(self, state: Any | None) -> bool:
        """Whether a frame under ``state`` would feed nothing and change no phase (then
        :meth:`on_idle_frame` does all that :meth:`on_frame` would do, without its columns)."""
        if self.st is None:
            return True
        control = ((state.mode, state.kv_nm_per_rad, state.bv_nm_s_per_rad)
                   if state is not None else None)
        if control != self._control:
            return False
        mode = state.mode if state is not None else None
        return mode not in LEARN_MODES and not (self.track_active and mode is not None)

    def on_idle_frame(self, t_last_s: float) -> None:
        """A frame :meth:`idle` said feeds nothing, its last sample at session time
        ``t_last_s``: as :meth:`on_frame` (nothing learnt, the window held)."""
        if self.st is None:
            return
        self._last_t = float(t_last_s)
        self._hold = HOLD_SAMPLES

    def on_frame(self, t_s: np.ndarray, theta_rad: np.ndarray, tau_robot_nm: np.ndarray,
                 state: Any | None) -> None:
        """One frame (session time ``t_s``) under controller ``state`` (None: unknown)."""
        st = self.st
        if st is None or len(t_s) == 0:
            return
        mode = state.mode if state is not None else None
        control = ((state.mode, state.kv_nm_per_rad, state.bv_nm_s_per_rad)
                   if state is not None else None)
        if control != self._control:
            self._flush()                           # the last samples of the phase before
            if self._control is not None and self.session_id is not None:
                self._store()                       # the phase that just ended
            self._control = control
            self._n_phase += 1
            self.phase = f"{self._n_phase} {mode or 'unknown'}"
            self.mode = mode
            self._next_event_t = float(t_s[0]) + EVENT_PERIOD_S
            self._phase_t0 = float(t_s[0])
        learn = mode in LEARN_MODES
        self._last_t = float(t_s[-1])
        if not learn and not (self.track_active and mode is not None):
            # Nothing is learnt outside passive phases: the tracker is not fed at all (its
            # filters would run for nothing), and its window must not span the skipped
            # samples when learning resumes.
            self._hold = HOLD_SAMPLES
            return
        theta = np.asarray(theta_rad, dtype=float)
        tau = np.asarray(tau_robot_nm, dtype=float)
        if self._hold > 0:
            k = min(self._hold, len(theta))
            self._hold -= k
            self._buf.append((theta[:k], tau[:k], False))
            if k < len(theta):
                self._buf.append((theta[k:], tau[k:], learn))
        else:
            self._buf.append((theta, tau, learn))
        self._buffered += len(theta)
        if self._buffered >= self._batch:
            self._batch = BATCH_SAMPLES
            self._flush()
            if (self.session_id is not None and self._next_event_t is not None
                    and self._last_t >= self._next_event_t):
                self._next_event_t = self._last_t + EVENT_PERIOD_S
                self._store()

    def _flush(self) -> None:
        """Feed the buffered samples to the tracker, one update per run of one learn flag."""
        buf, self._buf, self._buffered = self._buf, [], 0
        st = self.st
        if st is None or not buf:
            return
        i = 0
        try:
            while i < len(buf):
                j = i
                while j + 1 < len(buf) and buf[j + 1][2] == buf[i][2]:
                    j += 1
                part = buf[i:j + 1]
                st.update(np.concatenate([b[0] for b in part]),
                          np.concatenate([b[1] for b in part]), phase=self.phase,
                          passive=buf[i][2])
                i = j + 1
        except Exception as exc:                    # never stop the hot path
            self.errors += 1
            if self.errors == 1:
                log.warning("robot %s: online identification failed: %r", self.robot_id, exc)

    # -- outputs ----------------------------------------------------------------------------
    def record(self) -> dict[str, Any] | None:
        """The current phase's record with ``accepted`` and ``passive_phases`` (the event's
        payload), or None before any frame."""
        st = self.st
        if st is None or not self.phase:
            return None
        recs = [r for r in st.phase_records() if r["phase"] == self.phase]
        if not recs:
            return None
        acc = st.accepted()
        return {**recs[0], "t_start_s": self._phase_t0, "t_end_s": self._last_t,
                "mode": self.mode, "passive": self.mode in LEARN_MODES,
                "session_rows_used": st.tracker.rows_used,
                "prior": st.tracker.prior.source,
                "accepted": None if acc is None else acc.to_dict(),
                "passive_phases": list(st.passive_phases)}

    def _store(self) -> None:
        rec = self.record()
        if rec is not None:
            self._event("identification", rec.get("t_end_s", self._last_t), rec)

    def retune_estimator(self, est, intervals, t_s: float) -> dict[str, Any] | None:
        """Retune ``est`` (and ``intervals``' own tracker, if any) from the fit when it is
        confident and says something new (module docstring); the change, stored as an
        ``estimator_retune`` event, or None. Checks each new estimate once (cheap per frame)."""
        st = self.st
        if not hasattr(est, "retune"):
            return None
        restore, self._restore = self._restore, None
        restored = None
        if restore is not None and getattr(est, "tuned", None):
            # a new session or tracker: the estimator back to its profile's I and B
            restored = self._apply(est, intervals, est.retune(
                inertia_kg_m2=restore.inertia_kg_m2,
                damping_nm_s_per_rad=restore.damping_nm_s_per_rad), t_s, "new session")
        if st is None or st.last is self._checked:
            return restored
        self._checked = st.last
        try:
            change = retune_from(est, st.last, st.tracker.rows_used * self.dt_s, t_s)
        except Exception as exc:                    # never stop the hot path
            self.errors += 1
            log.warning("robot %s: estimator retune failed: %r", self.robot_id, exc)
            return restored
        return self._apply(est, intervals, change, t_s, "tracked") or restored

    def _apply(self, est, intervals, change: dict[str, Any] | None, t_s: float,
               reason: str) -> dict[str, Any] | None:
        if change is None:
            return None
        change = {"t_s": float(t_s), **change, "reason": reason}
        try:
            tracker = getattr(intervals, "tracker", None)
            if tracker is not None:
                tracker.retune(change["new_inertia_kg_m2"], change["new_damping_nm_s_per_rad"])
        except Exception as exc:                    # never stop the hot path
            self.errors += 1
            log.warning("robot %s: estimator retune failed: %r", self.robot_id, exc)
            return None
        self.retunes += 1
        change["phase"] = self.phase
        log.info("robot %s: estimator retuned: B %.4g -> %.4g N m s/rad, I %.4g -> %.4g "
                 "kg m^2", self.robot_id, change["old_damping_nm_s_per_rad"],
                 change["new_damping_nm_s_per_rad"], change["old_inertia_kg_m2"],
                 change["new_inertia_kg_m2"])
        self._event("estimator_retune", t_s, change)
        return change

    def split_stiffness(self) -> tuple[float, float] | None:
        """``(K, se_K)`` for the passive/active split (``--online-id-split``): the active
        filter's in an active phase it tracks, else the passive fit's; None: no tracker."""
        if self.st is None:
            return None
        k, se, _ = self.st.stiffness()
        return k, se

    def status(self) -> dict[str, Any] | None:
        """The ``identification`` field of the robot's status JSON (docs/protocol.md)."""
        st = self.st
        if st is None:
            return None
        est = st.last
        v, se = est.values(), est.uncertainties()
        return {"stiffness_nm_per_rad": v["stiffness_nm_per_rad"],
                "stiffness_se_nm_per_rad": se["stiffness_nm_per_rad"],
                "damping_nm_s_per_rad": v["damping_nm_s_per_rad"],
                "damping_se_nm_s_per_rad": se["damping_nm_s_per_rad"],
                "inertia_kg_m2": v["inertia_kg_m2"], "inertia_se_kg_m2": se["inertia_kg_m2"],
                "phase": self.phase, "learning": self.mode in LEARN_MODES,
                "rows_used": est.rows_used, "moving_share": est.moving_share,
                "prior": st.tracker.prior.source, "accepted": st.accepted() is not None,
                "errors": self.errors, **self._active_status(),
                **({"estimator_retunes": self.retunes} if self.retune_estimator_on else {})}

    def _active_status(self) -> dict[str, Any]:
        """With ``track_active``: the K the split would use now and where it comes from."""
        if not self.track_active or self.st is None:
            return {}
        k, se, source = self.st.stiffness()
        act = self.st.tracker.active
        return {"split_stiffness_nm_per_rad": k, "split_stiffness_se_nm_per_rad": se,
                "split_stiffness_source": source,
                "active_latched": bool(act is not None and act.running and act.latched)}


def for_pipeline(pipe) -> OnlineIdentification | None:
    """The tracker of a worker's :class:`server.live.frames.pipeline.RobotPipeline`, or None when
    the worker runs with ``online_id=False`` (``talus worker --no-online-id``)."""
    if not getattr(pipe.worker, "online_id", False):
        return None
    return OnlineIdentification(pipe.robot_id, dt_s=pipe.worker.dt_s, event=pipe._event,
                                track_active=getattr(pipe.worker, "online_id_active", False),
                                retune_estimator=getattr(pipe.worker, "online_id_estimator",
                                                         False))
