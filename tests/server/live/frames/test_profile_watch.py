"""The profile check in the worker (server/live/frames/profile_watch.py): fed frame by frame as
live, it names a robot whose friction is 25 % above the session's profile, once, as a
session event and in the status, and stays quiet on a robot that fits."""

from __future__ import annotations

import numpy as np
import pytest

from estimation.sim import run_protocol
from server.live.frames.profile_watch import ProfileWatch


def _friction_times(p, s):
    f = p.friction
    return p.with_changes(friction={**f.to_dict(), "static_nm": f.static_nm * s,
                                    "coulomb_nm": f.coulomb_nm * s,
                                    "viscous_nm_s_per_rad": f.viscous_nm_s_per_rad * s})


def _feed(watch, c, spf=20):
    n = c["t_s"].size
    phase = np.asarray(c["phase"]).astype(str)
    nan = np.full(n, np.nan)             # no load cell: the passive phase is what is known
    for i in range(0, n, spf):
        j = min(i + spf, n)
        watch.on_frame(c["t_s"][i:j], c["theta_rad"][i:j], c["theta_dot_rad_s"][i:j],
                       c["tau_robot_nm"][i:j], nan[i:j],
                       "passive" if phase[i] == "passive" else "active-2")


@pytest.mark.parametrize("case", ["drifted", "fits"])
def test_the_watch_names_a_drifted_robot_once(case):
    scale = 1.25 if case == "drifted" else 1.0
    res = run_protocol("ankle-test3", seed=5, friction_scale=scale)
    prof = _friction_times(res.profile, 1.0 / scale)
    events, widened_to = [], []
    watch = ProfileWatch("r1", 5e-4, lambda kind, t, p: events.append((kind, t, p)),
                         widen=widened_to.append)
    assert watch.status() is None
    watch.set_session(3, prof)
    _feed(watch, res.columns)
    status = watch.status()
    assert status is not None
    if case == "drifted":
        assert not status["ok"]
        assert [f["parameter"] for f in status["findings"]] == ["friction.static_nm"]
        assert "above its profile" in status["summary"]
        assert [k for k, _, _ in events] == ["profile_check"]
        assert events[0][2]["findings"][0]["parameter"] == "friction.static_nm"
        assert 0.0 < events[0][1] <= 12.0       # found in the passive phase
        # the intervals from then on: a band as wide as the friction measured
        assert len(widened_to) == 1
        assert widened_to[0].friction.static_nm > 1.15 * prof.friction.static_nm
    else:
        assert status["ok"] and status["findings"] == []
        # the first check is recorded, found or not; nothing after while nothing changes
        assert [(k, p["ok"]) for k, _, p in events] == [("profile_check", True)]
        assert widened_to == []
    # a new session starts over
    watch.set_session(4, prof)
    assert watch.status() is None


def test_the_window_keeps_the_last_samples_in_order():
    """The ring the watch keeps: the newest WINDOW_S of samples, oldest first, across its
    wrap and across frames larger than it."""
    watch = ProfileWatch("r1", 1.0, lambda *a: None)
    watch._cap = 7                      # a small ring (WINDOW_S of 7 samples at 1 Hz)
    watch.set_session(1, None)
    assert watch.window().shape == (5, 0)
    t = np.arange(20.0)
    for a, b in ((0, 3), (3, 8), (8, 9), (9, 20)):
        cols = tuple(t[a:b] + k for k in range(5))
        watch._append(cols)
        kept = t[max(0, b - 7):b]
        np.testing.assert_array_equal(watch.window()[0], kept)
        np.testing.assert_array_equal(watch.window()[4], kept + 4)


def test_with_online_id_estimator_the_estimator_moves_to_the_observed_friction():
    """``--online-id-estimator``: a finding also moves the estimator onto the friction the
    check observed (its kernels' constants in place, an ``estimator_retune`` event); the next
    session starts from its profile again, estimator and intervals alike."""
    from estimation.estimators import make_estimator
    res = run_protocol("ankle-test3", seed=5, friction_scale=1.25)
    prof = _friction_times(res.profile, 1.0 / 1.25)
    est = make_estimator("kalman", prof)
    events, widened_to = [], []
    watch = ProfileWatch("r1", 5e-4, lambda kind, t, p: events.append((kind, t, p)),
                         widen=widened_to.append, retune=est.retune_plant)
    watch.set_session(3, prof)
    _feed(watch, res.columns)
    retunes = [p for kind, _, p in events if kind == "estimator_retune"]
    assert len(retunes) == 1 and retunes[0]["source"] == "profile_check"
    true_static = res.profile.friction.static_nm
    assert est.constants.static_nm == pytest.approx(true_static, rel=0.10)
    assert est.c[list(est.constants._fields).index("static_nm")] == est.constants.static_nm
    assert retunes[0]["old_static_nm"] == prof.friction.static_nm
    watch.set_session(4, prof)
    assert est.constants.static_nm == prof.friction.static_nm
    assert widened_to[-1] == prof
