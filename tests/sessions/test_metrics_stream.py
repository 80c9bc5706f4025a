"""Metrics in one bounded-memory pass (sessions/store/metrics_stream.py) against the
whole-array computation (``sessions.store.metrics._summary``, i.e.
estimation.metrics.summarize), and a stop that answers before a long session's metrics."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sessions import samples
from sessions.store import metrics_stream as ms
from sessions.store.metrics import _summary

CHANNELS = ("theta_rad", "theta_dot_rad_s", "tau_robot_nm", "theta_ref_rad", "tau_ext_nm",
            "tau_ankle_nm", "tau_passive_nm", "tau_active_nm", "tau_ankle_std_nm", "held",
            "tau_ankle_lo_nm", "tau_ankle_hi_nm")


def _data(n, seed=3, lag_samples=7):
    rng = np.random.default_rng(seed)
    t = np.arange(n) / 2000.0
    ext = np.sin(2 * np.pi * 1.3 * t) + 0.3 * rng.standard_normal(n)
    d = {c: rng.standard_normal(n).astype(np.float32).astype(float) for c in CHANNELS}
    d["t_s"] = t
    d["seq"] = np.arange(n)
    d["tau_ext_nm"] = ext
    d["tau_ankle_nm"] = np.roll(ext, lag_samples) + 0.05 * rng.standard_normal(n)  # late
    d["held"] = (rng.random(n) < 0.3).astype(float)
    d["tau_ankle_lo_nm"] = d["tau_ankle_nm"] - 0.1
    d["tau_ankle_hi_nm"] = d["tau_ankle_nm"] + 0.1
    # the proven band: wider while held, unknown on a stretch (a chunk recorded before it)
    wide = np.where(d["held"] > 0.5, 0.4, 0.1)
    d["tau_ankle_min_nm"] = d["tau_ankle_nm"] - wide
    d["tau_ankle_max_nm"] = d["tau_ankle_nm"] + wide
    d["tau_ankle_min_nm"][n // 5:n // 4] = np.nan
    d["tau_ankle_max_nm"][n // 5:n // 4] = np.nan
    for c in ("tau_ext_nm", "theta_rad", "tau_active_nm", "held"):
        d[c][rng.random(n) < 0.02] = np.nan                   # gaps in some channels
    return d


def _batches(d, size):
    for i in range(0, d["t_s"].size, size):
        yield {c: v[i:i + size] for c, v in d.items()}


def _close(a, b):
    a = {k: v for k, v in a.items() if k != "dynamometry"}   # _close_dyn
    b = {k: v for k, v in b.items() if k != "dynamometry"}
    assert set(a) == set(b), set(a) ^ set(b)
    for k, v in b.items():
        if isinstance(v, float):
            assert a[k] == pytest.approx(v, rel=1e-9, abs=1e-12), k
        else:
            assert a[k] == v, k


def test_streamed_metrics_equal_the_whole_array_ones():
    d = _data(30_000)
    phases = [(0, "passive", 0.0, 4.0), (1, "active-1", 4.0, 9.5), (2, "active-2", 9.5, math.inf)]
    per, total = ms.summarize_stream(_batches(d, 1234), phases, [0, 1, 2], True,
                                     float(d["t_s"][0]), float(d["t_s"][-1]))
    where = samples.phase_index(d["t_s"], phases)
    for k in range(3):
        _close(per[k], _summary(d, np.flatnonzero(where == k)))
    _close(total, _summary(d, None))
    assert per[0]["lag_s"] == pytest.approx(7 / 2000.0, abs=2e-4)   # the lag we built in
    assert total["mean_width_proven_nm"] > total["mean_width_95_nm"] == pytest.approx(0.2)
    assert total["coverage_proven"] >= total["coverage_95"]


def test_streamed_metrics_without_the_band_channels():
    """Batches without the band's channels (as an older caller hands them) give no band's
    width or coverage, the same as the whole-array computation."""
    d = _data(6000)
    del d["tau_ankle_min_nm"], d["tau_ankle_max_nm"]
    phases = [(0, "passive", 0.0, math.inf)]
    per, total = ms.summarize_stream(_batches(d, 1000), phases, [0], True,
                                     float(d["t_s"][0]), float(d["t_s"][-1]))
    _close(total, _summary(d, None))
    assert total["mean_width_proven_nm"] is None and total["coverage_proven"] is None
    assert total["mean_width_95_nm"] == pytest.approx(0.2)


def _close_dyn(a, b, path="dynamometry"):
    """Streamed dynamometry against the whole-array one: same keys, numbers within 1e-9."""
    if isinstance(b, dict):
        assert set(a) == set(b), (path, set(a) ^ set(b))
        for k in b:
            _close_dyn(a[k], b[k], f"{path}.{k}")
    elif isinstance(b, (list, tuple)):
        assert len(a) == len(b), path
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            _close_dyn(x, y, f"{path}[{i}]")
    elif isinstance(b, float):
        assert a == pytest.approx(b, rel=1e-9, abs=1e-12), path
    else:
        assert a == b, path


def _whole_array_reference(d, phases, body_mass_kg=None):
    """Every metric from all samples in memory at once: ``_summary`` per phase and
    overall, ``estimation.dynamometry.session_dynamometry`` with the store's blocks."""
    from estimation import dynamometry as dm
    where = samples.phase_index(d["t_s"], phases)
    idx = [np.flatnonzero(where == k) for k in range(len(phases))]
    dyn = dm.session_dynamometry(d, [(p[1], i) for p, i in zip(phases, idx, strict=True)],
                                 body_mass_kg, block_samples=dm.STORE_BLOCK_SAMPLES)
    per = [{**_summary(d, i), "dynamometry": r} for i, r in zip(idx, dyn["phases"], strict=True)]
    return per, {**_summary(d, None), "dynamometry": dyn["overall"]}


@pytest.mark.parametrize("size", [2000, 1234, 8000, 30_000])
def test_streamed_dynamometry_equals_the_whole_array_one(size):
    d = _data(30_000)
    d["theta_rad"] = 0.3 * np.sin(2 * np.pi * 0.4 * d["t_s"])        # cycles to count
    d["theta_ref_rad"] = d["theta_rad"].copy()
    phases = [(0, "passive", 0.0, 4.0), (1, "active-1", 4.0, 9.5), (2, "active-2", 9.5, math.inf)]
    per, total = ms.summarize_stream(_batches(d, size), phases, [0, 1, 2], True,
                                     float(d["t_s"][0]), float(d["t_s"][-1]),
                                     body_mass_kg=70.0)
    ref_per, ref_total = _whole_array_reference(d, phases, 70.0)
    for k in range(3):
        _close(per[k], ref_per[k])
        _close_dyn(per[k]["dynamometry"], ref_per[k]["dynamometry"])
    _close(total, ref_total)
    _close_dyn(total["dynamometry"], ref_total["dynamometry"])
    assert total["dynamometry"]["n_repetitions"] > 0


def test_a_long_phase_takes_its_lag_from_the_middle_window_only():
    d = _data(200_000, lag_samples=11)                        # 100 s, one phase
    per, _ = ms.summarize_stream(_batches(d, 2000), [(0, "passive", 0.0, math.inf)], [0],
                                 False, 0.0, float(d["t_s"][-1]), window_s=10.0)
    whole = _summary(d, np.arange(d["t_s"].size))
    assert per[0]["lag_window_s"] == pytest.approx(10.0, abs=1e-3)
    assert per[0]["lag_s"] == pytest.approx(11 / 2000.0, abs=2e-4)
    assert per[0]["lag_s"] == pytest.approx(whole["lag_s"], abs=2e-4)
    for k in ("rmse_nm", "e_percent", "rom_rad", "observable_share", "coverage_95",
              "mean_width_95_nm", "mean_width_proven_nm", "coverage_proven"):
        assert per[0][k] == pytest.approx(whole[k], rel=1e-9), k


def test_stop_answers_first_and_the_metrics_follow(store, monkeypatch):
    from sessions.bench import EXAMPLE_SUBJECT, synthetic_stream
    from sessions.store import lifecycle
    monkeypatch.setattr(lifecycle, "SYNC_METRICS_SAMPLES", 1000)   # "long" = over 1000
    subj = store.create_subject(EXAMPLE_SUBJECT)
    sid = store.start_session(subj["id"], "r1", "kalman", {})["id"]
    store.add_phase(sid, "passive", 0.0)
    seq, smp, est = synthetic_stream(8000)
    with store.recorder(sid) as rec:
        rec.append(seq, smp, est)
    out = store.stop_session(sid)
    assert out["status"] == "completed"
    import time
    deadline = time.monotonic() + 30
    while True:
        rows = store.get_session(sid, compute_stale=False)["metrics"]
        if {r["label"] for r in rows} == {"passive", "all"}:
            break
        assert time.monotonic() < deadline, rows
        time.sleep(0.02)
    by = {r["label"]: r for r in rows}
    assert by["all"]["n_samples"] == 8000 and by["passive"]["n_samples"] == 8000
    assert store.get_session(sid)["metrics"] == rows             # nothing left stale


def test_a_stopped_session_stores_the_whole_array_metrics(store, monkeypatch):
    """Recorded through the store, stopped, metrics computed off the request in one pass
    over the chunks: the stored rows equal the whole-array figures of the same samples."""
    from sessions.bench import EXAMPLE_SUBJECT, synthetic_stream
    from sessions.store import lifecycle
    monkeypatch.setattr(lifecycle, "SYNC_METRICS_SAMPLES", 1000)
    subj = store.create_subject(EXAMPLE_SUBJECT)
    sid = store.start_session(subj["id"], "r1", "kalman", {})["id"]
    n = 90_000                                                  # 45 s, three phases
    with store.recorder(sid) as rec:
        for j, mode in enumerate(("passive", "active-1", "active-2")):
            rec.flush()
            store.add_phase(sid, mode, j * 15.0, k_v=20.0)
            seq, smp, est = synthetic_stream(n // 3, seed=j, t0=j * 15.0, seq0=j * n // 3)
            for i in range(0, n // 3, 200):
                rec.append(seq[i:i + 200], {k: v[i:i + 200] for k, v in smp.items()},
                           {k: v[i:i + 200] for k, v in est.items()})
    store.stop_session(sid)
    import time
    deadline = time.monotonic() + 60
    while len(rows := store.get_session(sid, compute_stale=False)["metrics"]) < 4:
        assert time.monotonic() < deadline, rows
        time.sleep(0.02)
    with store.engine.connect() as conn:
        d = samples.read(conn, sid)
        phases = samples.phase_table(conn, sid)
    ref_per, ref_total = _whole_array_reference(d, phases, EXAMPLE_SUBJECT["body_mass_kg"])
    by = {r["label"]: r for r in rows}
    for k, p in enumerate(phases):
        got = {c: v for c, v in by[p[1]].items() if c not in ("phase_id", "phase_index", "label")}
        _close(got, ref_per[k])
        _close_dyn(got["dynamometry"], ref_per[k]["dynamometry"])
    got = {c: v for c, v in by["all"].items() if c not in ("phase_id", "phase_index", "label")}
    _close(got, ref_total)
    _close_dyn(got["dynamometry"], ref_total["dynamometry"])
