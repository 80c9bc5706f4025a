"""``talus worker --cpu``: the process and its Zenoh threads on one CPU
(server/live/transport/_runtime.py)."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from server.live.transport import _runtime
from tests.server.live.conftest import free_port

pytestmark = pytest.mark.integration   # processes, Zenoh or a real server

CPUS = sorted(os.sched_getaffinity(0))


def test_the_least_busy_cpu_is_picked_and_ties_spread():
    assert _runtime.pick_cpu({0, 1, 2}, {0: 50, 1: 3, 2: 40}, tie=0) == 1
    assert _runtime.pick_cpu({0, 2}, {0: 50, 1: 3, 2: 40}, tie=0) == 2    # 1 not allowed
    # equally busy (within a tick): the tie-th of them, so two workers spread
    assert {_runtime.pick_cpu({0, 1}, {0: 4, 1: 5}, tie=t) for t in (10, 11)} == {0, 1}


def test_a_bad_cpu_option_is_refused_by_name():
    assert _runtime.check_cpu_option(" Auto ") == "auto"
    assert _runtime.check_cpu_option("none") == "none"
    with pytest.raises(ValueError, match="give a CPU number, auto or none"):
        _runtime.check_cpu_option("fast")
    with pytest.raises(ValueError, match="may run on CPUs"):
        _runtime.check_cpu_option(str(max(CPUS) + 1))


def _masks(pid: int) -> dict[str, str]:
    """Each thread's name and allowed CPUs (``Cpus_allowed_list``)."""
    out = {}
    for task in Path(f"/proc/{pid}/task").iterdir():
        status = (task / "status").read_text().splitlines()
        name = next(x for x in status if x.startswith("Name:")).split()[1]
        cpus = next(x for x in status if x.startswith("Cpus_allowed_list:")).split()[1]
        out[f"{name}:{task.name}"] = cpus
    return out


@pytest.mark.skipif(len(CPUS) < 2, reason="needs two CPUs to pin to one")
@pytest.mark.parametrize("choice", ["auto", str(CPUS[-1]), "none"])
def test_every_thread_of_the_worker_runs_where_cpu_says(components, choice):
    ep = f"tcp/127.0.0.1:{free_port()}"
    components("router", "--listen", ep).wait_for("listening", timeout=30)
    w = components("worker", "--no-store", "--zenoh-mode", "client", "--zenoh-connect", ep,
                   "--cpu", choice)
    w.wait_for("talus worker: ready", timeout=60)
    masks = _masks(w.proc.pid)
    assert any(k.startswith(("rx-", "tx-", "app-")) for k in masks), masks   # Zenoh's own
    if choice == "none":
        assert set(masks.values()) == {_runtime_list(CPUS)}, masks
    else:
        (only,) = set(masks.values())
        assert only.isdigit() and int(only) in CPUS, masks
        if choice != "auto":
            assert only == choice


def _runtime_list(cpus: list[int]) -> str:
    """``Cpus_allowed_list`` of a set of CPUs as the kernel writes it (``0-1``, ``0,2``)."""
    runs, start = [], cpus[0]
    for a, b in zip(cpus, cpus[1:] + [None], strict=True):
        if b != a + 1:
            runs.append(str(start) if start == a else f"{start}-{a}")
            start = b
    return ",".join(runs)
