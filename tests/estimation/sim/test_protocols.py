"""Protocols against the thesis's tables; determinism; user protocols and subjects."""

from __future__ import annotations

import json

import numpy as np
import pytest

from estimation.sim import (
    ProtocolError,
    Simulation,
    SubjectError,
    list_protocols,
    list_subjects,
    load_protocol,
    load_subject,
    run_protocol,
)

DT = 0.0005


def _phase_runs(cols: dict) -> list[tuple[str, int, float, float]]:
    """(label, samples, kv, bv) of each run of equal phase labels."""
    ph = cols["phase"]
    edges = np.flatnonzero(np.r_[True, ph[1:] != ph[:-1], True])
    return [(str(ph[a]), int(b - a), float(cols["kv_nm_per_rad"][a]),
             float(cols["bv_nm_s_per_rad"][a])) for a, b in zip(edges[:-1], edges[1:], strict=True)]


def test_mockup_test2_matches_table2(thesis):
    t2 = thesis["protocols"]["mockup_test2"]
    cols = run_protocol("mockup-test2", seed=0).columns
    runs = _phase_runs(cols)
    assert [r[0] for r in runs] == ["1", "2", "3"]
    for (label, n, kv, bv), ph in zip(runs, t2["phases"], strict=True):
        assert n == round(ph["duration_s"] / DT)
        assert kv == ph["kv"] and bv == t2["bv"]
        m = cols["phase"] == label
        assert np.all(cols["kv_nm_per_rad"][m] == ph["kv"])
    ref = thesis["protocols"]["reference"]
    np.testing.assert_allclose(cols["theta_ref_rad"],
                               ref["amplitude_rad"] * np.sin(2 * np.pi * ref["frequency_hz"]
                                                             * cols["t_s"]), atol=1e-12)


@pytest.mark.parametrize("test", [1, 2, 3, 4])
def test_ankle_tests_match_table4(thesis, test):
    t4 = thesis["protocols"]["ankle_tests"][f"test{test}"]
    proto = load_protocol(f"ankle-test{test}")
    assert proto.setup == "ankle"
    table = proto.phase_table()
    assert [p["mode"] for p in table] == [p["mode"] for p in t4["phases"]]
    assert [p["end_s"] - p["start_s"] for p in table] == [p["duration_s"] for p in t4["phases"]]
    assert all(p["kv"] == t4["kv"] and p["bv"] == t4["bv"] for p in table)
    cols = run_protocol(f"ankle-test{test}", seed=0).columns
    runs = _phase_runs(cols)
    assert [(r[0], r[1], r[2], r[3]) for r in runs] == [
        (p["mode"], round(p["duration_s"] / DT), t4["kv"], t4["bv"]) for p in t4["phases"]]


def test_mockup_test1_friction_check_and_identification_settings(thesis):
    pr = thesis["protocols"]
    p1 = load_protocol("mockup-test1").phases
    assert len(p1) == 1 and p1[0].duration_s == pr["mockup_test1"]["duration_s"]
    assert (p1[0].kv_nm_per_rad, p1[0].bv_nm_s_per_rad) == (90, 5)
    fc = load_protocol("friction-check").phases[0]
    assert (fc.kv_nm_per_rad, fc.bv_nm_s_per_rad) == (pr["friction_check"]["kv"],
                                                      pr["friction_check"]["bv"])
    ident = thesis["ankle_plus_anklebot_case_study"]["identification"]
    cols = run_protocol("identification", seed=0, friction=False).columns
    assert len(cols["t_s"]) == round(ident["duration_s"] / DT)
    assert np.all(cols["kv_nm_per_rad"] == ident["kv_nm_per_rad"])
    assert np.all(cols["bv_nm_s_per_rad"] == ident["bv_nm_s_per_rad"])
    assert np.max(np.abs(cols["tau_perturbation_nm"])) == pytest.approx(
        ident["perturbation_amplitude_nm"])
    # tau_robot is the total actuator torque: control plus perturbation
    control = 5.0 * (0.0 - cols["theta_rad"])
    np.testing.assert_allclose(cols["tau_robot_true_nm"], control + cols["tau_perturbation_nm"],
                               atol=1e-9)
    ramp = run_protocol("friction-ramp", seed=0).columns
    np.testing.assert_allclose(ramp["tau_robot_true_nm"],
                               thesis["anklebot"]["friction"]["ramp_slope_nm_per_s"]
                               * ramp["t_s"], atol=1e-9)


def test_same_seed_same_recording_different_seed_different():
    a = run_protocol("ankle-test3", seed=11).columns
    b = run_protocol("ankle-test3", seed=11).columns
    c = run_protocol("ankle-test3", seed=12).columns
    for name in a:
        assert np.array_equal(a[name], b[name]), name
    assert not np.array_equal(a["tau_robot_nm"], c["tau_robot_nm"])
    assert not np.array_equal(a["tau_ext_nm"], c["tau_ext_nm"])
    m1 = run_protocol("identification", seed=1).columns["tau_perturbation_nm"]
    m2 = run_protocol("identification", seed=2).columns["tau_perturbation_nm"]
    assert not np.array_equal(m1, m2)


def test_every_protocol_runs_with_and_without_friction():
    assert len(list_protocols()) >= 10
    for name in list_protocols():
        for friction in (True, False):
            sim = Simulation(name, seed=0, friction=friction)
            block = sim.step(400)
            assert set(sim.columns) == set(block)
            assert all(np.isfinite(block[c]).all() for c in block if c != "phase")
            assert (sim.profile.friction.static_nm > 0) == friction


def test_operation_modes_behave_as_sec_5_1_says():
    c1 = run_protocol("ankle-test1", seed=0).columns          # passive then active-1
    act = c1["phase"] == "active-1"
    pas = c1["phase"] == "passive"
    # holding 0 rad: the ankle moves much less and works against the robot
    assert np.ptp(c1["theta_true_rad"][act][4000:]) < 0.3 * np.ptp(c1["theta_true_rad"][pas])
    assert np.corrcoef(c1["tau_voluntary_true_nm"][act],
                       c1["tau_robot_true_nm"][act])[0, 1] < -0.8
    assert np.all(c1["tau_voluntary_true_nm"][pas][2000:] == 0.0)
    c3 = run_protocol("ankle-test3", seed=0).columns          # active-2: opposite
    m = c3["phase"] == "active-2"
    assert np.corrcoef(c3["theta_true_rad"][m], c3["theta_ref_rad"][m])[0, 1] < -0.5
    c4 = run_protocol("ankle-test4", seed=0).columns          # active-3: cooperates
    assert np.corrcoef(c4["theta_true_rad"][4000:], c4["theta_ref_rad"][4000:])[0, 1] > 0.8
    # effort raises the ankle's stiffness above its passive value
    assert c1["stiffness_true_nm_per_rad"][act].max() > 1.05 * 29.78
    np.testing.assert_allclose(c1["tau_passive_true_nm"], -29.78 * c1["theta_true_rad"],
                               atol=1e-12)
    np.testing.assert_allclose(c1["tau_passive_true_nm"] + c1["tau_active_true_nm"],
                               c1["tau_ext_nm"], atol=1e-12)


def test_weak_subject_is_limited_by_strength():
    weak = load_subject("stroke-weak-plantarflexors")
    cols = run_protocol("ankle-test2", subject=weak, seed=0).columns
    vol = cols["tau_voluntary_true_nm"]
    assert vol.min() >= -weak.max_plantarflexion_nm - 1e-9
    assert vol.max() <= weak.max_dorsiflexion_nm + 1e-9
    assert vol.min() == pytest.approx(-weak.max_plantarflexion_nm)
    assert set(list_subjects()) >= {"healthy-adult", "stroke-weak-plantarflexors", "elderly"}


def test_user_protocol_and_subject_files(tmp_path):
    proto = {"name": "mine", "setup": "ankle", "phases": [
        {"label": "warm", "duration_s": 1.0, "kv": 30, "bv": 5,
         "reference": {"kind": "sine", "amplitude_rad": 0.1, "frequency_hz": 0.5},
         "mode": "passive"},
        {"label": "push", "duration_s": 0.5, "kv": 60, "bv": 2, "mode": "active-1",
         "perturbation": {"kind": "random", "amplitude_nm": 1.0, "bandwidth_hz": 20}}]}
    path = tmp_path / "p.json"
    path.write_text(json.dumps(proto))
    subj = tmp_path / "s.json"
    subj.write_text(json.dumps({"preset": "elderly", "stiffness_nm_per_rad": 40.0}))
    res = run_protocol(str(path), subject=str(subj), seed=0)
    assert res.protocol.name == "mine"
    assert res.profile.stiffness_nm_per_rad == 40.0
    assert len(res.columns["t_s"]) == 3000
    assert list(dict.fromkeys(res.columns["phase"])) == ["warm", "push"]
    bad = dict(proto, phases=[dict(proto["phases"][0], mode="sleepy")])
    with pytest.raises(ProtocolError, match=r"phases\[0\]\.mode"):
        load_protocol(bad)
    with pytest.raises(ProtocolError, match=r"phases\[0\]\.duration_s"):
        load_protocol({"phases": [{"kv": 1}]})
    with pytest.raises(ProtocolError, match="unknown protocol 'nope'"):
        load_protocol("nope")
    with pytest.raises(SubjectError, match="stiffnes"):
        load_subject({"stiffnes_nm_per_rad": 3})
    with pytest.raises(SubjectError, match="inertia_kg_m2"):
        load_subject({"inertia_kg_m2": -1})
    with pytest.raises(SubjectError, match="unknown subject 'nobody'"):
        load_subject("nobody")
