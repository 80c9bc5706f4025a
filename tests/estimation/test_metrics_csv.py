"""Metrics (eq. 4.13, 5.1, lag) and the recording CSV contract."""

from __future__ import annotations

import io
import math

import numpy as np
import pytest

from estimation import metrics
from estimation.errors import RecordingError
from sessions.recording_csv import parse_recording, read_recording, write_csv_atomic

HEADER = "t_s,theta_rad,theta_dot_rad_s,tau_robot_nm,tau_ext_nm,phase\n"


def _csv(rows: list[str], header: str = HEADER) -> io.StringIO:
    return io.StringIO(header + "".join(r + "\n" for r in rows))


def _good_rows(n=10):
    return [f"{i * 0.0005:.4f},0.0,0.0,1.0,0.5,1" for i in range(n)]


def test_rmse_closed_form():
    assert metrics.rmse(np.array([1.0, 3.0]), np.array([0.0, 0.0])) == pytest.approx(
        math.sqrt(5.0))


def test_rms_error_percent_eq_5_1():
    est = np.full(100, 0.6)
    robot = np.full(100, 1.0)
    assert metrics.rms_error_percent(est, robot) == pytest.approx(40.0)


def test_eq_5_1_is_not_given_where_the_robot_applies_no_torque():
    """An idle phase: the robot's torque is sensor noise (0.05 N m), the estimate the
    subject's small torque (1 N m): eq. 5.1 would say about 2000 %; it says nothing, in
    the batch, the running and the stored figures alike."""
    from sessions.store.metrics_stream import Accumulator

    def stored(est, robot):
        n = est.size
        nan = np.full(n, np.nan)
        acc = Accumulator()
        acc.add({"t_s": np.arange(n) * 0.0005, "tau_ankle_nm": est, "tau_robot_nm": robot,
                 "tau_ext_nm": nan, "tau_active_nm": est, "tau_passive_nm": nan,
                 "theta_rad": np.zeros(n), "held": nan, "tau_ankle_lo_nm": nan,
                 "tau_ankle_hi_nm": nan, "tau_ankle_min_nm": nan, "tau_ankle_max_nm": nan})
        return acc.result()["e_percent"]

    rng = np.random.default_rng(0)
    n = 4000
    robot = 0.05 * rng.standard_normal(n)
    est = 1.0 + 0.05 * rng.standard_normal(n)
    assert math.isnan(metrics.rms_error_percent(est, robot))
    run = metrics.RunningError()
    run.add(est, robot, np.full(n, np.nan))
    assert run.e_percent() is None
    assert stored(est, robot) is None
    # just above the floor it is given again, in all three
    robot = np.full(n, metrics.E_MIN_ROBOT_RMS_NM * 1.01)
    e = metrics.rms_error_percent(est, robot)
    run = metrics.RunningError()
    run.add(est, robot, np.full(n, np.nan))
    assert e == pytest.approx(run.e_percent()) == pytest.approx(stored(est, robot))


@pytest.mark.parametrize("lag_s", [0.0, 0.1234, 0.35])
def test_time_lag_of_a_delayed_sine(lag_s):
    dt = 0.0005
    t = np.arange(0, 12, dt)
    w = 2 * np.pi * 0.25
    ref = np.sin(w * t)
    est = np.sin(w * (t - lag_s))
    assert metrics.time_lag_s(est, ref, dt) == pytest.approx(lag_s, abs=2e-3)


def _lag_by_full_correlation(est, ref, dt_s, max_lag_s=2.0):
    """The lag as first written: scipy.signal.correlate over every lag, then the window
    and the correlation coefficients from prefix sums."""
    from scipy import signal
    ok = np.isfinite(est) & np.isfinite(ref)
    est, ref = est[ok] - est[ok].mean(), ref[ok] - ref[ok].mean()
    n = est.size
    xc = signal.correlate(est, ref, mode="full", method="fft")
    lags = signal.correlation_lags(n, n, mode="full")
    window = np.abs(lags) <= min(int(round(max_lag_s / dt_s)), n - 3)
    lags, sxy = lags[window], xc[window]
    c1, c2 = (np.concatenate(([0.0], np.cumsum(v))) for v in (est, est * est))
    d1, d2 = (np.concatenate(([0.0], np.cumsum(v))) for v in (ref, ref * ref))
    pos, neg, m = np.maximum(lags, 0), np.maximum(-lags, 0), n - np.abs(lags)
    sx, sxx = c1[pos + m] - c1[pos], c2[pos + m] - c2[pos]
    sy, syy = d1[neg + m] - d1[neg], d2[neg + m] - d2[neg]
    var = np.maximum(sxx - sx * sx / m, 1e-300) * np.maximum(syy - sy * sy / m, 1e-300)
    xc = (sxy - sx * sy / m) / np.sqrt(var)
    k = int(np.argmax(xc))
    frac = 0.0
    if 0 < k < xc.size - 1:
        y0, y1, y2 = xc[k - 1], xc[k], xc[k + 1]
        frac = 0.5 * (y0 - y2) / (y0 - 2.0 * y1 + y2)
    return float((lags[k] + frac) * dt_s)


@pytest.mark.parametrize("n, shift", [(60_000, 7), (12_345, -40), (500, 3), (5_000, 0)])
def test_time_lag_equals_the_full_cross_correlation(n, shift):
    rng = np.random.default_rng(n)
    ref = np.sin(2 * np.pi * 1.3 * np.arange(n) / 2000.0) + 0.3 * rng.standard_normal(n)
    est = np.roll(ref, shift) + 0.05 * rng.standard_normal(n)
    est[rng.random(n) < 0.02] = np.nan
    # the same lag in exact arithmetic; the correlations come by two FFT routes (ours and
    # scipy.signal.correlate's), so allow their rounding: 1e-9 relative, 1e-12 s absolute
    # (2e-9 of a sample) for the lag near 0
    assert metrics.time_lag_s(est, ref, 0.0005) == pytest.approx(
        _lag_by_full_correlation(est, ref, 0.0005), rel=1e-9, abs=1e-12)


def test_summarize_per_phase():
    t = np.arange(4) * 0.5
    out = metrics.summarize(t, np.zeros(4), np.ones(4), np.array([1, 1, 2, 2.0]),
                            np.zeros(4), np.array([1, 1, 2, 2.0]),
                            tau_ext_nm=np.array([1, 1, 1, 1.0]), phase=["1", "1", "2", "2"])
    assert [p["phase"] for p in out["phases"]] == ["1", "2"]
    assert out["phases"][0]["rmse_nm"] == 0.0
    assert out["phases"][1]["rmse_nm"] == pytest.approx(1.0)


def test_reads_reference_recording(recordings_dir):
    rec = read_recording(recordings_dir / "mockup-test2-light-friction.csv.gz")
    assert len(rec) == 72000
    assert rec.sample_rate_hz == pytest.approx(2000.0)
    assert set(rec.phase) == {"1", "2", "3"}


@pytest.mark.parametrize("rows,header,match", [
    (["0,0,0"], "t_s,theta_rad,theta_dot_rad_s\n", "column 'tau_robot_nm'.*missing"),
    (_good_rows(3) + ["0.0015,abc,0,1,0.5,1"], HEADER, "row 5, column 'theta_rad'.*'abc'"),
    (_good_rows(3) + ["0.0015,nan,0,1,0.5,1"], HEADER, "row 5, column 'theta_rad'.*NaN"),
    (_good_rows(3) + ["0.0010,0,0,1,0.5,1"], HEADER, "row 5, column 't_s'.*increase"),
    ([f"{i * 0.001:.4f},0,0,1,0.5,1" for i in range(10)], HEADER, "sample rate is 1000 Hz"),
    (_good_rows(3) + ["0.0015,0,0,1"], HEADER, "row 5.*expected 6 fields"),
])
def test_broken_csv_names_row_and_column(rows, header, match):
    with pytest.raises(RecordingError, match=match):
        parse_recording(_csv(rows, header))


def test_optional_empty_is_nan_and_extra_kept():
    rows = [f"{i * 0.0005:.4f},0,0,1,,1,7" for i in range(5)]
    rec = parse_recording(_csv(rows, HEADER.strip() + ",emg_mv\n"))
    assert np.isnan(rec.tau_ext_nm).all()
    np.testing.assert_array_equal(rec.extra["emg_mv"], 7.0)


def test_atomic_write_round_trip(tmp_path):
    out = tmp_path / "o.csv"
    t = np.arange(5) * 0.0005
    write_csv_atomic(out, {"t_s": t, "theta_rad": t * 2, "theta_dot_rad_s": t,
                           "tau_robot_nm": t, "phase": np.array(list("aabbb"), dtype=object)})
    rec = read_recording(out)
    np.testing.assert_allclose(rec.theta_rad, t * 2)
    assert list(rec.phase) == list("aabbb")
    assert [p.name for p in tmp_path.iterdir()] == ["o.csv"]


def test_atomic_write_values_and_precision(tmp_path):
    # 9 decimals (rounded), NaN/inf kept, huge values by the general path, ints as ints
    from sessions.recording_csv import format_columns
    t = np.arange(6) * 0.0005
    x = np.array([1.2345678915e-5, -0.0000000004, np.nan, 3e12, -np.inf, 123.4567890126])
    cols = {"t_s": t, "theta_rad": x, "theta_dot_rad_s": t, "tau_robot_nm": t,
            "count": np.array([0, -1, 2**40, 3, 4, 5]),
            "phase": np.array(["passive", "passive", "a,b", "a,b", "", "x"], dtype=object)}
    rows = "".join(format_columns(cols)).splitlines()
    assert rows[0] == "t_s,theta_rad,theta_dot_rad_s,tau_robot_nm,count,phase"
    assert [r.split(",")[1] for r in rows[1:]] == ["0.000012346", "0", "nan", "3e+12", "-inf",
                                                   "123.456789013"]
    assert [r.split(",")[4:] for r in rows[1:4]] == [["0", "passive"], ["-1", "passive"],
                                                     [str(2**40), "a_b"]]
    out = tmp_path / "v.csv"
    rng = np.random.default_rng(1)
    t = np.arange(20_000) * 0.0005
    y = rng.standard_normal(t.size) * 10.0 ** rng.integers(-6, 3, t.size)
    write_csv_atomic(out, {"t_s": t, "theta_rad": y, "theta_dot_rad_s": -y, "tau_robot_nm": y})
    rec = read_recording(out)
    np.testing.assert_allclose(rec.t_s, t, atol=1e-12, rtol=0)
    np.testing.assert_allclose(rec.theta_rad, y, atol=5.001e-10, rtol=0)
    np.testing.assert_allclose(rec.theta_dot_rad_s, -y, atol=5.001e-10, rtol=0)


def test_bom_and_crlf_are_read(tmp_path):
    path = tmp_path / "excel.csv"
    rows = "".join(f"{i * 0.0005:.4f},0.1,0.0,1.0,0.5,passive\r\n" for i in range(10))
    path.write_bytes(b"\xef\xbb\xbf" + (HEADER.replace("\n", "\r\n") + rows).encode())
    rec = read_recording(path)
    assert len(rec) == 10
    np.testing.assert_array_equal(rec.theta_rad, 0.1)
    assert set(rec.phase) == {"passive"}
