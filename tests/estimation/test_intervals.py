"""95 % intervals and the held-by-friction band (estimation.intervals) on simulated truth.

The band of eq. 3.6 at rest, ``[tau_G - tau_robot - tau_s, tau_G - tau_robot + tau_s]``,
is computed here independently of the module, from the profile and the measured signals.
"""

from __future__ import annotations

import numpy as np
import pytest

from estimation.estimators import ESTIMATOR_NAMES, estimate_batch, make_estimator
from estimation.intervals import (
    IntervalTracker,
    coverage,
    intervals_batch,
    winkler_score,
)
from estimation.model import gravity_torque_nm
from estimation.sim import run_protocol

#: Every output of the tracker: the point, the 95 % interval, the held flag, the proven band.
FIELDS = ("tau_ankle_nm", "tau_ankle_lo_nm", "tau_ankle_hi_nm", "held", "tau_ankle_min_nm",
          "tau_ankle_max_nm")


@pytest.fixture(scope="module")
def run():
    return run_protocol("mockup-test1", seed=3)


@pytest.fixture(scope="module")
def outputs(run):
    c, p = run.columns, run.profile
    out = {}
    for name in ESTIMATOR_NAMES:
        est = estimate_batch(name, p, c["theta_rad"], c["theta_dot_rad_s"], c["tau_robot_nm"],
                             intervals=False)
        out[name] = (est, intervals_batch(p, c["theta_rad"], c["theta_dot_rad_s"],
                                          c["tau_robot_nm"], est.tau_ankle_nm))
    return out


@pytest.mark.parametrize("name", ESTIMATOR_NAMES)
def test_every_estimator_carries_the_tracker_and_streams_as_one_batch(run, outputs, name):
    """make_estimator / estimate_batch give the tracker's numbers beside the raw estimate,
    and frames of any size give the batch's."""
    c, p = run.columns, run.profile
    raw, iv = outputs[name]
    arrays = (c["theta_rad"], c["theta_dot_rad_s"], c["tau_robot_nm"])
    whole = estimate_batch(name, p, *arrays)
    np.testing.assert_array_equal(whole.extra["tau_ankle_raw_nm"], raw.tau_ankle_nm)
    for field in FIELDS:
        np.testing.assert_array_equal(getattr(whole, field), getattr(iv, field))
    est = make_estimator(name, p)
    cuts = np.sort(np.random.default_rng(5).choice(np.arange(1, arrays[0].size), 25,
                                                   replace=False))
    parts = [est.process(*(a[i:j] for a in arrays))
             for i, j in zip(np.r_[0, cuts], np.r_[cuts, arrays[0].size], strict=True)]
    for field in FIELDS:
        np.testing.assert_array_equal(np.concatenate([getattr(q, field) for q in parts]),
                                      getattr(whole, field))
    est.reset()
    again = est.process(*arrays)
    np.testing.assert_array_equal(again.tau_ankle_lo_nm, whole.tau_ankle_lo_nm)


@pytest.mark.parametrize("name", ESTIMATOR_NAMES)
def test_proven_band_contains_the_friction_band_at_rest(run, outputs, name):
    c, p = run.columns, run.profile
    _, iv = outputs[name]
    centre = gravity_torque_nm(c["theta_rad"], p.gravity) - c["tau_robot_nm"]
    ts = p.friction.static_nm
    held = iv.held
    assert held.mean() > 0.2            # the mock-up sticks at every turning point
    assert np.all(iv.tau_ankle_min_nm[held] <= centre[held] - ts + 1e-9)
    assert np.all(iv.tau_ankle_max_nm[held] >= centre[held] + ts - 1e-9)
    # and the truly stuck samples are flagged held
    stuck = c["theta_dot_true_rad_s"] == 0.0
    assert np.mean(held[stuck]) > 0.99


@pytest.mark.parametrize("name", ESTIMATOR_NAMES)
def test_point_inside_its_interval_inside_the_proven_band_on_every_sample(outputs, name):
    _, iv = outputs[name]
    assert np.all(iv.tau_ankle_lo_nm <= iv.tau_ankle_nm)
    assert np.all(iv.tau_ankle_nm <= iv.tau_ankle_hi_nm)
    assert np.all(iv.tau_ankle_min_nm <= iv.tau_ankle_lo_nm)
    assert np.all(iv.tau_ankle_hi_nm <= iv.tau_ankle_max_nm)
    assert np.all(np.isfinite(iv.tau_ankle_lo_nm)) and np.all(np.isfinite(iv.tau_ankle_hi_nm))


@pytest.mark.parametrize("name", ESTIMATOR_NAMES)
def test_point_at_rest_is_inside_the_band(run, outputs, name):
    """The estimator's raw value may leave the physically possible band; ours never (to the
    band's centre as the tracker reads it)."""
    c, p = run.columns, run.profile
    _, iv = outputs[name]
    centre = gravity_torque_nm(c["theta_rad"], p.gravity) - c["tau_robot_nm"]
    ts = p.friction.static_nm
    stuck = c["theta_dot_true_rad_s"] == 0.0
    # deep in a hold (stuck for the last 40 ms), where theta_dd = theta_d = 0 holds
    deep = iv.held & (np.convolve(stuck, np.ones(80), "full")[:stuck.size] == 80)
    assert deep.mean() > 0.1
    # the band's centre is read both as measured and averaged over 10 ms (the robot
    # torque's noise averages out): the point is inside the union of the two bands
    a = 1.0 - np.exp(-5e-4 / 0.01)
    lp = np.empty_like(centre)
    acc = centre[0]
    for k, x in enumerate(centre):
        acc += a * (x - acc)
        lp[k] = acc
    lag = np.abs(centre - lp)
    assert np.all(np.abs(iv.tau_ankle_nm[deep] - centre[deep]) <= ts + lag[deep] + 0.02)


def test_stream_equals_batch_and_reference(run, outputs):
    c, p = run.columns, run.profile
    est, whole = outputs["kalman"]
    tr = IntervalTracker(p)
    rng = np.random.default_rng(0)
    n = c["theta_rad"].size
    cuts = np.sort(rng.choice(np.arange(1, n), 40, replace=False))
    parts = []
    for a, b in zip(np.r_[0, cuts], np.r_[cuts, n], strict=True):
        parts.append(tr.process(c["theta_rad"][a:b], c["theta_dot_rad_s"][a:b],
                                c["tau_robot_nm"][a:b], est.tau_ankle_nm[a:b]))
    for field in FIELDS:
        joined = np.concatenate([getattr(q, field) for q in parts])
        assert np.array_equal(joined, getattr(whole, field)), field
    # the readable reference step gives the compiled numbers
    m = 6000
    ref = IntervalTracker(p, compiled=False).process(
        c["theta_rad"][:m], c["theta_dot_rad_s"][:m], c["tau_robot_nm"][:m],
        est.tau_ankle_nm[:m])
    np.testing.assert_allclose(ref.tau_ankle_lo_nm, whole.tau_ankle_lo_nm[:m], atol=1e-9)
    np.testing.assert_allclose(ref.tau_ankle_nm, whole.tau_ankle_nm[:m], atol=1e-9)
    np.testing.assert_allclose(ref.tau_ankle_min_nm, whole.tau_ankle_min_nm[:m], atol=1e-9)
    assert np.array_equal(ref.held, whole.held[:m])


@pytest.mark.parametrize("name", ESTIMATOR_NAMES)
@pytest.mark.parametrize("protocol,scale", [("mockup-test2", 0.5), ("ankle-test1", 1.0)])
def test_coverage_on_a_seeded_run(name, protocol, scale):
    res = run_protocol(protocol, seed=11, friction_scale=scale)
    c, p = res.columns, res.profile
    iv = estimate_batch(name, p, c["theta_rad"], c["theta_dot_rad_s"], c["tau_robot_nm"])
    y = c["tau_ext_nm"]
    rest = c["theta_dot_true_rad_s"] == 0.0
    assert coverage(iv.tau_ankle_lo_nm, iv.tau_ankle_hi_nm, y) >= 0.90
    assert coverage(iv.tau_ankle_lo_nm[rest], iv.tau_ankle_hi_nm[rest], y[rest]) >= 0.90


def test_winkler_score_closed_form():
    lo, hi = np.array([0.0, 0.0, 0.0]), np.array([1.0, 1.0, 1.0])
    y = np.array([0.5, -0.1, 1.2])
    np.testing.assert_allclose(winkler_score(lo, hi, y, 0.05), [1.0, 1.0 + 40 * 0.1,
                                                                1.0 + 40 * 0.2])


def test_split_bands_carry_the_stiffness_error_and_the_interval():
    from estimation.intervals import Z95, stiffness_se_nm_per_rad
    from estimation.model import passive_active_bands
    from estimation.profile import Profile
    prof = Profile.from_dict({
        "inertia_kg_m2": 0.04, "damping_nm_s_per_rad": 2.0, "stiffness_nm_per_rad": 30.0,
        "gravity": {"mass_kg": 1.0, "com_distance_m": 0.1},
        "friction": {"static_nm": 3.88, "coulomb_nm": 3.76, "viscous_nm_s_per_rad": 0.61,
                     "stick_velocity_rad_s": 0.05},
        "provenance": {"uncertainties": {"stiffness_nm_per_rad": 1.5}}})
    assert stiffness_se_nm_per_rad(prof) == 1.5
    assert stiffness_se_nm_per_rad(prof.with_changes(provenance={})) == pytest.approx(1.5)
    theta = np.array([-0.2, 0.0, 0.1])
    tau = np.array([5.0, 1.0, -2.0])
    lo, hi = tau - np.array([0.3, 4.0, 0.1]), tau + np.array([0.4, 4.0, 0.2])
    b = passive_active_bands(tau, lo, hi, theta, 30.0, 1.5)
    half = Z95 * 1.5 * np.abs(theta)                 # 0.588, 0, 0.294
    np.testing.assert_allclose(b["tau_passive_nm"], -30.0 * theta)
    np.testing.assert_allclose(b["tau_passive_hi_nm"] - b["tau_passive_nm"], half)
    np.testing.assert_allclose(b["tau_active_nm"], tau + 30.0 * theta)
    np.testing.assert_allclose(b["tau_active_nm"] - b["tau_active_lo_nm"],
                               np.hypot([0.3, 4.0, 0.1], half))
    np.testing.assert_allclose(b["tau_active_hi_nm"] - b["tau_active_nm"],
                               np.hypot([0.4, 4.0, 0.2], half))


def test_a_hold_without_events_gives_the_estimators_value_projected(run):
    """The joint still (no break-away, no creep), the robot's torque steady: the point is the
    estimator's own value clipped to the band [c - tau_s, c + tau_s], computed here from the
    profile, and with no event the 95 % interval is the whole proven band."""
    p = run.profile
    n = 4000
    theta = np.full(n, 0.05)
    theta_dot = np.zeros(n)
    tau_robot = np.full(n, 1.5)
    tau_hat = 10.0 * np.sin(np.linspace(0.0, 6.0, n))
    tracker = IntervalTracker(p)
    iv = tracker.process(theta, theta_dot, tau_robot, tau_hat)
    centre = float(gravity_torque_nm(0.05, p.gravity)) - 1.5
    ts = p.friction.static_nm
    assert iv.held.all()
    assert tracker.events == 0
    np.testing.assert_allclose(iv.tau_ankle_nm, np.clip(tau_hat, centre - ts, centre + ts),
                               atol=1e-9)
    np.testing.assert_array_equal(iv.tau_ankle_lo_nm, iv.tau_ankle_min_nm)
    np.testing.assert_array_equal(iv.tau_ankle_hi_nm, iv.tau_ankle_max_nm)
    assert np.all(iv.tau_ankle_min_nm < centre - ts) and np.all(iv.tau_ankle_max_nm > centre + ts)
