"""Stiffness in active phases by frequency separation: the band-pass
regression sees through a slow voluntary torque correlated with the angle, stays out where
nothing excites the band, and on the simulator tracks the effort-driven rise in K."""

from __future__ import annotations

import math

import numpy as np
import pytest

from estimation.identify.band import MIN_BAND_RMS_RAD, BandStiffness, reflex_stiffness
from estimation.reproduce.band import run

DT = 5e-4


def _feed(b: BandStiffness, theta, z, step: int = 1000) -> None:
    vel = np.gradient(theta) / DT
    for s in range(0, theta.size, step):
        idx = np.arange(s, min(theta.size, s + step))
        b.feed(theta[idx], vel[idx], z[idx], idx)


def test_the_slow_voluntary_torque_drops_out_of_the_band():
    # z = K theta - u with u = 15 N m following the 0.25-Hz angle (correlation 1: a plain
    # least squares cannot tell K from u) plus a 2-10 Hz excitation of 10 mrad
    rng = np.random.default_rng(0)
    t = np.arange(int(12 / DT)) * DT
    slow = 0.15 * np.sin(2 * np.pi * 0.25 * t)
    fast = np.convolve(rng.standard_normal(t.size), np.ones(40) / 40, mode="same")
    fast *= 0.01 / fast.std()
    theta = slow + fast
    z = 45.0 * theta - 100.0 * slow + rng.normal(0.0, 0.05, t.size)
    b = BandStiffness(DT)
    b.start(30.0, 0)
    _feed(b, theta, z)
    k, se, _, rms = b.estimate()
    assert b.sufficient and rms > MIN_BAND_RMS_RAD
    assert abs(k - 45.0) < 0.03 * 45.0 and abs(k - 45.0) < 4 * se
    plain = np.linalg.lstsq(np.column_stack([theta, np.ones_like(t)]), z, rcond=None)[0][0]
    assert abs(plain - 45.0) > 50.0          # what the band regression avoids


def test_without_band_excitation_the_band_is_not_used():
    t = np.arange(int(12 / DT)) * DT
    theta = 0.174 * np.sin(2 * np.pi * 0.25 * t)          # the ankle tests' sine alone
    b = BandStiffness(DT)
    b.start(30.0, 0)
    _feed(b, theta, 40.0 * theta + 5.0 * np.cos(2 * np.pi * 0.25 * t))
    assert b.rms_rad < 0.1 * MIN_BAND_RMS_RAD and not b.sufficient


def test_reflex_stiffness_of_a_sine_is_the_feedback_real_part_at_its_frequency():
    f0, kh, bh, td, ta = 4.0, 20.0, 0.5, 0.08, 0.04
    t = np.arange(int(20 / DT)) * DT
    x = 0.01 * np.sin(2 * np.pi * f0 * t)
    w = 2 * np.pi * f0
    # continuous-time form: H = 1 / (1 + j w tau), delay e^{-j w T_d}
    closed = ((kh + 1j * w * bh) * np.exp(-1j * w * td) / (1 + 1j * w * ta)).real
    got = reflex_stiffness(x, DT, feedback_stiffness_nm_per_rad=kh,
                           feedback_damping_nm_s_per_rad=bh, delay_s=td,
                           activation_tau_s=ta)
    assert got == pytest.approx(closed, abs=0.05 * abs(closed) + 0.2)


def test_tracked_stiffness_rises_with_effort_under_a_perturbation():
    rows = {r["phase"]: r for r in run(seed=1)}
    passive, active = rows["passive"], [rows[f"effort-{i}"] for i in range(3)]
    assert passive["band_share"] == 0.0
    assert passive["k_tracked"] == pytest.approx(passive["k_eff"], rel=0.02)
    k = [r["k_tracked"] for r in active]
    assert k[0] < k[1] < k[2] and k[2] > 1.4 * passive["k_tracked"]      # the rise
    for r in active:
        assert r["band_share"] > 0.7
        # within 15 % of the plant's band stiffness (K_eff plus the feedback's real part)
        # and of K_eff itself
        assert abs(r["k_tracked"] - r["k_reflex"]) < 0.15 * r["k_reflex"]
        assert abs(r["k_tracked"] - r["k_eff"]) < 0.15 * r["k_eff"]
        # the split of the true ankle torque: the stiffening is no longer active torque
        assert r["truth_vol_tracked"] < r["truth_vol_fixed"]
    assert math.isfinite(active[2]["k_se"]) and active[2]["k_se"] < 0.1 * k[2]
