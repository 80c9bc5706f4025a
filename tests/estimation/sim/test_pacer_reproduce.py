"""The real-time pacer's schedule logic (fake clock) and the reproduction helpers."""

from __future__ import annotations

import numpy as np
import pytest

from estimation.sim import RealTimePacer, Simulation
from estimation.sim.pacer import FakeClock


def test_pacer_keeps_an_absolute_schedule_on_a_jittery_clock():
    clock = FakeClock(seed=3, oversleep_s=0.002)
    sim = Simulation("mockup-test1", seed=0, loop=True)
    pacer = RealTimePacer(sim, 40, clock=clock, sleep=clock.sleep, max_blocks=3000)
    released, t_last = [], []
    for block in pacer:
        released.append(clock())
        t_last.append(block["t_s"][-1])
        if len(released) % 500 == 0:
            clock.work(0.05)            # a stall: the pacer must catch up, not shift
    released = np.asarray(released)
    deadlines = pacer.t0 + (np.arange(3000) + 1) * 40 * 0.0005
    lateness = released - deadlines
    assert lateness.min() >= 0.0                      # never early
    assert lateness[-1] <= 0.002 + 1e-12              # no accumulated drift after 60 s
    assert pacer.late_blocks >= 5                     # the stalls were caught up
    np.testing.assert_allclose(np.diff(t_last), 40 * 0.0005)
    assert t_last[-1] == pytest.approx(3000 * 40 * 0.0005 - 0.0005)


def test_pacer_stops_at_the_end_of_a_non_looping_protocol():
    clock = FakeClock()
    sim = Simulation("friction-ramp", seed=0, loop=False)
    blocks = list(RealTimePacer(sim, 1000, clock=clock, sleep=clock.sleep))
    assert sum(len(b["t_s"]) for b in blocks) == sim.n_samples == 3200
    assert clock() == pytest.approx(1.6, abs=0.01)


def test_peak_lags_of_a_shifted_sine():
    from estimation.reproduce.experiments import peak_lags
    t = np.arange(0, 12, 0.0005)
    ref = np.sin(2 * np.pi * 0.25 * t)
    est = 0.5 * np.sin(2 * np.pi * 0.25 * (t - 0.3))
    lag_max, lag_min = peak_lags(est, ref, t)
    assert lag_max == pytest.approx(0.3, abs=1e-3)
    assert lag_min == pytest.approx(0.3, abs=1e-3)


@pytest.mark.slow
def test_reproduce_writes_the_report(tmp_path):
    from server.cli.main import main
    assert main(["reproduce", "-o", str(tmp_path), "--seeds", "0"]) == 0
    text = (tmp_path / "README.md").read_text()
    for needle in ("Table 3", "0.6353", "43.23", "Friction bias", "What limits the accuracy"):
        assert needle in text
    for fig in ("fig18-momentum-gains.png", "fig24-mockup-test2.png", "fig26-ankle-test1.png",
                "fig29-ankle-test4.png", "fig10-identification-friction-bias.png"):
        assert (tmp_path / fig).stat().st_size > 10_000
    assert main(["reproduce", "-o", str(tmp_path), "--seeds", "a,b"]) == 2
