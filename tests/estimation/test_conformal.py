"""Adaptive conformal inference (estimation.conformal) against Gibbs & Candès's bound and the
simulator's load cell."""

from __future__ import annotations

import numpy as np
import pytest

from estimation.conformal import (
    ConformalRecalibrator,
    aci_bound,
    recalibrate,
    resolve_conformal_params,
)
from estimation.errors import ParameterError
from estimation.estimators import estimate_batch
from estimation.intervals import Z95, coverage
from estimation.sim import run_protocol


def _adversarial_stream(rng, n: int):
    """A base interval +-1 around 0 and a truth whose scale jumps between regimes, with
    heavy tails and runs: no fixed factor on the base covers 95 % of it."""
    scale = np.repeat(rng.choice([0.05, 0.5, 1.0, 4.0, 20.0], size=n // 500 + 1), 500)[:n]
    y = scale * rng.standard_t(2, size=n)
    return np.zeros(n), -np.ones(n), np.ones(n), y


@pytest.mark.parametrize("gamma", [0.005, 0.02])
@pytest.mark.parametrize("held", [False, True])
def test_long_run_miscoverage_obeys_the_gibbs_candes_bound(gamma, held):
    rng = np.random.default_rng(7)
    n = 60_000
    p, lo, hi, y = _adversarial_stream(rng, n)
    r = ConformalRecalibrator(params={"gamma": gamma}).process(p, lo, hi, np.full(n, held), y)
    # |mean err - alpha| <= (max(alpha_1, 1 - alpha_1) + gamma) / (gamma T)   (Prop. 4.1)
    bound = aci_bound(0.05, gamma, n)
    assert bound == pytest.approx((0.95 + gamma) / (gamma * n))
    assert abs(r.err.mean() - 0.05) <= bound
    assert ((r.tau_ankle_lo_nm <= p) & (p <= r.tau_ankle_hi_nm)).all()
    if held:        # held: the interval shown only widens
        assert (r.tau_ankle_lo_nm <= lo).all() and (r.tau_ankle_hi_nm >= hi).all()


def test_each_calibrator_obeys_the_bound_on_its_own_samples():
    rng = np.random.default_rng(8)
    n = 80_000
    p, lo, hi, y = _adversarial_stream(rng, n)
    held = np.repeat(rng.random(n // 1000) < 0.5, 1000)
    r = ConformalRecalibrator(params={"gamma": 0.01}).process(p, lo, hi, held, y)
    for mask in (held, ~held):
        assert abs(r.err[mask].mean() - 0.05) <= aci_bound(0.05, 0.01, int(mask.sum()))


@pytest.mark.parametrize("factor", [0.3, 1.0, 3.0])
def test_a_mis_scaled_base_is_brought_to_95_percent(factor):
    # a Gaussian truth and a base interval too narrow (0.3), right (1) or too wide (3)
    rng = np.random.default_rng(3)
    n = 100_000
    y = rng.normal(0.0, 1.0, n)
    half = factor * Z95
    p, lo, hi = np.zeros(n), np.full(n, -half), np.full(n, half)
    r = ConformalRecalibrator().process(p, lo, hi, np.zeros(n), y)
    assert abs(coverage(r.tau_ankle_lo_nm, r.tau_ankle_hi_nm, y) - 0.95) < 0.01
    # and the factor found is the one of the truth's 95 % quantile
    assert np.median(r.scale[n // 2:]) == pytest.approx(1.0 / factor, rel=0.1)


@pytest.fixture(scope="module")
def ankle():
    res = run_protocol("ankle-test3", seed=1, friction_scale=0.1)
    c = res.columns
    out = estimate_batch("kalman", res.profile, c["theta_rad"], c["theta_dot_rad_s"],
                         c["tau_robot_nm"])
    return out, c["tau_ext_nm"]


@pytest.mark.parametrize("factor", [0.3, 3.0])
def test_on_the_simulator_a_mis_scaled_interval_covers_95_percent_while_moving(ankle, factor):
    out, y = ankle
    p, held = out.tau_ankle_nm, out.held
    lo = p - factor * (p - out.tau_ankle_lo_nm)
    hi = p + factor * (out.tau_ankle_hi_nm - p)
    r = ConformalRecalibrator().process(p, lo, hi, held, y)
    mv = ~held
    base = coverage(lo[mv], hi[mv], y[mv])
    assert abs(base - 0.95) > 0.03                        # the base is mis-calibrated ...
    got = coverage(r.tau_ankle_lo_nm[mv], r.tau_ankle_hi_nm[mv], y[mv])
    assert abs(got - 0.95) < 0.02                          # ... the recalibrated one is not
    # held: never narrower than the base, which holds the friction band
    assert (r.tau_ankle_lo_nm[held] <= lo[held]).all()
    assert (r.tau_ankle_hi_nm[held] >= hi[held]).all()


def test_stream_equals_batch_and_samples_without_truth_change_nothing(ankle):
    out, y = ankle
    y = y.copy()
    y[5000:9000] = np.nan                                   # the load cell drops out
    args = (out.tau_ankle_nm, out.tau_ankle_lo_nm, out.tau_ankle_hi_nm, out.held, y)
    whole = recalibrate(out, y)
    rc = ConformalRecalibrator()
    cuts = [0, 1, 17, 4999, 5000, 8000, 20000, y.size]
    parts = [rc.process(*(a[i:j] for a in args)) for i, j in zip(cuts, cuts[1:], strict=False)]
    for name in ("tau_ankle_lo_nm", "tau_ankle_hi_nm", "alpha", "err", "scale"):
        np.testing.assert_array_equal(np.concatenate([getattr(q, name) for q in parts]),
                                      getattr(whole, name))
    assert np.isnan(whole.err[5000:9000]).all()
    # the samples without a truth taught nothing: skipping them changes nothing after
    keep = np.r_[0:5000, 9000:y.size]
    skipped = ConformalRecalibrator().process(*(a[keep] for a in args))
    np.testing.assert_array_equal(skipped.tau_ankle_lo_nm[5000:], whole.tau_ankle_lo_nm[9000:])
    np.testing.assert_array_equal(skipped.alpha[5000:], whole.alpha[9000:])


def test_bad_parameters_and_frames_are_refused():
    with pytest.raises(ParameterError, match="unknown conformal parameter 'beta'"):
        resolve_conformal_params({"beta": 1.0})
    with pytest.raises(ParameterError, match="'alpha' must be in"):
        resolve_conformal_params({"alpha": 1.5})
    rc = ConformalRecalibrator()
    with pytest.raises(ParameterError, match="inside its interval"):
        rc.process([0.0], [0.5], [1.0], [0.0], [0.0])
