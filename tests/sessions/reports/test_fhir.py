"""The FHIR export validated by fhir.resources' models.

fhir.resources 8 ships FHIR R5 (default), R4B (4.3) and STU3 models, and no R4 (4.0.1)
package. R4B changed only the medication-definition, evidence and subscription
modules; ``Bundle``, ``Patient`` and ``Observation`` are the same as in R4, so the R4B
models validate what an R4 server reads."""

from __future__ import annotations

import json

import pytest
from fhir.resources.R4B.bundle import Bundle
from fhir.resources.R4B.observation import Observation
from pydantic import ValidationError

from sessions.reports.catalogue import METRICS
from sessions.reports.fhir import CODE_SYSTEM, CODES, SUBJECT_SYSTEM, UCUM, progress_bundle
from tests.sessions.reports._data import K_TRUE, progress_report


@pytest.fixture(scope="module")
def bundle() -> dict:
    rep = progress_report(3)
    return progress_bundle(rep["subject"], rep["sessions"])


def test_every_metric_has_a_code():
    assert set(CODES) == {m.key for m in METRICS}
    assert len(set(CODES.values())) == len(CODES)


def test_bundle_validates_as_r4_collection(bundle):
    b = Bundle.model_validate(json.loads(json.dumps(bundle)))
    assert b.type == "collection"
    kinds = [e.resource.get_resource_type() for e in b.entry]
    assert kinds[0] == "Patient" and kinds.count("Patient") == 1
    assert kinds.count("Observation") == len(kinds) - 1 >= 3 * 10


def test_patient_carries_only_the_pseudonymous_code(bundle):
    patient = bundle["entry"][0]["resource"]
    assert set(patient) == {"resourceType", "id", "identifier"}
    assert patient["identifier"] == [{"system": SUBJECT_SYSTEM, "value": "S-001"}]


def test_observations_reference_the_patient_with_ucum_quantities(bundle):
    patient_url = bundle["entry"][0]["fullUrl"]
    obs = [e["resource"] for e in bundle["entry"][1:]]
    for o in obs:
        assert o["status"] == "final"
        assert o["subject"] == {"reference": patient_url}
        assert o["category"][0]["coding"][0]["code"] == "exam"
        assert o["valueQuantity"]["system"] == UCUM
        assert o["code"]["coding"][0]["system"] == CODE_SYSTEM
        assert o["effectiveDateTime"].endswith("Z")
        for c in o.get("component", []):
            assert c["valueQuantity"]["system"] == UCUM
    units = {o["valueQuantity"]["code"] for o in obs}
    assert {"N.m", "deg", "N.m/rad", "N.m/kg", "J", "W", "s", "%"} <= units
    # one observation per session and metric: the passive stiffness of session 3
    k = [o for o in obs if o["identifier"][0]["value"] == "session-3/passive-ankle-stiffness"]
    assert len(k) == 1
    q = k[0]["valueQuantity"]
    u = next(c for c in k[0]["component"] if c["code"]["coding"][0]["code"]
             == "standard-uncertainty")["valueQuantity"]
    assert q["code"] == "N.m/rad" and abs(q["value"] - K_TRUE) < max(3 * u["value"], 0.05)
    phases = [c for c in k[0]["component"] if c["code"]["coding"][0]["code"] == "phase-value"]
    assert [c["code"]["text"] for c in phases] == ["Phase 1 (passive)"]


def test_waveform_summary_components(bundle):
    wave = [e["resource"] for e in bundle["entry"]
            if e["resource"].get("code", {}).get("coding", [{}])[0].get("code")
            == "waveform-summary"]
    assert len(wave) == 3
    comps = {c["code"]["coding"][0]["code"]: c["valueQuantity"] for c in wave[0]["component"]}
    assert comps["robot-torque-rms"]["code"] == "N.m"
    assert comps["angle-max"]["code"] == "deg" and 8.0 < comps["angle-max"]["value"] < 10.0
    assert wave[0]["valueQuantity"] == {"value": 1200.0, "unit": "s", "system": UCUM,
                                        "code": "s"}
    # metrics without intervals (a session recorded before them): no width is claimed
    assert "ankle-torque-interval-mean-width" not in comps
    assert "ankle-torque-proven-range-mean-width" not in comps


def test_waveform_summary_carries_both_levels_mean_widths():
    """The 95 % interval's and the proven range's mean widths (the stored overall row's),
    as N m components; a session recorded before the band has only the interval's."""
    rep = progress_report(2)
    rep["sessions"][0]["overall"].update(mean_width_95_nm=0.8, mean_width_proven_nm=2.25)
    rep["sessions"][1]["overall"].update(mean_width_95_nm=0.7, mean_width_proven_nm=None)
    b = progress_bundle(rep["subject"], rep["sessions"])
    Bundle.model_validate(json.loads(json.dumps(b)))
    wave = [e["resource"] for e in b["entry"]
            if e["resource"].get("code", {}).get("coding", [{}])[0].get("code")
            == "waveform-summary"]
    comps = [{c["code"]["coding"][0]["code"]: c["valueQuantity"] for c in w["component"]}
             for w in wave]
    assert comps[0]["ankle-torque-interval-mean-width"]["value"] == 0.8
    assert comps[0]["ankle-torque-proven-range-mean-width"] == {
        "value": 2.25, "unit": "N m", "system": UCUM, "code": "N.m"}
    assert comps[1]["ankle-torque-interval-mean-width"]["value"] == 0.7
    assert "ankle-torque-proven-range-mean-width" not in comps[1]


def test_bundle_is_deterministic(bundle):
    rep = progress_report(3)
    assert progress_bundle(rep["subject"], rep["sessions"]) == bundle
    ids = [e["fullUrl"] for e in bundle["entry"]]
    assert len(set(ids)) == len(ids)


def test_the_validator_is_strict(bundle):
    """The check above can fail: a missing status or a bad quantity is refused."""
    obs = dict(bundle["entry"][1]["resource"])
    Observation.model_validate(obs)
    del obs["status"]
    with pytest.raises(ValidationError, match="status"):
        Observation.model_validate(obs)
    obs = dict(bundle["entry"][1]["resource"], valueQuantity={"value": "many"})
    with pytest.raises(ValidationError):
        Observation.model_validate(obs)
