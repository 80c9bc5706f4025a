"""The covariance stays symmetric positive semi-definite for any inputs and parameters."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from estimation.bench import BENCH_PROFILE
from estimation.estimators import make_estimator

finite = st.floats(-1e3, 1e3, allow_nan=False, allow_infinity=False)
positive = st.floats(1e-9, 10.0, allow_nan=False)
nonneg = st.one_of(st.just(0.0), positive)


def _frames(draw_arrays, sizes):
    th, thd, tau = draw_arrays
    start = 0
    for n in sizes:
        yield th[start:start + n], thd[start:start + n], tau[start:start + n]
        start += n


def _inputs(rng_seed, n, scale):
    rng = np.random.default_rng(rng_seed)
    th = rng.uniform(-1.0, 1.0, n) * scale[0]
    thd = rng.uniform(-1.0, 1.0, n) * scale[1]
    tau = rng.uniform(-1.0, 1.0, n) * scale[2]
    return th, thd, tau


def _assert_psd(P):
    assert np.all(np.isfinite(P))
    np.testing.assert_allclose(P, P.T, rtol=1e-9, atol=1e-12 * max(1.0, np.abs(P).max()))
    eig = np.linalg.eigvalsh(0.5 * (P + P.T))
    assert eig.min() >= -1e-9 * max(1.0, eig.max())


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), sizes=st.lists(st.integers(1, 200), min_size=1,
                                                      max_size=8),
       q=st.tuples(nonneg, nonneg, nonneg, nonneg), r=st.tuples(positive, positive),
       hz=st.floats(0.0, 20.0), propagation=st.sampled_from([0, 1]),
       load=st.sampled_from([0, 1]), scale=st.tuples(positive, positive, finite))
def test_kalman_covariance_psd(seed, sizes, q, r, hz, propagation, load, scale):
    params = dict(zip(("q_theta_dot", "q_theta", "q_tau", "q_int_tau"), q, strict=True))
    params.update(r_theta_dot=r[0], r_theta=r[1], disturbance_hz=hz, propagation=propagation,
                  friction_load=load)
    est = make_estimator("kalman", BENCH_PROFILE, params=params)
    arrays = _inputs(seed, sum(sizes), (min(scale[0], 1.5), scale[1], scale[2]))
    for frame in _frames(arrays, sizes):
        out = est.process(*frame)
        _assert_psd(est.P)
        assert np.all(out.tau_ankle_std_nm >= 0.0)


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), sizes=st.lists(st.integers(1, 200), min_size=1,
                                                      max_size=8),
       q=st.tuples(nonneg, nonneg), r=positive, a_d=st.floats(-100.0, 0.0),
       load=st.sampled_from([0, 1]), scale=st.tuples(positive, positive, finite))
def test_kalman_momentum_covariance_psd(seed, sizes, q, r, a_d, load, scale):
    params = {"q_p": q[0], "q_tau": q[1], "r_p": r, "a_d": a_d, "friction_load": load}
    est = make_estimator("kalman-momentum", BENCH_PROFILE, params=params)
    arrays = _inputs(seed, sum(sizes), (min(scale[0], 1.5), scale[1], scale[2]))
    for frame in _frames(arrays, sizes):
        out = est.process(*frame)
        _assert_psd(est.P)
        assert np.all(out.tau_ankle_std_nm >= 0.0)
