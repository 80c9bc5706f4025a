"""``talus worker --conformal``: the kind-6 interval recalibrated online against the robot's
load cell equals the offline recalibration (stream = batch); without a load cell it is
the interval as it was. The proven band is the tracker's, widened where the recalibrated
interval outgrew it (as ``talus estimate --conformal`` writes it)."""

from __future__ import annotations

import numpy as np
import pytest

from estimation.conformal import ConformalRecalibrator
from estimation.estimators import estimate_batch
from estimation.sim import Simulation
from server.live import wire
from server.live.worker import Worker
from tests.server.live.conftest import FakeTransport

N = 6000


@pytest.fixture(scope="module")
def sim():
    s = Simulation("mockup-test2", seed=3, loop=True, friction_scale=0.5)
    block = s.step(N)
    rec = np.empty(N, wire.SAMPLE_DTYPE)
    for name in wire.SAMPLE_DTYPE.names:
        rec[name] = block[name]
    return s.profile, rec


def _kind5(profile, rec, conformal: bool):
    transport = FakeTransport()
    worker = Worker(transport, estimator="kalman", profile=profile, conformal=conformal)
    for i in range(0, N, 40):
        worker.on_samples("talus/robots/c1/samples",
                          wire.encode_records(wire.KIND_SAMPLES, i, rec[i:i + 40]))
    worker._q.put((3, None, None, 0.0))     # the stop item: run() drains the queue, returns
    worker.run()
    return np.concatenate([wire.decode_estimates_v3(p).records
                           for p in transport.sent["talus/robots/c1/estimates2"]])


@pytest.mark.parametrize("load_cell", [True, False])
def test_worker_recalibrates_against_the_load_cell(sim, load_cell):
    profile, rec = sim
    if not load_cell:
        rec = rec.copy()
        rec["tau_ext_nm"] = np.nan
    got = _kind5(profile, rec, conformal=True)
    out = estimate_batch("kalman", profile, rec["theta_rad"], rec["theta_dot_rad_s"],
                         rec["tau_robot_nm"])
    ref = ConformalRecalibrator().process(out.tau_ankle_nm, out.tau_ankle_lo_nm,
                                          out.tau_ankle_hi_nm, out.held, rec["tau_ext_nm"])
    np.testing.assert_allclose(got["tau_ankle_lo_nm"], ref.tau_ankle_lo_nm, rtol=1e-12,
                               atol=1e-12)
    np.testing.assert_allclose(got["tau_ankle_hi_nm"], ref.tau_ankle_hi_nm, rtol=1e-12,
                               atol=1e-12)
    base = _kind5(profile, rec, conformal=False)
    np.testing.assert_array_equal(got["tau_ankle_nm"], base["tau_ankle_nm"])
    if load_cell:
        assert not np.array_equal(got["tau_ankle_lo_nm"], base["tau_ankle_lo_nm"])
    else:                                   # nothing learnt: the interval as it was
        np.testing.assert_array_equal(got["tau_ankle_lo_nm"], base["tau_ankle_lo_nm"])
        np.testing.assert_array_equal(got["tau_ankle_hi_nm"], base["tau_ankle_hi_nm"])
    assert (got["tau_ankle_lo_nm"] <= got["tau_ankle_nm"]).all()
    assert (got["tau_ankle_nm"] <= got["tau_ankle_hi_nm"]).all()
    np.testing.assert_allclose(got["tau_ankle_min_nm"],
                               np.minimum(out.tau_ankle_min_nm, ref.tau_ankle_lo_nm),
                               rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(got["tau_ankle_max_nm"],
                               np.maximum(out.tau_ankle_max_nm, ref.tau_ankle_hi_nm),
                               rtol=1e-12, atol=1e-12)
    assert (got["tau_ankle_min_nm"] <= got["tau_ankle_lo_nm"]).all()
    assert (got["tau_ankle_hi_nm"] <= got["tau_ankle_max_nm"]).all()
