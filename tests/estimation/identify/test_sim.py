"""Identification on Talus's simulator (estimation.sim) against its known truth."""

from __future__ import annotations

import numpy as np
import pytest

from estimation.estimators import estimate_batch
from estimation.identify import (
    combine_profiles,
    identify_friction,
    identify_gravity,
    identify_impedance,
    robot_profile,
    subject_profile,
)
from estimation.metrics import rmse

sim = pytest.importorskip("estimation.sim")


def _within(value, se, true, rel=0.05, k_se=2.0):
    assert value == pytest.approx(true, rel=rel)
    assert abs(value - true) <= k_se * se, (value, se, true)


@pytest.fixture(scope="module")
def friction_fit():
    c = sim.run_protocol("friction-ramp", seed=0).columns
    return identify_friction(c["t_s"], c["theta_rad"], c["theta_dot_rad_s"], c["tau_robot_nm"])


@pytest.fixture(scope="module")
def mockup_impedance_fit():
    c = sim.run_protocol("mockup-identification", seed=0, friction=False).columns
    return identify_impedance(c["t_s"], c["theta_rad"], c["theta_dot_rad_s"],
                              c["tau_robot_nm"], kv_nm_per_rad=5.0, bv_nm_s_per_rad=0.0,
                              theta_ref_rad=c["theta_ref_rad"])


def test_friction_ramp(friction_fit):
    f = friction_fit
    plant = sim.actuator_plant().friction          # the thesis's friction
    _within(f.coulomb_nm, f.coulomb_se_nm, plant.coulomb_nm)
    _within(f.viscous_nm_s_per_rad, f.viscous_se_nm_s_per_rad, plant.viscous_nm_s_per_rad)
    _within(f.static_nm, f.static_se_nm, plant.static_nm)
    assert f.inertia_kg_m2 == pytest.approx(0.0281, rel=0.05)
    # eq. 3.10 as printed is ~12 % high on the same run
    assert f.coulomb_naive_nm > 1.1 * plant.coulomb_nm


@pytest.mark.parametrize("seed", [0, 1])
def test_ankle_identification(seed):
    run = sim.run_protocol("identification", seed=seed, friction=False)
    c, truth = run.columns, run.profile
    fit = identify_impedance(c["t_s"], c["theta_rad"], c["theta_dot_rad_s"], c["tau_robot_nm"],
                             kv_nm_per_rad=5.0, theta_ref_rad=c["theta_ref_rad"],
                             gravity=truth.gravity)
    # the foot's gravity stiffens the joint about its sagging mean angle (eq. 3.15)
    assert 0.0 < fit.gravity_stiffness_nm_per_rad < 0.2
    _within(fit.inertia_kg_m2, fit.inertia_se_kg_m2, truth.inertia_kg_m2)
    _within(fit.damping_nm_s_per_rad, fit.damping_se_nm_s_per_rad, truth.damping_nm_s_per_rad)
    _within(fit.stiffness_nm_per_rad, fit.stiffness_se_nm_per_rad,
            truth.stiffness_nm_per_rad)


def test_mockup_identification(mockup_impedance_fit):
    fit = mockup_impedance_fit
    plant = sim.mockup_plant()
    _within(fit.inertia_kg_m2, fit.inertia_se_kg_m2, plant.inertia_kg_m2)
    _within(fit.damping_nm_s_per_rad, fit.damping_se_nm_s_per_rad, plant.damping_nm_s_per_rad)
    # the mock-up's spring is what the stiffness sees
    _within(fit.stiffness_nm_per_rad, fit.stiffness_se_nm_per_rad,
            plant.spring_stiffness_nm_per_rad)


def test_identified_profile_estimates_as_well_as_the_true_one(friction_fit,
                                                             mockup_impedance_fit):
    identified = combine_profiles(robot_profile(friction_fit),
                                  subject_profile(mockup_impedance_fit,
                                                  identify_gravity(mockup=True)))
    run = sim.run_protocol("mockup-test2", seed=0)
    c = run.columns
    scores = {}
    for label, profile in (("true", run.profile), ("identified", identified)):
        est = estimate_batch("kalman", profile, c["theta_rad"], c["theta_dot_rad_s"],
                             c["tau_robot_nm"]).tau_ankle_nm
        scores[label] = rmse(est, c["tau_ext_nm"])
    assert np.isfinite(scores["identified"])
    assert scores["identified"] <= 1.10 * scores["true"], scores
