"""The recording CSV fast path gives the strict parser's arrays, or defers to it."""

from __future__ import annotations

import io

import numpy as np
import pytest

from estimation.errors import RecordingError
from sessions import recording_csv as rc

HEADER = "t_s,theta_rad,theta_dot_rad_s,tau_robot_nm,theta_ref_rad,tau_ext_nm,phase,note_x\n"


def _rows(n=50, phase=lambda k: "passive" if k < 20 else "active-1"):
    return [f"{k * 5e-4:.10g},{0.01 * k:.6g},{-0.2:.3g},{1e-3 * k:.6e},0,nan,{phase(k)},{k}\n"
            for k in range(n)]


def _same(a, b):
    for name in ("t_s", "theta_rad", "theta_dot_rad_s", "tau_robot_nm", "theta_ref_rad",
                 "tau_ext_nm"):
        x, y = getattr(a, name), getattr(b, name)
        assert (x is None) == (y is None)
        if x is not None:
            np.testing.assert_array_equal(x, y)
            assert x.dtype == y.dtype and x.flags.c_contiguous
    assert (a.phase is None) == (b.phase is None)
    if a.phase is not None:
        assert a.phase.dtype == object and list(a.phase) == list(b.phase)
    assert a.extra.keys() == b.extra.keys()
    for k in a.extra:
        np.testing.assert_array_equal(a.extra[k], b.extra[k])


@pytest.mark.parametrize("text", [
    HEADER + "".join(_rows()),
    (HEADER + "".join(_rows())).replace("\n", "\r\n"),
    HEADER + "".join(_rows()[:10]) + "\n" + "".join(_rows()[10:]),
    HEADER + "".join(_rows()).rstrip("\n"),
    HEADER.replace(",phase", "") .replace(",note_x", "")
    + "".join(",".join(r.split(",")[:6]) + "\n" for r in _rows()),
    HEADER + "".join(_rows(phase=lambda k: str(k % 3))),
])
def test_fast_path_equals_strict(tmp_path, monkeypatch, text):
    monkeypatch.setattr(rc, "_CHUNK_CHARS", 300)   # many chunks
    path = tmp_path / "r.csv"
    path.write_text(text, newline="")
    fast = rc._parse_clean(rc._open_text(path), sample_rate_hz=2000.0)
    assert fast is not None
    _same(fast, rc.parse_recording(io.StringIO(text, newline=""), sample_rate_hz=2000.0))
    _same(rc.read_recording(path), fast)


@pytest.mark.parametrize("mutate,match", [
    (lambda r: r[:5] + ['0.0025,"1",0,0,0,0,passive,1\n'] + r[6:], None),
    (lambda r: r[:5] + ["0.0025,1,0,0,0,0,passive,1,9\n"] + r[6:], "row 7: expected 8 fields"),
    (lambda r: r[:5] + ["0.0025,1,0,0,0,0,passive\n"] + r[6:], "row 7: expected 8 fields"),
    (lambda r: r[:5] + ["0.0025,1,0,,0,0,passive,1\n"] + r[6:], "row 7, column 'tau_robot_nm'"),
    (lambda r: r[:5] + ["0.0025,1,inf,0,0,0,passive,1\n"] + r[6:],
     "row 7, column 'theta_dot_rad_s'"),
    (lambda r: r[:5] + ["0.0025,1,0,0,0,0,passive,x\n"] + r[6:], "row 7, column 'note_x'"),
    (lambda r: r[:5] + ["#0.0025,1,0,0,0,0,passive,1\n"] + r[6:], "row 7, column 't_s'"),
])
def test_unclean_files_go_to_the_strict_parser(tmp_path, mutate, match):
    path = tmp_path / "r.csv"
    path.write_text(HEADER + "".join(mutate(_rows())))
    assert rc._parse_clean(rc._open_text(path), sample_rate_hz=2000.0) is None
    if match is None:
        assert len(rc.read_recording(path)) == 50
    else:
        with pytest.raises(RecordingError, match=match):
            rc.read_recording(path)


def test_reference_recordings_read_identically(recordings_dir):
    for path in sorted(recordings_dir.glob("*.csv.gz")):
        if path.name.endswith(".truth.csv.gz"):
            continue
        fast = rc._parse_clean(rc._open_text(path), sample_rate_hz=None)
        assert fast is not None, path.name
        with rc._open_text(path) as fh:
            _same(fast, rc.parse_recording(fh, sample_rate_hz=None))
