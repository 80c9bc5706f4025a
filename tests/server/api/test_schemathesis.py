"""schemathesis over the OpenAPI schema: no 5xx anywhere, every 4xx explains itself, and
every one of schemathesis's checks holds: the document is the API.

Runs against an app over its own throw-away store (random writes, such as users that
schemathesis creates, stay there). Examples per operation are bounded and the generation
is derandomized (a fixed seed), to stay fast and repeatable.
"""

from __future__ import annotations

import pytest
import schemathesis
from fastapi.testclient import TestClient
from hypothesis import HealthCheck, given, settings
from hypothesis.errors import Unsatisfiable
from schemathesis import GenerationMode

from server.app import create_app
from server.auth import security
from tests.support import schemathesis_hooks  # noqa: F401 - new passwords' format
from tests.support.passwords import hashed
from tests.support.store import EXAMPLE_PROFILE, EXAMPLE_SUBJECT, synthetic_stream, temporary_store

# a fuzzer over the whole API: most of a minute, left out of the quick loop
pytestmark = pytest.mark.slow

MAX_EXAMPLES = 12



@pytest.fixture(scope="module")
def fuzz_env(settings):
    with temporary_store(recover=False) as store:
        admin = store.create_user("fuzz-admin", hashed("granite orbit"), "admin")
        ther = store.create_user("fuzz-ther", hashed("granite orbit"),
                                 "therapist")
        subject = store.create_subject(EXAMPLE_SUBJECT)
        store.add_profile(subject["id"], "r1", EXAMPLE_PROFILE)
        sess = store.start_session(subject["id"], "r1", "kalman", {})
        seq, smp, est = synthetic_stream(3000)
        with store.recorder(sess["id"]) as rec:
            rec.append(seq, smp, est)
        app = create_app(settings, store=store, web=False)
        with TestClient(app):
            yield {"app": app,
                   "admin": security.create_token(settings, admin["id"], "admin"),
                   "therapist": security.create_token(settings, ther["id"], "therapist")}


def _check(case, fuzz_env) -> None:
    admin_path = case.path.startswith(("/api/v1/users", "/api/v1/audit"))
    token = fuzz_env["admin" if admin_path else "therapist"]
    response = case.call(headers={"Authorization": f"Bearer {token}"})
    where = f"{case.method} {case.formatted_path}"
    assert response.status_code < 500, (where, response.text)
    if 400 <= response.status_code < 500:
        body = response.json()
        assert "detail" in body, (where, response.text)
        detail = body["detail"]
        if isinstance(detail, list):
            assert detail and all(isinstance(d.get("msg"), str) and d["msg"] for d in detail)
            assert all(isinstance(d.get("loc"), list) for d in detail), (where, detail)
        else:
            assert isinstance(detail, str) and detail, (where, response.text)


@pytest.mark.parametrize("mode", [GenerationMode.POSITIVE, GenerationMode.NEGATIVE])
def test_no_server_error_and_readable_client_errors(fuzz_env, mode):
    # (schemathesis' pytest loader does not run under pytest 9; drive hypothesis directly)
    schema = schemathesis.openapi.from_asgi("/openapi.json", fuzz_env["app"])
    operations = [r.ok() for r in schema.get_all_operations()]
    operations = [op for op in operations if not op.path.endswith("/disable")]
    assert len(operations) >= 20
    for op in operations:
        @given(case=op.as_strategy(generation_mode=mode))
        @settings(max_examples=MAX_EXAMPLES, deadline=None, derandomize=True, database=None,
                  suppress_health_check=list(HealthCheck))
        def run(case):
            _check(case, fuzz_env)

        try:
            run()
        except Unsatisfiable:
            # an operation without parameters or body has no invalid input to make
            assert mode == GenerationMode.NEGATIVE, op.label


def _reversed_range(case) -> bool:
    """A samples query whose ``t1`` is before its ``t0``: refused (422) by a rule between
    the two that the schema cannot state, so schema-valid yet rightly refused."""
    q = case.query or {}
    try:
        return (case.path.endswith("/samples") and q.get("t0") is not None
                and q.get("t1") is not None and float(q["t1"]) < float(q["t0"]))
    except (TypeError, ValueError):
        return False


def _all_checks():
    from schemathesis.checks import CHECKS, load_all_checks
    load_all_checks()
    return [c for c in CHECKS.get_all() if callable(c)]


@pytest.mark.parametrize("mode", [GenerationMode.POSITIVE, GenerationMode.NEGATIVE])
def test_every_schemathesis_check_holds(fuzz_env, mode):
    """``schemathesis run --checks all`` in-process: status codes, content types, headers,
    response schemas, positive data accepted, negative data refused, 405 with Allow."""
    from schemathesis.core.failures import FailureGroup

    checks = _all_checks()
    assert len(checks) >= 10
    # (every check on every route, the upload's too: a file that is not a recording CSV
    # is accepted, 202, and fails its identification job; tests/server/api/
    # test_identification_jobs.py)
    schema = schemathesis.openapi.from_asgi("/openapi.json", fuzz_env["app"])
    failures: list[str] = []
    for op in (r.ok() for r in schema.get_all_operations()):
        if op.path.endswith(("/disable", "/logout")):
            continue      # would lock the fuzzer's own accounts out

        @given(case=op.as_strategy(generation_mode=mode))
        @settings(max_examples=MAX_EXAMPLES, deadline=None, derandomize=True, database=None,
                  suppress_health_check=list(HealthCheck))
        def run(case):
            if _reversed_range(case):
                return    # t1 before t0: a rule across two parameters OpenAPI cannot state
            admin_path = case.path.startswith(("/api/v1/users", "/api/v1/audit"))
            token = fuzz_env["admin" if admin_path else "therapist"]
            try:
                case.call_and_validate(headers={"Authorization": f"Bearer {token}"},
                                       checks=checks)
            except (AssertionError, FailureGroup) as exc:
                failures.append(f"{case.method} {case.formatted_path}: {exc}"[:600])

        try:
            run()
        except Unsatisfiable:
            assert mode == GenerationMode.NEGATIVE, op.label
    assert not failures, "\n".join(failures[:10])
