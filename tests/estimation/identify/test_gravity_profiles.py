"""Gravity from anthropometrics (eq. 3.15-3.16, Table 1) and identified profiles."""

from __future__ import annotations

import json

import pytest

from estimation.errors import IdentificationError
from estimation.identify import (
    combine_profiles,
    identify_friction,
    identify_gravity,
    identify_impedance,
    robot_profile,
    subject_profile,
)
from estimation.profile import Profile
from tests.estimation.identify import plants


def test_table1_masses(thesis):
    case = thesis["anthropometrics"]["case_study"]
    fit = identify_gravity(case["body_mass_kg"], case["foot_length_m"])
    t1 = case["table1"]
    assert fit.m_foot_kg == pytest.approx(t1["m_foot_kg"], abs=5e-4)
    assert fit.x_foot_m == pytest.approx(t1["x_foot_m"], abs=1e-6)
    assert fit.mass_kg == pytest.approx(t1["M_kg"], abs=5e-4)
    # Table 1 prints l = 0.0505 m; eq. 3.16 with its inputs gives 0.1093 m (errata)
    assert fit.com_distance_m == pytest.approx((0.272 * 0.047 + 0.986 * 0.1265) / 1.258,
                                               abs=1e-4)
    assert fit.com_distance_m == pytest.approx(0.1093, abs=1e-4)
    assert fit.gravity_dict() == {"mass_kg": fit.mass_kg, "com_distance_m": fit.com_distance_m}


def test_mockup_gravity_is_the_foot_plate():
    fit = identify_gravity(mockup=True)
    assert (fit.mass_kg, fit.com_distance_m) == (0.272, 0.047)


def test_gravity_refuses_bad_input():
    with pytest.raises(IdentificationError, match="body_mass_kg"):
        identify_gravity(-3.0, 0.25)
    with pytest.raises(IdentificationError, match="needs body_mass_kg"):
        identify_gravity(None, 0.25)


@pytest.fixture(scope="module")
def fits():
    friction = identify_friction(*plants.ramp())
    t, th, thd, tau, _ = plants.perturbation(duration_s=20.0, seed=2)
    impedance = identify_impedance(t, th, thd, tau, kv_nm_per_rad=5.0)
    return friction, impedance, identify_gravity(68.0, 0.253)


def test_robot_subject_and_estimator_profiles(fits):
    friction, impedance, gravity = fits
    src = {"path": "/data/ramp.csv", "sha256": "ab" * 32}
    robot = robot_profile(friction, source=src, date="2026-12-13T10:00:00+00:00")
    assert robot.friction.coulomb_nm == pytest.approx(friction.coulomb_nm)
    assert robot.inertia_kg_m2 == pytest.approx(friction.inertia_kg_m2)
    prov = robot.provenance
    assert prov["kind"] == "robot"
    rec = prov["identified"]["friction"]
    assert rec["source"] == src and rec["date"].startswith("2026-12-13")
    assert "eq. 3.8" in rec["method"]
    assert rec["fit"]["line_r2"] > 0.99
    assert prov["uncertainties"]["friction.coulomb_nm"] == pytest.approx(friction.coulomb_se_nm)
    assert "gravity" in prov["defaulted"]

    subject = subject_profile(impedance, gravity, source={"path": "/data/id.csv"})
    assert subject.inertia_kg_m2 == pytest.approx(impedance.inertia_kg_m2)
    assert subject.stiffness_nm_per_rad == pytest.approx(impedance.stiffness_nm_per_rad)
    assert subject.gravity.mass_kg == pytest.approx(1.258)
    sp = subject.provenance
    assert set(sp["identified"]) == {"impedance", "gravity"}
    assert sp["identified"]["impedance"]["fit"]["mean_coherence"] > 0.9
    assert sp["uncertainties"]["inertia_kg_m2"] > 0
    assert sp["defaulted"] == ["friction"]

    est = combine_profiles(robot, subject)
    assert est.friction == robot.friction
    assert est.inertia_kg_m2 == subject.inertia_kg_m2
    assert est.gravity == subject.gravity
    ep = est.provenance
    assert ep["kind"] == "estimator"
    assert set(ep["identified"]) == {"impedance", "gravity", "friction"}
    assert ep["identified"]["friction"]["source"] == src
    # the JSON round trip keeps everything, provenance included
    again = Profile.from_json(json.dumps(est.to_dict()))
    assert again.to_dict() == est.to_dict()


def test_subject_profile_merges_into_a_base(fits):
    _, impedance, gravity = fits
    subject = subject_profile(impedance)
    with_gravity = subject_profile(gravity=gravity, base=subject)
    assert with_gravity.inertia_kg_m2 == subject.inertia_kg_m2
    assert with_gravity.gravity.mass_kg == pytest.approx(1.258)
    assert set(with_gravity.provenance["identified"]) == {"impedance", "gravity"}
    with pytest.raises(IdentificationError, match="inertia"):
        subject_profile(gravity=gravity)
