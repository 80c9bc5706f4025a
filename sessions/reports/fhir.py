"""A subject's progress as an HL7 FHIR R4 ``Bundle`` (type ``collection``), for a
hospital's record system.

The bundle holds one ``Patient`` carrying only the pseudonymous subject code (an
``identifier``; no name, birth date or sex: Talus stores none), and per session:

- one ``Observation`` per metric that has a value in the session's overall metrics
  row: ``status`` final, ``category`` exam (HL7 observation-category),
  ``code`` from the Talus code system below, ``subject`` the Patient,
  ``effectiveDateTime`` the session's start, ``issued`` its end, ``valueQuantity`` in
  UCUM (``N.m``, ``deg``, ``N.m/rad``, ``N.m/kg``, ``J``, ``W``, ``s``, ``%``), and as
  ``component``s its standard uncertainty (same unit) and its value in each phase;
- one ``Observation`` "waveform summary" whose ``valueQuantity`` is the recorded
  duration and whose ``component``s summarise the signals (samples, angle range,
  RMS and peak robot and ankle torque) and how sure the ankle torque was: the mean width
  of its 95 % interval and of its proven range (while the joint is held by friction, what
  the robot's data prove; while it moves, the interval), each where the session has it.

Codes. LOINC has range-of-motion terms for named goniometric movements (for example
41387-2, shoulder external rotation active range of motion), but we found no LOINC
term for what Talus measures: the excursion of a robot-driven ankle cycle, active
torques estimated by an observer, a passive stiffness regression. Rather than borrow a
code whose meaning differs, every metric is coded in the Talus code system
:data:`CODE_SYSTEM`, whose codes are the :data:`CODES` below (``display`` is the
report's label). A site that maps a metric to LOINC adds the LOINC coding beside it.
``CODE_SYSTEM`` and :data:`SUBJECT_SYSTEM` use the reserved ``.example`` domain; a
deployment that publishes its code system replaces them with its own canonical URLs.

Deterministic: resource ids are UUID 5 from the subject code, session id and metric, so
the same store gives the same bundle (``Bundle.timestamp`` is the latest session's end).
"""

from __future__ import annotations

import uuid
from collections.abc import Mapping, Sequence
from datetime import UTC, datetime
from typing import Any

from sessions.reports._pdf import as_datetime
from sessions.reports.catalogue import METRICS, MetricSpec

CODE_SYSTEM = "https://talus.example/fhir/CodeSystem/metric"
SUBJECT_SYSTEM = "https://talus.example/fhir/NamingSystem/subject-code"
OBSERVATION_SYSTEM = "https://talus.example/fhir/NamingSystem/observation"
UCUM = "http://unitsofmeasure.org"
CATEGORY = {"coding": [{"system": "http://terminology.hl7.org/CodeSystem/observation-category",
                        "code": "exam", "display": "Exam"}]}
_NS = uuid.uuid5(uuid.NAMESPACE_URL, CODE_SYSTEM)

#: Talus code of each metric (the catalogue key without its unit suffix, kebab-case).
CODES: dict[str, str] = {
    "peak_active_dorsi_nm": "peak-active-torque-dorsiflexion",
    "peak_active_plantar_nm": "peak-active-torque-plantarflexion",
    "mean_active_dorsi_nm": "mean-active-torque-dorsiflexion",
    "mean_active_plantar_nm": "mean-active-torque-plantarflexion",
    "peak_active_dorsi_nm_per_kg": "peak-active-torque-dorsiflexion-per-body-mass",
    "peak_active_plantar_nm_per_kg": "peak-active-torque-plantarflexion-per-body-mass",
    "angle_at_peak_dorsi_rad": "angle-at-peak-dorsiflexion-torque",
    "angle_at_peak_plantar_rad": "angle-at-peak-plantarflexion-torque",
    "time_to_peak_dorsi_s": "time-to-peak-dorsiflexion-torque",
    "time_to_peak_plantar_s": "time-to-peak-plantarflexion-torque",
    "rom_rad": "ankle-range-of-motion",
    "passive_stiffness_nm_per_rad": "passive-ankle-stiffness",
    "n_repetitions": "repetitions",
    "mean_work_j": "work-per-repetition",
    "mean_power_w": "mean-power-per-repetition",
    "fatigue_index_percent": "work-fatigue-index",
    "rmse_nm": "estimate-rmse-vs-load-cell",
    "e_percent": "estimate-rms-error-vs-robot-torque",
}
#: Codes of the components.
UNCERTAINTY = "standard-uncertainty"
PHASE_VALUE = "phase-value"
WAVEFORM = "waveform-summary"


def _coding(code: str, display: str) -> dict[str, Any]:
    return {"coding": [{"system": CODE_SYSTEM, "code": code, "display": display}],
            "text": display}


def _quantity(v: float, unit: str, ucum: str, digits: int | None = None) -> dict[str, Any]:
    value = round(float(v), 6 if digits is None else max(digits + 3, 3))
    return {"value": value, "unit": unit or ucum, "system": UCUM, "code": ucum}


def _instant(v: datetime | str | None) -> str | None:
    d = as_datetime(v)
    return None if d is None else d.astimezone(UTC).isoformat(timespec="seconds").replace(
        "+00:00", "Z")


def _uuid(*parts: Any) -> str:
    return str(uuid.uuid5(_NS, "/".join(str(p) for p in parts)))


def _metric_observation(spec: MetricSpec, sess: Mapping[str, Any], patient_url: str,
                        code: str, subject_code: str) -> dict[str, Any] | None:
    overall = sess.get("overall")
    v = spec.display(overall)
    if v is None:
        return None
    components = []
    u = spec.display_std(overall)
    if u is not None:
        components.append({"code": _coding(UNCERTAINTY, "Standard uncertainty"),
                           "valueQuantity": _quantity(u, spec.unit, spec.ucum)})
    for p in sess.get("phases") or []:
        pv = spec.display(p.get("metrics"))
        if pv is None:
            continue
        label = f"Phase {int(p.get('index', 0)) + 1} ({p.get('mode', '')})"
        c = _coding(PHASE_VALUE, "Value in one phase")
        c["text"] = label
        components.append({"code": c, "valueQuantity": _quantity(pv, spec.unit, spec.ucum)})
    obs: dict[str, Any] = {
        "resourceType": "Observation",
        "id": _uuid(subject_code, sess["id"], code),
        "identifier": [{"system": OBSERVATION_SYSTEM, "value": f"session-{sess['id']}/{code}"}],
        "status": "final",
        "category": [CATEGORY],
        "code": _coding(code, spec.label),
        "subject": {"reference": patient_url},
        "effectiveDateTime": _instant(sess.get("started_at")),
        "valueQuantity": _quantity(v, spec.unit, spec.ucum),
        "method": {"text": f"Talus {sess.get('estimator', '')} estimator on robot "
                           f"{sess.get('robot_id', '')}, session {sess['id']}"},
    }
    if sess.get("ended_at") is not None:
        obs["issued"] = _instant(sess["ended_at"])
    if components:
        obs["component"] = components
    return obs


#: Waveform summary components: (field of the overall row, code, display, unit, UCUM,
#: scale from the stored value).
_WAVEFORM_PARTS = (
    ("n_samples", "samples", "Samples recorded", "samples", "1", 1.0),
    ("theta_min_rad", "angle-min", "Smallest angle (plantarflexion < 0)", "deg", "deg",
     180.0 / 3.141592653589793),
    ("theta_max_rad", "angle-max", "Largest angle (dorsiflexion > 0)", "deg", "deg",
     180.0 / 3.141592653589793),
    ("rms_robot_nm", "robot-torque-rms", "RMS robot torque", "N m", "N.m", 1.0),
    ("peak_robot_nm", "robot-torque-peak", "Peak robot torque magnitude", "N m", "N.m", 1.0),
    ("rms_ankle_nm", "ankle-torque-rms", "RMS ankle torque (estimate)", "N m", "N.m", 1.0),
    ("peak_ankle_nm", "ankle-torque-peak", "Peak ankle torque magnitude (estimate)", "N m",
     "N.m", 1.0),
    ("mean_width_95_nm", "ankle-torque-interval-mean-width",
     "Mean width of the ankle torque's 95 % interval", "N m", "N.m", 1.0),
    ("mean_width_proven_nm", "ankle-torque-proven-range-mean-width",
     "Mean width of the ankle torque's proven range (joint held: what the robot's data "
     "prove)", "N m", "N.m", 1.0),
)


def _waveform_observation(sess: Mapping[str, Any], patient_url: str,
                          subject_code: str) -> dict[str, Any] | None:
    overall = sess.get("overall") or {}
    dyn = overall.get("dynamometry") or {}
    duration = sess.get("duration_s")
    if duration is None:
        duration = overall.get("duration_s") or dyn.get("duration_s")
    if duration is None:
        return None
    comps = []
    for key, code, display, unit, ucum, scale in _WAVEFORM_PARTS:
        v = overall.get(key, dyn.get(key))
        if isinstance(v, (int, float)) and not isinstance(v, bool):
            comps.append({"code": _coding(code, display),
                          "valueQuantity": _quantity(v * scale, unit, ucum)})
    obs = {
        "resourceType": "Observation",
        "id": _uuid(subject_code, sess["id"], WAVEFORM),
        "identifier": [{"system": OBSERVATION_SYSTEM,
                        "value": f"session-{sess['id']}/{WAVEFORM}"}],
        "status": "final",
        "category": [CATEGORY],
        "code": _coding(WAVEFORM, "Talus session waveform summary (recorded duration)"),
        "subject": {"reference": patient_url},
        "effectiveDateTime": _instant(sess.get("started_at")),
        "valueQuantity": _quantity(float(duration), "s", "s"),
    }
    if comps:
        obs["component"] = comps
    return obs


def progress_bundle(subject: Mapping[str, Any], sessions: Sequence[Mapping[str, Any]]
                    ) -> dict[str, Any]:
    """The FHIR R4 Bundle (a JSON-ready dict) of a subject's sessions.

    ``subject`` needs ``code``; each session ``id``, ``started_at`` (and ideally
    ``ended_at``, ``robot_id``, ``estimator``, ``duration_s``), ``overall`` (its "all"
    metrics row) and ``phases`` (each with ``index``, ``mode`` and ``metrics``)."""
    code = str(subject["code"])
    patient_id = _uuid("patient", code)
    patient_url = f"urn:uuid:{patient_id}"
    entries = [{"fullUrl": patient_url, "resource": {
        "resourceType": "Patient", "id": patient_id,
        "identifier": [{"system": SUBJECT_SYSTEM, "value": code}]}}]
    stamps = []
    for sess in sorted(sessions, key=lambda s: (as_datetime(s.get("started_at"))
                                                 or datetime.min.replace(tzinfo=UTC),
                                                 s.get("id", 0))):
        if sess.get("started_at") is None:
            continue
        stamps.append(as_datetime(sess.get("ended_at") or sess["started_at"]))
        for spec in METRICS:
            obs = _metric_observation(spec, sess, patient_url, CODES[spec.key], code)
            if obs is not None:
                entries.append({"fullUrl": f"urn:uuid:{obs['id']}", "resource": obs})
        obs = _waveform_observation(sess, patient_url, code)
        if obs is not None:
            entries.append({"fullUrl": f"urn:uuid:{obs['id']}", "resource": obs})
    stamp = max(stamps) if stamps else as_datetime(subject.get("updated_at")
                                                   or subject.get("created_at"))
    bundle: dict[str, Any] = {"resourceType": "Bundle", "id": _uuid("bundle", code),
                              "type": "collection", "entry": entries}
    if stamp is not None:
        bundle["timestamp"] = _instant(stamp)
    return bundle
