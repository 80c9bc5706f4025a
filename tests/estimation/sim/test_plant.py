"""The simulated plant against closed forms and its own equation of motion."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from estimation.profile import NO_FRICTION
from estimation.sim import PlantParams, Simulation, mockup_plant, run_protocol

DT = 0.0005


def _open_loop(torque_nm: float, duration_s: float = 1.0, kind: str = "constant") -> dict:
    return {"name": "open-loop", "setup": "mockup",
            "phases": [{"label": "1", "duration_s": duration_s, "controller": False,
                        "perturbation": {"kind": kind, "amplitude_nm": torque_nm}}]}


def _bare(**changes) -> PlantParams:
    """The mock-up's inertia without gravity, spring or stops."""
    base = replace(mockup_plant(0.0), gravity_mass_kg=0.0, gravity_com_m=0.0,
                   hard_stops=False)
    return replace(base, **changes)


def test_frictionless_free_plant_decays_as_its_damping_says():
    plant = _bare(friction=NO_FRICTION, initial_theta_dot_rad_s=2.0)
    cols = run_protocol(_open_loop(0.0, 0.5), plant=plant).columns
    t = cols["t_s"]
    rate = plant.damping_nm_s_per_rad / plant.inertia_kg_m2          # B / I
    w_expected = 2.0 * np.exp(-rate * t)                               # w0 e^{-Bt/I}
    th_expected = 2.0 / rate * (1.0 - np.exp(-rate * t))               # w0 I/B (1 - e^{-Bt/I})
    np.testing.assert_allclose(cols["theta_dot_true_rad_s"], w_expected, rtol=2e-3, atol=1e-6)
    np.testing.assert_allclose(cols["theta_true_rad"], th_expected, rtol=2e-3, atol=1e-6)
    # and the encoder reads the true angle to within its resolution
    assert np.max(np.abs(cols["theta_rad"] - cols["theta_true_rad"])) <= \
        0.5 * plant.encoder_resolution_rad + 1e-12


def test_stuck_joint_stays_stuck_below_static_friction():
    plant = _bare()
    static = plant.friction.static_nm
    for torque in (0.5 * static, 0.97 * static, -0.97 * static):
        cols = run_protocol(_open_loop(torque), plant=plant).columns
        assert np.all(cols["theta_true_rad"] == 0.0)
        assert np.all(cols["theta_dot_true_rad_s"] == 0.0)
        # the friction balances the applied torque exactly
        np.testing.assert_allclose(cols["tau_friction_true_nm"], torque)


def test_stuck_joint_breaks_away_above_static_friction():
    plant = _bare()
    static = plant.friction.static_nm
    for torque in (1.03 * static, -1.03 * static):
        cols = run_protocol(_open_loop(torque, 0.5), plant=plant).columns
        w = cols["theta_dot_true_rad_s"]
        assert np.sign(w[-1]) == np.sign(torque) and abs(w[-1]) > 0.1
        # once slipping the friction falls from static toward Coulomb (Stribeck)
        fr = np.abs(cols["tau_friction_true_nm"][-100:])
        vis = plant.friction.viscous_nm_s_per_rad * np.abs(w[-100:])
        np.testing.assert_allclose(fr - vis, plant.friction.coulomb_nm, atol=1e-3)


def test_slow_sine_below_static_friction_never_moves():
    proto = {"setup": "mockup", "phases": [
        {"duration_s": 2.0, "kv": 3.0, "bv": 0.0,
         "reference": {"kind": "sine", "amplitude_rad": 1.0, "frequency_hz": 1.0}}]}
    cols = run_protocol(proto, plant=_bare()).columns
    assert np.abs(cols["tau_robot_true_nm"]).max() > 2.9
    assert np.all(cols["theta_true_rad"] == 0.0)


def test_torque_saturates_at_23_nm_and_hard_stops_hold():
    plant = replace(mockup_plant(0.0), friction=NO_FRICTION)
    cols = run_protocol(_open_loop(40.0, 1.0), plant=plant).columns
    assert cols["tau_robot_true_nm"].max() == pytest.approx(23.0)
    limit = plant.dorsiflexion_limit_rad
    k_stop = plant.stop_stiffness_nm_per_rad
    net = 23.0 - plant.gravity_mass_kg * 9.81 * plant.gravity_com_m * math.cos(limit)
    # resting on the stop: the stop spring carries the net torque
    assert cols["theta_true_rad"][-1] == pytest.approx(limit + net / k_stop, rel=1e-3)
    assert cols["tau_stop_true_nm"][-1] == pytest.approx(-net, rel=1e-3)
    assert cols["theta_true_rad"].max() < limit + 0.03          # impact overshoot
    cols = run_protocol(_open_loop(-40.0, 1.0), plant=plant).columns
    assert cols["theta_true_rad"].min() > -plant.plantarflexion_limit_rad - 0.03


def _eom_residual(cols: dict, inertia: float, damping: float) -> tuple[np.ndarray, float]:
    """I dw/dt - (tau_robot[k] + trapezoid of the other torques) per sample interval."""
    w = cols["theta_dot_true_rad_s"]
    held = cols["tau_robot_true_nm"]
    other = (cols["tau_ext_nm"] + cols["tau_stop_true_nm"] - damping * w
             - cols["tau_gravity_true_nm"] - cols["tau_friction_true_nm"])
    lhs = inertia * np.diff(w) / DT
    rhs = held[:-1] + 0.5 * (other[:-1] + other[1:])
    scale = float(np.sqrt(np.mean(held ** 2)))
    return lhs - rhs, scale


@pytest.mark.parametrize("protocol", ["mockup-test2", "ankle-test3"])
def test_truth_columns_satisfy_the_equation_of_motion(protocol):
    res = run_protocol(protocol, seed=3, friction=False)
    prof = res.profile
    r, scale = _eom_residual(res.columns, prof.inertia_kg_m2, prof.damping_nm_s_per_rad)
    assert np.sqrt(np.mean(r ** 2)) < 0.01 * scale


@pytest.mark.parametrize("protocol", ["mockup-test2", "ankle-test1"])
def test_truth_columns_balance_with_friction_on(protocol):
    res = run_protocol(protocol, seed=3)
    prof = res.profile
    r, scale = _eom_residual(res.columns, prof.inertia_kg_m2, prof.damping_nm_s_per_rad)
    # stick/slip switches inside a sample interval spoil a few intervals, not the rest
    assert np.percentile(np.abs(r), 95) < 0.01 * scale
    assert np.mean(res.columns["theta_dot_true_rad_s"] == 0.0) > 0.1   # it does stick


def test_load_cell_voltage_reads_the_spring_torque():
    from estimation.sim.plant import load_cell_torque_nm
    cols = run_protocol("mockup-test1", seed=0).columns
    tau = load_cell_torque_nm(cols["load_cell_v"])
    assert np.std(tau - cols["tau_ext_nm"]) < 0.05
    np.testing.assert_allclose(cols["tau_ext_nm"], -20.0 * cols["theta_true_rad"], atol=1e-12)


def test_streaming_blocks_equal_one_run_and_loop_continues_time():
    whole = run_protocol("ankle-test1", seed=5).columns
    sim = Simulation("ankle-test1", seed=5, loop=True)
    sizes = [1, 7, 1000, 20, 12345]
    parts = []
    while sum(len(p["t_s"]) for p in parts) < len(whole["t_s"]):
        parts.append(sim.step(sizes[len(parts) % len(sizes)]))
    n = len(whole["t_s"])
    for name, col in whole.items():
        got = np.concatenate([p[name] for p in parts])[:n]
        assert np.array_equal(got, col), name
    more = sim.step(100)
    t_all = np.concatenate([p["t_s"] for p in parts] + [more["t_s"]])
    assert t_all.size > n + 100
    np.testing.assert_allclose(np.diff(t_all), DT, rtol=1e-6)
    assert sim.dt_s == DT and math.isclose(sim.profile.stiffness_nm_per_rad, 29.78)


def test_compiled_friction_equals_the_reference_function():
    from estimation.sim import _kernel
    from estimation.sim.friction import friction_truth
    rng = np.random.default_rng(0)
    for _ in range(200):
        v = float(rng.choice([0.0, rng.normal(0, 0.05), rng.normal(0, 2.0)]))
        stuck = bool(rng.integers(2)) and v == 0.0
        f = float(rng.normal(0, 5))
        args = (v, stuck, f, 3.88, 3.76, 0.61, 0.02)
        assert _kernel._friction_truth(*args) == pytest.approx(friction_truth(*args), abs=1e-12)
    # the Stribeck curve: static at rest, Coulomb well above the Stribeck velocity
    assert friction_truth(1e-9, False, 0.0, 3.88, 3.76, 0.0, 0.02) == pytest.approx(3.88)
    assert friction_truth(-1.0, False, 0.0, 3.88, 3.76, 0.0, 0.02) == pytest.approx(-3.76)
