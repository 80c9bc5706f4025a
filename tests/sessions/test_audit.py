"""The failed-login backoff: threshold, doubling, cap, reset on success."""

from __future__ import annotations

from datetime import timedelta

from sessions.audit import BackoffPolicy
from sessions.models import LoginFailure, utcnow


def _locked_until(store, key):
    with store.read() as s:
        return s.get(LoginFailure, key).locked_until


def test_backoff_doubles_from_the_threshold_up_to_the_cap(store):
    policy = BackoffPolicy(threshold=3, base_s=2.0, max_s=10.0)
    key = "user:alice"
    for _ in range(2):
        store.login_failed([(key, policy)])
    assert store.login_locked_for_s([key]) == 0
    delays = []
    for _ in range(4):
        before = utcnow()
        store.login_failed([(key, policy)])
        delays.append((_locked_until(store, key) - before).total_seconds())
    # 3rd failure: 2 s, then 4 s, 8 s, then capped at 10 s
    for got, want in zip(delays, (2.0, 4.0, 8.0, 10.0), strict=True):
        assert want - 0.5 < got <= want + 0.01
    assert 8 <= store.login_locked_for_s([key, "ip:1.2.3.4"]) <= 10
    store.login_succeeded([key])
    assert store.login_locked_for_s([key]) == 0


def test_an_old_count_is_forgotten(store):
    policy = BackoffPolicy(threshold=2, base_s=1.0, max_s=10.0, forget_after_s=60.0)
    key = "ip:10.0.0.1"
    store.login_failed([(key, policy)])
    with store.write() as s:
        s.get(LoginFailure, key).last_at = utcnow() - timedelta(seconds=120)
    store.login_failed([(key, policy)])   # counts as the first again: no lock
    assert store.login_locked_for_s([key]) == 0
