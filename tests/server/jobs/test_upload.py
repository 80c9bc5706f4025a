"""Upload bombs and over-long CSV fields: the identify upload is
inflated in bounded chunks; a bomb is a 422 naming ``file`` before any job is queued, and
a file that cannot be read fails its identification job with a clear ``file:`` message."""

from __future__ import annotations

import gzip
import io
import tracemalloc

import pytest

from sessions.inflate import InflateError, inflate

MB = 1024 * 1024


def _bomb(inflated_mb: int) -> bytes:
    buf = io.BytesIO()
    with gzip.GzipFile(fileobj=buf, mode="wb", compresslevel=9) as gz:
        zeros = b"0" * MB
        for _ in range(inflated_mb):
            gz.write(zeros)
    return buf.getvalue()


def test_a_bomb_is_refused_holding_at_most_the_limit():
    bomb = _bomb(200)                     # 200 MB of "0" in about 200 KB
    assert len(bomb) < 400 * 1024
    tracemalloc.start()
    try:
        with pytest.raises(InflateError, match="inflates more than 100 times"):
            inflate(bomb, max_bytes=512 * MB, max_ratio=100)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    # gzip.decompress would hold all 200 MB; the bounded inflate stops near the ratio
    # limit (100 x 200 KB = 20 MB) plus one chunk
    assert peak < 64 * MB, peak
    with pytest.raises(InflateError, match="more than 4194304 bytes"):
        inflate(bomb, max_bytes=4 * MB, max_ratio=1e9)


def test_inflate_reads_real_gzip_including_several_members():
    text = b"t_s,theta_rad\n" + b"".join(f"{i},0.{i}\n".encode() for i in range(1000))
    two = gzip.compress(text[:5000]) + gzip.compress(text[5000:])
    assert inflate(two, 10 * MB, 100) == text
    with pytest.raises(InflateError, match="not a readable gzip"):
        inflate(gzip.compress(text)[:-20], 10 * MB, 100)


def test_the_identify_route_refuses_a_bomb_with_422(client, auth, session, store):
    """Before any job is queued: the inflate limits are checked in the request."""
    sid = session["subject_id"]
    r = client.post(f"/api/v1/subjects/{sid}/profiles/identify", headers=auth["therapist"],
                    files={"file": ("bomb.csv.gz", _bomb(200), "application/gzip")},
                    data={"robot_id": "robot-sec", "kind": "impedance"})
    assert r.status_code == 422, r.text
    (d,) = r.json()["detail"]
    assert d["loc"] == ["file"] and "decompression bomb" in d["msg"]
    assert len(store.list_profiles(sid)) == 1          # nothing stored


def test_an_over_long_csv_field_fails_the_job_clearly_not_a_500(client, auth, session):
    """(The upload is identified as a background job: the message that was the 422's is
    the failed job's ``error``.)"""
    import csv

    from tests.support.jobs import follow
    sid = session["subject_id"]
    long_field = "1" * (csv.field_size_limit() + 10)
    body = f"t_s,theta_rad,theta_dot_rad_s,tau_robot_nm\n{long_field},0,0,0\n".encode()
    r = client.post(f"/api/v1/subjects/{sid}/profiles/identify", headers=auth["therapist"],
                    files={"file": ("long.csv", body, "text/csv")},
                    data={"robot_id": "robot-sec"})
    job = follow(client, r, auth["therapist"])
    assert job["state"] == "failed", job
    assert job["error"].startswith("file: not a readable CSV recording")
    assert f"at most {csv.field_size_limit()} characters" in job["error"]
