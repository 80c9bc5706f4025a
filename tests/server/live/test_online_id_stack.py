"""Online identification in a real worker process: ``talus worker`` with a
store, ``talus robot-sim`` driven to passive mode, a Zenoh probe on the status, and the
session's stored ``identification`` events; and ``--no-online-id``."""

from __future__ import annotations

import math
import time

import pytest

from tests.server.live.conftest import command, free_port, recording_stack, statuses

pytestmark = pytest.mark.integration   # processes, Zenoh or a real server


def _ident(m, rid):
    return [s["identification"] for s in statuses(m, rid) if s.get("identification")]


def test_worker_tracks_k_and_b_in_passive_phases_and_stores_them(components, probes,
                                                                 tmp_path):
    store, subject, probe = recording_stack(components, probes, tmp_path, "o1", "S12",
                                            status_period=0.5)
    probe.wait(lambda m: _ident(m, "o1"), what="a status with identification")
    sess = store.start_session(subject["id"], "o1", "kalman", {})
    ack = command(probe, "o1", b'{"v": 1, "mode": "passive", "k_v_nm_per_rad": 60}')
    assert ack["ok"] and ack["mode"] == "passive"
    got = probe.wait(lambda m: [i for i in _ident(m, "o1") if i["learning"]
                                and i["rows_used"] > 2000], timeout=30,
                     what="tracked K and B from passive movement")[-1]
    for name in ("stiffness_nm_per_rad", "damping_nm_s_per_rad"):
        assert math.isfinite(got[name]) and got[name] > 0
        se = got[name.replace("_nm", "_se_nm", 1)]
        assert math.isfinite(se) and se > 0
    assert "passive" in got["phase"] and got["errors"] == 0
    # stored with the session: an identification event of the passive phase within ~10 s
    # (a phase that ended as the command came may have been stored before, with few rows)
    deadline = time.monotonic() + 40
    while True:
        events = [e for e in store.get_session(sess["id"])["events"]
                  if e["kind"] == "identification" and e["payload"]["mode"] == "passive"
                  and e["payload"]["rows_used"] > 2000]
        if events:
            break
        assert time.monotonic() < deadline, "no identification event stored"
        time.sleep(0.5)
    p = events[-1]["payload"]
    assert p["passive_phases"] and p["phase"] in p["passive_phases"]
    assert p["t_end_s"] - p["t_start_s"] >= 9.0 and events[-1]["t_s"] == p["t_end_s"]
    assert p["values"]["stiffness_nm_per_rad"] > 0
    assert p["uncertainties"]["stiffness_nm_per_rad"] > 0
    store.stop_session(sess["id"])
    store.close()


def test_no_online_id_leaves_the_status_without_it(components, probes):
    ep = f"tcp/127.0.0.1:{free_port()}"
    components("worker", "--zenoh-listen", ep, "--no-store", "--no-online-id",
               "--status-period", "0.3").wait_for("talus worker: ready")
    probe = probes("peer", connect=[ep])
    probe.subscribe("talus/robots/o2/status")
    components("robot-sim", "--robot-id", "o2", "--zenoh-connect", ep).wait_for(
        "talus robot-sim: publishing")
    st = probe.wait(lambda m: [s for s in statuses(m, "o2") if s.get("samples", 0) > 0],
                    what="a status")[-1]
    assert "identification" in st and st["identification"] is None
