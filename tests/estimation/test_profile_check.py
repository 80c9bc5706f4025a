"""The profile check (estimation.profile_check): a robot whose friction or gravity has
drifted from its profile is named, and the intervals widen until the profile is fixed.

On Talus's simulator over ten noise seeds (ankle test 3: a passive phase, where the ankle
torque is known from the profile's impedance, then active-2): friction 25 % above the
profile, the gravity of Table 1's centre of mass (0.73 N m too little) and the true profile.
The independent simulator's recordings, whose profiles are true, must pass.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from estimation.estimators import estimate_batch
from estimation.intervals import intervals_batch
from estimation.profile import Profile
from estimation.profile_check import check, known_torque, widened
from estimation.sim import run_protocol
from server.cli.main import main
from sessions.recording_csv import read_recording, write_csv_atomic

SEEDS = range(10)


def _friction_times(p: Profile, s: float) -> Profile:
    f = p.friction
    return p.with_changes(friction={**f.to_dict(), "static_nm": f.static_nm * s,
                                    "coulomb_nm": f.coulomb_nm * s,
                                    "viscous_nm_s_per_rad": f.viscous_nm_s_per_rad * s})


CASES = {
    # plant friction x1.25 against the nominal profile
    "friction": (1.25, lambda p: _friction_times(p, 1.0 / 1.25), "friction.static_nm"),
    # Table 1's centre of mass (0.0505 m) instead of eq. 3.16's (0.1093 m)
    "gravity": (1.0, lambda p: p.with_changes(
        gravity={**p.gravity.to_dict(), "com_distance_m": 0.0505}), "gravity.com_distance_m"),
    "true": (1.0, lambda p: p, None),
}


def _run(case: str, seed: int):
    scale, change, _ = CASES[case]
    res = run_protocol("ankle-test3", seed=seed, friction_scale=scale)
    c = res.columns
    prof = change(res.profile)
    args = (c["theta_rad"], c["theta_dot_rad_s"], c["tau_robot_nm"])
    known = known_torque(c["t_s"].size, c["theta_rad"], c["phase"], None,
                         prof.stiffness_nm_per_rad)
    return c, prof, args, check(prof, *args, known)


@pytest.mark.parametrize("case", list(CASES))
def test_the_finding_is_named_in_every_seed_and_coverage_holds(case):
    expected = CASES[case][2]
    named, covered = 0, []
    for seed in SEEDS:
        c, prof, args, result = _run(case, seed)
        params = [f.parameter for f in result.findings]
        named += (expected in params) if expected else (not params)
        raw = estimate_batch("kalman", prof, *args, intervals=False).tau_ankle_nm
        iv = intervals_batch(widened(prof, result), *args, raw)
        y = c["tau_ext_nm"]
        inside = (y >= iv.tau_ankle_lo_nm) & (y <= iv.tau_ankle_hi_nm)
        stuck = c["theta_dot_true_rad_s"] == 0.0
        covered.append((inside.mean(), inside[iv.held].mean(), inside[stuck].mean()))
    assert named >= 0.95 * len(SEEDS)
    assert np.min(covered) >= 0.90, covered


def test_a_finding_says_what_and_how_much():
    _, prof, _, result = _run("friction", 0)
    f = result.findings[0].to_dict()
    assert set(f) == {"parameter", "profile", "observed", "se", "direction", "advice"}
    assert f["profile"] == pytest.approx(prof.friction.static_nm)
    assert 1.15 < f["observed"] / f["profile"] < 1.35
    assert "above its profile" in f["advice"] and "robot check" in f["advice"]
    _, prof, _, result = _run("gravity", 0)
    g = result.findings[0]
    assert g.observed == pytest.approx(0.1093, abs=0.01)        # eq. 3.16's, recovered
    # the intervals' profile: the band moved by the constant torque (either explanation of
    # it gives the same band) and a little wider
    wide = widened(prof, result)
    assert wide.gravity.com_distance_m == pytest.approx(g.observed)
    assert prof.friction.static_nm < wide.friction.static_nm < prof.friction.static_nm + 0.5


def test_the_independent_recordings_fit_their_profiles(recordings_dir):
    for name in ("mockup-test2-thesis-friction", "ankle-active1-hold-thesis-friction",
                 "ankle-active2-oppose-half-friction", "mockup-test2-light-friction"):
        rec = read_recording(recordings_dir / f"{name}.csv.gz")
        prof = Profile.from_json((recordings_dir / f"{name}.profile.json").read_text())
        known = known_torque(len(rec), rec.theta_rad, rec.phase, rec.tau_ext_nm,
                             prof.stiffness_nm_per_rad)
        result = check(prof, rec.theta_rad, rec.theta_dot_rad_s, rec.tau_robot_nm, known)
        assert result.ok, (name, result.to_dict())
        assert result.measured["static_events"]["+"] >= 3


def test_no_known_torque_no_judgement():
    res = run_protocol("mockup-test2", seed=0)
    c = res.columns
    known = known_torque(c["t_s"].size, c["theta_rad"], c["phase"], None, 0.0)
    result = check(res.profile, c["theta_rad"], c["theta_dot_rad_s"], c["tau_robot_nm"], known)
    assert result.ok and "no sample where the ankle torque is known" in result.measured["reason"]


def test_estimate_reports_the_check_and_widens(tmp_path, capsys):
    c, prof, _, _ = _run("friction", 3)
    cols = {k: c[k] for k in ("t_s", "theta_rad", "theta_dot_rad_s", "tau_robot_nm")}
    cols["phase"] = np.asarray(c["phase"])
    rec, pj, out = tmp_path / "r.csv", tmp_path / "p.json", tmp_path / "o.csv"
    write_csv_atomic(rec, cols)
    pj.write_text(prof.to_json())
    assert main(["estimate", str(rec), "--profile", str(pj), "-o", str(out), "--json"]) == 0
    cap = capsys.readouterr()
    report = json.loads(cap.out)["profile_check"]
    assert report["ok"] is False
    assert report["findings"][0]["parameter"] == "friction.static_nm"
    assert "profile check: robot static friction" in cap.err
    lines = out.read_text().splitlines()
    head = lines[0].split(",")
    data = np.array([[float(v) for v in line.split(",")] for line in lines[1:]])
    lo, hi = data[:, head.index("tau_ankle_lo_nm")], data[:, head.index("tau_ankle_hi_nm")]
    y = c["tau_ext_nm"]
    assert np.mean((y >= lo) & (y <= hi)) >= 0.90


@pytest.mark.parametrize("scale", [1.0, 0.5])
def test_friction_stronger_one_way_is_named_as_the_offset_and_covered(scale):
    """Friction 20 % stronger in dorsiflexion and 20 % weaker in plantarflexion (the plant;
    the profile symmetric): over a session's few degrees that is a constant torque, named as
    the gravity finding whose advice says either; the widened intervals cover the truth."""
    from dataclasses import replace
    for seed in range(5):
        r0 = run_protocol("ankle-test3", seed=seed, friction_scale=scale)
        res = run_protocol("ankle-test3", seed=seed, subject=r0.subject,
                           plant=replace(r0.plant, friction_asymmetry=0.2))
        c, prof = res.columns, r0.profile
        args = (c["theta_rad"], c["theta_dot_rad_s"], c["tau_robot_nm"])
        result = check(prof, *args, known_torque(c["t_s"].size, c["theta_rad"], c["phase"],
                                                 None, prof.stiffness_nm_per_rad))
        assert [f.parameter for f in result.findings] == ["gravity.com_distance_m"]
        assert "stronger one way" in result.findings[0].advice
        raw = estimate_batch("kalman", prof, *args, intervals=False).tau_ankle_nm
        iv = intervals_batch(widened(prof, result), *args, raw)
        y = c["tau_ext_nm"]
        inside = (y >= iv.tau_ankle_lo_nm) & (y <= iv.tau_ankle_hi_nm)
        assert inside.mean() >= 0.90 and inside[iv.held].mean() >= 0.90


def test_the_tracked_impedance_is_judged_too():
    """The online tracker's stiffness 30 % above the profile's, 1 % standard error: a finding
    naming stiffness_nm_per_rad; within its error, none."""
    from estimation.profile_check import with_impedance
    _, prof, _, result = _run("true", 0)
    k = prof.stiffness_nm_per_rad
    off = with_impedance(result, prof, {"stiffness_nm_per_rad": 1.3 * k,
                                        "stiffness_se_nm_per_rad": 0.01 * k})
    assert [f.parameter for f in off.findings] == ["stiffness_nm_per_rad"]
    assert "stiffness 30 % above the profile" in off.findings[0].advice
    near = with_impedance(result, prof, {"stiffness_nm_per_rad": 1.02 * k,
                                         "stiffness_se_nm_per_rad": 0.05 * k})
    assert near.ok and with_impedance(result, prof, None) is result


def test_a_torque_no_centre_of_mass_can_explain_widens_the_band_instead():
    """A light foot-plate's profile against a robot with a large constant torque (the
    worker's default profile on a subject's robot): the move would need a centre of mass
    beyond the plausible; the band is widened by the whole torque, and the profile holds."""
    from estimation.profile import MOCKUP_PROFILE
    from estimation.profile_check import Finding, ProfileCheck
    prof = MOCKUP_PROFILE
    g = prof.gravity
    off = 1.5                                              # N m: 0.56 m more at 0.272 kg
    far = ProfileCheck(False, [Finding("gravity.com_distance_m", g.com_distance_m,
                                       g.com_distance_m + off / (g.mass_kg * 9.81), 0.01,
                                       None, "")], {"offset_nm": {"value": off, "se": 0.01}})
    wide = widened(prof, far)
    assert wide.gravity.com_distance_m == g.com_distance_m
    assert wide.friction.static_nm == pytest.approx(prof.friction.static_nm + off)


def test_the_estimator_on_the_observed_friction_comes_closer_to_the_truth(tmp_path, capsys):
    """``talus estimate --use-observed``: friction 25 % above the profile; the estimator run
    again on the friction the check observed is closer to the truth than on the profile
    (Kalman filter, ankle test 3: 1.33-1.38 N m RMS against 0.98-1.07 over three seeds) and
    within 10 % of the estimate on the true profile; the values it ran on are reported."""
    from estimation.profile_check import observed
    seed = 1
    c, prof, args, result = _run("friction", seed)
    true_prof = run_protocol("ankle-test3", seed=seed, friction_scale=1.25).profile
    true_static = true_prof.friction.static_nm
    po = observed(prof, result)
    assert po.friction.static_nm == pytest.approx(true_static, rel=0.10)
    assert observed(prof, _run("true", seed)[3]) is prof
    cols = {k: c[k] for k in ("t_s", "theta_rad", "theta_dot_rad_s", "tau_robot_nm")}
    cols["phase"] = np.asarray(c["phase"])
    rec, pj = tmp_path / "r.csv", tmp_path / "p.json"
    write_csv_atomic(rec, cols)
    pj.write_text(prof.to_json())
    rms = {}
    for flag in ([], ["--use-observed"]):
        out = tmp_path / f"o{len(flag)}.csv"
        assert main(["estimate", str(rec), "--profile", str(pj), "-o", str(out), "--json",
                     *flag]) == 0
        report = json.loads(capsys.readouterr().out)
        lines = out.read_text().splitlines()
        col = lines[0].split(",").index("tau_ankle_nm")
        est = np.array([float(line.split(",")[col]) for line in lines[1:]])
        rms[bool(flag)] = float(np.sqrt(np.mean((est - c["tau_ext_nm"]) ** 2)))
        assert ("profile_used" in report) == bool(flag)
    assert report["profile_used"]["friction.static_nm"] == pytest.approx(po.friction.static_nm)
    assert rms[True] < 0.85 * rms[False], rms
    on_true = estimate_batch("kalman", true_prof, *args).tau_ankle_nm
    assert rms[True] < 1.10 * float(np.sqrt(np.mean((on_true - c["tau_ext_nm"]) ** 2)))
