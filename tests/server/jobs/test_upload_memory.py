"""The decompression budget is the job's memory: an upload well under the upload size and
both inflate limits (1.16 MB of gzip, ratio 35, 40 MB of CSV, 3 M rows) is read row by
row into arrays, and refused at the row limit, with a bounded peak of memory; a file
with no line break is refused without being held whole."""

from __future__ import annotations

import gzip
import tracemalloc

import numpy as np
import pytest
from fastapi.testclient import TestClient

from tests.support.jobs import follow
from tests.support.secure_app import build_app, make_settings, token

#: the peak of Python and numpy allocations a refused bomb may take (the code before
#: this limit took about 500 MB on this file; the rows it may keep are 100 000 x 4 x 8 B)
PEAK_BYTES = 64 * 1024 * 1024
MAX_ROWS = 100_000
#: the peak a 24 MB line may take: the upload, the fast path's 4 M-character chunk and a
#: few 256 K line reads (the code before held the whole text three times, about 75 MB)
LINE_PEAK_BYTES = 32 * 1024 * 1024


def _bomb() -> bytes:
    rng = np.random.default_rng(7)
    parts = [b"t_s,theta_rad,theta_dot_rad_s,tau_robot_nm\n"]
    block = b"0.0005,0,0,0\n" * 19
    for v in rng.integers(0, 10**9, size=150_000):
        parts.append(block + b"0.0005,0,0,%d\n" % v)
    return gzip.compress(b"".join(parts), 6)


@pytest.fixture()
def api(store, users):
    settings = make_settings(identify_max_rows=MAX_ROWS)
    app = build_app(store, settings)
    with TestClient(app, base_url="http://testserver") as c:
        yield c, {"Authorization": f"Bearer {token(settings, users['therapist'])}"}


def _identify(c, headers, sid, name, body):
    r = c.post(f"/api/v1/subjects/{sid}/profiles/identify", headers=headers,
               files={"file": (name, body, "application/gzip")}, data={"robot_id": "robot-sec"})
    return follow(c, r, headers)


def test_a_bomb_under_every_limit_is_refused_at_the_row_limit(api, session, store):
    c, headers = api
    raw = _bomb()
    assert len(raw) < 2 * 1024 * 1024                 # under the upload limit (8 MB here)
    tracemalloc.start()
    try:
        job = _identify(c, headers, session["subject_id"], "bomb.csv.gz", raw)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert job["state"] == "failed", job
    assert f"more than {MAX_ROWS} sample rows" in job["error"]
    assert peak < PEAK_BYTES, f"peak {peak / 2**20:.0f} MB"
    assert len(store.list_profiles(session["subject_id"])) == 1     # nothing stored


def test_a_file_without_line_breaks_is_not_held_whole(api, session):
    c, headers = api
    digits = np.frombuffer(b"0," * 12_000_000, dtype=np.uint8).copy()  # 24 MB, one line
    digits[::20] = np.random.default_rng(3).integers(48, 58, size=digits[::20].size)
    body = gzip.compress(b"t_s,theta_rad,theta_dot_rad_s,tau_robot_nm\n" + digits.tobytes())
    tracemalloc.start()
    try:
        job = _identify(c, headers, session["subject_id"], "one-line.csv.gz", body)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert job["state"] == "failed", job
    assert peak < LINE_PEAK_BYTES, f"peak {peak / 2**20:.0f} MB"


def test_a_plain_recording_streams_the_same_arrays(tmp_path):
    """Two routes that must agree: the file reader and the upload's stream."""
    from sessions.inflate import open_text
    from sessions.recording_csv import read_recording, read_recording_stream
    t = np.arange(5000) / 2000.0
    text = "t_s,theta_rad,theta_dot_rad_s,tau_robot_nm,phase\n" + "".join(
        f"{a:.6f},{np.sin(a):.6f},{np.cos(a):.6f},{a * 2:.6f},passive\n" for a in t)
    path = tmp_path / "r.csv.gz"
    path.write_bytes(gzip.compress(text.encode()))
    a = read_recording(path, sample_rate_hz=None)
    b = read_recording_stream(lambda: open_text(path.read_bytes(), 10**9, 1000.0),
                              sample_rate_hz=None, max_rows=5000)
    for name in ("t_s", "theta_rad", "theta_dot_rad_s", "tau_robot_nm"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    assert list(a.phase) == list(b.phase)
