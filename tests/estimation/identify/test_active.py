"""Stiffness through active phases: the augmented Kalman filter follows a
rise in K where the voluntary torque is slow, and holds with a widening band on the
simulator's ankle tests, where the voluntary torque moves in the angle's band."""

from __future__ import annotations

import json

import numpy as np
import pytest

from estimation.identify.active import ActiveStiffnessFilter
from estimation.identify.online import SessionTracker, profile_prior
from estimation.identify.tracked_split import passive_mask, tracked_stiffness
from estimation.model import passive_active_bands
from estimation.sim import run_protocol

DT = 5e-4


def test_follows_a_rise_in_stiffness_under_a_slow_voluntary_torque():
    # z = K(t) theta + u: the 0.25-Hz sine of the ankle tests, a held voluntary torque,
    # K rising by 20 % over 6 s (effort building up), row noise of the passive fit's size
    rng = np.random.default_rng(0)
    t = np.arange(int(24 / DT)) * DT
    theta = 0.1 * np.sin(2 * np.pi * 0.25 * t)
    k_true = 30.0 + 6.0 * np.clip((t - 6.0) / 6.0, 0.0, 1.0)
    r = 0.002
    z = k_true * theta + 2.0 + rng.normal(0.0, np.sqrt(r), t.size)
    f = ActiveStiffnessFilter(DT, 12.5)
    f.start(30.0, 0.5, 0)
    k, se, at = [], [], []
    for s in range(0, t.size, 1000):
        idx = np.arange(s, min(t.size, s + 1000))
        f.feed(theta[idx], z[idx], idx, r)
        e = f.estimate(idx[-1] + 1)
        k.append(e.stiffness_nm_per_rad)
        se.append(e.stiffness_se_nm_per_rad)
        at.append(idx[-1])
    k, se, truth = np.array(k), np.array(se), k_true[np.array(at)]
    late = t[np.array(at)] >= 14.0
    err_tracked = np.sqrt(np.mean((k[late] - truth[late]) ** 2))
    err_fixed = np.sqrt(np.mean((30.0 - truth[late]) ** 2))
    assert not f.latched
    assert err_tracked < 0.15 * err_fixed                    # ~0.3 vs 6 N m/rad
    assert np.all(np.abs(k[late] - truth[late]) < 2.5 * se[late])
    assert abs(-f.estimate(t.size).voluntary_nm - 2.0) < 0.5


@pytest.mark.parametrize("protocol", ["ankle-test1", "ankle-test3"])
def test_holds_and_widens_where_the_voluntary_torque_is_not_slow(protocol):
    res = run_protocol(protocol, seed=1)
    c = res.columns
    phase = np.asarray(c["phase"])
    act = phase != "passive"
    out = tracked_stiffness(c["theta_rad"], c["tau_robot_nm"], passive_mask(phase, act.size),
                            res.profile)
    k, se = out["stiffness_nm_per_rad"], out["stiffness_se_nm_per_rad"]
    first = int(np.flatnonzero(act)[0])
    k_passive, se_passive = k[first], se[first]
    rec = out["phase_records"][-1]["active"]
    # active-1 of test 1: the joint is held, no rows; active-2 of test 3: the voluntary
    # torque follows the angle (corr 0.85), the innovation test latches: K is held
    assert rec["rows_used"] == 0 or rec["latched"]
    assert np.max(np.abs(k[act] - k_passive)) < 1.0           # nothing invented
    assert se[-1] > 3.0 * se_passive                           # the band widens
    k_eff = c["stiffness_true_nm_per_rad"][act].mean()
    assert k_eff > k_passive + 2.0                             # the stiffening is there ...
    assert abs(k_eff - k[-1]) < 2.5 * se[-1]                   # ... and inside the band


def test_active_tracking_leaves_the_passive_fit_alone():
    res = run_protocol("ankle-test3", seed=2)
    c = res.columns
    passive = np.asarray(c["phase"]) == "passive"
    ests = []
    for track in (False, True):
        st = SessionTracker(res.profile.friction, profile_prior(res.profile),
                            gravity=res.profile.gravity, track_active=track)
        for s in range(0, passive.size, 1000):
            st.update(c["theta_rad"][s:s + 1000], c["tau_robot_nm"][s:s + 1000],
                      phase="p" if passive[s] else "a", passive=bool(passive[s]))
        ests.append(st.last.to_dict())
        assert ("active" in st.phase_records()[-1]) == track
    assert ests[0] == ests[1]


def test_split_with_a_per_sample_stiffness_equals_the_scalar_one():
    rng = np.random.default_rng(1)
    theta, tau = rng.normal(0, 0.1, 50), rng.normal(0, 3, 50)
    a = passive_active_bands(tau, tau - 1, tau + 1, theta, 30.0, 1.5)
    b = passive_active_bands(tau, tau - 1, tau + 1, theta, np.full(50, 30.0), np.full(50, 1.5))
    for key in a:
        np.testing.assert_allclose(a[key], b[key])


def test_estimate_track_impedance_option(tmp_path, capsys):
    from server.cli.main import main
    from sessions.recording_csv import read_recording

    rec, prof = tmp_path / "rec.csv", tmp_path / "p.json"
    assert main(["simulate", "--protocol", "ankle-test1", "--seed", "1", "-o", str(rec),
                 "--profile-out", str(prof)]) == 0
    plain, tracked = tmp_path / "plain.csv", tmp_path / "tracked.csv"
    assert main(["estimate", str(rec), "--profile", str(prof), "-o", str(plain)]) == 0
    capsys.readouterr()
    assert main(["estimate", str(rec), "--profile", str(prof), "-o", str(tracked),
                 "--track-impedance", "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert [r["passive"] for r in report["tracked_impedance"]] == [True, False]
    a = np.genfromtxt(plain, delimiter=",", names=True)
    b = np.genfromtxt(tracked, delimiter=",", names=True)
    theta = read_recording(rec).theta_rad
    np.testing.assert_allclose(b["tau_passive_nm"], -b["stiffness_nm_per_rad"] * theta,
                               atol=1e-6)
    np.testing.assert_array_equal(a["tau_ankle_nm"], b["tau_ankle_nm"])   # estimator untouched
    assert "stiffness_nm_per_rad" not in a.dtype.names
    # without a phase column there is nothing to learn K from: refused, naming the option
    lines = rec.read_text().splitlines()
    i = lines[0].split(",").index("phase")
    bare = tmp_path / "bare.csv"
    bare.write_text("\n".join(",".join(c for j, c in enumerate(ln.split(",")) if j != i)
                              for ln in lines) + "\n")
    capsys.readouterr()
    assert main(["estimate", str(bare), "--profile", str(prof), "-o", str(tmp_path / "x.csv"),
                 "--track-impedance"]) != 0
    assert "--track-impedance needs the recording's phase column" in capsys.readouterr().err


def test_the_tracked_split_changes_nothing_on_ankle_test_3():
    """The figures behind "off by default" (docs/identification.md): on the active phase
    the tracked split is the fixed one to within 0.01 N m, and even the true K_eff(t)
    would gain little beside the estimator's own error."""
    from estimation.reproduce.tracked import run_test, truth_fit
    rows = {r["phase"]: r for r in run_test("ankle-test3", seed=1)}
    a = rows["active-2"]
    assert abs(a["rmse_active_tracked"] - a["rmse_active_fixed"]) < 0.01
    assert abs(a["rmse_vol_tracked"] - a["rmse_vol_fixed"]) < 0.01
    assert a["rmse_vol_oracle"] < a["rmse_vol_fixed"] < 1.3 * a["rmse_vol_oracle"]
    assert rows["passive"]["rmse_active_tracked"] == pytest.approx(
        rows["passive"]["rmse_active_fixed"], abs=0.005)
    fit = truth_fit("ankle-test3", seed=1)        # even the true torques do not give K_eff
    assert abs(fit["k_fit"] - fit["k_eff"]) > 50.0
