"""Store behaviour: subjects, profiles, sessions, phases, metrics, samples, exports."""

from __future__ import annotations

import io

import numpy as np
import pytest

from estimation.metrics import summarize
from sessions import exports, samples
from sessions.errors import Conflict, NotFound, StoreInputError
from sessions.recording_csv import parse_recording
from tests.support.store import EXAMPLE_PROFILE as PROFILE
from tests.support.store import EXAMPLE_SUBJECT as SUBJECT
from tests.support.store import synthetic_stream


def _record(store, session_id, n, seed=0, t0=0.0, seq0=0, block=100):
    seq, smp, est = synthetic_stream(n, seed=seed, t0=t0, seq0=seq0)
    rec = store.recorder(session_id)
    for i in range(0, n, block):
        sl = slice(i, i + block)
        rec.append(seq[sl], {k: v[sl] for k, v in smp.items()},
                   {k: v[sl] for k, v in est.items()})
    rec.close()
    return seq, smp, est


@pytest.mark.parametrize("field,value", [
    ("body_mass_kg", -5.0), ("body_mass_kg", 401.0), ("foot_length_m", 3.0),
    ("foot_length_m", 0.05), ("affected_side", "up"), ("code", "has space"),
    ("body_mass_kg", float("nan")), ("body_mass_kg", "70"),
])
def test_impossible_subject_values_are_refused_by_name_and_nothing_is_stored(store, field, value):
    with pytest.raises(StoreInputError, match=field) as err:
        store.create_subject({**SUBJECT, field: value})
    assert err.value.field == field
    assert store.list_subjects() == []


def test_subject_update_and_unique_code(store):
    s = store.create_subject(SUBJECT)
    with pytest.raises(Conflict):
        store.create_subject({**SUBJECT, "body_mass_kg": 80.0})
    out = store.update_subject(s["id"], {"body_mass_kg": 72.5, "notes": "week 2"})
    assert out["body_mass_kg"] == 72.5 and out["notes"] == "week 2"
    with pytest.raises(StoreInputError, match="foot_length_m"):
        store.update_subject(s["id"], {"foot_length_m": 3.0})
    assert store.get_subject(s["id"])["foot_length_m"] == SUBJECT["foot_length_m"]
    with pytest.raises(NotFound):
        store.get_subject(999)


def test_profiles_are_versioned_per_subject_and_robot_and_validated(store):
    s = store.create_subject(SUBJECT)
    v1 = store.add_profile(s["id"], "r1", PROFILE, source="identification",
                           recording={"sha256": "ab" * 32, "samples": 1000},
                           fit_quality={"r2": 0.98})
    v2 = store.add_profile(s["id"], "r1", {**PROFILE, "stiffness_nm_per_rad": 29.78})
    other = store.add_profile(s["id"], "r2", PROFILE)
    assert (v1["version"], v2["version"], other["version"]) == (1, 2, 1)
    assert store.get_profile(s["id"], "r1")["profile"]["stiffness_nm_per_rad"] == 29.78
    assert store.get_profile(s["id"], "r1", 1)["fit_quality"] == {"r2": 0.98}
    assert [p["version"] for p in store.list_profiles(s["id"], "r1")] == [1, 2]
    bad = {**PROFILE, "inertia_kg_m2": -1.0}
    with pytest.raises(StoreInputError, match="inertia_kg_m2"):
        store.add_profile(s["id"], "r1", bad)
    assert len(store.list_profiles(s["id"])) == 3


def test_one_live_session_per_robot(store):
    s = store.create_subject(SUBJECT)
    store.add_profile(s["id"], "r1", PROFILE)
    a = store.start_session(s["id"], "r1", "kalman", {"q_tau": 0.002})
    with pytest.raises(Conflict):
        store.start_session(s["id"], "r1", "momentum", {})
    live = store.live_session_for_robot("r1")
    assert live["id"] == a["id"] and live["estimator"] == "kalman"
    assert live["params"] == {"q_tau": 0.002} and live["profile_version"] == 1
    assert live["profile"]["inertia_kg_m2"] == PROFILE["inertia_kg_m2"]
    assert store.live_session_for_robot("r2") is None
    b = store.start_session(s["id"], "r2", "momentum", {})
    store.stop_session(a["id"])
    assert store.live_session_for_robot("r1") is None
    c = store.start_session(s["id"], "r1", "momentum", {})
    assert c["id"] not in (a["id"], b["id"])
    with pytest.raises(NotFound):
        store.start_session(s["id"], "r3", "kalman", {}, profile_version=7)


def test_recorded_samples_read_back_by_time_range(store):
    s = store.create_subject(SUBJECT)
    sess = store.start_session(s["id"], "r1", "kalman", {})
    seq, smp, est = _record(store, sess["id"], 12_345, block=333)
    data = store.read_samples(sess["id"])
    np.testing.assert_array_equal(data["seq"], seq)
    np.testing.assert_array_equal(data["t_s"], smp["t_s"])
    np.testing.assert_array_equal(data["theta_rad"], smp["theta_rad"].astype(np.float32))
    np.testing.assert_array_equal(data["tau_active_nm"], est["tau_active_nm"].astype(np.float32))
    part = store.read_samples(sess["id"], 1.0, 2.0)
    assert part["t_s"][0] == 1.0 and part["t_s"][-1] == 2.0 and part["seq"].size == 2001
    info = store.session_info(sess["id"])
    assert info["n_samples"] == 12_345 and info["last_sample_t_s"] == smp["t_s"][-1]
    with store.read() as orm:
        from sqlalchemy import func, select

        from sessions.models import Chunk
        biggest = orm.scalar(select(func.max(Chunk.n)))
        spans = orm.scalars(select(Chunk.t1_s - Chunk.t0_s)).all()
    assert biggest <= 2000 and max(spans) < 1.0


def test_phase_metrics_agree_with_estimation_metrics(store):
    s = store.create_subject(SUBJECT)
    sess = store.start_session(s["id"], "r1", "kalman", {})
    store.add_phase(sess["id"], "passive", 0.0, k_v=20.0, b_v=1.0)
    seq, smp, est = _record(store, sess["id"], 8000)
    store.add_phase(sess["id"], "active-1", 2.0, k_v=5.0)
    store.add_event(sess["id"], "alert", 3.0, {"limit": "torque"})
    out = store.stop_session(sess["id"])
    assert out["status"] == "completed" and out["ended_at"] is not None
    assert [p["mode"] for p in out["phases"]] == ["passive", "active-1"]
    assert out["phases"][1]["t_end_s"] == smp["t_s"][-1]
    f32 = {k: v.astype(np.float32).astype(float) for k, v in {**smp, **est}.items()}
    labels = np.where(smp["t_s"] < 2.0, "0", "1")
    ref = summarize(smp["t_s"], f32["theta_rad"], f32["tau_robot_nm"], f32["tau_ankle_nm"],
                    f32["tau_passive_nm"], f32["tau_active_nm"], tau_ext_nm=f32["tau_ext_nm"],
                    phase=labels)
    by_label = {m["label"]: m for m in out["metrics"]}
    assert set(by_label) == {"passive", "active-1", "all"}
    for stored, expected in ((by_label["passive"], ref["phases"][0]),
                             (by_label["active-1"], ref["phases"][1]),
                             (by_label["all"], ref["overall"])):
        assert stored["n_samples"] == expected["n_samples"]
        for key in ("rmse_nm", "e_percent", "peak_active_nm", "mean_passive_nm", "rom_rad"):
            assert stored[key] == pytest.approx(expected[key], rel=1e-9)
    # RMSE of tau_ankle against the load cell: the synthetic estimate's 0.1 N m noise
    assert by_label["all"]["rmse_nm"] == pytest.approx(0.1, rel=0.05)
    assert [e["kind"] for e in out["events"]] == ["alert"]


def test_csv_export_is_a_readable_recording_equal_to_what_was_stored(store):
    s = store.create_subject(SUBJECT)
    sess = store.start_session(s["id"], "r1", "kalman", {})
    store.add_phase(sess["id"], "passive", 0.0)
    _record(store, sess["id"], 5000)
    store.add_phase(sess["id"], "active-2", 1.5)
    text = b"".join(exports.iter_csv(store.iter_samples(sess["id"]))).decode()
    rec = parse_recording(io.StringIO(text))
    stored = store.read_samples(sess["id"])
    assert len(rec) == 5000
    np.testing.assert_allclose(rec.t_s, stored["t_s"], atol=5e-7, rtol=0)
    for name in ("theta_rad", "theta_dot_rad_s", "tau_robot_nm", "theta_ref_rad", "tau_ext_nm"):
        np.testing.assert_allclose(getattr(rec, name), stored[name], atol=5.1e-7, rtol=0)
    for name in ("tau_ankle_nm", "tau_ankle_std_nm"):
        np.testing.assert_allclose(rec.extra[name], stored[name], atol=5.1e-7, rtol=0)
    np.testing.assert_array_equal(rec.extra["seq"], stored["seq"])
    assert list(rec.phase[:2]) == ["passive", "passive"] and rec.phase[-1] == "active-2"


def test_csv_formatter_edge_values():
    data = {"t_s": np.array([0.0, 1.5, 2.0, 3.0]), "seq": np.array([0, -1, 2**40, 3]),
            "x": np.array([-0.0000004, -2.5, np.nan, 2e12]),
            "phase": np.array(["a", "", "b,c", "a"])}
    rows = exports.format_rows(data, ["t_s", "x", "phase", "seq"]).decode().splitlines()
    assert rows == ["0,0,a,0", "1.5,-2.5,,-1", f"2,,b_c,{2**40}", "3,2e+12,a,3"]


def test_decimation_keeps_every_spike():
    n = 100_000
    rng = np.random.default_rng(7)
    data = {"t_s": np.arange(n) / 2000.0, "seq": np.arange(n)}
    for name in samples.chunks.CHANNELS:
        data[name] = rng.standard_normal(n).astype(np.float32)
    data["tau_ankle_nm"][12_345] = 50.0
    data["tau_ankle_nm"][67_890] = -40.0
    data["theta_ref_rad"][:] = np.nan
    out = samples.decimate(data, 1000)
    assert out["t_s"].size <= 1000
    assert np.max(out["tau_ankle_nm"]) == 50.0 and np.min(out["tau_ankle_nm"]) == -40.0
    for name in ("theta_rad", "tau_robot_nm"):
        assert np.max(out[name]) == data[name].max() and np.min(out[name]) == data[name].min()
    assert np.all(np.diff(out["t_s"]) >= 0)
    assert np.isnan(out["theta_ref_rad"]).all()


def test_interrupt_and_resume(store):
    s = store.create_subject(SUBJECT)
    sess = store.start_session(s["id"], "r1", "kalman", {})
    _record(store, sess["id"], 3000)
    store.mark_interrupted(sess["id"], 1.4995, reason="robot gone")
    info = store.session_info(sess["id"])
    assert info["status"] == "interrupted" and info["last_sample_t_s"] == 1.4995
    assert store.live_session_for_robot("r1") is None
    assert store.mark_resumed(sess["id"])["status"] == "live"
    _record(store, sess["id"], 1000, t0=1.5, seq0=3000)
    data = store.read_samples(sess["id"])
    np.testing.assert_array_equal(data["seq"], np.arange(4000))
    kinds = [e["kind"] for e in store.get_session(sess["id"])["events"]]
    assert kinds == ["interrupted", "resumed"]


def test_recorder_after_stop_keeps_in_flight_data_then_refuses(store, monkeypatch):
    from sessions import recorder as recorder_mod
    s = store.create_subject(SUBJECT)
    sess = store.start_session(s["id"], "r1", "kalman", {})
    seq, smp, est = synthetic_stream(4000)
    rec = store.recorder(sess["id"])
    rec.append(seq[:2000], {k: v[:2000] for k, v in smp.items()})
    store.stop_session(sess["id"])
    assert rec.append(seq[2000:3000], {k: v[2000:3000] for k, v in smp.items()}) is True
    assert rec.flush() is True  # within the grace period: kept, metrics marked stale
    assert store.get_session(sess["id"])["metrics"][-1]["n_samples"] == 3000
    monkeypatch.setattr(recorder_mod, "GRACE_S", -1.0)
    rec.append(seq[3000:], {k: v[3000:] for k, v in smp.items()})
    assert rec.flush() is False and rec.samples_discarded == 1000
    rec.close()
    assert store.read_samples(sess["id"])["seq"].size == 3000


def test_recover_marks_a_stale_recorder_interrupted(store):
    s = store.create_subject(SUBJECT)
    sess = store.start_session(s["id"], "r1", "kalman", {})
    untouched = store.start_session(s["id"], "r2", "kalman", {})
    seq, smp, _ = synthetic_stream(500)
    rec = store.recorder(sess["id"])
    rec.append(seq, smp)
    rec.flush()
    assert store.recover() == []  # this process is alive and just committed
    assert store.recover(stale_after_s=-1.0) == [sess["id"]]
    info = store.session_info(sess["id"])
    assert info["status"] == "interrupted" and info["last_sample_t_s"] == smp["t_s"][-1]
    assert store.session_info(untouched["id"])["status"] == "live"


def test_list_sessions_filters(store):
    a = store.create_subject(SUBJECT)
    b = store.create_subject({**SUBJECT, "code": "S02"})
    s1 = store.start_session(a["id"], "r1", "kalman", {})
    s2 = store.start_session(b["id"], "r2", "kalman", {})
    store.stop_session(s1["id"])
    assert [x["id"] for x in store.list_sessions(subject_id=a["id"])] == [s1["id"]]
    assert [x["id"] for x in store.list_sessions(status="live")] == [s2["id"]]
    since = store.session_info(s2["id"])["started_at"]
    assert [x["id"] for x in store.list_sessions(since=since)] == [s2["id"]]
    until = store.session_info(s1["id"])["started_at"]
    assert store.list_sessions(until=until)[0]["id"] == s1["id"]


def test_non_finite_values_in_json_payloads_are_stored_as_null(store):
    s = store.create_subject(SUBJECT)
    p = store.add_profile(s["id"], "r1", PROFILE, fit_quality={"r2": float("nan"),
                                                               "se": [1.0, float("inf")]})
    assert store.get_profile(s["id"], "r1", p["version"])["fit_quality"] == {"r2": None,
                                                                            "se": [1.0, None]}
    sess = store.start_session(s["id"], "r1", "kalman", {})
    e = store.add_event(sess["id"], "alert", 1.0, {"tau_nm": float("nan"), "limit_nm": 23.0})
    assert store.get_session(sess["id"])["events"][0]["payload"] == {"tau_nm": None,
                                                                     "limit_nm": 23.0}
    assert e["kind"] == "alert"


def test_a_failed_commit_keeps_the_buffer_for_the_next_flush(store, monkeypatch):
    from sessions.recorder import Recorder
    s = store.create_subject(SUBJECT)
    sess = store.start_session(s["id"], "r1", "kalman", {})
    seq, smp, est = synthetic_stream(1500)
    rec = store.recorder(sess["id"])
    rec.append(seq, smp, est)
    real = Recorder._commit

    def broken(self, *args):
        raise ConnectionError("database away")

    monkeypatch.setattr(Recorder, "_commit", broken)
    with pytest.raises(ConnectionError):
        rec.flush()
    monkeypatch.setattr(Recorder, "_commit", real)
    assert rec.flush() is True
    rec.close()
    np.testing.assert_array_equal(store.read_samples(sess["id"])["seq"], seq)


def test_streamed_decimation_matches_decimation_in_memory(store):
    s = store.create_subject(SUBJECT)
    sess = store.start_session(s["id"], "r1", "kalman", {})
    store.add_phase(sess["id"], "passive", 0.0)
    _record(store, sess["id"], 30_000, block=1000)
    whole = store.read_samples(sess["id"])
    for max_points, t0, t1 in ((600, None, None), (100, 2.0, 9.5), (10**6, None, None)):
        part = {k: v for k, v in store.read_samples(sess["id"], t0, t1).items()
                if k != "phase"}
        expected = samples.decimate(part, max_points)
        got = store.decimated_samples(sess["id"], max_points, t0, t1)
        assert got.pop("decimated") is (part["t_s"].size > max_points)
        assert got["t_s"].size <= max_points
        assert set(got["phase"]) == {"passive"}
        for name in ("theta_rad", "tau_ankle_nm", "tau_ext_nm"):
            assert np.nanmax(got[name]) == np.nanmax(part[name])
            assert np.nanmin(got[name]) == np.nanmin(part[name])
        if t0 is None:   # the sample count is exact: the same buckets as in memory
            for name in samples.COLUMNS:
                np.testing.assert_array_equal(got[name], expected[name])
    assert whole["seq"].size == 30_000


def test_unknown_estimator_or_parameter_is_refused(store):
    s = store.create_subject(SUBJECT)
    with pytest.raises(StoreInputError, match="magic") as err:
        store.start_session(s["id"], "r1", "magic", {})
    assert err.value.field == "estimator"
    with pytest.raises(StoreInputError, match="q_nothing") as err:
        store.start_session(s["id"], "r1", "kalman", {"q_nothing": 1.0})
    assert err.value.field == "params"
    assert store.list_sessions() == []
    ok = store.start_session(s["id"], "r1", "momentum", {"k_i": 3.0,
                                                         "active_torque_limit_nm": 8.0})
    assert ok["params"] == {"k_i": 3.0, "active_torque_limit_nm": 8.0}


def test_recording_while_another_store_writes_and_reads(db_url):
    """Two stores on one database (as the worker and the API are): no lock errors."""
    import threading

    from sessions.store import open_store
    worker, api = open_store(database_url=db_url), open_store(database_url=db_url)
    try:
        s = api.create_subject(SUBJECT)
        sess = api.start_session(s["id"], "r1", "kalman", {})
        seq, smp, est = synthetic_stream(40_000)
        errors = []

        def record():
            try:
                rec = worker.recorder(sess["id"])
                for i in range(0, 40_000, 200):
                    rec.append(seq[i:i + 200], {k: v[i:i + 200] for k, v in smp.items()},
                               {k: v[i:i + 200] for k, v in est.items()})
                rec.close()
            except Exception as exc:  # reported below
                errors.append(exc)

        th = threading.Thread(target=record)
        th.start()
        marks = 0
        while th.is_alive():
            api.add_event(sess["id"], "mark", float(marks), {"n": marks})
            api.read_samples(sess["id"], 0.0, 1.0)
            api.audit(None, "read", f"session:{sess['id']}")
            marks += 1
        th.join()
        assert errors == []
        assert api.read_samples(sess["id"])["seq"].size == 40_000
        assert len(api.get_session(sess["id"])["events"]) == marks
    finally:
        worker.close()
        api.close()


def test_numpy_scalars_from_the_worker_are_accepted(store):
    s = store.create_subject(SUBJECT)
    sess = store.start_session(s["id"], "r1", "kalman", {})
    e = store.add_event(sess["id"], "gap", np.float32(1.5), {"first_missing_seq": np.int64(7),
                                                             "t": np.float32(2.0)})
    assert e["t_s"] == 1.5 and e["payload"] == {"first_missing_seq": 7, "t": 2.0}
    store.mark_interrupted(sess["id"], np.float64(3.25), reason="gone")
    assert store.session_info(sess["id"])["last_sample_t_s"] == 3.25
