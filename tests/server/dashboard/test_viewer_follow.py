"""The live 3D scene follows the robot's angle and its camera frames the whole range of
motion (no browser: the scene's own state; the browser test adds a screenshot where
WebGL draws)."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

from server.dashboard import viewer
from server.dashboard.framing import corners, project
from server.dashboard.live_feed import E, RobotFeed, S


class _Hub:
    def __init__(self):
        self.feeds = {"sim-f": RobotFeed("sim-f")}


def _push(feed: RobotFeed, seq: int, theta_rad: float) -> None:
    s = np.zeros((10, len(S)))
    s[:, S["t_s"]] = seq * 0.0005 + np.arange(10) * 0.0005
    s[:, S["theta_rad"]] = theta_rad
    s[:, S["theta_ref_rad"]] = theta_rad / 2
    feed.add_samples(seq, s)
    e = np.zeros((10, len(E)))
    e[:, E["t_s"]] = s[:, S["t_s"]]
    e[:, E["tau_passive_nm"]] = -29.78 * theta_rad
    feed.add_estimates(e)


def _until(fn, timeout_s: float = 20.0):
    deadline = time.monotonic() + timeout_s
    while not fn():
        if time.monotonic() > deadline:
            raise AssertionError("the scene did not follow")
        time.sleep(0.02)


def test_live_scene_follows_the_angle():
    hub = _Hub()
    vh = viewer.ViewerHub(lambda: hub)
    try:
        scene = vh.scene("live", "sim-f")
        for k, deg in enumerate((12.0, -30.0, 20.0)):
            _push(hub.feeds["sim-f"], 10 * (k + 1), math.radians(deg))
            _until(lambda d=deg: abs(scene.pose[0] - math.radians(d)) < 1e-9)
            assert scene.pose[1] == pytest.approx(math.radians(deg) / 2)
            assert scene.pose[2] == pytest.approx(-29.78 * math.radians(deg))
            # dorsiflexion lifts the toes: a rotation of -theta about y
            assert scene.foot.wxyz == pytest.approx(viewer.foot_rotation(math.radians(deg)))
    finally:
        vh.stop()


def test_camera_frames_the_range_of_motion():
    pos, at = viewer.frame_box(viewer.SCENE_LO, viewer.SCENE_HI, viewer.CAMERA_DIRECTION,
                               viewer.CAMERA_FOV_RAD, viewer.CAMERA_ASPECT)
    ndc = project(corners(viewer.SCENE_LO, viewer.SCENE_HI), pos, at, viewer.CAMERA_FOV_RAD,
                  viewer.CAMERA_ASPECT)
    assert np.all(np.abs(ndc) <= 1.0)            # shank top to toes at 45 deg plantarflexion
    assert np.abs(ndc[:, 1]).max() > 0.9         # and they fill the panel's height
    # the toes at both limits of the robot are inside the box
    for theta in (-viewer.PLANTARFLEXION_LIMIT_RAD, viewer.DORSIFLEXION_LIMIT_RAD):
        c, s = math.cos(-theta), math.sin(-theta)
        toe_z = -s * 0.21 + c * -0.081
        # at the plantarflexion limit the toes are the box's lowest point: toe_z equals
        # SCENE_LO[2] in exact arithmetic (numpy's cos/sin there, math's here), so 1e-9 m
        assert viewer.SCENE_LO[2] - 1e-9 <= toe_z <= viewer.SCENE_HI[2] + 1e-9
