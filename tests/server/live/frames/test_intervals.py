"""The estimate frames with intervals end to end in the worker: kind 6 (95 % intervals,
held by friction, the proven band) and the kind 5 before it, which every reader still
reads. Bytes against docs/protocol.md's examples, round trips, the adapter's fallback and
split bands against hand computation, the worker publishing kind 2 unchanged beside kind 6
(its band the batch estimator's), the store link recording the intervals and the band,
and the active-torque alert's certainty."""

from __future__ import annotations

import math
import struct
from types import SimpleNamespace

import numpy as np
import pytest

from estimation.estimators import estimate_batch
from estimation.intervals import intervals_batch
from estimation.profile import Profile
from server.live import wire
from server.live.frames.alerts import AlertChecker
from server.live.frames.intervals_adapter import interval_fields, stiffness_se_nm_per_rad
from server.live.wire import FrameError
from server.live.worker import DEFAULT_PROFILE, Worker
from tests.server.live.conftest import FakeTransport

#: docs/protocol.md, "Kind 5", the example frame.
DOC_HEX = """
01 05 01 00 00 00 00 00 2a 00 00 00 00 00 00 00
00 00 00 00 00 00 f8 3f 00 00 00 00 00 00 e8 3f
00 00 00 00 00 00 d0 bf 00 00 00 00 00 00 f0 3f
00 00 00 00 00 00 f8 7f 00 00 00 00 00 00 0a c0
00 00 00 00 00 00 13 40 00 00 00 00 00 00 e0 bf
00 00 00 00 00 00 00 00 00 00 00 00 00 00 08 c0
00 00 00 00 00 00 13 40 01 00 00 00 00 00 00 00
"""

#: docs/protocol.md, "Kind 6", the example frame: kind 5's example with the proven band
#: [-6.5, 8.0] before the flag word.
DOC_HEX_V3 = """
01 06 01 00 00 00 00 00 2a 00 00 00 00 00 00 00
00 00 00 00 00 00 f8 3f 00 00 00 00 00 00 e8 3f
00 00 00 00 00 00 d0 bf 00 00 00 00 00 00 f0 3f
00 00 00 00 00 00 f8 7f 00 00 00 00 00 00 0a c0
00 00 00 00 00 00 13 40 00 00 00 00 00 00 e0 bf
00 00 00 00 00 00 00 00 00 00 00 00 00 00 08 c0
00 00 00 00 00 00 13 40 00 00 00 00 00 00 1a c0
00 00 00 00 00 00 20 40 01 00 00 00 00 00 00 00
"""
_EXAMPLE = (42, 1.5, 0.75, -0.25, 1.0, math.nan, -3.25, 4.75, -0.5, 0.0, -3.0, 4.75)


def test_kind5_bytes_are_the_documented_example():
    assert wire.ESTIMATE_V2_DTYPE.itemsize == 96
    payload = wire.encode_estimates_v2(42, 1.5, 0.75, -0.25, 1.0, math.nan, -3.25, 4.75,
                                       -0.5, 0.0, -3.0, 4.75, True)
    assert payload == bytes.fromhex(DOC_HEX)
    # packed independently of numpy: header <BBHIQ, eleven <d, one <Q
    head = struct.pack("<BBHIQ", 1, 5, 1, 0, 42)
    assert payload[:16] == head
    values = struct.unpack_from("<11dQ", payload, 16)
    assert values[:4] == (1.5, 0.75, -0.25, 1.0) and math.isnan(values[4])
    assert values[5:] == (-3.25, 4.75, -0.5, 0.0, -3.0, 4.75, 1)
    # the first 40 bytes of the record are kind 2's record of the same estimate
    v1 = wire.encode_estimates(42, 1.5, 0.75, -0.25, 1.0, math.nan)
    assert payload[16:56] == v1[16:56]


def test_kind6_bytes_are_the_documented_example():
    assert wire.ESTIMATE_V3_DTYPE.itemsize == 112
    payload = wire.encode_estimates_v3(*_EXAMPLE, -6.5, 8.0, True)
    assert payload == bytes.fromhex(DOC_HEX_V3)
    # packed independently of numpy: header <BBHIQ, thirteen <d, one <Q
    assert payload[:16] == struct.pack("<BBHIQ", 1, 6, 1, 0, 42)
    values = struct.unpack_from("<13dQ", payload, 16)
    assert values[11:] == (-6.5, 8.0, 1)
    # kind 5's float fields keep their offsets: only the flag word moves, behind the band
    v2 = wire.encode_estimates_v2(*_EXAMPLE, True)
    assert payload[2:16] == v2[2:16] and payload[16:104] == v2[16:104]


@pytest.mark.parametrize("n", [1, 3, 1000])
def test_kind6_round_trip(n):
    rng = np.random.default_rng(n)
    cols = rng.normal(size=(13, n))
    cols[0] = np.arange(n) * 0.0005
    cols[11, 1::2] = np.nan                      # a band absent on some samples
    held = rng.random(n) < 0.5
    payload = wire.encode_estimates_v3(9, *cols, held)
    for frame in (wire.decode_estimates_v3(payload), wire.decode_interval_estimates(payload)):
        assert frame.first_seq == 9 and frame.count == n
        assert frame.records.dtype == wire.ESTIMATE_V3_DTYPE
        for name, col in zip(wire.ESTIMATE_V3_FIELDS, cols, strict=True):
            np.testing.assert_array_equal(frame.records[name], col)
        np.testing.assert_array_equal(wire.held_flags(frame.records), held)


def test_a_kind5_frame_still_decodes_with_no_band():
    """An older worker's kind 5 reads as kind 6 with the proven band NaN (unknown)."""
    n = 7
    rng = np.random.default_rng(5)
    cols = rng.normal(size=(11, n))
    cols[0] = np.arange(n) * 0.0005
    held = np.arange(n) % 3 == 0
    frame = wire.decode_interval_estimates(wire.encode_estimates_v2(4, *cols, held))
    assert frame.first_seq == 4 and frame.records.dtype == wire.ESTIMATE_V3_DTYPE
    for name, col in zip(wire.ESTIMATE_V2_FIELDS, cols, strict=True):
        np.testing.assert_array_equal(frame.records[name], col)
    for name in wire.BAND_FIELDS:
        assert np.isnan(frame.records[name]).all()
    np.testing.assert_array_equal(wire.held_flags(frame.records), held)


@pytest.mark.parametrize("n", [1, 3, 1000])
def test_kind5_round_trip(n):
    rng = np.random.default_rng(n)
    cols = rng.normal(size=(11, n))
    cols[0] = np.arange(n) * 0.0005
    cols[4, ::2] = np.nan                        # std absent on some samples
    held = rng.random(n) < 0.5
    frame = wire.decode_estimates_v2(wire.encode_estimates_v2(9, *cols, held))
    assert frame.first_seq == 9 and frame.count == n
    for name, col in zip(wire.ESTIMATE_V2_FIELDS, cols, strict=True):
        np.testing.assert_array_equal(frame.records[name], col)
    np.testing.assert_array_equal(wire.held_flags(frame.records), held)


def test_kind5_is_refused_where_kind_2_or_samples_are_expected():
    v2 = wire.encode_estimates_v2(0, [0.0, 0.0005], 1, 0, 1, np.nan, 0, 2, 0, 0, 0, 2, False)
    for decode in (wire.decode_estimates, wire.decode_samples):
        with pytest.raises(FrameError) as info:
            decode(v2)
        assert info.value.reason == "kind"
    with pytest.raises(FrameError) as info:
        wire.decode_estimates_v2(wire.encode_estimates(0, 0.0, 1, 0, 1))
    assert info.value.reason == "kind"
    with pytest.raises(FrameError) as info:
        wire.decode_estimates_v2(v2[:-8])
    assert info.value.reason == "length"
    bad = bytearray(v2)
    struct.pack_into("<d", bad, 16 + 96, math.nan)       # t_s of record 1
    with pytest.raises(FrameError) as info:
        wire.decode_estimates_v2(bytes(bad))
    assert info.value.reason == "non_finite"


def test_kind6_is_refused_where_kind_2_5_or_samples_are_expected():
    v3 = wire.encode_estimates_v3(0, [0.0, 0.0005], 1, 0, 1, np.nan, 0, 2, 0, 0, 0, 2, -1, 3,
                                  False)
    for decode in (wire.decode_estimates, wire.decode_samples, wire.decode_estimates_v2):
        with pytest.raises(FrameError) as info:
            decode(v3)
        assert info.value.reason == "kind"
    for decode in (wire.decode_estimates_v3, wire.decode_interval_estimates):
        with pytest.raises(FrameError) as info:
            decode(wire.encode_estimates(0, 0.0, 1, 0, 1))
        assert info.value.reason == "kind"
    with pytest.raises(FrameError) as info:
        wire.decode_interval_estimates(v3[:-8])
    assert info.value.reason == "length"
    bad = bytearray(v3)
    struct.pack_into("<d", bad, 16 + 112, math.inf)      # t_s of record 1
    with pytest.raises(FrameError) as info:
        wire.decode_interval_estimates(bytes(bad))
    assert info.value.reason == "non_finite"
    # a NaN band is no fault: only t_s is required
    struct.pack_into("<d", bad, 16 + 112, 0.0005)
    struct.pack_into("<2d", bad, 16 + 112 + 88, math.nan, math.nan)
    assert np.isnan(wire.decode_estimates_v3(bytes(bad)).records["tau_ankle_max_nm"][1])


# --- the adapter --------------------------------------------------------------------------

def test_adapter_falls_back_to_196_std_and_not_held():
    theta = np.array([0.1, -0.2, 0.0])
    out = SimpleNamespace(tau_ankle_nm=np.array([1.0, 2.0, 3.0]),
                          tau_ankle_std_nm=np.array([0.5, 0.1, np.nan]), extra={})
    iv = interval_fields(out, theta, 10.0, 1.0)
    np.testing.assert_allclose(iv.tau_ankle_lo_nm[:2], [1.0 - 1.959964 * 0.5, 2.0 - 0.1959964],
                               rtol=1e-6)
    np.testing.assert_allclose(iv.tau_ankle_hi_nm[:2], [1.0 + 1.959964 * 0.5, 2.0 + 0.1959964],
                               rtol=1e-6)
    assert np.isnan(iv.tau_ankle_lo_nm[2]) and np.isnan(iv.tau_ankle_hi_nm[2])
    assert not iv.held.any()
    # a covariance proves nothing: no band
    assert np.isnan(iv.tau_ankle_min_nm).all() and np.isnan(iv.tau_ankle_max_nm).all()
    # the split, and its bands by hand: passive -K theta +- 1.96 se_K |theta|
    np.testing.assert_allclose(iv.tau_passive_nm, [-1.0, 2.0, 0.0])
    np.testing.assert_allclose(iv.tau_active_nm, [2.0, 0.0, 3.0])
    half_p = 1.959964 * 1.0 * np.abs(theta)
    np.testing.assert_allclose(iv.tau_passive_hi_nm - iv.tau_passive_nm, half_p, rtol=1e-6)
    np.testing.assert_allclose(iv.tau_active_nm[0] - iv.tau_active_lo_nm[0],
                               math.hypot(1.959964 * 0.5, half_p[0]), rtol=1e-6)


def test_adapter_takes_the_estimators_interval_and_flag_when_given():
    out = SimpleNamespace(tau_ankle_nm=np.array([1.0, 2.0]),
                          tau_ankle_std_nm=np.array([np.nan, np.nan]),
                          extra={"tau_ankle_lo_nm": np.array([-3.0, 1.5]),
                                 "tau_ankle_hi_nm": np.array([4.0, 2.5]),
                                 "held": np.array([1.0, 0.0])})
    iv = interval_fields(out, np.zeros(2), 0.0, 0.0)
    np.testing.assert_array_equal(iv.tau_ankle_lo_nm, [-3.0, 1.5])
    np.testing.assert_array_equal(iv.tau_ankle_hi_nm, [4.0, 2.5])
    np.testing.assert_array_equal(iv.held, [True, False])
    # with no stiffness the active part is the ankle torque, band and all
    np.testing.assert_array_equal(iv.tau_active_lo_nm, [-3.0, 1.5])
    np.testing.assert_array_equal(iv.tau_active_hi_nm, [4.0, 2.5])
    # an interval of its own and no band: the band is unknown, not the interval
    assert np.isnan(iv.tau_ankle_min_nm).all() and np.isnan(iv.tau_ankle_max_nm).all()


def test_adapter_takes_the_band_and_widens_it_to_hold_a_widened_interval():
    """The band comes with the interval; where the interval was widened after the tracker
    (the online recalibration) the band widens with it, so min <= lo and hi <= max."""
    out = SimpleNamespace(tau_ankle_nm=np.array([1.0, 2.0, 3.0]),
                          tau_ankle_std_nm=np.full(3, np.nan),
                          tau_ankle_lo_nm=np.array([-3.0, 1.5, 0.0]),
                          tau_ankle_hi_nm=np.array([4.0, 2.5, 9.0]),
                          tau_ankle_min_nm=np.array([-5.0, 1.5, 1.0]),
                          tau_ankle_max_nm=np.array([6.0, 2.5, 8.0]),
                          held=np.array([True, False, True]))
    iv = interval_fields(out, np.zeros(3), 0.0, 0.0)
    np.testing.assert_array_equal(iv.tau_ankle_min_nm, [-5.0, 1.5, 0.0])
    np.testing.assert_array_equal(iv.tau_ankle_max_nm, [6.0, 2.5, 9.0])
    # the compiled fill of the worker's payloads writes the same
    from server.live.frames.intervals_adapter import IntervalSource
    src = IntervalSource(Profile.from_dict(DEFAULT_PROFILE), 0.0005)
    rec = wire.decode_estimates_v3(src.frames(0, [0.0, 0.0005, 0.001], out, np.zeros(3),
                                              np.zeros(3), np.zeros(3))[1]).records
    np.testing.assert_array_equal(rec["tau_ankle_min_nm"], iv.tau_ankle_min_nm)
    np.testing.assert_array_equal(rec["tau_ankle_max_nm"], iv.tau_ankle_max_nm)


def test_stiffness_standard_error_from_the_profile():
    body = dict(DEFAULT_PROFILE, stiffness_nm_per_rad=30.0)
    assert stiffness_se_nm_per_rad(Profile.from_dict(body)) == pytest.approx(0.05 * 30.0)
    body["provenance"] = {"uncertainties": {"stiffness_nm_per_rad": 0.7}}
    assert stiffness_se_nm_per_rad(Profile.from_dict(body)) == 0.7


def test_an_estimator_without_intervals_gets_the_tracker_beside_it():
    from server.live.frames.intervals_adapter import IntervalSource
    profile = Profile.from_dict(DEFAULT_PROFILE)
    rec = _records(400)
    args = (rec["theta_rad"], rec["theta_dot_rad_s"], rec["tau_robot_nm"])
    raw = estimate_batch("kalman", profile, *args)
    raw = raw.extra.get("tau_ankle_raw_nm", raw.tau_ankle_nm)
    src = IntervalSource(profile, 0.0005)
    parts = []
    for i in range(0, 400, 40):                        # frames, the tracker's state kept
        out = SimpleNamespace(tau_ankle_nm=raw[i:i + 40], tau_ankle_std_nm=np.full(40, 0.3))
        parts.append(src.frames(i, rec["t_s"][i:i + 40], out,
                                *(a[i:i + 40].copy() for a in args))[2])
    got = np.concatenate(parts)
    ref = intervals_batch(profile, *args, raw)
    np.testing.assert_allclose(got["tau_ankle_lo_nm"], ref.tau_ankle_lo_nm, rtol=1e-12,
                               atol=1e-12)
    np.testing.assert_allclose(got["tau_ankle_nm"], ref.tau_ankle_nm, rtol=1e-12, atol=1e-12)
    np.testing.assert_array_equal(wire.held_flags(got), ref.held)
    for name in wire.BAND_FIELDS:                      # the tracker's proven band too
        np.testing.assert_allclose(got[name], getattr(ref, name), rtol=1e-12, atol=1e-12)
    assert src.failures == 0


# --- the worker publishes both frames -----------------------------------------------------

def _records(n):
    rng = np.random.default_rng(1)
    rec = np.empty(n, wire.SAMPLE_DTYPE)
    rec["t_s"] = np.arange(n) * 0.0005
    rec["theta_rad"] = 0.2 * np.sin(np.arange(n) / 200)
    rec["theta_dot_rad_s"] = rng.normal(0, 0.1, n)
    rec["tau_robot_nm"] = rng.normal(0, 1, n)
    rec["theta_ref_rad"] = np.nan
    rec["tau_ext_nm"] = np.nan
    return rec


@pytest.mark.parametrize("estimator", ["kalman", "momentum"])
def test_worker_publishes_kind_2_unchanged_and_kind_6_beside_it(estimator):
    transport = FakeTransport()
    worker = Worker(transport, estimator=estimator)
    rec = _records(400)
    for i in range(0, 400, 40):
        worker.on_samples("talus/robots/w5/samples",
                          wire.encode_records(wire.KIND_SAMPLES, i, rec[i:i + 40]))
    worker._q.put((3, None, None, 0.0))     # the stop item: run() drains the queue, returns
    worker.run()
    v1 = [wire.decode_estimates(p) for p in transport.sent["talus/robots/w5/estimates"]]
    v2 = [wire.decode_estimates_v3(p) for p in transport.sent["talus/robots/w5/estimates2"]]
    assert [f.first_seq for f in v1] == [f.first_seq for f in v2] == list(range(0, 400, 40))
    a = np.concatenate([f.records for f in v1])
    b = np.concatenate([f.records for f in v2])
    profile = Profile.from_dict(DEFAULT_PROFILE)
    ref = estimate_batch(estimator, profile, rec["theta_rad"], rec["theta_dot_rad_s"],
                         rec["tau_robot_nm"])
    np.testing.assert_allclose(a["tau_ankle_nm"], ref.tau_ankle_nm, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(a["tau_passive_nm"], -profile.stiffness_nm_per_rad
                               * rec["theta_rad"], rtol=1e-12, atol=1e-15)
    for name in ("t_s", "tau_ankle_std_nm"):
        np.testing.assert_array_equal(a[name], b[name])
    # kind 6's interval is the estimator's own (estimation.intervals inside the registry),
    # or the tracker run beside an estimator without one: either way the stream in frames
    # equals one batch over the whole recording
    iv = ref if getattr(ref, "tau_ankle_lo_nm", None) is not None else intervals_batch(
        profile, rec["theta_rad"], rec["theta_dot_rad_s"], rec["tau_robot_nm"],
        ref.tau_ankle_nm)
    np.testing.assert_allclose(b["tau_ankle_nm"], iv.tau_ankle_nm, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(b["tau_ankle_lo_nm"], iv.tau_ankle_lo_nm, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(b["tau_ankle_hi_nm"], iv.tau_ankle_hi_nm, rtol=1e-12, atol=1e-12)
    np.testing.assert_array_equal(wire.held_flags(b), np.asarray(iv.held, dtype=bool))
    # the proven band: the batch estimator's, the same stream in frames as in one batch
    np.testing.assert_allclose(b["tau_ankle_min_nm"], iv.tau_ankle_min_nm, rtol=1e-12,
                               atol=1e-12)
    np.testing.assert_allclose(b["tau_ankle_max_nm"], iv.tau_ankle_max_nm, rtol=1e-12,
                               atol=1e-12)
    held = wire.held_flags(b)
    assert held.any() and not held.all()
    lo, hi, tau = b["tau_ankle_lo_nm"], b["tau_ankle_hi_nm"], b["tau_ankle_nm"]
    mn, mx = b["tau_ankle_min_nm"], b["tau_ankle_max_nm"]
    assert np.all(lo <= tau) and np.all(tau <= hi)
    assert np.all(mn <= lo) and np.all(hi <= mx)
    # held, after a break-away measured the torque, the interval is narrower than the band
    assert np.any(mx[held] - mn[held] > hi[held] - lo[held] + 1e-9)
    np.testing.assert_array_equal(mn[~held], lo[~held])     # moving: the band is the interval
    np.testing.assert_array_equal(mx[~held], hi[~held])
    assert np.all(b["tau_active_lo_nm"] <= b["tau_active_nm"])
    assert np.all(b["tau_active_nm"] <= b["tau_active_hi_nm"])
    np.testing.assert_allclose(b["tau_active_nm"], tau - b["tau_passive_nm"], atol=1e-12)


def test_store_link_records_the_intervals(tmp_path):
    from server.live.store_link import StoreLink
    from sessions.store import open_store
    store = open_store(data_dir=tmp_path)
    try:
        subject = store.create_subject({"code": "S5", "body_mass_kg": 60,
                                        "foot_length_m": 0.25, "affected_side": "left"})
        sess = store.start_session(subject["id"], "s5", "kalman", {})
        link = StoreLink(store, lambda rid, s: None, poll_s=0.05)
        link.start()
        link.add_robot("s5")                    # looks the live session up at once
        assert link.sync()
        n = 50
        t = np.arange(2 * n) * 0.0005
        held = np.arange(2 * n) % 2 == 0
        # kind 6 (this worker), then kind 5 (an older worker's records: no band)
        payload = wire.encode_estimates_v3(0, t[:n], 1.0, 0.5, 0.5, 0.2, 0.6, 1.4, 0.4, 0.6,
                                           0.0, 1.0, -2.5, 3.5, held[:n])
        est = np.frombuffer(payload, wire.ESTIMATE_V3_DTYPE, offset=wire.HEADER_SIZE)
        old = wire.encode_estimates_v2(n, t[n:], 1.0, 0.5, 0.5, 0.2, 0.6, 1.4, 0.4, 0.6, 0.0,
                                       1.0, held[n:])
        est_old = np.frombuffer(old, wire.ESTIMATE_V2_DTYPE, offset=wire.HEADER_SIZE)
        rec = _records(2 * n)
        rec["t_s"] = t
        link.record("s5", sess["id"], rec[:n], est, 0)
        link.record("s5", sess["id"], rec[n:], est_old, n)
        assert link.sync()
        link.stop()
        data = store.read_samples(sess["id"])
        assert data["t_s"].size == 2 * n
        np.testing.assert_allclose(data["tau_ankle_lo_nm"], 0.6, rtol=1e-6)
        np.testing.assert_allclose(data["tau_ankle_hi_nm"], 1.4, rtol=1e-6)
        np.testing.assert_array_equal(data["held"], held.astype(float))
        np.testing.assert_allclose(data["tau_active_hi_nm"], 1.0)
        np.testing.assert_array_equal(data["tau_ankle_min_nm"][:n], -2.5)
        np.testing.assert_array_equal(data["tau_ankle_max_nm"][:n], 3.5)
        assert np.isnan(data["tau_ankle_min_nm"][n:]).all()
        assert np.isnan(data["tau_ankle_max_nm"][n:]).all()
    finally:
        store.close()


# --- the active-torque alert: certainly or possibly beyond the limit ----------------------

def test_active_torque_alert_says_whether_the_limit_is_certainly_crossed():
    chk = AlertChecker("r1", active_torque_limit_nm=5.0, min_on_s=0.0, clear_hold_s=0.0)
    t = np.arange(6) * 0.0005
    z = np.zeros(6)
    active = np.array([0.0, 6.0, 0.0, 0.0, -7.0, 0.0])
    lo = np.array([-1.0, 2.0, -1.0, -1.0, -9.0, -1.0])     # sample 1: [2, 10] holds 5
    hi = np.array([1.0, 10.0, 1.0, 1.0, -5.5, 1.0])        # sample 4: [-9, -5.5] all beyond
    msgs = [wire.decode_json(m) for m in chk.check(0, t, z, z, active, lo, hi)]
    raised = [m for m in msgs if m["state"] == "raised"]
    assert [(m["seq"], m["certain"]) for m in raised] == [(1, False), (4, True)]
    assert raised[0]["interval"] == [2.0, 10.0]
    assert "may be over the subject's 5 N·m limit" in raised[0]["message"]
    assert "between 2.0 and 10.0 N·m" in raised[0]["message"]
    assert raised[1]["message"].startswith("Active torque 7.0 N·m is over the subject's 5 N·m")
    # without an interval (an estimator without one) the alert is as before
    chk2 = AlertChecker("r2", active_torque_limit_nm=5.0, min_on_s=0.0, clear_hold_s=0.0)
    (m,) = [wire.decode_json(x) for x in chk2.check(0, t[:2], z[:2], z[:2], active[:2],
                                                       np.full(2, np.nan), np.full(2, np.nan))]
    assert "certain" not in m
    assert m["message"] == "Active torque 6.0 N·m is over the subject's 5 N·m limit: ask the " \
        "subject to ease off."
