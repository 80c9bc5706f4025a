"""The worker's receive path (server/live/frames/intake.py): joining a robot's consecutive frames
gives the estimator the same samples, in order, as the frames one by one."""

from __future__ import annotations

import numpy as np

from estimation.estimators import make_estimator
from estimation.profile import Profile
from server.live import wire
from server.live.frames import frame_path
from server.live.frames.intake import coalesce, coalesce_scanned
from server.live.worker import DEFAULT_PROFILE


def _frame(first_seq: int, n: int) -> bytes:
    t = (first_seq + np.arange(n)) * 0.0005
    return wire.encode_samples(first_seq, t, np.sin(t), np.cos(t), 0.1 * t)


def _seqs_and_values(payloads):
    seqs, theta = [], []
    for p in payloads:
        p = p[0] if isinstance(p, tuple) else p
        f = wire.decode_samples(p)
        seqs.append(np.arange(f.first_seq, f.end_seq))
        theta.append(f.records["theta_rad"])
    return np.concatenate(seqs), np.concatenate(theta)


def test_consecutive_frames_join_into_one_with_the_same_samples():
    frames = [_frame(20 * k, 20) for k in range(5)]
    joined = coalesce(frames)
    assert len(joined) == 1 and joined[0][1] == [joined[0][0]]      # checked: one frame
    head = wire.decode_header(joined[0][0])
    assert (head.first_seq, head.count) == (0, 100)
    for a, b in zip(_seqs_and_values(joined), _seqs_and_values(frames), strict=True):
        np.testing.assert_array_equal(a, b)


def test_gaps_other_kinds_bad_frames_and_the_size_limit_break_runs_in_order():
    bad = b"\x01\x01\x05\x00" + bytes(12)                 # a header with no records
    est = wire.encode_estimates(40, [0.0], [1.0], [0.0], [1.0])
    frames = [_frame(0, 20), _frame(20, 20), _frame(60, 20), est, _frame(80, 20), bad,
              _frame(100, 600), _frame(700, 600)]        # 1200 > MAX_COUNT: not joined
    out = [payload for payload, _ in coalesce(frames)]
    assert [wire.decode_header(p).first_seq for p in out[:2]] == [0, 60]
    assert wire.decode_header(out[0]).count == 40
    assert out[2] == est and wire.decode_header(out[3]).first_seq == 80
    assert out[4] == bad
    assert [wire.decode_header(p).count for p in out[5:]] == [600, 600]
    assert len(coalesce([frames[0]])) == 1 and coalesce([]) == []


def test_a_join_with_a_bad_part_hands_back_its_parts():
    good = _frame(20, 20)
    nan = bytearray(_frame(0, 20))
    nan[16 + 8:16 + 16] = np.array([np.nan]).tobytes()   # theta of the first record
    (payload, parts), = coalesce([bytes(nan), good])
    assert parts == [bytes(nan), good] and parts[0] is not payload


def test_a_scanned_join_carries_its_scan_and_a_bad_one_none():
    """The intake scans a joined frame once (the robot's compiled path) and hands the scan on:
    the same joins as :func:`coalesce`, each checked join with the scan of its bytes."""
    path = frame_path.for_estimator(make_estimator("kalman", Profile.from_dict(DEFAULT_PROFILE)))
    assert path is not None
    nan = bytearray(_frame(110, 20))                     # after a gap of 10
    nan[16 + 8:16 + 16] = np.array([np.nan]).tobytes()
    frames = [_frame(20 * k, 20) for k in range(5)] + [bytes(nan), _frame(130, 20),
                                                      _frame(200, 1)]
    out = coalesce_scanned(frames, path.scan)
    assert [(p, parts) for p, parts, _ in out] == coalesce(frames)
    (joined, _, scanned), (bad, bad_parts, bad_scan), (single, _, single_scan) = out
    assert bad_scan is None and bad_parts == [bytes(nan), _frame(130, 20)]
    assert single_scan is None                      # a frame alone: the pipeline scans it
    again = path.scan(joined)
    assert scanned[:2] == again[:2] == (0, 100)
    np.testing.assert_array_equal(scanned[2][:4], again[2][:4])
