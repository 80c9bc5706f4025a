"""The 3D view's camera: every corner of the scene's box is in the picture, the box fills
the limiting dimension, and the foot stays in it at both ends of the range of motion."""

from __future__ import annotations

import math

import numpy as np
import pytest

from server.dashboard.framing import ankle_extent, corners, frame_box, project

FOV = math.radians(40)


@pytest.mark.parametrize("aspect", [0.8, 1.6, 2.4])
@pytest.mark.parametrize("direction", [(0.3, -1.0, 0.25), (0.0, -1.0, 0.0), (1, -1, 1)])
def test_box_fills_the_picture(aspect, direction):
    lo, hi = (-0.1, -0.1, -0.16), (0.22, 0.1, 0.43)
    pos, at = frame_box(lo, hi, direction, FOV, aspect, margin=1.08)
    ndc = project(corners(lo, hi), pos, at, FOV, aspect)
    assert np.all(np.abs(ndc) <= 1.0)                       # nothing cut off
    assert np.abs(ndc).max() >= 0.9                          # and nearly reaches the edge
    pos, at = frame_box(lo, hi, direction, FOV, aspect, margin=1.0)
    tight = project(corners(lo, hi), pos, at, FOV, aspect)
    assert np.abs(tight).max() == pytest.approx(1.0, abs=1e-9)   # touches it without margin
    span = ndc.max(axis=0) - ndc.min(axis=0)
    assert span.max() > 1.6                                  # > 80 % of the panel


def test_closed_form_distance_of_a_flat_square():
    """A square of side h facing the camera: D = (h/2) / tan(fov/2)."""
    pos, at = frame_box((-0.5, 0.0, -0.5), (0.5, 0.0, 0.5), (0, -1, 0), FOV, 1.0, margin=1.0)
    assert math.dist(pos, at) == pytest.approx(0.5 / math.tan(FOV / 2), rel=1e-12)


def test_the_foot_stays_in_the_box_over_the_range_of_motion():
    lo, hi = ankle_extent(0.42, 0.045, (-0.09, 0.21), (-0.081, -0.01), 0.1,
                          math.radians(25), math.radians(45))
    for theta in np.radians([-45, -20, 0, 10, 25]):
        c, s = math.cos(-theta), math.sin(-theta)
        toe = (c * 0.21 + s * -0.081, -s * 0.21 + c * -0.081)
        assert lo[0] - 1e-9 <= toe[0] <= hi[0] + 1e-9 and lo[2] - 1e-9 <= toe[1] <= hi[2] + 1e-9
    # 45 deg of plantarflexion takes the toes 0.2 m below the axis
    assert lo[2] == pytest.approx(-(0.21 * math.sin(math.radians(45))
                                    + 0.081 * math.cos(math.radians(45))), abs=2e-3)
    assert hi[2] == 0.42
