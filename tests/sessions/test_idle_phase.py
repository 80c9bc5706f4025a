"""An idle phase (the robot's controller off) gets no eq. 5.1 figure and no friction
advice, while a driven phase with the same signals gets both."""

from __future__ import annotations

import numpy as np

from tests.support.store import EXAMPLE_SUBJECT, synthetic_stream


def test_idle_phase_has_no_e_and_no_advice(store):
    subject = store.create_subject({**EXAMPLE_SUBJECT, "code": "IDLE-1"})
    sess = store.start_session(subject["id"], "robot-idle", "kalman", {})
    n = 8000
    seq, smp, est = synthetic_stream(n)
    est["held"] = np.ones(n, dtype=bool)              # held by friction throughout
    idle = smp["t_s"] >= smp["t_s"][n // 2]
    smp["tau_robot_nm"] = np.where(idle, 0.02 * np.sin(np.arange(n)), smp["tau_robot_nm"])
    with store.recorder(sess["id"]) as rec:
        for i in range(0, n, 1000):
            rec.append(seq[i:i + 1000], {k: v[i:i + 1000] for k, v in smp.items()},
                       {k: v[i:i + 1000] for k, v in est.items()})
    store.add_phase(sess["id"], "passive", t_s=float(smp["t_s"][0]), k_v=20.0)
    store.add_phase(sess["id"], "idle", t_s=float(smp["t_s"][n // 2]), k_v=0.0)
    store.stop_session(sess["id"])
    rows = {m["label"]: m for m in store.get_session(sess["id"])["metrics"]}
    assert rows["passive"]["e_percent"] is not None and rows["passive"]["note"]
    assert "raise K_v" in rows["passive"]["note"]
    assert rows["idle"]["e_percent"] is None
    assert rows["idle"]["note"] is None
