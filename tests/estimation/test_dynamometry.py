"""Dynamometry metrics against hand-computed values on closed-form signals.

theta = A sin(w t) over whole cycles; with tau = k theta (a spring) or tau = c theta_dot
(a damper) the work, power, peaks, angles and times have closed forms:

    spring:  positive work per cycle k A^2 (two lobes of k A^2 / 2), net work 0,
             peak k A at theta = A, t = T/4 into the cycle; plantar peak k A at 3T/4;
             mean while positive 2 k A / pi
    damper:  work per cycle = net work = pi c A^2 w, mean power c A^2 w^2 / 2
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import stats

from estimation.dynamometry import (
    DynamometryError,
    dynamometry,
    fatigue_index_percent,
    passive_stiffness,
    repetition_bounds,
    session_dynamometry,
    torque_angle_curve,
    work_j,
)

FS = 2000.0
A = 0.174          # rad, the thesis's reference amplitude
F = 0.25           # Hz
W = 2 * math.pi * F
T = 1 / F


def sine(cycles: float, lead_s: float = 0.0):
    """``t, theta`` for ``cycles`` whole cycles; ``lead_s`` of motion before the first."""
    t = np.arange(-lead_s, cycles * T + 5.5 / FS, 1 / FS)   # a few samples past the end
    return t, A * np.sin(W * t)


def test_repetitions_are_whole_cycles_between_upward_midline_crossings():
    t, th = sine(4, lead_s=T / 4)            # starts at the minimum, 4 cycles from t = 0
    bounds = repetition_bounds(th)
    assert len(bounds) == 4
    starts = [t[i0] for i0, _ in bounds]
    np.testing.assert_allclose(starts, [0, T, 2 * T, 3 * T], atol=1 / FS)


def test_noise_at_the_midline_does_not_split_a_cycle():
    t, th = sine(3, lead_s=T / 4)
    rng = np.random.default_rng(1)
    noisy = th + rng.normal(0, 0.01 * A, th.size)     # many midline crossings per cycle
    assert len(repetition_bounds(noisy)) == 3


def test_spring_peaks_angles_times_and_work():
    k = 20.0
    t, th = sine(4, lead_s=T / 4)
    tau = k * th
    m = dynamometry(t, th, tau, theta_ref_rad=th, body_mass_kg=68.0)
    assert m.repetition_source == "theta_ref_rad"
    assert m.n_repetitions == 4
    assert m.peak_active_dorsi_nm == pytest.approx(k * A, rel=1e-6)
    assert m.peak_active_plantar_nm == pytest.approx(k * A, rel=1e-6)
    assert m.peak_active_dorsi_nm_per_kg == pytest.approx(k * A / 68.0, rel=1e-6)
    assert m.angle_at_peak_dorsi_rad == pytest.approx(A, rel=1e-6)
    assert m.angle_at_peak_plantar_rad == pytest.approx(-A, rel=1e-6)
    assert m.time_to_peak_dorsi_s == pytest.approx(T / 4, abs=2 / FS)
    assert m.time_to_peak_plantar_s == pytest.approx(3 * T / 4, abs=2 / FS)
    assert m.mean_active_dorsi_nm == pytest.approx(2 * k * A / math.pi, rel=1e-3)
    assert m.mean_active_plantar_nm == pytest.approx(2 * k * A / math.pi, rel=1e-3)
    assert m.rom_rad == pytest.approx(2 * A, rel=1e-6)
    for r in m.repetitions:
        assert r.work_j == pytest.approx(k * A * A, rel=1e-4)
        assert r.net_work_j == pytest.approx(0.0, abs=1e-6)
        assert r.t_end_s - r.t_start_s == pytest.approx(T, abs=1 / FS)
    assert m.mean_power_w == pytest.approx(k * A * A / T, rel=1e-3)
    assert m.fatigue_index_percent == pytest.approx(0.0, abs=1e-6)


def test_waveform_summary_of_a_sine():
    t, th = sine(4)
    m = dynamometry(t, th, np.zeros_like(t), tau_robot_nm=2.0 * np.sin(W * t),
                    tau_ankle_nm=np.full_like(t, -1.5))
    assert m.rms_robot_nm == pytest.approx(2.0 / math.sqrt(2), rel=1e-3)
    assert m.peak_robot_nm == pytest.approx(2.0, rel=1e-6)
    assert m.rms_ankle_nm == pytest.approx(1.5) and m.peak_ankle_nm == pytest.approx(1.5)


def test_damper_work_and_power():
    c = 3.0
    t, th = sine(3, lead_s=T / 4)
    tau = c * A * W * np.cos(W * t)           # c * theta_dot
    m = dynamometry(t, th, tau)
    assert m.repetition_source == "theta_rad"  # no reference: the measured angle drives
    assert m.n_repetitions == 3
    for r in m.repetitions:
        assert r.work_j == pytest.approx(math.pi * c * A * A * W, rel=1e-4)
        assert r.net_work_j == pytest.approx(math.pi * c * A * A * W, rel=1e-4)
        assert r.mean_power_w == pytest.approx(c * A * A * W * W / 2, rel=1e-3)


def test_fatigue_index_is_last_third_against_first_third():
    gains = [1.0, 1.0, 0.9, 0.8, 0.7, 0.6]
    t, th = sine(6, lead_s=T / 4)
    g = np.ones_like(t)
    for j, gj in enumerate(gains):
        g[(t >= j * T) & (t < (j + 1) * T)] = gj
    tau = 3.0 * g * A * W * np.cos(W * t)
    m = dynamometry(t, th, tau)
    assert m.n_repetitions == 6
    assert m.fatigue_index_percent == pytest.approx((1 - (0.7 + 0.6) / 2.0) * 100, abs=0.1)
    assert fatigue_index_percent([4.0, 2.0, 1.0]) == pytest.approx(75.0)
    assert fatigue_index_percent([4.0, 2.0]) is None


def test_uncertainty_of_peak_mean_and_work():
    k, s = 20.0, 0.3
    t, th = sine(2, lead_s=T / 4)
    std = np.full_like(t, s)
    m = dynamometry(t, th, k * th, tau_active_std_nm=std)
    assert m.peak_active_dorsi_std_nm == pytest.approx(s)
    assert m.mean_active_plantar_std_nm == pytest.approx(s)
    # fully correlated bound: s * path length, 4 A per cycle
    assert m.repetitions[0].work_std_j == pytest.approx(s * 4 * A, rel=1e-4)


def test_work_of_a_straight_path():
    th = np.linspace(0.0, 0.5, 101)
    pos, net = work_j(th, np.full(101, 2.0))
    assert pos == pytest.approx(1.0) and net == pytest.approx(1.0)
    pos, net = work_j(th[::-1], np.full(101, 2.0))
    assert pos == 0.0 and net == pytest.approx(-1.0)


def test_stiffness_recovers_k_and_matches_ols_standard_error_on_white_noise():
    k, sigma = 29.78, 0.2
    t, th = sine(3)
    rng = np.random.default_rng(7)
    tau = 0.4 - k * th + rng.normal(0, sigma, t.size)
    fit = passive_stiffness(th, tau, t_s=t)
    ref = stats.linregress(th, tau)
    assert fit.stiffness_nm_per_rad == pytest.approx(-ref.slope, rel=1e-9)
    assert fit.intercept_nm == pytest.approx(ref.intercept, abs=1e-9)
    # white residuals: Newey-West's error is the textbook one, give or take its own noise
    # (it is never taken below the OLS one: the floor is exactly 1 in exact arithmetic;
    # 1e-9 relative covers our OLS error and scipy's being computed by different routes)
    assert 1.0 - 1e-9 <= fit.stiffness_se_nm_per_rad / ref.stderr < 1.5
    assert fit.stiffness_nm_per_rad == pytest.approx(k, abs=4 * fit.stiffness_se_nm_per_rad)


def test_stiffness_standard_error_covers_correlated_noise():
    """Newey-West's SE matches the spread of K over repeated draws of correlated noise."""
    k, rho = 29.78, 0.95
    t, th = sine(2)
    th, t = th[::4], t[::4]
    thd = A * W * np.cos(W * t)
    rng = np.random.default_rng(3)
    ks, ses = [], []
    for _ in range(200):
        e = np.empty(t.size)
        e[0] = rng.normal()
        for i in range(1, t.size):
            e[i] = rho * e[i - 1] + math.sqrt(1 - rho * rho) * rng.normal()
        fit = passive_stiffness(th, -k * th - 1.5 * thd + 0.3 * e, thd, t)
        ks.append(fit.stiffness_nm_per_rad)
        ses.append(fit.stiffness_se_nm_per_rad)
        assert fit.damping_nm_s_per_rad == pytest.approx(1.5, abs=1.0)
    spread = float(np.std(ks, ddof=1))
    assert np.mean(ks) == pytest.approx(k, abs=3 * spread / math.sqrt(200))
    assert 0.7 < float(np.median(ses)) / spread < 1.4
    naive = stats.linregress(th, -k * th + 0.3 * e).stderr
    assert naive < 0.5 * spread      # the uncorrected OLS error would be far too small


def test_stiffness_needs_motion():
    assert passive_stiffness(np.zeros(100), np.ones(100)) is None


def test_passive_phase_stiffness_and_torque_angle_curve():
    k = 10.0
    t, th = sine(2)
    tau_ankle = -k * th
    m = dynamometry(t, th, np.zeros_like(t), tau_ankle_nm=tau_ankle,
                    tau_passive_nm=tau_ankle, passive=True)
    assert m.passive_stiffness_nm_per_rad == pytest.approx(k, rel=1e-9)
    assert m.peak_active_dorsi_nm is None and m.peak_active_plantar_nm is None
    curve = torque_angle_curve(th, tau_ankle, k * th, tau_ankle, n_bins=10)
    centers = np.array(curve["theta_rad"])
    assert centers.size == 10 and sum(curve["n"]) == th.size
    half_bin = 2 * A / 10 / 2
    np.testing.assert_allclose(curve["tau_active_nm"], k * centers, atol=k * half_bin)
    np.testing.assert_allclose(curve["tau_ankle_nm"], -k * centers, atol=k * half_bin)


def test_session_pools_passive_phases_and_to_dict_is_json_ready():
    import json
    k = 25.0
    t, th = sine(4, lead_s=T / 4)
    n = t.size
    half = n // 2
    active = np.where(np.arange(n) >= half, 5.0 * np.sin(W * t), 0.0)
    data = {"t_s": t, "theta_rad": th, "theta_ref_rad": th, "tau_ankle_nm": -k * th + active,
            "tau_passive_nm": -k * th, "tau_active_nm": active,
            "tau_ankle_std_nm": np.full(n, np.nan)}
    out = session_dynamometry(data, [("passive", np.arange(half)),
                                     ("active-3", np.arange(half, n))], body_mass_kg=70.0)
    assert out["phases"][0]["passive_stiffness_nm_per_rad"] == pytest.approx(k, rel=1e-9)
    assert out["phases"][1]["passive_stiffness_nm_per_rad"] is None
    assert out["overall"]["passive_stiffness_nm_per_rad"] == pytest.approx(k, rel=1e-9)
    assert out["phases"][1]["peak_active_dorsi_nm"] == pytest.approx(5.0, rel=1e-5)
    assert out["phases"][1]["peak_active_dorsi_std_nm"] is None
    # the session's repetitions are the active phase's (the passive one's work is not work)
    assert out["overall"]["n_repetitions"] == out["phases"][1]["n_repetitions"] >= 1
    assert out["overall"]["mean_work_j"] == pytest.approx(out["phases"][1]["mean_work_j"])
    json.dumps(out, allow_nan=False)


def test_bad_input_names_the_field():
    with pytest.raises(DynamometryError, match="theta_rad"):
        dynamometry(np.zeros(5), np.zeros(4), np.zeros(5))
    with pytest.raises(DynamometryError, match="body_mass_kg"):
        dynamometry(np.arange(5.0), np.zeros(5), np.zeros(5), body_mass_kg=-1.0)
    with pytest.raises(DynamometryError, match="theta_ref_rad"):
        dynamometry(np.arange(5.0), np.zeros(5), np.zeros(5), theta_ref_rad=np.zeros(3))


def test_uncertainty_comes_from_the_interval_first():
    from estimation.dynamometry import active_std_nm
    n = 5
    lo, hi = np.full(n, -1.96), np.full(n, 1.96)
    got = active_std_nm({"tau_ankle_lo_nm": lo, "tau_ankle_hi_nm": hi,
                         "tau_ankle_std_nm": np.full(n, 0.1)})
    np.testing.assert_allclose(got, 1.0, rtol=1e-4)
    np.testing.assert_allclose(active_std_nm({"tau_ankle_std_nm": np.full(n, 0.1)}), 0.1)
    assert active_std_nm({"tau_ankle_std_nm": np.full(n, np.nan)}) is None


def _session(seed: int = 5):
    rng = np.random.default_rng(seed)
    t, th = sine(6, lead_s=T / 4)
    n = t.size
    tau_act = np.where(t > 3 * T, 4.0 * np.sin(W * t + 0.3), 0.0) + rng.normal(0, 0.05, n)
    return {"t_s": t, "theta_rad": th, "theta_ref_rad": A * np.sin(W * t + 0.1),
            "theta_dot_rad_s": A * W * np.cos(W * t), "tau_active_nm": tau_act,
            "tau_passive_nm": -20.0 * th,
            "tau_ankle_nm": -20.0 * th + rng.normal(0, 0.05, n),   # the passive fit's input
            "tau_robot_nm": 10 * np.sin(W * t), "tau_active_std_nm": np.full(n, 0.3)}


def test_batches_split_anywhere_give_the_same_result():
    """Streaming (batches of random length, block means read between them) = one batch,
    for every block size."""
    from estimation.dynamometry import DynamometryAccumulator
    data = _session()
    n = data["t_s"].size
    rng = np.random.default_rng(11)
    for block in (1, 7, 100):
        one = DynamometryAccumulator(passive=True, block_samples=block)
        one.add(data)
        many = DynamometryAccumulator(passive=True, block_samples=block)
        cuts = np.sort(rng.choice(np.arange(1, n), 40, replace=False))
        for j, (a, b) in enumerate(zip(np.r_[0, cuts], np.r_[cuts, n], strict=True)):
            many.add({k: v[a:b] for k, v in data.items()})
            if j % 5 == 0:
                many.block_means()      # read mid-stream: the later blocks are unchanged
        a, b = many.result(70.0).to_dict(), one.result(70.0).to_dict()
        a.pop("repetitions"), b.pop("repetitions")
        ra, rb = many.result(70.0).repetitions, one.result(70.0).repetitions
        assert [r.__dict__ for r in ra] == [r.__dict__ for r in rb]
        ta, tb = a.pop("torque_angle"), b.pop("torque_angle")
        assert ta == tb
        assert a.pop("repetition_source") == b.pop("repetition_source")
        assert a == pytest.approx(b, rel=1e-12, abs=1e-12)


def test_store_blocks_agree_with_every_sample():
    """The store's 50 ms block means against the per-sample figures (closed-form sine)."""
    from estimation.dynamometry import STORE_BLOCK_SAMPLES, DynamometryAccumulator
    data = _session()
    res = {}
    for block in (1, STORE_BLOCK_SAMPLES):
        acc = DynamometryAccumulator(passive=True, block_samples=block)
        acc.add(data)
        res[block] = acc.result(70.0)
    fine, coarse = res[1], res[STORE_BLOCK_SAMPLES]
    # exact over every sample either way
    for key in ("peak_active_dorsi_nm", "mean_active_plantar_nm", "rom_rad", "rms_robot_nm",
                "angle_at_peak_dorsi_rad"):
        assert getattr(coarse, key) == getattr(fine, key)
    assert coarse.n_repetitions == fine.n_repetitions == 6
    for a, b in zip(coarse.repetitions, fine.repetitions, strict=True):
        assert a.t_start_s == pytest.approx(b.t_start_s, abs=0.05)
        if b.work_j > 0.5:      # the active cycles: the same work
            assert a.work_j == pytest.approx(b.work_j, rel=1e-2)
        else:                   # noise alone: its rectified "work" shrinks with averaging
            assert a.work_j < b.work_j
    assert coarse.passive_stiffness_nm_per_rad == pytest.approx(20.0, abs=0.3)
    assert fine.passive_stiffness_nm_per_rad == pytest.approx(20.0, abs=0.3)
    for a, b in zip(coarse.repetitions, fine.repetitions, strict=True):
        if b.work_j > 0.5:      # a real peak: found within a block (50 ms) or two
            assert a.time_to_peak_dorsi_s == pytest.approx(b.time_to_peak_dorsi_s, abs=0.1)
