"""Online identification in the worker (server/live/frames/online_id.py): the per-robot
wrapper against simulated truth (tests/estimation/identify/friction_plants.py, not Talus's
simulator),
its per-phase events and its status, without a network; the worker with the option on
and off in test_live_online_id.py."""

from __future__ import annotations

import numpy as np
import pytest

from estimation.profile import Profile
from estimation.sim.controller import ControllerState
from server.live.frames.online_id import BATCH_SAMPLES, OnlineIdentification
from tests.estimation.identify import friction_plants

SCALE = 0.5
TRUTH = friction_plants.CASE_STUDY
PASSIVE = {"amplitude_nm": 0.0, "kv": 60.0, "bv": 5.0, "ref_amplitude_rad": 0.174,
           "scale": SCALE}


def _profile(k_scale: float, b_scale: float) -> Profile:
    ts, tc, tv = (SCALE * f for f in friction_plants.THESIS_FRICTION)
    return Profile.from_dict({
        "inertia_kg_m2": TRUTH["inertia_kg_m2"],
        "damping_nm_s_per_rad": b_scale * TRUTH["damping_nm_s_per_rad"],
        "stiffness_nm_per_rad": k_scale * TRUTH["stiffness_nm_per_rad"],
        "gravity": {"mass_kg": 0.0, "com_distance_m": 0.0},
        "friction": {"static_nm": ts, "coulomb_nm": tc, "viscous_nm_s_per_rad": tv,
                     "stick_velocity_rad_s": 0.05}})


def _state(mode: str) -> ControllerState:
    return ControllerState(seq=0, t_s=0.0, mode=mode, kv_nm_per_rad=60.0, bv_nm_s_per_rad=5.0)


def _feed(oid, c, t0_s, t1_s, state, spf=20):
    i0, i1 = (int(round(x * 2000)) for x in (t0_s, t1_s))
    for i in range(i0, i1, spf):
        j = min(i + spf, i1)
        oid.on_frame(c["t_s"][i:j], c["theta_rad"][i:j], c["tau_robot_nm"][i:j], state)


@pytest.fixture(scope="module")
def run60():
    return friction_plants.run(duration_s=72.0, seed=11, **PASSIVE)


def test_tracks_k_and_b_from_a_stale_profile_and_holds_them_when_active(run60):
    events = []
    oid = OnlineIdentification("r1", dt_s=0.0005,
                               event=lambda kind, t, p: events.append((kind, t, p)))
    oid.set_session(7, _profile(0.7, 1.5))
    start = oid.status()
    assert start["stiffness_nm_per_rad"] == pytest.approx(0.7 * TRUTH["stiffness_nm_per_rad"])
    _feed(oid, run60, 0.0, 60.0, _state("passive"))
    s = oid.status()
    assert s["learning"] and s["phase"] == "1 passive" and s["prior"] == "profile"
    for name in ("stiffness_nm_per_rad", "damping_nm_s_per_rad"):
        assert s[name] == pytest.approx(TRUTH[name], rel=0.10), name
        se = s[name.replace("_nm", "_se_nm", 1)]
        assert 0 < se < 0.1 * TRUTH[name]
    # an active phase: the subject's torque is not the ankle's impedance, nothing learnt
    _feed(oid, run60, 60.0, 71.0, _state("active-1"))
    held = oid.status()
    assert not held["learning"] and held["phase"] == "2 active-1"
    assert held["stiffness_nm_per_rad"] == pytest.approx(s["stiffness_nm_per_rad"], rel=0.02)
    # stored: a record of phase 1 every 10 s and when it ended; none of the active phase
    assert {k for k, _, _ in events} == {"identification"}
    by_phase = {}
    for _, t, p in events:
        by_phase[p["phase"]] = (t, p)
    assert list(by_phase) == ["1 passive"]
    t_end, p1 = by_phase["1 passive"]
    assert p1["mode"] == "passive" and p1["t_start_s"] == 0.0
    assert t_end == pytest.approx(60.0, abs=BATCH_SAMPLES / 2000)
    assert p1["values"]["stiffness_nm_per_rad"] == pytest.approx(
        TRUTH["stiffness_nm_per_rad"], rel=0.10)
    assert p1["uncertainties"]["stiffness_nm_per_rad"] > 0 and p1["rows_used"] > 10 * 2000
    assert p1["passive_phases"] == ["1 passive"]
    assert p1["accepted"] is not None            # precise enough to become a profile
    assert p1["accepted"]["stiffness_nm_per_rad"] == pytest.approx(
        TRUTH["stiffness_nm_per_rad"], rel=0.10)
    assert sum(1 for _, _, p in events if p["phase"] == "1 passive") >= 6


def test_without_a_controller_state_nothing_is_learnt(run60):
    oid = OnlineIdentification("r2", dt_s=0.0005)
    oid.set_session(None, _profile(0.7, 1.5))
    _feed(oid, run60, 0.0, 5.0, None)
    s = oid.status()
    assert not s["learning"] and s["rows_used"] == 0
    assert s["stiffness_nm_per_rad"] == pytest.approx(0.7 * TRUTH["stiffness_nm_per_rad"])


def test_a_break_keeps_the_junction_out_of_the_fit(run60):
    """Frames from 0-5 s, then from 20-25 s with a break between: the rows across the
    junction (a jump in angle) would be nonsense; the tracker stays near the truth."""
    oid = OnlineIdentification("r3", dt_s=0.0005)
    oid.set_session(1, _profile(1.0, 1.0))
    _feed(oid, run60, 0.0, 20.0, _state("passive"))
    before = oid.status()["stiffness_nm_per_rad"]
    oid.on_break()
    _feed(oid, run60, 41.3, 43.0, _state("passive"))
    after = oid.status()
    assert after["stiffness_nm_per_rad"] == pytest.approx(before, rel=0.05)
    assert after["errors"] == 0


def test_frame_size_does_not_change_the_estimate(run60):
    """Frames are gathered into batches of BATCH_SAMPLES: 1 or 40 samples per frame give
    the same batches, hence the same estimate."""
    out = []
    for spf in (1, 40):
        oid = OnlineIdentification("r4", dt_s=0.0005)
        oid.set_session(None, _profile(0.7, 1.5))
        _feed(oid, run60, 0.0, 6.0, _state("passive"), spf=spf)
        out.append(oid.status())
    assert out[0]["stiffness_nm_per_rad"] == pytest.approx(out[1]["stiffness_nm_per_rad"],
                                                           rel=1e-9)
    assert np.isfinite(out[0]["damping_se_nm_s_per_rad"])


def test_active_phases_are_tracked_and_stored_with_the_option():
    """``--online-id-active`` on the simulator's ankle test 3 (passive, then active-2 where
    the voluntary torque follows the angle): the active filter holds K with a widening
    band, says so, and the active phase gets its events."""
    from estimation.sim import run_protocol
    res = run_protocol("ankle-test3", seed=1)
    c = res.columns
    events = []
    oid = OnlineIdentification("r5", dt_s=0.0005, track_active=True,
                               event=lambda kind, t, p: events.append((kind, t, p)))
    oid.set_session(3, res.profile)
    _feed(oid, c, 0.0, 12.0, _state("passive"), spf=40)
    passive = oid.status()
    assert passive["split_stiffness_source"] == "passive"
    _feed(oid, c, 12.0, 24.0, _state("active-2"), spf=40)
    s = oid.status()
    assert s["split_stiffness_source"] == "active" and s["active_latched"]
    assert s["split_stiffness_nm_per_rad"] == pytest.approx(
        passive["stiffness_nm_per_rad"], abs=1.0)
    assert s["split_stiffness_se_nm_per_rad"] > 3 * passive["stiffness_se_nm_per_rad"]
    assert s["stiffness_nm_per_rad"] == pytest.approx(passive["stiffness_nm_per_rad"], rel=1e-3)
    active = [p for _, _, p in events if p["phase"] == "2 active-2"]
    assert active and active[-1]["active"]["latched"] and not active[-1]["passive"]
    assert oid.split_stiffness() == pytest.approx(
        (s["split_stiffness_nm_per_rad"], s["split_stiffness_se_nm_per_rad"]))


def test_worker_splits_with_the_tracked_stiffness_when_asked():
    from server.live import wire
    from server.live.worker import Worker
    from tests.server.live.frames.test_intervals import FakeTransport, _records

    rec = _records(400)
    out = {}
    for split in (False, True):
        transport = FakeTransport()
        worker = Worker(transport, online_id_split=split)
        worker.on_samples("talus/robots/w6/samples",
                          wire.encode_records(wire.KIND_SAMPLES, 0, rec[:40]))
        worker._q.put((3, None, None, 0.0))
        worker.run()
        worker.robots["w6"].online.split_stiffness = lambda: (50.0, 2.0)   # a tracked K
        for i in range(40, 400, 40):
            worker.on_samples("talus/robots/w6/samples",
                              wire.encode_records(wire.KIND_SAMPLES, i, rec[i:i + 40]))
        worker._q.put((3, None, None, 0.0))
        worker.run()
        sent = transport.sent["talus/robots/w6/estimates2"]
        frames = [wire.decode_estimates_v3(p) for p in sent]
        out[split] = np.concatenate([f.records for f in frames[1:]])
    theta = rec["theta_rad"][40:]
    np.testing.assert_allclose(out[True]["tau_passive_nm"], -50.0 * theta, atol=1e-12)
    half = out[True]["tau_passive_hi_nm"] - out[True]["tau_passive_nm"]
    np.testing.assert_allclose(half, 1.959963984540054 * 2.0 * np.abs(theta), atol=1e-9)
    assert not np.allclose(out[False]["tau_passive_nm"], -50.0 * theta)
    np.testing.assert_array_equal(out[False]["tau_ankle_nm"], out[True]["tau_ankle_nm"])
