"""``--online-id-estimator``: the robot's estimator retuned with the tracked
I and B, an ``estimator_retune`` event each time, the compiled frame path on the same
retuned constants as the readable path; a new session starts from the profile again."""

from __future__ import annotations

import numpy as np
import pytest

from estimation.estimators import make_estimator
from estimation.identify.online import TrackedImpedance
from server.live.frames.online_id import OnlineIdentification
from tests.estimation.identify import friction_plants
from tests.server.live.frames.test_online_id import PASSIVE, TRUTH, _profile, _state


@pytest.fixture(scope="module")
def run30():
    return friction_plants.run(duration_s=30.0, seed=11, **PASSIVE)


def test_a_stale_damping_is_retuned_and_recorded(run30):
    c = run30
    events = []
    oid = OnlineIdentification("r1", dt_s=0.0005, retune_estimator=True,
                               event=lambda kind, t, p: events.append((kind, t, p)))
    stale = _profile(1.0, 1.5)
    oid.set_session(7, stale)
    est = make_estimator("kalman", stale)
    n, spf = c["t_s"].size, 40
    for i in range(0, n, spf):
        j = min(n, i + spf)
        oid.retune_estimator(est, None, float(c["t_s"][i]))
        est.process(c["theta_rad"][i:j], c["theta_dot_rad_s"][i:j], c["tau_robot_nm"][i:j])
        oid.on_frame(c["t_s"][i:j], c["theta_rad"][i:j], c["tau_robot_nm"][i:j],
                     _state("passive"))
    retunes = [p for kind, _, p in events if kind == "estimator_retune"]
    assert retunes and retunes[0]["old_damping_nm_s_per_rad"] == stale.damping_nm_s_per_rad
    assert retunes[0]["phase"] == "1 passive" and retunes[0]["reason"] == "tracked"
    assert est.constants.damping_nm_s_per_rad == retunes[-1]["new_damping_nm_s_per_rad"]
    assert est.constants.damping_nm_s_per_rad == pytest.approx(
        TRUTH["damping_nm_s_per_rad"], rel=0.1)
    assert oid.status()["estimator_retunes"] == len(retunes)
    # a new session: the estimator back to its profile's values, recorded as such
    oid.set_session(8, stale)
    back = oid.retune_estimator(est, None, 0.0)
    assert back["reason"] == "new session"
    assert est.constants.damping_nm_s_per_rad == stale.damping_nm_s_per_rad


def _confident(b: float) -> TrackedImpedance:
    return TrackedImpedance(t_s=1.0, inertia_kg_m2=0.04, damping_nm_s_per_rad=b,
                            stiffness_nm_per_rad=30.0, offset_nm=0.0, inertia_se_kg_m2=0.0,
                            damping_se_nm_s_per_rad=0.01 * b, stiffness_se_nm_per_rad=0.3,
                            rows_used=10**6, samples_seen=10**6, moving_share=0.5)


def test_the_compiled_frame_path_uses_the_retuned_values():
    from server.live import wire
    from server.live.worker import Worker
    from tests.server.live.frames.test_intervals import FakeTransport, _records

    rec = _records(800)
    out = {}
    for case in ("off", "fast", "readable"):
        transport = FakeTransport()
        worker = Worker(transport, online_id_estimator=case != "off")
        worker.on_samples("talus/robots/w7/samples",
                          wire.encode_records(wire.KIND_SAMPLES, 0, rec[:40]))
        worker._q.put((3, None, None, 0.0))
        worker.run()
        pipe = worker.robots["w7"]
        if case == "readable":
            pipe.fast = None
        else:
            assert pipe.fast is not None            # the compiled path is the one tested
        b0 = pipe.estimator.constants.damping_nm_s_per_rad
        st = pipe.online.st
        st.last = _confident(2.0 * b0)              # a confident tracked B, twice the profile's
        st.tracker.rows_used = 10**6
        for i in range(40, 800, 40):
            worker.on_samples("talus/robots/w7/samples",
                              wire.encode_records(wire.KIND_SAMPLES, i, rec[i:i + 40]))
        worker._q.put((3, None, None, 0.0))
        worker.run()
        want = 2.0 * b0 if case != "off" else b0
        assert pipe.estimator.constants.damping_nm_s_per_rad == want
        assert pipe.estimator.c[2] == want == pipe.estimator.intervals.c[2]
        sent = transport.sent["talus/robots/w7/estimates2"]
        out[case] = np.concatenate([wire.decode_estimates_v3(p).records for p in sent[1:]])
    np.testing.assert_allclose(out["fast"]["tau_ankle_nm"], out["readable"]["tau_ankle_nm"],
                               rtol=0, atol=1e-12)
    assert not np.allclose(out["fast"]["tau_ankle_nm"], out["off"]["tau_ankle_nm"])
