"""The worker's receive path on Zenoh: one FIFO channel, drained in batches by the
processing thread itself (to hold a frame's cost near a bare Zenoh echo's).

Before, every sample frame cost two thread hand-offs: Zenoh's callback thread took the GIL
to run a Python callback that pushed ``(tag, key, bytes, t)`` onto a ``SimpleQueue``, and the
processing thread woke up to pop it. Now the samples subscriber (an advanced one,
:mod:`server.live.transport.reliable`) has a :class:`zenoh.handlers.FifoChannel`: Zenoh's own
threads push into it without Python, and the processing thread blocks in ``recv()`` (GIL released),
then takes what else is there with ``try_recv()``: one wake-up per batch, no Python on
Zenoh's threads. Per batch, a robot's frames that follow each other in seq are joined into
one frame (:func:`coalesce`) before the estimator sees them, so a worker that falls behind
spends fewer Python and numpy calls per sample, catches up, and the batches shrink again.

Everything else (liveliness, sessions, membership, stop, ``call``) still arrives on the
worker's queue, now a :class:`WakingQueue`: each ``put`` also publishes an empty sample on
:data:`WAKE_KEY`, a key the samples subscription matches, with
``allowed_destination=SESSION_LOCAL`` so it never leaves the process. A timer does the same
when the loop has been idle for a tick, so ticks still run every ``TICK_S``.

Order: queued items are handled before each batch is routed; a frame whose routing finds
the queue non-empty goes onto the queue behind those items (and so does the rest of its
batch), so a membership change keeps its place between the frames decided before and after
it, as with the queue alone (:class:`server.live.failover.membership.Sharing`).
"""

from __future__ import annotations

import queue
import struct
import threading
import time

from server.live import wire

#: A local-only key matched by ``talus/robots/*/samples`` that no robot can have
#: (``~`` is not allowed in a robot id).
WAKE_KEY = "talus/robots/~wake/samples"
#: Frames the FIFO channel holds before Zenoh waits for the worker (no loss: backpressure).
FIFO_CAPACITY = 16384
#: At most this many frames per batch (then ticks and the queue get their turn).
MAX_BATCH = 512
#: A ``recv()`` that took longer than this slept: the batch is the one frame it woke for.
WAITED_S = 30e-6

_HEAD = struct.Struct("<BBHIQ")
_RECORD = wire.RECORD_DTYPES[wire.KIND_SAMPLES].itemsize


class WakingQueue(queue.SimpleQueue):
    """The worker's queue; ``put`` also calls ``wake`` (a no-op until an intake sets it)."""

    wake = staticmethod(lambda: None)

    def put(self, item, block: bool = True, timeout: float | None = None) -> None:
        super().put(item)
        self.wake()


def coalesce(payloads: list[bytes]) -> list[tuple[bytes, list[bytes]]]:
    """Join runs of kind-1 frames that continue each other in seq (``first_seq + count`` is
    the next one's ``first_seq``), up to :data:`server.live.wire.MAX_COUNT` samples.

    Returns ``(payload, parts)`` in order: ``parts`` are the frames ``payload`` was made of
    (``[payload]`` for a frame left alone: other kinds, bad lengths, gaps). A joined frame
    is checked like any frame (:func:`server.live.wire.decode_samples`); when that fails
    (a non-finite value in one part, say) its parts go on one by one, so a bad frame is
    rejected alone, as without joining."""
    return [(payload, parts) for payload, parts, _ in coalesce_scanned(payloads)]


def coalesce_scanned(payloads: list[bytes], scan=None) -> list[tuple[bytes, list[bytes], object]]:
    """:func:`coalesce` with ``scan`` (a robot's
    :meth:`server.live.frames.frame_path.FramePath.scan`) as the check of a joined
    frame: ``(payload, parts, scanned)``, ``scanned`` the scan of a
    joined frame that checked (None otherwise), so the frame is decoded once, not twice. A
    join that ``scan`` refuses is still checked by the readable decode (which decides)."""
    if len(payloads) < 2:
        return [(p, [p], None) for p in payloads]
    out: list[tuple[bytes, list[bytes], object]] = []
    run: list[bytes] = []
    first = end = total = 0
    for p in payloads:
        ok = len(p) >= 16
        if ok:
            version, kind, count, flags, seq = _HEAD.unpack_from(p)
            ok = (version == wire.VERSION and kind == wire.KIND_SAMPLES and flags == 0
                  and len(p) == 16 + count * _RECORD)
        if ok and run and seq == end and total + count <= wire.MAX_COUNT:
            run.append(p)
            end += count
            total += count
            continue
        if run:
            out.append(_join(run, first, total, scan))
            run = []
        if ok:
            run, first, end, total = [p], seq, seq + count, count
        else:
            out.append((p, [p], None))
    if run:
        out.append(_join(run, first, total, scan))
    return out


def _join(run: list[bytes], first_seq: int, count: int, scan=None):
    if len(run) == 1:
        return run[0], run, None
    joined = _HEAD.pack(wire.VERSION, wire.KIND_SAMPLES, count, 0, first_seq) \
        + b"".join(p[16:] for p in run)
    scanned = scan(joined) if scan is not None else None
    if scanned is None:
        try:
            wire.decode_samples(joined)
        except wire.FrameError:
            return joined, run, None  # the caller sees parts != [payload]: one by one
    return joined, [joined], scanned


class Intake:
    """The processing loop of a worker on Zenoh (see the module docstring)."""

    def __init__(self, worker, session, *, samples_tag: int, key: str = wire.ALL_SAMPLES):
        import zenoh

        from server.live.transport import reliable
        self.worker = worker
        self.tag = samples_tag          # the worker's queue tag of a sample frame
        self.subscriber = reliable.advanced_subscriber(
            session, key, zenoh.handlers.FifoChannel(FIFO_CAPACITY))
        self._wake_pub = session.declare_publisher(
            WAKE_KEY, allowed_destination=zenoh.Locality.SESSION_LOCAL)
        self._last_loop = time.monotonic()
        self._stop = threading.Event()
        self.batches = 0
        self.frames = 0
        q = worker._q
        if isinstance(q, WakingQueue):
            q.wake = self.wake
        threading.Thread(target=self._ticker, name="talus-intake-tick", daemon=True).start()

    def wake(self) -> None:
        self._wake_pub.put(b"")

    def _ticker(self) -> None:
        tick = self.worker.tick_s
        while not self._stop.wait(tick):
            if time.monotonic() - self._last_loop >= tick:
                self.wake()

    def close(self) -> None:
        self._stop.set()

    def run(self) -> None:
        """Until the worker's queue says stop."""
        w = self.worker
        recv, try_recv = self.subscriber.recv, self.subscriber.try_recv
        q = w._q
        clock = time.perf_counter
        while True:
            t_wait = clock()
            sample = recv()
            batch = [sample]
            # recv() that slept found the channel empty: one frame, no try_recv() for more
            # (a worker behind never sleeps there, and takes its batches as before)
            while clock() - t_wait < WAITED_S and len(batch) < MAX_BATCH:
                more = try_recv()
                if more is None:
                    break
                batch.append(more)
            now = time.monotonic()
            self._last_loop = now
            if not q.empty() and not self._drain(now):
                return self.close()
            if len(batch) == 1:        # the common case below capacity: one frame
                self._one(sample, now)
                self.batches += 1
                if not q.empty() and not self._drain(time.monotonic()):
                    return self.close()
                w._maybe_tick(now)
                continue
            groups = self._route(batch, now)
            by_key = w._by_key
            for key, payloads in groups.items():
                # a robot's frames join once it has a pipeline (a bad key counts per frame)
                robot = by_key.get(key)
                if robot is None:
                    runs = [(p, [p], None) for p in payloads]
                else:
                    fast = robot.fast
                    runs = coalesce_scanned(payloads, fast.scan if fast is not None else None)
                for payload, parts, scanned in runs:
                    if scanned is not None and by_key.get(key) is robot:
                        robot.handle(payload, now, scanned=(fast, scanned))   # scanned once
                    elif parts[0] is payload:        # one frame, or a join that checked
                        w._handle_item(self.tag, key, payload, now)
                    else:                            # a join with a bad part: one by one
                        for part in parts:
                            w._handle_item(self.tag, key, part, now)
            self.batches += 1
            if not q.empty() and not self._drain(time.monotonic()):
                return self.close()
            w._maybe_tick(time.monotonic())

    def _one(self, sample, now: float) -> None:
        """A batch of one frame: :meth:`_route` and the loop of :meth:`run` without the
        grouping (nothing to join, and the queue was found empty)."""
        key = str(sample.key_expr)
        if key == WAKE_KEY:
            return
        w = self.worker
        if w.admit is not None and not w.admits_key(key):
            return
        payload = sample.payload.to_bytes()
        self.frames += 1
        sharing = w.sharing
        if sharing is not None and not sharing.owns_key(key):
            ours: list = []
            sharing.on_samples(key, payload, now, ours.append)
            if not ours:
                return
        if not w._q.empty():         # an item came meanwhile: the frame goes behind it
            w._q.put((self.tag, key, payload, now))
            return
        w._handle_item(self.tag, key, payload, now)

    def _drain(self, now: float) -> bool:
        """Handle what is queued; False after stop."""
        w = self.worker
        q = w._q
        while True:
            try:
                tag, key, value, _t = q.get_nowait()
            except queue.Empty:
                return True
            if not w._handle_item(tag, key, value, now):
                return False

    def _route(self, batch, now: float) -> dict[str, list[bytes]]:
        """Our frames by key in arrival order; a frame that finds the queue busy is queued
        behind what is there, with the rest of the batch (module docstring, Order)."""
        w = self.worker
        q = w._q
        sharing = w.sharing
        groups: dict[str, list[bytes]] = {}
        queued = False
        tag = self.tag
        for sample in batch:
            key = str(sample.key_expr)
            if key == WAKE_KEY or (w.admit is not None and not w.admits_key(key)):
                continue
            payload = sample.payload.to_bytes()
            self.frames += 1
            if sharing is None and not queued and q.empty():
                groups.setdefault(key, []).append(payload)
                continue

            def put(t_rx: float, key=key, payload=payload) -> None:
                nonlocal queued
                if queued or not q.empty():
                    queued = True
                    q.put((tag, key, payload, t_rx))
                else:
                    groups.setdefault(key, []).append(payload)
            if sharing is None:
                put(now)
            else:
                sharing.on_samples(key, payload, now, put)
        return groups
