"""Chunk codec: exact time and sequence, float32 channels, under 40 bytes a sample."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sessions import chunks
from sessions.errors import StoreInputError
from tests.support.store import synthetic_stream


def _cols(n, seed=0):
    seq, samples, estimates = synthetic_stream(n, seed=seed)
    _, t, cols = chunks.normalize(seq, samples, estimates)
    return seq, t, cols


def test_round_trip_is_exact_for_time_and_seq_and_float32_for_channels():
    seq, t, cols = _cols(2000)
    seq = seq + 10**12  # large sequence numbers survive
    out = chunks.decode(chunks.encode(seq, t, cols), seq.size, int(seq[0]))
    np.testing.assert_array_equal(out["seq"], seq)
    np.testing.assert_array_equal(out["t_s"], t)
    for name in chunks.CHANNELS:
        np.testing.assert_array_equal(out[name], cols[name].astype(np.float32))


@settings(max_examples=40, deadline=None)
@given(n=st.integers(1, 2000), gap=st.integers(1, 5), start=st.floats(-1e6, 1e6),
       seed=st.integers(0, 2**16))
def test_round_trip_property(n, gap, start, seed):
    rng = np.random.default_rng(seed)
    seq = np.cumsum(rng.integers(1, gap + 1, n))
    t = start + np.cumsum(rng.uniform(1e-4, 1e-3, n))
    cols = {c: rng.standard_normal(n) * 30 for c in chunks.CHANNELS}
    cols["theta_ref_rad"][:] = np.nan
    out = chunks.decode(chunks.encode(seq, t, cols), n, int(seq[0]))
    np.testing.assert_array_equal(out["seq"], seq)
    np.testing.assert_array_equal(out["t_s"], t)
    assert np.isnan(out["theta_ref_rad"]).all()
    np.testing.assert_array_equal(out["tau_ankle_nm"], cols["tau_ankle_nm"].astype(np.float32))


def test_all_channels_fit_in_under_40_bytes_per_sample():
    seq, t, cols = _cols(2000, seed=3)
    size = len(chunks.encode(seq, t, cols))
    assert size / 2000 < 40.0


def test_unknown_or_misshaped_channels_are_refused_by_name():
    seq, samples, estimates = synthetic_stream(10)
    with pytest.raises(StoreInputError, match="tau_foo"):
        chunks.normalize(seq, {**samples, "tau_foo": samples["t_s"]}, estimates)
    with pytest.raises(StoreInputError, match="theta_rad"):
        chunks.normalize(seq, {**samples, "theta_rad": samples["t_s"][:5]}, estimates)
    with pytest.raises(StoreInputError, match="t_s"):
        chunks.normalize(seq, {k: v for k, v in samples.items() if k != "t_s"}, estimates)
    with pytest.raises(StoreInputError, match="seq"):
        chunks.normalize(samples["t_s"], samples, estimates)
