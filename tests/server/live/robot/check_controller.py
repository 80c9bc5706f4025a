"""Check a simulated robot's controller from outside, with a plain Zenoh client (prints figures).

    .venv/bin/python -m tests.server.live.robot.check_controller [--robot-id chk]
        [--endpoint tcp/127.0.0.1:P]

Starts ``talus router`` and ``talus robot-sim --robot-id ID --zenoh-mode client --zenoh-connect
EP`` (no other options), then, with zenoh-python only (no Talus code on the client side):

1. commands ``{"v":1,"k_v_nm_per_rad":60}`` then ``{"v":1,"k_v_nm_per_rad":0}``; for each, the
   answer, the delay to the first controller message with that K_v and an integer seq, and
   the RMS of the robot torque over 0.5..3.5 s after that seq;
2. a negative K_v and a non-JSON payload: both must be answered ``"ok": false`` (the first
   naming k_v);
3. samples still arriving afterwards.

Exit status 0 when every check passes. ``--endpoint`` uses a router already running there
(then no router is started).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import socket
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[4]
HEADER = struct.Struct("<BBHIQ")
SAMPLE = np.dtype([(n, "<f8") for n in ("t_s", "theta_rad", "theta_dot_rad_s", "tau_robot_nm",
                                         "theta_ref_rad", "tau_ext_nm")])


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _talus(*args: str) -> subprocess.Popen:
    env = {k: v for k, v in os.environ.items() if not k.startswith("TALUS_")}
    env["PYTHONUNBUFFERED"] = "1"
    return subprocess.Popen([sys.executable, "-m", "server.cli", *args], cwd=ROOT, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def _wait_line(proc: subprocess.Popen, text: str, timeout: float = 60.0) -> str:
    deadline = time.monotonic() + timeout
    lines = []

    def read() -> None:
        for line in proc.stdout:
            lines.append(line)
            if text in line:
                return
    t = threading.Thread(target=read, daemon=True)
    t.start()
    t.join(max(0.0, deadline - time.monotonic()))
    if not any(text in ln for ln in lines):
        raise SystemExit(f"no {text!r} from {proc.args}: {''.join(lines[-20:])}")
    # keep draining so the pipe never fills
    threading.Thread(target=lambda: [None for _ in proc.stdout], daemon=True).start()
    return next(ln for ln in lines if text in ln)


class Client:
    """A plain zenoh-python client: samples and controller messages of one robot."""

    def __init__(self, endpoint: str, robot_id: str):
        import zenoh
        conf = zenoh.Config()
        conf.insert_json5("mode", '"client"')
        conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
        conf.insert_json5("scouting/multicast/enabled", "false")
        self.session = zenoh.open(conf)
        self.robot_id = robot_id
        self.lock = threading.Lock()
        self.seqs: list[np.ndarray] = []
        self.records: list[np.ndarray] = []
        self.controller: list[tuple[float, dict]] = []
        base = f"talus/robots/{robot_id}"
        self._subs = [self.session.declare_subscriber(f"{base}/samples", self._on_samples),
                      self.session.declare_subscriber(f"{base}/controller", self._on_state)]

    def _on_samples(self, sample) -> None:
        raw = sample.payload.to_bytes()
        version, kind, count, _flags, first_seq = HEADER.unpack_from(raw)
        rec = np.frombuffer(raw, SAMPLE, count=count, offset=HEADER.size)
        with self.lock:
            self.seqs.append(np.arange(first_seq, first_seq + count))
            self.records.append(rec.copy())

    def _on_state(self, sample) -> None:
        with self.lock:
            self.controller.append((time.monotonic(), json.loads(sample.payload.to_bytes())))

    def n_samples(self) -> int:
        with self.lock:
            return sum(len(s) for s in self.seqs)

    def command(self, payload: bytes, timeout: float = 1.0) -> tuple[dict | None, float]:
        t0 = time.monotonic()
        for reply in self.session.get(f"talus/robots/{self.robot_id}/command", payload=payload,
                                      timeout=timeout):
            if reply.ok is not None:
                return json.loads(reply.ok.payload.to_bytes()), time.monotonic() - t0
        return None, time.monotonic() - t0

    def wait_state(self, since: float, kv: float, timeout: float = 2.0) -> tuple[dict, float]:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            with self.lock:
                for t, msg in self.controller:
                    if t >= since and msg.get("k_v_nm_per_rad") == kv \
                            and isinstance(msg.get("seq"), int):
                        return msg, t - since
            time.sleep(0.002)
        return {}, math.inf

    def torque(self, seq0: int, seq1: int, timeout: float = 10.0) -> np.ndarray:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            with self.lock:
                if self.seqs and self.seqs[-1][-1] >= seq1:
                    seqs = np.concatenate(self.seqs)
                    rec = np.concatenate(self.records)
                    break
            time.sleep(0.02)
        else:
            raise SystemExit(f"samples up to seq {seq1} did not arrive")
        inside = (seqs >= seq0) & (seqs < seq1)
        return rec["tau_robot_nm"][inside]

    def close(self) -> None:
        self.session.close()


def run(robot_id: str, endpoint: str | None) -> dict:
    procs = []
    try:
        if endpoint is None:
            endpoint = f"tcp/127.0.0.1:{_free_port()}"
            router = _talus("router", "--listen", endpoint)
            procs.append(router)
            _wait_line(router, "talus router: listening")
        robot = _talus("robot-sim", "--robot-id", robot_id, "--zenoh-mode", "client",
                       "--zenoh-connect", endpoint)
        procs.append(robot)
        _wait_line(robot, "talus robot-sim: publishing")
        client = Client(endpoint, robot_id)
        deadline = time.monotonic() + 20
        while client.n_samples() < 2000 and time.monotonic() < deadline:
            time.sleep(0.05)
        out: dict = {"endpoint": endpoint, "samples_before": client.n_samples()}
        for kv in (60.0, 0.0):
            sent = time.monotonic()
            answer, rtt = client.command(json.dumps({"v": 1, "k_v_nm_per_rad": kv}).encode())
            msg, delay = client.wait_state(sent, kv)
            seq = (answer or {}).get("seq")
            tau = client.torque(seq + 1000, seq + 7000) if isinstance(seq, int) else np.array([])
            out[f"kv{kv:g}"] = {
                "ok": bool(answer and answer.get("ok")), "answer_s": rtt,
                "seq": seq, "message_seq": msg.get("seq"), "message_delay_s": delay,
                "rms_tau_robot_nm": float(np.sqrt(np.mean(tau ** 2))) if len(tau) else math.nan}
        neg, _ = client.command(b'{"v": 1, "k_v_nm_per_rad": -5}')
        bad, _ = client.command(b"this is not json")
        n0 = client.n_samples()
        time.sleep(1.0)
        out["negative_kv"] = neg
        out["not_json"] = bad
        out["samples_per_s_after"] = client.n_samples() - n0
        client.close()
        return out
    finally:
        for p in reversed(procs):
            p.terminate()
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                p.kill()


def verdicts(out: dict) -> dict[str, bool]:
    a, b = out["kv60"], out["kv0"]
    return {
        "K_v 60 acknowledged": a["ok"], "K_v 0 acknowledged": b["ok"],
        "controller message with K_v 60 within 0.5 s (integer seq)":
            a["message_delay_s"] <= 0.5 and isinstance(a["message_seq"], int),
        "controller message with K_v 0 within 0.5 s (integer seq)":
            b["message_delay_s"] <= 0.5 and isinstance(b["message_seq"], int),
        "RMS torque at K_v 0 <= RMS at K_v 60 / 5":
            b["rms_tau_robot_nm"] <= a["rms_tau_robot_nm"] / 5,
        "negative K_v refused naming k_v": bool(out["negative_kv"]) and
            out["negative_kv"]["ok"] is False and "k_v" in out["negative_kv"]["error"],
        "non-JSON refused": bool(out["not_json"]) and out["not_json"]["ok"] is False,
        "robot keeps publishing (>= 1500 samples in 1 s)": out["samples_per_s_after"] >= 1500,
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robot-id", default="chk")
    ap.add_argument("--endpoint", default=None)
    args = ap.parse_args(argv)
    out = run(args.robot_id, args.endpoint)
    for kv in ("kv60", "kv0"):
        r = out[kv]
        print(f"K_v {kv[2:]:>2}: ok={r['ok']} answer {r['answer_s'] * 1e3:.1f} ms, "
              f"seq {r['seq']}, controller message seq {r['message_seq']} after "
              f"{r['message_delay_s'] * 1e3:.1f} ms, RMS tau_robot "
              f"{r['rms_tau_robot_nm']:.3f} N m")
    print(f"ratio RMS(K_v 0)/RMS(K_v 60) = "
          f"{out['kv0']['rms_tau_robot_nm'] / out['kv60']['rms_tau_robot_nm']:.4f}")
    print(f"negative K_v: {out['negative_kv']}")
    print(f"not JSON:     {out['not_json']}")
    print(f"samples in the second after: {out['samples_per_s_after']}")
    checks = verdicts(out)
    for name, good in checks.items():
        print(f"{'PASS' if good else 'FAIL'}  {name}")
    return 0 if all(checks.values()) else 1


if __name__ == "__main__":
    raise SystemExit(main())
