"""Wire protocol v1: round trips, every rejection reason, random bytes, eq. 3.1-3.2 and 4.1-4.2."""

from __future__ import annotations

import math
import struct

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from server.live import wire
from server.live.wire import FrameError


def _samples(n: int, first_seq: int = 7, seed: int = 0) -> tuple[bytes, np.ndarray]:
    rng = np.random.default_rng(seed)
    cols = rng.normal(size=(6, n))
    cols[0] = np.arange(n) * 0.0005
    return wire.encode_samples(first_seq, *cols), cols


def test_header_and_record_sizes_match_the_contract():
    assert wire.HEADER_SIZE == 16
    assert wire.SAMPLE_DTYPE.itemsize == 48
    assert wire.ESTIMATE_DTYPE.itemsize == 40
    assert wire.RAW_ACTUATOR_DTYPE.itemsize == 72
    assert wire.LOAD_CELL_DTYPE.itemsize == 48
    assert wire.ESTIMATE_V2_DTYPE.itemsize == 96
    assert wire.ESTIMATE_V3_DTYPE.itemsize == 112


def test_sample_frame_bytes_are_the_documented_layout():
    # Hand-packed with struct, independently of numpy: header <BBHIQ then six <d.
    payload = wire.encode_samples(42, 1.5, 0.1, -0.2, 3.0, np.nan, 0.25)
    head = struct.pack("<BBHIQ", 1, 1, 1, 0, 42)
    body = struct.pack("<6d", 1.5, 0.1, -0.2, 3.0, math.nan, 0.25)
    assert payload[:16] == head
    assert payload[16:16 + 32] == body[:32]
    assert math.isnan(struct.unpack_from("<d", payload, 16 + 32)[0])
    assert payload[16 + 40:] == body[40:]
    assert payload.hex() == (
        "01" "01" "0100" "00000000" "2a00000000000000"        # header: v1, kind 1, 1, 0, seq 42
        "000000000000f83f" "9a9999999999b93f" "9a9999999999c9bf"  # 1.5, 0.1, -0.2
        "0000000000000840" "000000000000f87f" "000000000000d03f")  # 3.0, NaN, 0.25


@pytest.mark.parametrize("n", [1, 3, 1000])
def test_sample_round_trip(n):
    payload, cols = _samples(n)
    frame = wire.decode_samples(payload)
    assert frame.first_seq == 7 and frame.count == n and frame.end_seq == 7 + n
    for name, col in zip(wire.SAMPLE_FIELDS, cols, strict=True):
        np.testing.assert_array_equal(frame.records[name], col)


def test_estimate_round_trip_keeps_nan_std():
    t = np.arange(5) * 0.0005
    payload = wire.encode_estimates(100, t, t + 1, t + 2, t + 3)
    frame = wire.decode_estimates(payload)
    assert frame.first_seq == 100 and frame.count == 5
    np.testing.assert_array_equal(frame.records["tau_active_nm"], t + 3)
    assert np.isnan(frame.records["tau_ankle_std_nm"]).all()
    with pytest.raises(FrameError, match="kind"):
        wire.decode_samples(payload)
    with pytest.raises(FrameError, match="kind"):
        wire.decode_estimates(_samples(2)[0])


def _tamper(payload: bytes, offset: int, fmt: str, value) -> bytes:
    out = bytearray(payload)
    struct.pack_into(fmt, out, offset, value)
    return bytes(out)


GOOD = _samples(4)[0]


@pytest.mark.parametrize("payload, reason", [
    (b"", "short"),
    (GOOD[:15], "short"),
    (_tamper(GOOD, 0, "<B", 2), "version"),
    (_tamper(GOOD, 1, "<B", 9), "kind"),
    (_tamper(GOOD, 1, "<B", 0), "kind"),
    (_tamper(GOOD, 2, "<H", 0), "count"),
    (_tamper(GOOD, 2, "<H", 1001), "count"),
    (_tamper(GOOD, 2, "<H", 5), "length"),
    (GOOD + b"\0", "length"),
    (GOOD[:-1], "length"),
    (_tamper(GOOD, 4, "<I", 1), "flags"),
    (_tamper(GOOD, 8, "<Q", 2**64 - 2), "seq"),
    (_tamper(GOOD, 16 + 48 * 2 + 8, "<d", math.nan), "non_finite"),   # theta_rad
    (_tamper(GOOD, 16 + 48 * 3 + 24, "<d", math.inf), "non_finite"),  # tau_robot_nm
    (_tamper(GOOD, 16, "<d", -math.inf), "non_finite"),               # t_s
])
def test_every_rejection_reason(payload, reason):
    with pytest.raises(FrameError) as info:
        wire.decode_samples(payload)
    assert info.value.reason == reason
    assert reason in wire.REASONS


def test_optional_channels_may_be_nan():
    payload = _tamper(_tamper(GOOD, 16 + 32, "<d", math.nan), 16 + 40, "<d", math.nan)
    frame = wire.decode_samples(payload)
    assert np.isnan(frame.records["theta_ref_rad"][0])


def test_robot_id_rule():
    assert wire.check_robot_id("robot_1-A") == "robot_1-A"
    assert wire.check_robot_id("x" * 64)
    for bad in ("", "x" * 65, "a/b", "a b", "é", "*", "a.b"):
        with pytest.raises(FrameError) as info:
            wire.check_robot_id(bad)
        assert info.value.reason == "robot_id"
    assert wire.robot_id_from_key("talus/robots/r1/samples") == "r1"
    with pytest.raises(FrameError):
        wire.robot_id_from_key("talus/robots/r1/x/samples")


@settings(max_examples=400, deadline=None)
@given(st.binary(max_size=200))
def test_random_bytes_raise_only_frame_error(data):
    for decode in (wire.decode_samples, wire.decode_estimates,
                   wire.decode_interval_estimates):
        try:
            decode(data)
        except FrameError as exc:
            assert exc.reason in wire.REASONS


@settings(max_examples=200, deadline=None)
@given(st.integers(0, 255), st.integers(0, 255), st.integers(0, 2000),
       st.integers(0, 2**32 - 1), st.integers(0, 2**64 - 1), st.binary(max_size=600))
def test_random_headers_raise_only_frame_error(version, kind, count, flags, seq, body):
    data = struct.pack("<BBHIQ", version, kind, count, flags, seq) + body
    geometry = wire.RobotGeometry(x_length_m=0.1)
    try:
        frame = wire.decode_samples(data, geometry)
    except FrameError as exc:
        assert exc.reason in wire.REASONS
    else:
        assert np.isfinite(frame.records.view("<f8").reshape(-1, 6)[:, :4]).all()


def test_raw_actuator_frame_uses_eq_3_1_and_3_2():
    geometry = wire.RobotGeometry(x_length_m=0.2, theta_offset_rad=0.05)
    raw = np.zeros(3, wire.RAW_ACTUATOR_DTYPE)
    raw["t_s"] = [0.0, 0.0005, 0.001]
    raw["x_left_m"] = [0.01, 0.02, -0.03]
    raw["x_right_m"] = [0.01, 0.0, -0.01]
    raw["v_left_m_s"] = [0.1, 0.0, 0.0]
    raw["v_right_m_s"] = [0.1, 0.2, 0.0]
    raw["f_left_n"] = [10.0, -5.0, 0.0]
    raw["f_right_n"] = [20.0, -5.0, 1.0]
    raw["theta_ref_rad"] = np.nan
    raw["tau_ext_nm"] = np.nan
    payload = wire.encode_records(wire.KIND_RAW_ACTUATOR, 0, raw)
    with pytest.raises(FrameError) as info:
        wire.decode_samples(payload)
    assert info.value.reason == "geometry"
    frame = wire.decode_samples(payload, geometry)
    assert frame.kind == wire.KIND_RAW_ACTUATOR
    # tau = (F_R + F_L) x_length: 30 N * 0.2 m = 6 N m
    np.testing.assert_allclose(frame.records["tau_robot_nm"], [6.0, -2.0, 0.2])
    # theta = offset + atan((X_R + X_L) / x_length): atan(0.1) + 0.05
    np.testing.assert_allclose(frame.records["theta_rad"][0], 0.05 + math.atan(0.1))
    np.testing.assert_allclose(frame.records["theta_rad"][2], 0.05 + math.atan(-0.2))
    # theta_dot against a finite difference of eq. 3.2
    h = 1e-7
    u0, u1 = (0.02) / 0.2, (0.02 + 0.2 * h) / 0.2
    np.testing.assert_allclose(frame.records["theta_dot_rad_s"][0],
                               (math.atan(u1) - math.atan(u0)) / h, rtol=1e-5)


def test_load_cell_volts_frame_uses_eq_4_1_and_4_2():
    raw = np.zeros(2, wire.LOAD_CELL_DTYPE)
    raw["load_cell_v"] = [2.0, 97.487 / 48.577]
    payload = wire.encode_records(wire.KIND_LOAD_CELL_VOLTS, 5, raw)
    frame = wire.decode_samples(payload)
    np.testing.assert_allclose(frame.records["tau_ext_nm"],
                               [(48.577 * 2.0 - 97.487) * 0.15, 0.0], atol=1e-12)


def test_geometry_json_is_checked_by_field():
    g = wire.RobotGeometry.from_json('{"x_length_m": 0.1, "load_cell": {"lever_arm_m": 0.2}}')
    assert g.load_cell_lever_arm_m == 0.2 and g.load_cell_gain_n_per_v == 48.577
    with pytest.raises(ValueError, match="x_length_m"):
        wire.RobotGeometry.from_dict({})
    with pytest.raises(ValueError, match="x_length_m"):
        wire.RobotGeometry.from_dict({"x_length_m": -1})


def test_alert_and_status_json():
    msg = wire.decode_json(wire.alert_message("r1", "robot_torque", "raised", 12, 0.006,
                                              24.0, 23.0, "N m"))
    assert msg == {"v": 1, "type": "alert", "robot_id": "r1", "kind": "robot_torque",
                   "state": "raised", "seq": 12, "t_s": 0.006, "value": 24.0, "limit": 23.0,
                   "unit": "N m", "session_id": None, "message": ""}
    status = wire.decode_json(wire.status_message("r1", gaps=np.int64(2), alive=True))
    assert status["gaps"] == 2 and status["type"] == "status"
