"""The compiled per-frame path (server/live/frames/frame_path.py) against the readable one: the same
kind-2 and kind-6 bytes, alerts, counters and estimator state, frame after frame, for every
estimator, through gaps, overlaps, restarts, rejected frames and alert crossings; and the
proven band each path sends, the batch estimator's."""

from __future__ import annotations

import math

import numpy as np
import pytest

from estimation.estimators import ESTIMATOR_NAMES, estimate_batch, make_estimator
from estimation.intervals import intervals_batch
from estimation.model import SAMPLE_TIME_S
from estimation.profile import Profile
from server.live import wire
from server.live.frames import frame_path, fused
from server.live.frames.alerts import AlertChecker
from server.live.worker import DEFAULT_PROFILE, Worker
from tests.server.live.conftest import FakeTransport

KEY = "talus/robots/fp1/samples"


def _records(n: int, seed: int = 3) -> np.ndarray:
    """A swinging, sometimes resting joint that crosses the angle and torque limits."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) * SAMPLE_TIME_S
    rec = np.empty(n, wire.SAMPLE_DTYPE)
    rec["t_s"] = t
    theta = 0.6 * np.sin(2 * np.pi * 0.7 * t) + 0.05 * rng.normal(size=n)
    theta[n // 3: n // 3 + 300] = 0.1                      # held: the interval's rest branch
    rec["theta_rad"] = theta
    rec["theta_dot_rad_s"] = np.gradient(theta, SAMPLE_TIME_S)
    rec["theta_dot_rad_s"][n // 3: n // 3 + 300] = 0.0
    rec["tau_robot_nm"] = 18 * np.sin(2 * np.pi * 1.3 * t) + 4 * rng.normal(size=n)
    rec["theta_ref_rad"] = np.nan
    rec["tau_ext_nm"] = np.nan
    return rec


def _frames(rec: np.ndarray) -> list[bytes]:
    """Frames of 1, 20 and 7 samples, with a gap, an overlap, a repeat, a restart at seq 0
    and two bad frames (a NaN angle, a wrong length)."""
    out, seq = [], 0
    for spf in [1] * 30 + [20] * 40 + [7] * 20:
        out.append(wire.encode_records(wire.KIND_SAMPLES, seq, rec[seq:seq + spf]))
        seq += spf
    out.append(out[-1])                                              # duplicate
    out.append(wire.encode_records(wire.KIND_SAMPLES, seq - 3, rec[seq - 3:seq + 10]))
    seq += 10                                                        # overlap of 3
    seq += 50                                                        # a gap of 50
    bad = rec[seq:seq + 5].copy()
    bad["theta_rad"][2] = np.nan
    out.append(wire.encode_records(wire.KIND_SAMPLES, seq, bad))
    out.append(wire.encode_records(wire.KIND_SAMPLES, seq, rec[seq:seq + 5])[:-8])
    for spf in [20] * 30:
        out.append(wire.encode_records(wire.KIND_SAMPLES, seq, rec[seq:seq + spf]))
        seq += spf
    out.append(None)                               # the robot's token goes and comes back
    for s in range(0, 600, 20):                                      # a restart from 0
        out.append(wire.encode_records(wire.KIND_SAMPLES, s, rec[s:s + 20]))
    return out


def _run(estimator: str, payloads: list[bytes], *, compiled: bool, active_limit: float,
         prescan: bool = False, fused: bool = True):
    """``prescan``: each frame comes with its scan, as the intake hands on a joined frame's
    (every other one from a stale path, which the pipeline must ignore). ``fused=False``:
    the five compiled calls for every frame (no one-call step, server/live/frames/fused.py)."""
    transport = FakeTransport()
    worker = Worker(transport, estimator=estimator)
    robot = worker._robot_for_key(KEY)
    if not compiled:
        robot.fast = None
    else:
        assert robot.fast is not None, "the compiled path must serve the built-in estimators"
        assert robot.fast.fused is not None, "and the fused step too"
        if not fused:
            robot.fast.fused = None
    robot.alerts.set_active_limit(active_limit)
    for i, p in enumerate(payloads):
        if p is None:
            for alive in (True, False, True):
                robot.set_alive(alive, 0.0)
        elif prescan and robot.fast is not None and robot.fast.scan(p) is not None:
            if i % 2:            # another path's scan: never used (it would not unpack)
                robot.handle(p, 0.0, scanned=(frame_path.for_estimator(robot.estimator), ()))
            else:
                robot.handle(p, 0.0, scanned=(robot.fast, robot.fast.scan(p)))
        else:
            worker._handle_item(0, KEY, p, 0.0)
    return transport, robot


@pytest.mark.parametrize("estimator", ESTIMATOR_NAMES)
def test_compiled_path_publishes_the_same_bytes_as_the_readable_one(estimator):
    payloads = _frames(_records(4000))
    a, ra = _run(estimator, payloads, compiled=False, active_limit=6.0)
    b, rb = _run(estimator, payloads, compiled=True, active_limit=6.0)
    c, _ = _run(estimator, payloads, compiled=True, active_limit=6.0, prescan=True)
    d, rd = _run(estimator, payloads, compiled=True, active_limit=6.0, fused=False)
    assert rb.fast is not None                     # it served every frame to the end
    # the in-order frames took the one-call step, the others the five calls
    assert 100 < rb.one_call_frames < len(payloads) - 5
    assert rd.one_call_frames == 0 and ra.one_call_frames == 0
    for topic in ("estimates", "estimates2", "alerts"):
        key = f"talus/robots/fp1/{topic}"
        assert a.sent.get(key) == b.sent.get(key) == c.sent.get(key) == d.sent.get(key), topic
    assert len(a.sent["talus/robots/fp1/estimates2"]) > 150
    # every interval frame is kind 6, its proven band around its interval
    got = np.concatenate([wire.decode_estimates_v3(p).records
                          for p in b.sent["talus/robots/fp1/estimates2"]])
    assert np.isfinite(got["tau_ankle_min_nm"]).all()
    assert np.all(got["tau_ankle_min_nm"] <= got["tau_ankle_lo_nm"])
    assert np.all(got["tau_ankle_hi_nm"] <= got["tau_ankle_max_nm"])
    # crossings were walked (each raised; a clear waits for its minimum time on)
    assert len(a.sent["talus/robots/fp1/alerts"]) >= 3
    assert ra.status(0.0)["rejected"] == rb.status(0.0)["rejected"] == {"non_finite": 1,
                                                                        "length": 1}
    assert ra.tracker.counters() == rb.tracker.counters()
    for r in (ra, rd):   # what the lean frames skip is the same as the full ones did
        assert (r.samples, r.frames, r.last_t_s) == (rb.samples, rb.frames, rb.last_t_s)
        assert r.controller._end_seq == rb.controller._end_seq
        assert (r.online._last_t, r.online._hold, r.online.phase) == (
            rb.online._last_t, rb.online._hold, rb.online.phase)
    assert rb.tracker.restarts == 1 and rb.tracker.gaps == 1
    assert ra.samples == rb.samples and ra.estimator.samples_seen == rb.estimator.samples_seen
    for x, y in zip(ra.estimator.kernel_state, rb.estimator.kernel_state, strict=True):
        np.testing.assert_array_equal(x, y)
    np.testing.assert_array_equal(ra.estimator.intervals.s, rb.estimator.intervals.s)


@pytest.mark.parametrize("estimator", ESTIMATOR_NAMES)
def test_every_path_sends_the_batch_estimators_proven_band(estimator):
    """The one-call step, the five calls and the readable path, each over a stream in
    frames: the band of ``estimate_batch`` over the whole recording (stream = batch)."""
    rec = _records(3000)
    payloads = [wire.encode_records(wire.KIND_SAMPLES, s, rec[s:s + 20])
                for s in range(0, 3000, 20)]
    args = (rec["theta_rad"], rec["theta_dot_rad_s"], rec["tau_robot_nm"])
    profile = Profile.from_dict(DEFAULT_PROFILE)
    ref = estimate_batch(estimator, profile, *args)
    if ref.tau_ankle_min_nm is None:          # an estimator without intervals of its own
        ref = intervals_batch(profile, *args, ref.tau_ankle_nm)
    for how in ({"compiled": True}, {"compiled": True, "fused": False}, {"compiled": False}):
        transport, _ = _run(estimator, payloads, active_limit=6.0, **how)
        got = np.concatenate([wire.decode_estimates_v3(p).records
                              for p in transport.sent["talus/robots/fp1/estimates2"]])
        for name in wire.BAND_FIELDS:
            np.testing.assert_allclose(got[name], getattr(ref, name), rtol=1e-12, atol=1e-12,
                                       err_msg=f"{how} {name}")
        np.testing.assert_array_equal(wire.held_flags(got), ref.held)
    held = wire.held_flags(got)
    assert held.any()
    width = got["tau_ankle_max_nm"] - got["tau_ankle_min_nm"]
    assert np.all(width[held] >= got["tau_ankle_hi_nm"][held] - got["tau_ankle_lo_nm"][held])


@pytest.mark.parametrize("estimator", ESTIMATOR_NAMES)
def test_the_fused_step_hands_back_a_bad_frame_unchanged(estimator):
    """A non-finite required field: BAD, no state touched; the full path then rejects the
    frame by name, and the next good frame takes the one-call step again."""
    transport = FakeTransport()
    worker = Worker(transport, estimator=estimator)
    robot = worker._robot_for_key(KEY)
    rec = _records(60)
    for s in range(0, 40, 2):
        worker._handle_item(0, KEY, wire.encode_records(wire.KIND_SAMPLES, s, rec[s:s + 2]), 0.0)
    before = ([a.copy() for a in robot.estimator.kernel_state],
              robot.estimator.intervals.s.copy(), robot.estimator.samples_seen)
    bad = rec[40:42].copy()
    bad["theta_dot_rad_s"][1] = np.inf
    payload = wire.encode_records(wire.KIND_SAMPLES, 40, bad)
    rc, _, _ = robot.fast.step(payload, 40, 2, 1.0, 0.1, robot.alerts.bounds)
    assert rc == fused.BAD and robot.fast.rejected == 1
    for x, y in zip(before[0], robot.estimator.kernel_state, strict=True):
        np.testing.assert_array_equal(x, y)
    np.testing.assert_array_equal(before[1], robot.estimator.intervals.s)
    assert before[2] == robot.estimator.samples_seen
    n = robot.one_call_frames
    worker._handle_item(0, KEY, payload, 0.0)
    assert robot.rejected == {"non_finite": 1} and robot.one_call_frames == n
    worker._handle_item(0, KEY, wire.encode_records(wire.KIND_SAMPLES, 40, rec[40:42]), 0.0)
    assert robot.one_call_frames == n + 1 and robot.tracker.expected == 42
    assert len(transport.sent["talus/robots/fp1/estimates"]) == 21


def test_the_readable_path_serves_what_the_compiled_one_cannot():
    profile = Profile.from_dict(DEFAULT_PROFILE)
    assert frame_path.for_estimator(make_estimator("kalman", profile, dt_s=SAMPLE_TIME_S,
                                                   compiled=False)) is None
    assert frame_path.for_estimator(make_estimator("kalman", profile, dt_s=SAMPLE_TIME_S,
                                                   intervals=False)) is None
    assert frame_path.for_estimator(object()) is None
    path = frame_path.for_estimator(make_estimator("momentum", profile, dt_s=SAMPLE_TIME_S))
    rec = _records(3)
    good = wire.encode_records(wire.KIND_SAMPLES, 7, rec)
    seq, count, cols = path.scan(good)
    assert (seq, count) == (7, 3)
    for i, name in enumerate(wire.REQUIRED_SAMPLE_FIELDS):
        np.testing.assert_array_equal(cols[i], rec[name])
    assert np.isnan(cols[path.std_row]).all()                # momentum has no std
    assert path.scan(bytearray(good)) is None                # not bytes: decoded as before
    assert path.scan(good[:-1]) is None
    bad = rec.copy()
    bad["tau_robot_nm"][1] = math.inf
    assert path.scan(wire.encode_records(wire.KIND_SAMPLES, 7, bad)) is None
    absent = rec.copy()
    absent["tau_ext_nm"] = np.nan                            # optional channels may be NaN
    assert path.scan(wire.encode_records(wire.KIND_SAMPLES, 7, absent))[:2] == (7, 3)


@pytest.mark.parametrize("timed", [False, True])
def test_alert_quiet_means_check_would_say_nothing(timed):
    """Where ``quiet`` says so, ``check`` returns no message and changes no state (with the
    minimum on and clear times, ``timed``, and without them)."""
    rng = np.random.default_rng(11)
    hold = 0.1 if timed else 0.0       # a few frames of 25 ms samples when timed
    checker = AlertChecker("q1", active_torque_limit_nm=8.0, min_on_s=hold, clear_hold_s=hold)
    t0 = 0.0
    stats = np.empty(9)
    quiet_frames = 0
    for k in range(3000):
        n = int(rng.integers(1, 25))
        scale = rng.choice([0.2, 1.0, 3.0])
        theta = rng.normal(0, 0.4 * scale, n)
        tau_robot = rng.normal(0, 10 * scale, n)
        active = rng.normal(0, 4 * scale, n)
        if k % 17 == 0:
            active[rng.integers(n)] = np.nan
        frame_path._extremes(theta, False, stats, 0)
        frame_path._extremes(tau_robot, True, stats, 3)
        frame_path._extremes(active, True, stats, 6)
        before = [(lim.active, lim.below_since) for lim in checker._limits]
        # the compiled verdict of the fused step (server/live/frames/fused.py) is the same
        assert frame_path._quiet(stats, checker.bounds) == checker.quiet(stats)
        t = t0 + np.arange(n) * 0.0005 * (50 if timed else 0)    # 25 ms a sample: times pass
        t0 = t[-1] + 0.0005
        if checker.quiet(stats):
            quiet_frames += 1
            assert checker.check(k, t, theta, tau_robot, active) == []
            assert [(lim.active, lim.below_since) for lim in checker._limits] == before
        else:
            checker.check(k, t, theta, tau_robot, active)
    assert (100 if timed else 300) < quiet_frames < 2900


def test_the_fused_steps_file_changes_with_any_of_its_sources(tmp_path, monkeypatch):
    """numba's cache checks only the cached function's own file: the generated file's name
    carries a digest of every source, so a change in any gives a new file."""
    probe = tmp_path / "talus_digest_probe.py"
    probe.write_text("X = 1\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setattr(fused, "_SOURCES", (*fused._SOURCES, "talus_digest_probe"))
    before = fused._digest()
    assert fused._digest() == before
    probe.write_text("X = 2\n")
    assert fused._digest() != before


def test_an_unwritable_cache_dir_compiles_the_fused_step_in_memory(tmp_path, monkeypatch):
    blocked = tmp_path / "not-a-dir"
    blocked.write_text("")
    monkeypatch.setenv("TALUS_CACHE_DIR", str(blocked))
    monkeypatch.setattr(fused, "_made", {})
    path = frame_path.for_estimator(make_estimator("momentum", Profile.from_dict(DEFAULT_PROFILE),
                                                   dt_s=SAMPLE_TIME_S))
    assert path.fused is not None and not blocked.is_dir()
    payload = wire.encode_records(wire.KIND_SAMPLES, 0, _records(3))
    rc, v1, _ = path.step(payload, 0, 3, 1.0, 0.1, AlertChecker("m1").bounds)
    assert rc in (fused.QUIET, fused.WALK) and wire.decode_estimates(bytes(v1)).first_seq == 0
