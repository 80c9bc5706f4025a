"""``Estimator.retune``: another inertia and damping mid-stream, the filter state kept.

Retuning to the values in use changes not a bit; an estimator started with B +50 % and
retuned to the true B gives, after a settling time, what an estimator started with the
true B gives (seeded simulator run); the compiled kernels and the readable reference agree
across a retune.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from estimation.errors import ParameterError
from estimation.estimators import make_estimator
from estimation.sim import run_protocol

NAMES = ("momentum", "kalman", "kalman-momentum")
#: After the retune, max |difference| of the estimator's own output (N m) once settled:
#: the observer and the 2-state filter forget the old B at their own rates (1/k_i, the
#: Kalman gain); the 4-state filter's slow 0.25-Hz disturbance mode keeps ~20 mN m (of a
#: 1.8 N m active-phase RMSE) for tens of seconds.
SETTLED_ATOL = {"momentum": 1e-4, "kalman": 0.03, "kalman-momentum": 1e-3}
SETTLE_S = 5.0
#: The same for the point with its interval, in RMS (N m): the held phases' hypotheses
#: keep what the estimator handed them at the hold's start a little longer.
FINAL_RMS_ATOL = 0.03


@pytest.fixture(scope="module")
def run():
    res = run_protocol("ankle-test1", seed=1)
    c = res.columns
    return res.profile, (c["theta_rad"], c["theta_dot_rad_s"], c["tau_robot_nm"])


def _split(est, frames, cut, **retune):
    a = est.process(*(x[:cut] for x in frames))
    change = est.retune(**retune)
    b = est.process(*(x[cut:] for x in frames))
    return a, b, change


@pytest.mark.parametrize("name", NAMES)
def test_retune_to_the_same_values_changes_nothing(run, name):
    prof, frames = run
    ref = make_estimator(name, prof).process(*frames)
    est = make_estimator(name, prof)
    a, b, change = _split(est, frames, 10_000, inertia_kg_m2=prof.inertia_kg_m2,
                          damping_nm_s_per_rad=prof.damping_nm_s_per_rad)
    assert change is None
    np.testing.assert_array_equal(np.r_[a.tau_ankle_nm, b.tau_ankle_nm], ref.tau_ankle_nm)
    np.testing.assert_array_equal(np.r_[a.tau_ankle_lo_nm, b.tau_ankle_lo_nm],
                                  ref.tau_ankle_lo_nm)


@pytest.mark.parametrize("name", NAMES)
def test_retune_from_a_wrong_damping_joins_the_true_one(run, name):
    prof, frames = run
    wrong = dataclasses.replace(prof, damping_nm_s_per_rad=1.5 * prof.damping_nm_s_per_rad)
    ref = make_estimator(name, prof).process(*frames)
    raw_ref = ref.extra["tau_ankle_raw_nm"]
    cut = 16_000
    before = make_estimator(name, wrong).process(*frames).extra["tau_ankle_raw_nm"]
    est = make_estimator(name, wrong)
    _, b, change = _split(est, frames, cut,
                          damping_nm_s_per_rad=prof.damping_nm_s_per_rad)
    assert change["old_damping_nm_s_per_rad"] == wrong.damping_nm_s_per_rad
    assert change["new_damping_nm_s_per_rad"] == prof.damping_nm_s_per_rad
    assert est.c[2] == prof.damping_nm_s_per_rad == est.intervals.c[2]
    settled = slice(int(SETTLE_S / 5e-4), None)
    diff = np.abs(b.extra["tau_ankle_raw_nm"] - raw_ref[cut:])[settled]
    wrong_diff = np.abs(before - raw_ref)[cut:][settled]
    assert diff.max() < SETTLED_ATOL[name]
    assert diff.mean() < 0.5 * wrong_diff.mean()        # the wrong B did matter
    # the final point (with its interval: a hold's hypotheses keep what they were handed
    # a little longer) in RMS within the same tolerance
    final = (b.tau_ankle_nm - ref.tau_ankle_nm[cut:])[settled]
    assert np.sqrt(np.mean(final**2)) < FINAL_RMS_ATOL


@pytest.mark.parametrize("name", NAMES)
def test_retuned_inertia_keeps_the_estimate_continuous(run, name):
    prof, frames = run
    wrong = dataclasses.replace(prof, inertia_kg_m2=1.5 * prof.inertia_kg_m2)
    cut = 16_000
    est = make_estimator(name, wrong, intervals=False)
    a, b, _ = _split(est, frames, cut, inertia_kg_m2=prof.inertia_kg_m2)
    ref = make_estimator(name, prof, intervals=False).process(*frames).tau_ankle_nm
    # no step at the retune larger than the estimate's own sample-to-sample motion
    step = abs(b.tau_ankle_nm[0] - a.tau_ankle_nm[-1])
    assert step < 5 * np.abs(np.diff(ref[cut - 200:cut + 200])).max() + 1e-3
    tail = np.abs(b.tau_ankle_nm - ref[cut:])[int(SETTLE_S / 5e-4):]
    assert tail.max() < SETTLED_ATOL[name]


@pytest.mark.parametrize("name", NAMES)
def test_compiled_and_reference_agree_across_a_retune(run, name):
    prof, frames = run
    short = tuple(x[:3000] for x in frames)
    outs = []
    for compiled in (True, False):
        est = make_estimator(name, prof, compiled=compiled)
        _, b, _ = _split(est, short, 1500, inertia_kg_m2=0.05, damping_nm_s_per_rad=2.5)
        outs.append(b.tau_ankle_nm)
    np.testing.assert_allclose(outs[0], outs[1], rtol=0, atol=1e-9)


def test_reset_keeps_the_retuned_values_and_bad_values_are_refused(run):
    prof, frames = run
    est = make_estimator("kalman", prof)
    est.retune(damping_nm_s_per_rad=2.5)
    est.reset()
    assert est.constants.damping_nm_s_per_rad == 2.5 and est.c[2] == 2.5
    fresh = make_estimator("kalman", dataclasses.replace(prof, damping_nm_s_per_rad=2.5))
    short = tuple(x[:2000] for x in frames)
    np.testing.assert_array_equal(est.process(*short).tau_ankle_nm,
                                  fresh.process(*short).tau_ankle_nm)
    with pytest.raises(ParameterError):
        est.retune(inertia_kg_m2=0.0)
    with pytest.raises(ParameterError):
        est.retune(damping_nm_s_per_rad=float("nan"))
