"""The live feed with kind-6 estimates (and an older worker's kind 5): per bucket the
band's envelope (lo = min of lo, hi = max of hi, the same of the proven band's min and
max) and the share of samples held by friction; kind 2 is not mixed in."""

from __future__ import annotations

import numpy as np

from server.dashboard.live_feed import BUCKET_S, LiveHub, _Cursor, build_frame
from server.live import wire

FS = 2000.0
PER = int(round(BUCKET_S * FS))   # samples per bucket (20)


def _feed(hub: LiveHub, n: int = 400, kind: int = 5) -> tuple[np.ndarray, ...]:
    """Samples and interval frames of ``kind`` (5, or 6 with a proven band twice the
    interval's half-width)."""
    t = np.arange(n) / FS
    tau = np.sin(t * 7.0)
    half = np.where((np.arange(n) // PER) % 2 == 1, 3.9, 0.2)   # odd buckets: held band
    half[PER * 4 + 3] = 6.0                                      # one wider sample, bucket 4
    held = (np.arange(n) // PER) % 2 == 1
    held[PER * 2:PER * 2 + 5] = True                             # 5 of bucket 2's 20
    for i in range(0, n, 40):
        s = slice(i, i + 40)
        hub.ingest("r5", "samples", wire.encode_samples(i, t[s], 0.0, 0.0, 0.0))
        cols = (i, t[s], tau[s], 0.0, tau[s], np.nan, tau[s] - half[s], tau[s] + half[s],
                0.0, 0.0, tau[s] - half[s], tau[s] + half[s])
        hub.ingest("r5", "estimates2", wire.encode_estimates_v2(*cols, held[s]) if kind == 5
                   else wire.encode_estimates_v3(*cols, tau[s] - 2 * half[s],
                                                 tau[s] + 2 * half[s], held[s]))
        # the worker's kind-2 frame of the same samples: ignored beside kind 5
        hub.ingest("r5", "estimates", wire.encode_estimates(i, t[s], 99.0, 0.0, 99.0, 9.0))
    return t, tau, half, held


def test_frame_carries_band_envelope_and_held_share():
    hub = LiveHub(None)
    t, tau, half, held = _feed(hub)
    e = build_frame(hub.feed("r5"), _Cursor(), first=True)["e"]
    k = len(e["t"])
    assert k == 19                                   # the last bucket is still open
    assert 99.0 not in e["tau"]
    lo = (tau - half).reshape(-1, PER).min(axis=1)[:k]
    hi = (tau + half).reshape(-1, PER).max(axis=1)[:k]
    np.testing.assert_allclose(e["lo"], lo, atol=1e-4)
    np.testing.assert_allclose(e["hi"], hi, atol=1e-4)
    np.testing.assert_allclose(e["alo"], lo, atol=1e-4)
    share = held.reshape(-1, PER).mean(axis=1)[:k]
    np.testing.assert_allclose(e["held"], share, atol=1e-3)
    assert e["held"][1] == 1.0 and e["held"][2] == 0.25 and e["held"][0] == 0.0
    assert len(e["tau"]) == 2 * k and len(e["held"]) == k
    # kind 5 has no proven band: none is shown
    assert e["min"] == [None] * k and e["max"] == [None] * k


def test_kind6_frame_carries_the_proven_bands_envelope():
    hub = LiveHub(None)
    t, tau, half, held = _feed(hub, kind=6)
    e = build_frame(hub.feed("r5"), _Cursor(), first=True)["e"]
    k = len(e["t"])
    mn = (tau - 2 * half).reshape(-1, PER).min(axis=1)[:k]
    mx = (tau + 2 * half).reshape(-1, PER).max(axis=1)[:k]
    np.testing.assert_allclose(e["min"], mn, atol=1e-4)
    np.testing.assert_allclose(e["max"], mx, atol=1e-4)
    assert all(a <= b for a, b in zip(e["min"], e["lo"], strict=True))
    assert all(a >= b for a, b in zip(e["max"], e["hi"], strict=True))
    np.testing.assert_allclose(e["held"], held.reshape(-1, PER).mean(axis=1)[:k], atol=1e-3)


def test_kind_2_alone_gives_the_196_std_band_and_no_flag():
    hub = LiveHub(None)
    t = np.arange(100) / FS
    hub.ingest("r2", "samples", wire.encode_samples(0, t, 0.0, 0.0, 0.0))
    hub.ingest("r2", "estimates", wire.encode_estimates(0, t, 1.0, 0.0, 1.0, 0.5))
    e = build_frame(hub.feed("r2"), _Cursor(), first=True)["e"]
    assert e["lo"][0] == round(1.0 - 1.959964 * 0.5, 4)
    assert e["held"] == [None] * len(e["t"])
    assert e["min"] == [None] * len(e["t"])
