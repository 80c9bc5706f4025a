"""Session and progress reports (PDF) and the FHIR export through the API: the stored
dynamometry metrics, who may download them, the audit trail, and what the files hold."""

from __future__ import annotations

import shutil
import subprocess

import numpy as np
import pytest
from fhir.resources.R4B.bundle import Bundle

from tests.support.store import EXAMPLE_SUBJECT, synthetic_stream

# sessions.bench's stream: tau_ankle = -1.2 theta + 0.5 sin(2 pi 1.1 t) + noise,
# theta = 0.3 sin(2 pi 0.4 t): a passive stiffness of 1.2 N m/rad, a 0.6 rad range
K_STREAM = 1.2
poppler = pytest.mark.skipif(shutil.which("pdftotext") is None,
                             reason="poppler-utils (scripts/setup installs it)")


@pytest.fixture(scope="module")
def recorded(client, auth, store, new_code):
    t = auth["therapist"]
    code = new_code("REP")
    sid = client.post("/api/v1/subjects", json={**EXAMPLE_SUBJECT, "code": code},
                      headers=t).json()["id"]
    sess = client.post("/api/v1/sessions", json={"robot_id": "robot-rep", "subject_id": sid,
                                                 "estimator": "kalman"}, headers=t).json()
    url = f"/api/v1/sessions/{sess['id']}"
    client.post(url + "/phases", json={"mode": "passive", "k_v": 20, "b_v": 1, "t_s": 0.0},
                headers=t)
    seq, smp, est = synthetic_stream(40_000)
    with store.recorder(sess["id"]) as rec:
        for i in range(0, 40_000, 1000):
            rec.append(seq[i:i + 1000], {k: v[i:i + 1000] for k, v in smp.items()},
                       {k: v[i:i + 1000] for k, v in est.items()})
    client.post(url + "/phases", json={"mode": "active-1", "k_v": 40, "t_s": 10.0}, headers=t)
    assert client.post(url + "/stop", headers=t).status_code == 200
    return {"subject_id": sid, "code": code, "session_id": sess["id"], "stream": (smp, est)}


def _pdf_text(data: bytes, tmp_path) -> str:
    f = tmp_path / "r.pdf"
    f.write_bytes(data)
    return subprocess.run(["pdftotext", "-layout", str(f), "-"], capture_output=True, text=True,
                          check=True).stdout


def test_dynamometry_is_stored_per_phase_and_session(client, auth, recorded):
    detail = client.get(f"/api/v1/sessions/{recorded['session_id']}",
                        headers=auth["clinician"]).json()
    rows = {m["label"]: m for m in detail["metrics"]}
    assert set(rows) == {"passive", "active-1", "all"}
    passive = rows["passive"]["dynamometry"]
    k, se = passive["passive_stiffness_nm_per_rad"], passive["passive_stiffness_se_nm_per_rad"]
    assert k == pytest.approx(K_STREAM, abs=max(4 * se, 0.05)) and 0 < se < 0.2
    assert rows["active-1"]["dynamometry"]["passive_stiffness_nm_per_rad"] is None
    # the session's stiffness is its passive phase's
    assert rows["all"]["dynamometry"]["passive_stiffness_nm_per_rad"] == pytest.approx(k)
    smp, est = recorded["stream"]
    active = est["tau_active_nm"][20_000:]
    d = rows["active-1"]["dynamometry"]
    assert d["peak_active_dorsi_nm"] == pytest.approx(active.max(), abs=1e-5)
    assert d["peak_active_plantar_nm"] == pytest.approx(-active.min(), abs=1e-5)
    assert d["peak_active_dorsi_nm_per_kg"] == pytest.approx(
        active.max() / EXAMPLE_SUBJECT["body_mass_kg"], rel=1e-5)
    assert d["rom_rad"] == pytest.approx(np.ptp(smp["theta_rad"][20_000:]), abs=1e-5)
    # 0.4 Hz from t = 10 s to 20 s: the reference crosses its midline upward at 10, 12.5,
    # 15 and 17.5 s; the first (the phase's first sample) has no low before it and the
    # cycle from 17.5 s is not finished: 2 whole repetitions
    assert d["n_repetitions"] == 2 and d["repetition_source"] == "theta_ref_rad"
    assert len(d["torque_angle"]["theta_rad"]) == 20


def test_reports_need_a_token(client, recorded):
    for path in (f"/api/v1/sessions/{recorded['session_id']}/report?format=pdf",
                 f"/api/v1/subjects/{recorded['subject_id']}/report?format=pdf",
                 f"/api/v1/subjects/{recorded['subject_id']}/progress?format=fhir"):
        r = client.get(path)
        assert r.status_code == 401, path
        assert r.headers["www-authenticate"] == "Bearer"


def test_missing_ids_and_formats(client, auth):
    c = auth["clinician"]
    assert client.get("/api/v1/sessions/987654/report", headers=c).status_code == 404
    assert client.get("/api/v1/subjects/987654/report", headers=c).status_code == 404
    assert client.get("/api/v1/subjects/987654/progress?format=fhir",
                      headers=c).status_code == 404
    assert client.get("/api/v1/sessions/1/report?format=docx", headers=c).status_code == 422


@poppler
def test_session_report_for_a_clinician(client, auth, store, recorded, tmp_path):
    sid = recorded["session_id"]
    r = client.get(f"/api/v1/sessions/{sid}/report?format=pdf", headers=auth["clinician"])
    assert r.status_code == 200 and r.headers["content-type"] == "application/pdf"
    assert r.content.startswith(b"%PDF-")
    text = _pdf_text(r.content, tmp_path)
    assert f"subject {recorded['code']}, session {sid}" in text
    assert "robot-rep" in text and "kalman" in text
    assert " N m" in text and "N m/rad" in text
    # the same session gives the same file
    again = client.get(f"/api/v1/sessions/{sid}/report", headers=auth["therapist"])
    assert again.content == r.content
    audit = client.get("/api/v1/audit", params={"limit": 50}, headers=auth["admin"]).json()
    assert any(a["username"] == "clinician-1" and a["action"] == "export"
               and a["target"] == f"session:{sid}" and a["detail"].get("report") == "pdf"
               for a in audit)


@poppler
def test_progress_report_pdf(client, auth, recorded, tmp_path):
    r = client.get(f"/api/v1/subjects/{recorded['subject_id']}/report?format=pdf",
                   headers=auth["clinician"])
    assert r.status_code == 200 and r.headers["content-type"] == "application/pdf"
    text = _pdf_text(r.content, tmp_path)
    assert f"Progress report — subject {recorded['code']}" in text
    assert "1 session(s)" in text and "Change from the first session" in text


def test_fhir_export_validates(client, auth, recorded):
    r = client.get(f"/api/v1/subjects/{recorded['subject_id']}/progress",
                   params={"format": "fhir"}, headers=auth["clinician"])
    assert r.status_code == 200
    assert r.headers["content-type"].startswith("application/fhir+json")
    bundle = Bundle.model_validate(r.json())
    assert bundle.type == "collection"
    patient = bundle.entry[0]
    assert patient.resource.get_resource_type() == "Patient"
    assert [i.value for i in patient.resource.identifier] == [recorded["code"]]
    obs = [e.resource for e in bundle.entry[1:]]
    assert obs and all(o.get_resource_type() == "Observation" for o in obs)
    assert all(o.subject.reference == patient.fullUrl for o in obs)
    assert all(o.valueQuantity.system == "http://unitsofmeasure.org" for o in obs)
    k = [o for o in obs if o.code.coding[0].code == "passive-ankle-stiffness"]
    assert len(k) == 1 and k[0].valueQuantity.code == "N.m/rad"
    assert float(k[0].valueQuantity.value) == pytest.approx(K_STREAM, abs=0.1)
    audit = client.get("/api/v1/audit", params={"limit": 50}, headers=auth["admin"]).json()
    assert any(a["action"] == "export" and a["target"] == f"subject:{recorded['subject_id']}"
               and a["detail"].get("progress") == "fhir" for a in audit)
