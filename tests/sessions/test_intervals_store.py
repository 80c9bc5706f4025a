"""The 95 % intervals and the proven band in the store: chunks (codec s3z; old s2z and s1z
chunks still read, without what they did not hold), the decimated bands' envelopes,
exports, the per-phase observable share and coverage and the two levels' widths, and the
worker's stream recorded as the batch estimator gives it."""

from __future__ import annotations

import io
import zlib

import numpy as np
import pytest
import sqlalchemy as sa

from sessions import chunks, exports, samples
from sessions.models import Chunk
from sessions.recording_csv import parse_recording
from sessions.store.metrics import MIN_OBSERVABLE_SHARE, band_summary, observability
from tests.support.store import EXAMPLE_SUBJECT as SUBJECT
from tests.support.store import synthetic_stream


def _intervals(est: dict, smp: dict, held: np.ndarray, half: np.ndarray) -> dict:
    """Interval channels around the synthetic stream's estimate."""
    tau = est["tau_ankle_nm"]
    return {**est, "tau_ankle_lo_nm": tau - half, "tau_ankle_hi_nm": tau + half,
            "held": held.astype(float),
            "tau_passive_lo_nm": est["tau_passive_nm"] - 0.01,
            "tau_passive_hi_nm": est["tau_passive_nm"] + 0.01,
            "tau_active_lo_nm": est["tau_active_nm"] - half,
            "tau_active_hi_nm": est["tau_active_nm"] + half}


def _band(est: dict, held: np.ndarray, half: np.ndarray) -> dict:
    """The proven band: the interval while moving, three times as wide while held."""
    tau = est["tau_ankle_nm"]
    wide = np.where(held, 3.0 * half, half)
    return {**est, "tau_ankle_min_nm": tau - wide, "tau_ankle_max_nm": tau + wide}


def _s1z_blob(seq: np.ndarray, t: np.ndarray, cols: dict,
              channels: tuple = chunks.CHANNELS_V1) -> bytes:
    """A chunk as an older codec wrote it: the codec before the intervals (nine float32
    channels), or with ``chunks.CHANNELS_V2`` the one before the proven band (s2z)."""
    dseq = np.concatenate([[0], np.diff(seq)]).astype(np.int64)
    tbits = t.astype(np.float64).view(np.int64)
    dt = np.concatenate([[tbits[0]], np.diff(tbits)]).astype(np.int64)
    parts = [chunks._shuffle(dseq), chunks._shuffle(dt)]
    parts += [chunks._shuffle(np.asarray(cols[c], dtype=np.float32)) for c in channels]
    return zlib.compress(b"".join(parts))


def test_intervals_round_trip_and_old_chunks_still_read(store):
    s = store.create_subject(SUBJECT)
    sess = store.start_session(s["id"], "r1", "kalman", {})
    seq, smp, est = synthetic_stream(3000)
    held = (np.arange(3000) // 500) % 2 == 1
    est2 = _intervals(est, smp, held, np.where(held, 3.9, 0.1))
    with store.recorder(sess["id"]) as rec:
        rec.append(seq[:2000], {k: v[:2000] for k, v in smp.items()},
                   {k: v[:2000] for k, v in est2.items()})
    # a chunk written by the earlier codec, 1000 samples later in the same session
    old = {**{k: v[2000:] for k, v in smp.items()}, **{k: v[2000:] for k, v in est.items()}}
    with store.write() as w:
        w.execute(sa.insert(Chunk), [{
            "session_id": sess["id"], "seq0": 2000, "seq1": 2999, "n": 1000,
            "t0_s": float(smp["t_s"][2000]), "t1_s": float(smp["t_s"][-1]), "codec": "s1z",
            "data": _s1z_blob(seq[2000:], smp["t_s"][2000:], old)}])
    data = store.read_samples(sess["id"])
    np.testing.assert_array_equal(data["seq"], seq)
    np.testing.assert_allclose(data["tau_ankle_nm"], est["tau_ankle_nm"], atol=1e-6)
    np.testing.assert_allclose(data["tau_ankle_lo_nm"][:2000], est2["tau_ankle_lo_nm"][:2000],
                               atol=1e-6)
    np.testing.assert_array_equal(data["held"][:2000], held[:2000].astype(float))
    for name in chunks.INTERVAL_CHANNELS:         # the old chunk has none: NaN
        assert np.isnan(data[name][2000:]).all()
    # the CSV export carries the interval columns, empty where unknown
    text = b"".join(exports.iter_csv(store.iter_samples(sess["id"]))).decode()
    header = text.splitlines()[0].split(",")
    for name in chunks.INTERVAL_CHANNELS:
        assert name in header
    rec = parse_recording(io.StringIO(text))
    np.testing.assert_allclose(rec.extra["tau_ankle_hi_nm"][:2000],
                               est2["tau_ankle_hi_nm"][:2000], atol=2e-6)
    assert np.isnan(rec.extra["held"][2500])


def test_decimated_band_is_the_envelope_and_held_a_share():
    n = 20_000
    seq, smp, est = synthetic_stream(n)
    held = np.zeros(n, dtype=bool)
    held[5_000:5_050] = True                          # 25 ms held inside one bucket
    half = np.full(n, 0.2)
    half[7_777] = 5.0                                 # one wide sample
    data = {"seq": seq, **smp, **{c: np.full(n, np.nan) for c in chunks.CHANNELS}}
    data.update(_intervals(est, smp, held, half))
    data.update({k: smp[k] for k in chunks.SAMPLE_CHANNELS})
    out = samples.decimate(data, 200)                 # buckets of 200 samples
    lo, hi, tau = out["tau_ankle_lo_nm"], out["tau_ankle_hi_nm"], out["tau_ankle_nm"]
    # both rows of a bucket carry its envelope, which holds every sample's interval
    np.testing.assert_array_equal(lo[0::2], lo[1::2])
    assert np.all(lo <= tau) and np.all(tau <= hi)
    k = 7_777 // 200
    assert hi[2 * k] == np.max(data["tau_ankle_hi_nm"][k * 200:(k + 1) * 200])
    assert hi[2 * k] - lo[2 * k] > 9.9
    share = out["held"][0::2]
    assert share[5_000 // 200] == 50 / 200 and share.sum() == 50 / 200


def test_observability_share_coverage_and_note():
    held = np.array([1, 1, 1, 0] * 25, dtype=float)
    lo, hi = np.zeros(100), np.ones(100)
    y = np.full(100, 0.5)
    y[:10] = 2.0                                      # 10 of 100 outside
    m = observability(held, lo, hi, y)
    assert m["observable_share"] == 0.25 and m["coverage_95"] == 0.9
    assert m["observable_share"] < MIN_OBSERVABLE_SHARE
    assert "held by friction for 75 %" in m["note"] and "raise K_v" in m["note"]
    m = observability(np.zeros(100), lo, hi, np.full(100, np.nan))   # no load cell
    assert m == {"observable_share": 1.0, "coverage_95": None, "note": None}
    m = observability(np.full(100, np.nan), lo, hi, y)               # no flag recorded
    assert m["observable_share"] is None and m["note"] is None


def test_phase_metrics_carry_observable_share_and_coverage(store):
    s = store.create_subject(SUBJECT)
    sess = store.start_session(s["id"], "r1", "kalman", {})
    n = 8000
    seq, smp, est = synthetic_stream(n)
    held = np.zeros(n, dtype=bool)
    held[4000:7000] = True                            # active-1: 3000 of 4000 held
    est2 = _intervals(est, smp, held, np.full(n, 0.5))
    store.add_phase(sess["id"], "passive", 0.0)
    with store.recorder(sess["id"]) as rec:
        rec.append(seq, smp, est2)
    store.add_phase(sess["id"], "active-1", float(smp["t_s"][4000]))
    out = store.stop_session(sess["id"])
    by = {m["label"]: m for m in out["metrics"]}
    assert by["passive"]["observable_share"] == 1.0 and by["passive"]["note"] is None
    assert by["active-1"]["observable_share"] == 0.25
    assert "raise K_v" in by["active-1"]["note"]
    # tau_ankle is tau_ext + 0.1 N m noise: a +-0.5 N m band holds it (5 sd)
    assert by["passive"]["coverage_95"] == 1.0
    rows = exports.progress_rows([store.get_session(sess["id"])])
    assert {r["mode"]: r["observable_share"] for r in rows}["active-1"] == 0.25


def test_the_proven_band_round_trips_and_s2z_chunks_still_read(store):
    """Codec s3z keeps the band beside the interval; a chunk of the codec before it (s2z,
    a session recorded before the band) reads with its intervals and the band NaN, and the
    exports carry the band's columns, empty there."""
    s = store.create_subject(SUBJECT)
    sess = store.start_session(s["id"], "r1", "kalman", {})
    n = 3000
    seq, smp, est = synthetic_stream(n)
    held = (np.arange(n) // 500) % 2 == 1
    half = np.where(held, 1.5, 0.1)
    est3 = _band(_intervals(est, smp, held, half), held, half)
    with store.recorder(sess["id"]) as rec:
        rec.append(seq[:2000], {k: v[:2000] for k, v in smp.items()},
                   {k: v[:2000] for k, v in est3.items()})
    old = {**{k: v[2000:] for k, v in smp.items()}, **{k: v[2000:] for k, v in est3.items()}}
    with store.write() as w:
        w.execute(sa.insert(Chunk), [{
            "session_id": sess["id"], "seq0": 2000, "seq1": 2999, "n": 1000,
            "t0_s": float(smp["t_s"][2000]), "t1_s": float(smp["t_s"][-1]), "codec": "s2z",
            "data": _s1z_blob(seq[2000:], smp["t_s"][2000:], old, chunks.CHANNELS_V2)}])
    data = store.read_samples(sess["id"])
    np.testing.assert_array_equal(data["seq"], seq)
    for name in chunks.BAND_CHANNELS:
        np.testing.assert_allclose(data[name][:2000], est3[name][:2000], atol=1e-6)
        assert np.isnan(data[name][2000:]).all()            # the s2z chunk has none
    for name in chunks.INTERVAL_CHANNELS:                   # but its intervals
        np.testing.assert_allclose(data[name][2000:], est3[name][2000:], atol=1e-6)
    assert np.all(data["tau_ankle_min_nm"][:2000] <= data["tau_ankle_lo_nm"][:2000])
    assert np.all(data["tau_ankle_hi_nm"][:2000] <= data["tau_ankle_max_nm"][:2000])
    # the CSV export: the band's columns after the interval's, empty where unknown
    text = b"".join(exports.iter_csv(store.iter_samples(sess["id"]))).decode()
    header = text.splitlines()[0].split(",")
    assert header[-3:] == ["tau_ankle_min_nm", "tau_ankle_max_nm", "seq"]
    csv = parse_recording(io.StringIO(text))
    np.testing.assert_allclose(csv.extra["tau_ankle_max_nm"][:2000],
                               est3["tau_ankle_max_nm"][:2000], atol=2e-6)
    assert np.isnan(csv.extra["tau_ankle_min_nm"][2000:]).all()
    # the decimated view keeps the band's envelope: min of min, max of max per bucket
    out = samples.decimate(data, 200)
    assert np.all(out["tau_ankle_min_nm"][:20] <= out["tau_ankle_lo_nm"][:20])
    assert out["tau_ankle_max_nm"][0] == np.max(data["tau_ankle_max_nm"][:30])


def test_a_session_recorded_before_the_band_loads_exports_and_gets_its_metrics(store):
    """Only s2z chunks (the worker before the band): it reads, decimates, exports, and its
    metrics have no proven band's width or coverage, nothing else missing (the JSON export:
    tests/server/api/test_flow.py)."""
    s = store.create_subject(SUBJECT)
    sess = store.start_session(s["id"], "r1", "kalman", {})
    n = 4000
    seq, smp, est = synthetic_stream(n)
    held = (np.arange(n) // 400) % 3 == 1
    cols = {**smp, **_intervals(est, smp, held, np.full(n, 0.5))}
    store.add_phase(sess["id"], "passive", 0.0)
    with store.write() as w:
        w.execute(sa.insert(Chunk), [{
            "session_id": sess["id"], "seq0": i, "seq1": i + 1999, "n": 2000,
            "t0_s": float(smp["t_s"][i]), "t1_s": float(smp["t_s"][i + 1999]), "codec": "s2z",
            "data": _s1z_blob(seq[i:i + 2000], smp["t_s"][i:i + 2000],
                              {k: v[i:i + 2000] for k, v in cols.items()}, chunks.CHANNELS_V2)}
            for i in (0, 2000)])
        from sessions.models import Session
        w.execute(sa.update(Session).where(Session.id == sess["id"]).values(
            n_samples=n, first_sample_t_s=float(smp["t_s"][0]),
            last_sample_t_s=float(smp["t_s"][-1])))
    data = store.read_samples(sess["id"])
    assert data["t_s"].size == n and np.isnan(data["tau_ankle_max_nm"]).all()
    dec = store.decimated_samples(sess["id"], 100)
    assert np.isnan(dec["tau_ankle_min_nm"]).all()
    text = b"".join(exports.iter_csv(store.iter_samples(sess["id"]))).decode()
    assert parse_recording(io.StringIO(text)).t_s.size == n
    out = store.stop_session(sess["id"])
    row = next(m for m in out["metrics"] if m["label"] == "passive")
    assert row["mean_width_95_nm"] == pytest.approx(1.0, abs=1e-5)
    assert row["mean_width_proven_nm"] is None and row["coverage_proven"] is None
    assert row["coverage_95"] is not None
    prog = exports.progress_rows([store.get_session(sess["id"])])
    assert {r["mode"]: r["mean_width_proven_nm"] for r in prog}["passive"] is None
    assert "mean_width_proven_nm" in exports.progress_csv(prog).splitlines()[0]


def test_band_summary_widths_and_coverage():
    lo, hi = np.zeros(100), np.ones(100)
    mn, mx = lo - np.where(np.arange(100) < 50, 1.0, 0.0), hi.copy()
    y = np.full(100, 0.5)
    y[:20] = -0.5                                     # outside the interval, inside the band
    y[99] = 5.0                                       # outside both
    m = band_summary(lo, hi, mn, mx, y)
    assert m["mean_width_95_nm"] == 1.0 and m["mean_width_proven_nm"] == 1.5
    assert m["coverage_proven"] == 0.99
    m = band_summary(lo, hi, None, None, y)           # no band channel at all
    assert m == {"mean_width_95_nm": 1.0, "mean_width_proven_nm": None, "coverage_proven": None}
    m = band_summary(lo, hi, mn, mx, np.full(100, np.nan))            # no load cell
    assert m["coverage_proven"] is None and m["mean_width_proven_nm"] == 1.5


def test_the_workers_stream_is_stored_and_exported_as_the_batch_estimator_gives_it(store):
    """A simulated robot whose joint sticks, through the worker (compiled path, frames of
    40) into the store: the stored and exported proven band equals ``estimate_batch``'s
    over the same samples (to float32), with min <= lo and hi <= max, and the stopped
    session's metrics give both levels' widths and, against the simulator's load cell,
    the band's coverage."""
    from estimation.estimators import estimate_batch
    from estimation.sim import Simulation
    from server.live import wire
    from server.live.worker import Worker
    from tests.server.live.conftest import FakeTransport, wait_until

    n = 6000
    sim = Simulation("mockup-test2", seed=3, loop=True, friction_scale=0.5)
    block = sim.step(n)
    rec = np.empty(n, wire.SAMPLE_DTYPE)
    for name in wire.SAMPLE_DTYPE.names:
        rec[name] = block[name]
    s = store.create_subject(SUBJECT)
    sess = store.start_session(s["id"], "b1", "kalman", {})
    store.add_phase(sess["id"], "passive", 0.0)
    worker = Worker(FakeTransport(), estimator="kalman", profile=sim.profile, store=store,
                    poll_s=0.05).start()
    key = wire.key(wire.SAMPLES_KEY, "b1")
    try:
        worker.on_alive(wire.key(wire.ALIVE_KEY, "b1"), True)
        for i in range(0, n, 40):
            worker.on_samples(key, wire.encode_records(wire.KIND_SAMPLES, i, rec[i:i + 40]))
        wait_until(lambda: "b1" in worker.robots and worker.robots["b1"].samples >= n,
                   timeout=30, what="estimated")
    finally:
        worker.stop()
    ref = estimate_batch("kalman", sim.profile, rec["theta_rad"], rec["theta_dot_rad_s"],
                         rec["tau_robot_nm"])
    data = store.read_samples(sess["id"])
    np.testing.assert_array_equal(data["seq"], np.arange(n))
    for name in ("tau_ankle_min_nm", "tau_ankle_max_nm", "tau_ankle_lo_nm", "tau_ankle_hi_nm"):
        np.testing.assert_allclose(data[name], getattr(ref, name), rtol=1e-6, atol=1e-6,
                                   err_msg=name)
    np.testing.assert_array_equal(data["held"], ref.held.astype(float))
    assert ref.held.any()
    assert np.all(data["tau_ankle_min_nm"] <= data["tau_ankle_lo_nm"])
    assert np.all(data["tau_ankle_hi_nm"] <= data["tau_ankle_max_nm"])
    text = b"".join(exports.iter_csv(store.iter_samples(sess["id"]))).decode()
    csv = parse_recording(io.StringIO(text))
    for name in ("tau_ankle_min_nm", "tau_ankle_max_nm"):
        np.testing.assert_allclose(csv.extra[name], getattr(ref, name), rtol=1e-6, atol=2e-6)
    out = store.stop_session(sess["id"])
    row = next(m for m in out["metrics"] if m["label"] == "passive")
    assert row["mean_width_proven_nm"] >= row["mean_width_95_nm"] > 0
    assert 0.0 <= row["coverage_proven"] <= 1.0
    assert row["coverage_proven"] >= row["coverage_95"]
