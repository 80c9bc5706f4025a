"""Safety alerts, checked on every sample of every frame (the Anklebot's limits, sec. 3.1).

=====================  ==========================  ====================================
kind                   raised when                 cleared when
=====================  ==========================  ====================================
``rom_dorsiflexion``   theta > 25 deg              theta < 25 deg - 0.5 deg
``rom_plantarflexion`` theta < -45 deg             theta > -45 deg + 0.5 deg
``robot_torque``       abs(tau_robot) > 23 N m     abs(tau_robot) < 23 - 0.5 N m
``active_torque``      abs(tau_active) > limit     abs(tau_active) < 0.95 limit
=====================  ==========================  ====================================

The active-torque limit is the subject's, given by the live session. The hysteresis keeps
a value that hovers at a limit from flooding the alert topic, and so do two times (after
IEC 60601-1-8, the standard for medical alarm systems: an alarm that flaps is one a
therapist learns to ignore): an alert stays raised at least :data:`MIN_ON_S`, and clears
only once its signal has stayed inside the clear level for :data:`CLEAR_HOLD_S` (robot
sample time). Raising is never delayed. Every alert of this module is of high priority
(a safety limit crossed) and its message says in plain words what happened and what to
do. The common case (every
sample inside every limit) costs one vectorised comparison per limit and frame. Only
frames where a state changes are walked sample by sample.

The active torque is an estimate with a 95 % interval ``[lo, hi]``
(:mod:`server.live.frames.intervals_adapter`). Its alert is raised by the point estimate, as
before, and says how sure it is: the limit is **certainly** crossed when the whole
interval lies beyond it (``lo > limit`` or ``hi < -limit``), else only **possibly** (the
joint may be held by friction, and the torque is then known only within a wide band).
The alert JSON carries ``"certain": true | false`` and ``"interval": [lo, hi]``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from estimation.model import DORSIFLEXION_LIMIT_RAD, MAX_TORQUE_NM, PLANTARFLEXION_LIMIT_RAD
from server.live import wire

ROM_HYSTERESIS_RAD = math.radians(0.5)
TORQUE_HYSTERESIS_NM = 0.5
ACTIVE_CLEAR_FRACTION = 0.95
#: An alert stays raised at least this long (s of sample time) ...
MIN_ON_S = 3.0
#: ... and clears once its signal has stayed inside the clear level this long.
CLEAR_HOLD_S = 2.0
#: IEC 60601-1-8 priority of a safety limit crossed.
PRIORITY = "high"


@dataclass
class _Limit:
    kind: str
    channel: str          # "theta", "tau_robot", "tau_active"
    sign: float           # +1: value itself, -1: negated, 0: absolute value
    raise_above: float
    clear_below: float
    unit: str
    active: bool = False
    raised_t: float = 0.0               # sample time the alert was raised
    below_since: float | None = None    # since when an active alert's signal is inside

    def signal(self, values: np.ndarray) -> np.ndarray:
        return np.abs(values) if self.sign == 0 else self.sign * values


class AlertChecker:
    """Alert state of one robot; :meth:`check` returns the alert messages of one frame."""

    def __init__(self, robot_id: str, active_torque_limit_nm: float | None = None, *,
                 dorsiflexion_limit_rad: float = DORSIFLEXION_LIMIT_RAD,
                 plantarflexion_limit_rad: float = PLANTARFLEXION_LIMIT_RAD,
                 max_torque_nm: float = MAX_TORQUE_NM, min_on_s: float = MIN_ON_S,
                 clear_hold_s: float = CLEAR_HOLD_S):
        self.robot_id = robot_id
        self.min_on_s = float(min_on_s)
        self.clear_hold_s = float(clear_hold_s)
        self.session_id: str | None = None
        self.raised = 0
        self._limits = [
            _Limit("rom_dorsiflexion", "theta", 1.0, dorsiflexion_limit_rad,
                   dorsiflexion_limit_rad - ROM_HYSTERESIS_RAD, "rad"),
            _Limit("rom_plantarflexion", "theta", -1.0, plantarflexion_limit_rad,
                   plantarflexion_limit_rad - ROM_HYSTERESIS_RAD, "rad"),
            _Limit("robot_torque", "tau_robot", 0.0, max_torque_nm,
                   max_torque_nm - TORQUE_HYSTERESIS_NM, "N m"),
        ]
        self._active: _Limit | None = None
        self._band: tuple = (None, None)
        #: :meth:`quiet` as bounds on the extremes, for the compiled verdict
        #: (:func:`server.live.frames.frame_path._quiet`); kept up to date by every change.
        self.bounds = np.empty(9)
        self.set_active_limit(active_torque_limit_nm)

    def set_active_limit(self, limit_nm: float | None) -> None:
        if self._active is not None:
            self._limits.remove(self._active)
            self._active = None
        if limit_nm is not None and math.isfinite(limit_nm) and limit_nm > 0:
            self._active = _Limit("active_torque", "tau_active", 0.0, float(limit_nm),
                                  ACTIVE_CLEAR_FRACTION * float(limit_nm), "N m")
            self._limits.append(self._active)
        self._rebound()

    def _rebound(self) -> None:
        """:attr:`bounds` from the limits and their states: per channel of
        :data:`server.live.frames.frame_path.STAT_CHANNELS` the lowest min and the highest max
        that raise or clear nothing, and 1.0 where a NaN changes nothing (:meth:`quiet`)."""
        b = [-math.inf, math.inf, 1.0] * 3
        for lim in self._limits:
            if lim.channel == "theta" and lim.sign != 0.0:
                j = 0
            elif lim.channel in ("tau_robot", "tau_active") and lim.sign == 0.0:
                j = 3 if lim.channel == "tau_robot" else 6
            else:                     # a limit quiet cannot tell: never quiet
                b = [math.inf, -math.inf, 0.0] * 3
                break
            if not lim.active:        # quiet while no value exceeds the limit
                if lim.sign < 0:
                    b[j] = max(b[j], -lim.raise_above)
                else:
                    b[j + 1] = min(b[j + 1], lim.raise_above)
            elif lim.below_since is not None:   # waiting to clear: every frame walks
                b[j] = math.inf
                b[j + 2] = 0.0
            else:                     # quiet while every value is at or above the clear level
                if lim.sign < 0:
                    b[j + 1] = min(b[j + 1], -lim.clear_below)
                else:
                    b[j] = max(b[j], lim.clear_below)
                b[j + 2] = 0.0
        self.bounds[:] = b

    def check(self, first_seq: int, t_s: np.ndarray, theta_rad: np.ndarray,
              tau_robot_nm: np.ndarray, tau_active_nm: np.ndarray,
              tau_active_lo_nm: np.ndarray | None = None,
              tau_active_hi_nm: np.ndarray | None = None) -> list[bytes]:
        channels = {"theta": theta_rad, "tau_robot": tau_robot_nm, "tau_active": tau_active_nm}
        self._band = (tau_active_lo_nm, tau_active_hi_nm)
        out: list[bytes] = []
        for lim in self._limits:
            x = lim.signal(channels[lim.channel])
            if not lim.active:
                if not (x > lim.raise_above).any():
                    continue
            elif lim.below_since is None and (x >= lim.clear_below).all():
                continue
            for i in range(len(x)):  # a state changes in this frame: walk it
                xi, ti = x[i], float(t_s[i])
                if not lim.active:
                    if xi > lim.raise_above:
                        lim.active, lim.raised_t, lim.below_since = True, ti, None
                        self.raised += 1
                        out.append(self._message(lim, "raised", first_seq + i, ti,
                                                 channels[lim.channel][i], i))
                elif xi < lim.clear_below:
                    # (a robot restarted: its clock went back; the times count from now)
                    if lim.below_since is None or ti < lim.below_since:
                        lim.below_since = ti
                    lim.raised_t = min(lim.raised_t, ti)
                    if (ti - lim.below_since >= self.clear_hold_s
                            and ti - lim.raised_t >= self.min_on_s):
                        lim.active, lim.below_since = False, None
                        out.append(self._message(lim, "cleared", first_seq + i, ti,
                                                 channels[lim.channel][i], i))
                else:                # back at the limit (or unknown): the wait starts again
                    lim.below_since = None
        self._rebound()
        return out

    def quiet(self, stats) -> bool:
        """True when :meth:`check` would walk no sample of a frame whose signals have the
        extremes ``stats`` (so it returns no message): per channel of
        :data:`server.live.frames.frame_path.STAT_CHANNELS` (theta, |tau_robot|, |tau_active|)
        the max and min ignoring NaN and 1.0 if any NaN. An inactive limit walks when some
        value exceeds it (the max does), an active one when some value is not at or above
        its clear level (the min is not, or a NaN). False for a limit it cannot tell."""
        for lim in self._limits:
            if lim.channel == "theta" and lim.sign != 0.0:
                hi, lo = (stats[0], stats[1]) if lim.sign > 0 else (-stats[1], -stats[0])
                nan = stats[2]
            elif lim.channel in ("tau_robot", "tau_active") and lim.sign == 0.0:
                j = 3 if lim.channel == "tau_robot" else 6
                hi, lo, nan = stats[j], stats[j + 1], stats[j + 2]
            else:
                return False
            if not lim.active:
                if hi > lim.raise_above:
                    return False
            elif nan or not lo >= lim.clear_below or lim.below_since is not None:
                return False
        return True

    def _message(self, lim: _Limit, state: str, seq: int, t_s: float, value: float,
                 i: int) -> bytes:
        """The alert in plain words: what happened, and what to do about it."""
        limit = lim.raise_above if lim.sign >= 0 else -lim.raise_above
        extra: dict = {"priority": PRIORITY}
        raised = state == "raised"
        if lim.kind == "active_torque":
            text = (f"Active torque {abs(value):.1f} N·m is over the subject's "
                    f"{lim.raise_above:g} N·m limit: ask the subject to ease off."
                    if raised else
                    f"Active torque back under the subject's {lim.raise_above:g} N·m limit.")
            if self._band[0] is not None and math.isfinite(self._band[0][i]) \
                    and math.isfinite(self._band[1][i]):
                lo, hi = float(self._band[0][i]), float(self._band[1][i])
                certain = lo > lim.raise_above or hi < -lim.raise_above
                extra.update(certain=certain,
                             interval=[wire.json_float(lo), wire.json_float(hi)])
                if raised and not certain:
                    # the joint may be held by friction: the torque is known only in a band
                    text = (f"Active torque may be over the subject's {lim.raise_above:g} "
                            f"N·m limit (estimate {abs(value):.1f} N·m, somewhere between "
                            f"{lo:.1f} and {hi:.1f} N·m): watch the subject and ask them "
                            f"to ease off if in doubt.")
        elif lim.unit == "rad":
            side = "dorsiflexion" if lim.kind == "rom_dorsiflexion" else "plantarflexion"
            text = (f"Ankle angle {math.degrees(value):.1f}° is past the {side} limit "
                    f"({math.degrees(limit):.0f}°): check the foot and the reference; stop "
                    f"the robot if it does not come back." if raised else
                    f"Ankle angle back within the {side} limit ({math.degrees(limit):.0f}°).")
        else:
            text = (f"Robot torque {abs(value):.1f} N·m is over the robot's "
                    f"{lim.raise_above:g} N·m limit: stop the robot if it stays there."
                    if raised else
                    f"Robot torque back under the robot's {lim.raise_above:g} N·m limit.")
        return wire.alert_message(self.robot_id, lim.kind, state, seq, t_s, value, limit,
                                  lim.unit, self.session_id, text, **extra)

    def active_kinds(self) -> list[str]:
        return [lim.kind for lim in self._limits if lim.active]
