"""No samples lost across a router outage, each component in its own
process on loopback: the robot side's advanced publisher caches 30 s, the worker's advanced
subscriber recovers the missed samples in order before it goes on, and the worker's own
estimates can be recovered the same way by any advanced subscriber."""

from __future__ import annotations

import functools
import shutil
import signal
import socket
import struct
import subprocess
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from sessions.store import open_store
from tests.server.live.conftest import free_port, last_status, wait_until

pytestmark = pytest.mark.integration   # processes, Zenoh or a real server

_wait = functools.partial(wait_until, timeout=20.0)

OUTAGE_S = 3.0   # the router is away this long (the outage itself, not a wait)


def _restart_router(components, router, ep):
    router.signal(signal.SIGKILL)
    router.proc.wait()
    time.sleep(OUTAGE_S)
    router = components("router", "--listen", ep)
    router.wait_for("talus router: listening")
    return router


def test_router_restart_mid_session_leaves_every_sample_stored(components, probes, tmp_path):
    store = open_store(data_dir=tmp_path)
    subject = store.create_subject({"code": "S01", "body_mass_kg": 70, "foot_length_m": 0.26,
                                    "affected_side": "left"})
    sess = store.start_session(subject["id"], "ro", "kalman", {})
    ep = f"tcp/127.0.0.1:{free_port()}"
    router = components("router", "--listen", ep)
    router.wait_for("talus router: listening")
    client = ("--zenoh-mode", "client", "--zenoh-connect", ep)
    worker = components("worker", *client, "--data-dir", str(tmp_path), "--poll", "0.2",
                        "--status-period", "0.2")
    worker.wait_for("talus worker: ready")
    probe = probes("client", connect=[ep])
    probe.subscribe("talus/robots/ro/status")
    robot = components("robot-sim", "--robot-id", "ro", *client, "--loop",
                       "--samples-per-frame", "20")
    probe.wait(lambda m: (s := last_status(m, "ro")) and s["recording"]
               and s["samples"] >= 4000, timeout=30, what="recording")

    router = _restart_router(components, router, ep)
    probe.wait(lambda m: (s := last_status(m, "ro")) and s["samples"]
               >= (OUTAGE_S + 4.0) * 2000, timeout=30, what="streaming again after the outage")
    robot.stop()                       # SIGTERM: the last frames go out before the token
    _wait(lambda: store.session_info(sess["id"])["status"] == "interrupted", timeout=10,
          what="session interrupted when the robot goes")
    assert worker.stop() == 0, "\n".join(worker.lines[-30:])   # SIGTERM: it flushes its recorder
    data = store.read_samples(sess["id"])
    seq = data["seq"]
    missing = sorted(set(range(int(seq[-1]) + 1)) - set(seq.tolist()))
    kinds = [e["kind"] for e in store.get_session(sess["id"], compute_stale=False)["events"]]
    print(f"router outage {OUTAGE_S:g} s: {seq.size} samples stored, seq {seq[0]}..{seq[-1]}, "
          f"missing {missing[:3]}..{missing[-3:]}, events {kinds}")
    assert seq[0] == 0 and seq.size == seq[-1] + 1            # every sample, once, in order
    np.testing.assert_array_equal(np.diff(seq), 1)
    assert seq.size >= (OUTAGE_S + 4.0) * 2000
    assert np.isfinite(data["tau_ankle_nm"]).all()            # recovered ones estimated too
    events = store.get_session(sess["id"], compute_stale=False)["events"]
    kinds = [e["kind"] for e in events]
    assert "gap" not in kinds and "restart" not in kinds
    outages = [e for e in events if e["kind"] == "outage"]
    assert len(outages) == 1, kinds
    assert outages[0]["payload"]["missing"] == 0
    assert outages[0]["payload"]["silent_s"] >= OUTAGE_S - 0.5
    store.close()


C_DRIVER = r"""
/* A tiny robot driver: v1 sample frames (docs/protocol.md) over UDP, at 2 kHz.
   usage: driver HOST PORT SECONDS SAMPLES_PER_FRAME */
#include <arpa/inet.h>
#include <math.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/socket.h>
#include <time.h>
#include <unistd.h>

static double now_s(void) {
    struct timespec ts; clock_gettime(CLOCK_MONOTONIC, &ts);
    return ts.tv_sec + ts.tv_nsec * 1e-9;
}

int main(int argc, char **argv) {
    if (argc != 5) { fprintf(stderr, "usage: driver HOST PORT SECONDS N\n"); return 2; }
    int fd = socket(AF_INET, SOCK_DGRAM, 0);
    struct sockaddr_in to; memset(&to, 0, sizeof to);
    to.sin_family = AF_INET; to.sin_port = htons((uint16_t)atoi(argv[2]));
    inet_pton(AF_INET, argv[1], &to.sin_addr);
    double seconds = atof(argv[3]); int n = atoi(argv[4]);
    const double dt = 0.0005;
    long total = (long)(seconds / dt) / n * n;
    unsigned char buf[16 + 48 * 1000];
    double t0 = now_s();
    for (long seq = 0, k = 0; seq < total; seq += n, k++) {
        uint8_t version = 1, kind = 1; uint16_t count = (uint16_t)n; uint32_t flags = 0;
        uint64_t first = (uint64_t)seq;
        memcpy(buf, &version, 1); memcpy(buf + 1, &kind, 1); memcpy(buf + 2, &count, 2);
        memcpy(buf + 4, &flags, 4); memcpy(buf + 8, &first, 8);
        for (int i = 0; i < n; i++) {
            double t = (seq + i) * dt;
            double rec[6] = {t, 0.2 * sin(2 * M_PI * 0.5 * t), 0.2 * M_PI * cos(2 * M_PI * 0.5 * t),
                             1.5 * sin(2 * M_PI * 0.5 * t + 0.3), NAN, NAN};
            memcpy(buf + 16 + 48 * i, rec, sizeof rec);
        }
        double due = t0 + (k + 1) * n * dt, wait = due - now_s();
        if (wait > 0) { struct timespec ts = {(time_t)wait, (long)((wait - (time_t)wait) * 1e9)};
                        nanosleep(&ts, NULL); }
        if (sendto(fd, buf, 16 + 48 * n, 0, (struct sockaddr *)&to, sizeof to) < 0) {
            perror("sendto"); return 1; }
    }
    printf("sent %ld\n", total);
    return 0;
}
"""


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class _EstimateCollector:
    """An advanced subscriber (history and recovery) on a robot's v1 estimates."""

    def __init__(self, session, robot_id: str):
        from server.live.transport import reliable
        self.seqs: list[np.ndarray] = []
        self._lock = threading.Lock()
        head = struct.Struct("<BBHIQ")

        def on(sample) -> None:
            b = sample.payload.to_bytes()
            _v, kind, count, _f, first = head.unpack_from(b)
            if kind == 2:
                with self._lock:
                    self.seqs.append(np.arange(first, first + count))
        self.sub = reliable.advanced_subscriber(session, f"talus/robots/{robot_id}/estimates",
                                                on)

    def all(self) -> np.ndarray:
        with self._lock:
            return np.concatenate(self.seqs) if self.seqs else np.zeros(0, np.int64)


@pytest.mark.skipif(shutil.which("gcc") is None, reason="needs gcc")
def test_c_driver_over_udp_survives_a_router_outage(components, tmp_path):
    from server.live.transport.zenoh_config import open_session

    src = tmp_path / "driver.c"
    src.write_text(C_DRIVER)
    exe = tmp_path / "driver"
    subprocess.run(["gcc", "-O2", "-o", str(exe), str(src), "-lm"], check=True)
    ep = f"tcp/127.0.0.1:{free_port()}"
    router = components("router", "--listen", ep)
    router.wait_for("talus router: listening")
    client = ("--zenoh-mode", "client", "--zenoh-connect", ep)
    udp = _free_udp_port()
    worker = components("worker", *client, "--no-store", "--estimator", "kalman")
    worker.wait_for("talus worker: ready")
    bridge = components("robot-bridge", "--robot-id", "cdrv", "--udp", f"127.0.0.1:{udp}",
                        *client)
    bridge.wait_for("talus robot-bridge: udp")
    session = open_session("client", [ep], [])
    plain: list[int] = []     # a plain subscriber reads the advanced publisher's v1 frames
    try:
        collector = _EstimateCollector(session, "cdrv")
        plain_sub = session.declare_subscriber(
            "talus/robots/cdrv/estimates",
            lambda sample: plain.append(struct.unpack_from("<H", sample.payload.to_bytes(), 2)[0]))
        time.sleep(0.5)   # the subscriber's declaration reaches the router
        driver = subprocess.Popen([str(exe), "127.0.0.1", str(udp), "10", "20"],
                                  stdout=subprocess.PIPE, text=True)
        time.sleep(3.0)   # three seconds of stream, then the outage
        router = _restart_router(components, router, ep)
        out, _ = driver.communicate(timeout=30)
        sent = int(out.split()[-1])
        _wait(lambda: collector.all().size >= sent, timeout=20, what="every estimate")
        seqs = collector.all()
        unique = np.unique(seqs)
        share = unique.size / sent
        print(f"C driver: {sent} samples sent, estimates for {unique.size} "
              f"({100 * share:.3f} %), {seqs.size - unique.size} twice")
        assert share >= 0.999
        assert seqs.size == unique.size                       # none twice
        assert worker.proc.poll() is None and bridge.proc.poll() is None
        assert 0.5 * sent < sum(plain) <= sent       # live frames only: no recovery there
        plain_sub.undeclare()
    finally:
        session.close()
    assert Path(exe).exists()
