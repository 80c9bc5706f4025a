"""Online impedance tracking: convergence from a body-mass prior to the offline
identification, a +50 % step in K, and the recursion against its single-sample form."""

from __future__ import annotations

import numpy as np
import pytest

from estimation.errors import IdentificationError
from estimation.identify.friction_aware import identify_impedance_friction_aware
from estimation.identify.online import (
    OnlineImpedanceTracker,
    body_mass_prior,
    rls_frame,
    track_impedance,
)
from estimation.profile import FrictionParams
from tests.estimation.identify import friction_plants

SCALE = 0.5
FRICTION = FrictionParams(*(SCALE * x for x in friction_plants.THESIS_FRICTION), 0.05)
PASSIVE = {"amplitude_nm": 0.0, "kv": 60.0, "bv": 5.0, "ref_amplitude_rad": 0.174,
           "scale": SCALE}


def _at(out, t_s, name):
    return out[name][np.searchsorted(out["t_s"], t_s) - 1]


@pytest.fixture(scope="module")
def offline():
    c = friction_plants.run(scale=SCALE, amplitude_nm=15.0, seed=6)
    return identify_impedance_friction_aware(c["t_s"], c["theta_rad"], c["tau_robot_nm"],
                                             friction=FRICTION, kv_nm_per_rad=5.0,
                                             plain=False).values()


def test_converges_within_60_s_of_passive_movement(offline):
    c = friction_plants.run(duration_s=60.0, seed=7, **PASSIVE)
    assert np.mean(c["theta_dot_true_rad_s"] != 0) >= 0.5
    prior = body_mass_prior(50.0, inertia_kg_m2=offline["inertia_kg_m2"])
    assert prior.mean["stiffness_nm_per_rad"] < 0.8 * offline["stiffness_nm_per_rad"]
    out = track_impedance(c["theta_rad"], c["tau_robot_nm"], friction=FRICTION, prior=prior)
    for name in ("stiffness_nm_per_rad", "damping_nm_s_per_rad"):
        assert _at(out, 60.0, name) == pytest.approx(offline[name], rel=0.10), name
        se = _at(out, 60.0, name.replace("_nm", "_se_nm", 1))
        assert 0 < se < 0.1 * offline[name]


def test_follows_a_step_in_stiffness_within_10_s():
    c = friction_plants.run(duration_s=80.0, seed=8, k_step_at_s=60.0, k_scale=1.5, **PASSIVE)
    out = track_impedance(c["theta_rad"], c["tau_robot_nm"], friction=FRICTION,
                          prior=body_mass_prior(68.0))
    k = friction_plants.CASE_STUDY["stiffness_nm_per_rad"]
    assert _at(out, 59.9, "stiffness_nm_per_rad") == pytest.approx(k, rel=0.10)
    assert _at(out, 70.0, "stiffness_nm_per_rad") == pytest.approx(1.5 * k, rel=0.10)


def test_held_while_not_learning():
    c = friction_plants.run(duration_s=20.0, seed=9, **PASSIVE)
    prior = body_mass_prior(50.0)
    out = track_impedance(c["theta_rad"], c["tau_robot_nm"], friction=FRICTION, prior=prior,
                          learn=np.zeros(c["t_s"].size, dtype=bool))
    assert out["rows_used"][-1] == 0
    assert out["stiffness_nm_per_rad"][-1] == pytest.approx(prior.mean["stiffness_nm_per_rad"])


def test_frame_update_equals_sample_updates():
    rng = np.random.default_rng(0)
    X = rng.standard_normal((50, 3))
    y = rng.standard_normal(50)
    w = (rng.random(50) > 0.3).astype(float)
    lam = 0.999
    D, d = rls_frame(np.eye(3), np.ones(3), X, y, w, lam)
    D1, d1 = np.eye(3), np.ones(3)
    for i in range(50):
        D1 = lam * D1 + w[i] * np.outer(X[i], X[i])      # D = lambda D + w x x'
        d1 = lam * d1 + w[i] * X[i] * y[i]
    np.testing.assert_allclose(D, D1, rtol=1e-12)
    np.testing.assert_allclose(d, d1, rtol=1e-12)
    # held samples (forget 0) forget nothing
    f = (rng.random(50) > 0.5).astype(float)
    D, d = rls_frame(np.eye(3), np.ones(3), X, y, w, lam, forget=f)
    D1, d1 = np.eye(3), np.ones(3)
    for i in range(50):
        D1 = lam ** f[i] * D1 + w[i] * np.outer(X[i], X[i])
        d1 = lam ** f[i] * d1 + w[i] * X[i] * y[i]
    np.testing.assert_allclose(D, D1, rtol=1e-12)
    np.testing.assert_allclose(d, d1, rtol=1e-12)


def test_frame_size_does_not_matter():
    c = friction_plants.run(duration_s=10.0, seed=10, **PASSIVE)
    a = track_impedance(c["theta_rad"], c["tau_robot_nm"], friction=FRICTION,
                        prior=body_mass_prior(68.0), frame_samples=20)
    b = track_impedance(c["theta_rad"], c["tau_robot_nm"], friction=FRICTION,
                        prior=body_mass_prior(68.0), frame_samples=200)
    # the windows differ, so the running noise reading (motion threshold) may differ a bit
    assert a["rows_used"][-1] == pytest.approx(b["rows_used"][-1], rel=0.02)
    assert a["stiffness_nm_per_rad"][-1] == pytest.approx(b["stiffness_nm_per_rad"][-1],
                                                           rel=0.02)


def test_bad_input():
    with pytest.raises(IdentificationError, match="body_mass_kg"):
        body_mass_prior(-3.0)
    trk = OnlineImpedanceTracker(FRICTION, body_mass_prior(68.0))
    with pytest.raises(IdentificationError, match="differ in length"):
        trk.update(np.zeros(3), np.zeros(4))
    with pytest.raises(IdentificationError, match="non-finite"):
        trk.update(np.array([0.0, np.nan]), np.zeros(2))


def test_online_profile_provenance():
    from estimation.identify.profiles import online_profile
    from estimation.profile import GravityParams, Profile
    c = friction_plants.run(duration_s=20.0, seed=7, **PASSIVE)
    trk = OnlineImpedanceTracker(FRICTION, body_mass_prior(68.0))
    est = trk.update(c["theta_rad"], c["tau_robot_nm"])
    base = Profile(0.04, 1.992, GravityParams(0.0, 0.0), FRICTION, 29.78)
    prof = online_profile(est, base=base, session=12, phases=["passive", "3"])
    assert prof.stiffness_nm_per_rad == pytest.approx(est.stiffness_nm_per_rad)
    assert prof.friction == FRICTION
    rec = prof.provenance["identified"]["impedance"]
    assert rec["method"] == "online, session 12, phases passive, 3"
    assert prof.provenance["uncertainties"]["stiffness_nm_per_rad"] > 0


def test_session_tracker_learns_in_passive_phases_only():
    from estimation.identify.online import SessionTracker
    c = friction_plants.run(duration_s=60.0, seed=7, **PASSIVE)
    st = SessionTracker(FRICTION, body_mass_prior(50.0))
    n = c["t_s"].size
    for start in range(0, n, 200):
        phase = "passive" if start < n // 2 else "active-1"
        st.update(c["theta_rad"][start:start + 200], c["tau_robot_nm"][start:start + 200],
                  phase=phase, passive=phase == "passive")
    recs = st.phase_records()
    assert [r["phase"] for r in recs] == ["passive", "active-1"]
    # rows reach the fit MARGIN_S late: the passive phase's last ones arrive in active-1
    assert recs[0]["rows_used"] > 0
    assert recs[1]["rows_used"] <= st.tracker.margin
    assert st.passive_phases == ["passive"]
    acc = st.accepted()
    assert acc is not None
    assert acc.stiffness_nm_per_rad == pytest.approx(29.78, rel=0.10)


def test_converges_on_the_simulator_to_its_offline_fit():
    # Talus's simulator (stick-slip with a Stribeck term, the thesis's full friction):
    # 60 s of the thesis's passive sine from a 50 kg prior, against the offline
    # friction-aware fit of an identification-friction run on the same subject
    from estimation.sim import run_protocol
    off = run_protocol("identification-friction", seed=2)
    c = off.columns
    offline = identify_impedance_friction_aware(
        c["t_s"], c["theta_rad"], c["tau_robot_nm"], friction=off.profile.friction,
        kv_nm_per_rad=5.0, plain=False).values()
    passive = {"name": "p", "setup": "ankle", "phases": [{
        "label": "passive", "duration_s": 60, "kv": 60, "bv": 5,
        "reference": {"kind": "sine", "amplitude_rad": 0.174, "frequency_hz": 0.25}}]}
    run = run_protocol(passive, seed=2)
    c = run.columns
    assert np.mean(np.abs(c["theta_dot_true_rad_s"]) > 0.05) >= 0.5
    out = track_impedance(c["theta_rad"], c["tau_robot_nm"], friction=run.profile.friction,
                          prior=body_mass_prior(50.0,
                                                inertia_kg_m2=offline["inertia_kg_m2"]))
    for name in ("stiffness_nm_per_rad", "damping_nm_s_per_rad"):
        assert out[name][-1] == pytest.approx(offline[name], rel=0.10), name
