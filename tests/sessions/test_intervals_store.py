"""The 95 % intervals in the store: chunks (codec s2z; old s1z chunks still read), the
decimated band's envelope, exports, and the per-phase observable share and coverage."""

from __future__ import annotations

import io
import zlib

import numpy as np
import sqlalchemy as sa

from sessions import chunks, exports, samples
from sessions.models import Chunk
from sessions.recording_csv import parse_recording
from sessions.store.metrics import MIN_OBSERVABLE_SHARE, observability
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


def _s1z_blob(seq: np.ndarray, t: np.ndarray, cols: dict) -> bytes:
    """A chunk as the codec before the intervals wrote it (nine float32 channels)."""
    dseq = np.concatenate([[0], np.diff(seq)]).astype(np.int64)
    tbits = t.astype(np.float64).view(np.int64)
    dt = np.concatenate([[tbits[0]], np.diff(tbits)]).astype(np.int64)
    parts = [chunks._shuffle(dseq), chunks._shuffle(dt)]
    parts += [chunks._shuffle(np.asarray(cols[c], dtype=np.float32)) for c in chunks.CHANNELS_V1]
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
