"""Streaming equals batch, and the numba kernels equal the Python reference."""

from __future__ import annotations

import numpy as np
import pytest

from estimation.bench import BENCH_PROFILE, synthetic_inputs
from estimation.estimators import ESTIMATOR_NAMES, estimate_batch, make_estimator, run_chunked

VARIANTS = [
    ("momentum", {}),
    ("momentum", {"k_i": 0.85, "friction_load": "robot"}),
    ("kalman", {}),
    ("kalman", {"propagation": "linear"}),
    ("kalman", {"friction_load": 0, "disturbance_hz": 1.0, "q_tau": 0.01}),
    ("kalman-momentum", {}),
    ("kalman-momentum", {"a_d": -2.0, "r_p": 2e-5, "friction_load": 0}),
]


@pytest.fixture(scope="module")
def inputs():
    return synthetic_inputs(4000, seed=7)


def _assert_same(a, b, tol):
    np.testing.assert_allclose(a.tau_ankle_nm, b.tau_ankle_nm, rtol=0, atol=tol)
    np.testing.assert_allclose(a.tau_ankle_std_nm, b.tau_ankle_std_nm, rtol=0, atol=tol)
    assert a.extra.keys() == b.extra.keys()
    for k in a.extra:
        np.testing.assert_allclose(a.extra[k], b.extra[k], rtol=0, atol=tol)


@pytest.mark.parametrize("name,params", VARIANTS)
def test_streaming_random_frames_equals_batch(inputs, name, params):
    batch = estimate_batch(name, BENCH_PROFILE, *inputs, params=params)
    rng = np.random.default_rng(11)
    est = make_estimator(name, BENCH_PROFILE, params=params)
    parts, start, n = [], 0, inputs[0].size
    while start < n:
        stop = min(n, start + int(rng.integers(1, 300)))
        parts.append(est.process(*(a[start:stop] for a in inputs)))
        start = stop
    tau = np.concatenate([p.tau_ankle_nm for p in parts])
    np.testing.assert_allclose(tau, batch.tau_ankle_nm, rtol=0, atol=1e-12)
    std = np.concatenate([p.tau_ankle_std_nm for p in parts])
    np.testing.assert_allclose(std, batch.tau_ankle_std_nm, rtol=0, atol=1e-12)
    # chunked batch with a progress callback is the same run too
    calls = []
    chunked = run_chunked(make_estimator(name, BENCH_PROFILE, params=params), *inputs,
                          progress=lambda d, t: calls.append((d, t)), chunk=999)
    _assert_same(chunked, batch, 1e-12)
    assert calls[-1] == (n, n) and len(calls) == 5


@pytest.mark.parametrize("name,params", VARIANTS)
def test_kernel_equals_python_reference(inputs, name, params):
    short = tuple(a[:1500] for a in inputs)
    fast = make_estimator(name, BENCH_PROFILE, params=params)
    slow = make_estimator(name, BENCH_PROFILE, params=params, compiled=False)
    for lo, hi in ((0, 1), (1, 40), (40, 1500)):
        _assert_same(fast.process(*(a[lo:hi] for a in short)),
                     slow.process(*(a[lo:hi] for a in short)), 1e-12)
    for attr in ("x", "P", "K", "s"):
        if hasattr(fast, attr):
            np.testing.assert_allclose(getattr(fast, attr), getattr(slow, attr),
                                       rtol=0, atol=1e-12)


@pytest.mark.parametrize("name", ESTIMATOR_NAMES)
def test_reset_starts_over(inputs, name):
    est = make_estimator(name, BENCH_PROFILE)
    first = est.process(*inputs)
    est.reset()
    again = est.process(*inputs)
    _assert_same(first, again, 0.0)


def test_momentum_std_is_nan_and_kalman_std_positive(inputs):
    m = estimate_batch("momentum", BENCH_PROFILE, *inputs)
    assert np.isnan(m.tau_ankle_std_nm).all()
    assert set(m.extra) == {"r_nm", "tau_unfiltered_nm", "tau_ankle_raw_nm"}
    np.testing.assert_array_equal(m.extra["r_nm"], m.extra["tau_ankle_raw_nm"])
    for name in ("kalman", "kalman-momentum"):
        out = estimate_batch(name, BENCH_PROFILE, *inputs)
        assert np.all(out.tau_ankle_std_nm > 0) and np.all(np.isfinite(out.tau_ankle_std_nm))
