"""The robot bridge: raw frames from a hardware driver (UDP or stdin) republished on Zenoh.

A driver only writes bytes: v1 sample frames (kind 1), raw-actuator frames (kind 3,
converted with the robot geometry by eq. 3.1-3.2) or load-cell-volts frames (kind 4,
eq. 4.1-4.2); see docs/protocol.md. The bridge checks every frame with
:func:`server.live.wire.decode_samples`. It republishes good kind-1 frames byte for byte and
re-encodes kinds 3 and 4 as kind 1. It counts rejected frames by reason, logs them at a
limited rate, and holds the robot's liveliness token while it runs.

- UDP (``--udp HOST:PORT``): one datagram is one frame. A datagram carries at most 65507
  bytes, so at most 1000 kind-1 or 909 kind-3 records. A datagram that starts with ``{`` is
  the driver's controller state as JSON (docs/protocol.md, "From a hardware driver"): the
  bridge checks it (:func:`server.live.robot.controller.driver_state`), publishes it on
  ``talus/robots/{id}/controller`` with ``accepts_commands: false`` and repeats the last one
  once a second (:meth:`Bridge.tick`); a bad one is counted under ``controller``.
- stdin (``--stdin``): frames back to back. The header gives each frame's length. After
  bytes that cannot start a frame, the bridge skips ahead one byte at a time until a
  plausible header (and counts a ``resync``).
"""

from __future__ import annotations

import logging
import socket
import threading
import time
from collections import Counter
from collections.abc import Iterator
from typing import BinaryIO

import numpy as np

from server.live import wire
from server.live.transport._runtime import RateLimitedLog

log = logging.getLogger("talus.bridge")

_PLAUSIBLE_KINDS = (wire.KIND_SAMPLES, wire.KIND_RAW_ACTUATOR, wire.KIND_LOAD_CELL_VOLTS)


class Bridge:
    """Validate and republish frames for one robot (``publisher`` has ``put(bytes)``)."""

    def __init__(self, publisher, robot_id: str, geometry: wire.RobotGeometry | None = None,
                 controller_publisher=None):
        self.publisher = publisher
        self.controller_publisher = controller_publisher
        self.controller_states = 0
        self._last_state: bytes | None = None
        self._last_state_at = 0.0
        self.robot_id = wire.check_robot_id(robot_id)
        self.geometry = geometry
        self.frames = 0
        self.samples = 0
        self.rejected: Counter = Counter()
        self._rlog = RateLimitedLog(log)

    def handle(self, payload: bytes) -> bool:
        if payload[:1] == b"{" or (payload[:1].isspace() and payload.lstrip()[:1] == b"{"):
            return self.handle_controller(payload)
        try:
            frame = wire.decode_samples(payload, self.geometry)
        except wire.FrameError as exc:
            self.rejected[exc.reason] += 1
            self._rlog.warning(exc.reason, "robot %s: frame rejected: %s", self.robot_id, exc)
            return False
        if frame.kind == wire.KIND_SAMPLES:
            self.publisher.put(bytes(payload))
        else:
            self.publisher.put(wire.encode_records(wire.KIND_SAMPLES, frame.first_seq,
                                                   frame.records))
        self.frames += 1
        self.samples += frame.count
        return True

    def handle_controller(self, payload: bytes) -> bool:
        """A driver's controller datagram -> the robot's controller key."""
        from server.live.robot import controller as wc
        try:
            fields = wc.driver_state(payload, self.robot_id)
        except wc.ControllerMessageError as exc:
            self.rejected["controller"] += 1
            self._rlog.warning("controller", "robot %s: controller datagram rejected: %s",
                               self.robot_id, exc)
            return False
        message = wc.controller_message(self.robot_id, fields, False)
        if self.controller_publisher is not None:
            self.controller_publisher.put(message)
        self._last_state = message
        self._last_state_at = time.monotonic()
        self.controller_states += 1
        return True

    def tick(self, now: float | None = None) -> None:
        """Repeat the last controller state if a second has passed (any thread)."""
        now = time.monotonic() if now is None else now
        if self._last_state is not None and self.controller_publisher is not None \
                and now - self._last_state_at >= 1.0:
            self._last_state_at = now
            self.controller_publisher.put(self._last_state)

    def stats(self) -> dict:
        out = {"frames": self.frames, "samples": self.samples, "rejected": dict(self.rejected)}
        if self.controller_states:
            out["controller_states"] = self.controller_states
        return out


def parse_host_port(text: str) -> tuple[str, int]:
    host, sep, port = text.rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise ValueError(f"expected HOST:PORT, got {text!r}")
    return host.strip("[]"), int(port)


def udp_frames(sock: socket.socket, stop: threading.Event) -> Iterator[bytes]:
    """Datagrams from a bound UDP socket until ``stop`` is set."""
    sock.settimeout(0.2)
    while not stop.is_set():
        try:
            data = sock.recv(65535)
        except TimeoutError:
            continue
        except OSError:
            if stop.is_set():
                return
            raise
        yield data


def _frame_size(head: bytes) -> int | None:
    """Total size announced by a plausible header, else None."""
    h = np.frombuffer(head, wire.HEADER_DTYPE, count=1)[0]
    kind, count = int(h["kind"]), int(h["count"])
    if int(h["version"]) != wire.VERSION or kind not in _PLAUSIBLE_KINDS \
            or not 1 <= count <= wire.MAX_COUNT or int(h["flags"]) != 0:
        return None
    return wire.HEADER_SIZE + count * wire.RECORD_DTYPES[kind].itemsize


def stream_frames(stream: BinaryIO, counters: Counter | None = None) -> Iterator[bytes]:
    """Frames from a byte stream (see the module docstring); ends at end of stream."""
    buf = bytearray()
    read = getattr(stream, "read1", stream.read)

    def fill(n: int) -> bool:
        while len(buf) < n:
            chunk = read(max(n - len(buf), 65536))
            if not chunk:
                return False
            buf.extend(chunk)
        return True

    skipping = False
    while True:
        if not fill(wire.HEADER_SIZE):
            if buf and counters is not None:
                counters["truncated"] += 1
            return
        size = _frame_size(bytes(buf[:wire.HEADER_SIZE]))
        if size is None:
            if not skipping and counters is not None:
                counters["resync"] += 1
            skipping = True
            del buf[0]
            continue
        skipping = False
        if not fill(size):
            if counters is not None:
                counters["truncated"] += 1
            return
        frame = bytes(buf[:size])
        del buf[:size]
        yield frame
