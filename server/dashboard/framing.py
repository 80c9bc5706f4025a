"""Where the 3D view's camera stands so the shank and foot fill the panel.

A perspective camera with vertical field of view ``fov`` and aspect ratio ``a`` (width
over height) at distance ``D`` from the centre ``c`` of a box, looking along ``f``, sees
a point ``p`` with view coordinates ``x = (p - c)·r``, ``y = (p - c)·u`` and depth
``D + (p - c)·f`` (``r``, ``u`` the camera's right and up axes). The point is inside the
picture when::

    |y| <= (D + z) tan(fov / 2)        |x| <= (D + z) a tan(fov / 2)

so the nearest distance that keeps every corner of the box inside is::

    D = max over corners of  max(|y| / tan(fov/2), |x| / (a tan(fov/2))) - z

and :func:`frame_box` stands the camera at ``margin`` times that. The box is the scene's
extent over the robot's whole range of motion (:func:`ankle_extent`), so the foot stays
in the picture, and fills it, whatever the angle it follows.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence

import numpy as np


def _basis(direction: Sequence[float], up: Sequence[float] = (0.0, 0.0, 1.0)):
    """``(forward, right, up)`` unit vectors of a camera looking along ``-direction``."""
    f = -np.asarray(direction, dtype=float)
    f /= np.linalg.norm(f)
    r = np.cross(f, np.asarray(up, dtype=float))
    r /= np.linalg.norm(r)
    return f, r, np.cross(r, f)


def corners(lo: Sequence[float], hi: Sequence[float]) -> np.ndarray:
    return np.array(list(itertools.product(*zip(lo, hi, strict=True))), dtype=float)


def frame_box(lo: Sequence[float], hi: Sequence[float], direction: Sequence[float],
              fov_rad: float, aspect: float, margin: float = 1.08
              ) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    """``(position, look_at)`` of a camera on the side ``direction`` of the box ``[lo, hi]``
    that shows all of it with ``margin`` to spare (see the module docstring)."""
    c = 0.5 * (np.asarray(lo, dtype=float) + np.asarray(hi, dtype=float))
    f, r, u = _basis(direction)
    q = corners(lo, hi) - c
    x, y, z = q @ r, q @ u, q @ f
    t = math.tan(fov_rad / 2)
    d = float(np.max(np.maximum(np.abs(y) / t, np.abs(x) / (aspect * t)) - z))
    pos = c - margin * d * f
    return tuple(float(v) for v in pos), tuple(float(v) for v in c)


def project(points: np.ndarray, position: Sequence[float], look_at: Sequence[float],
            fov_rad: float, aspect: float) -> np.ndarray:
    """Normalised picture coordinates (-1..1 inside) of ``points`` for that camera."""
    pos = np.asarray(position, dtype=float)
    f, r, u = _basis(pos - np.asarray(look_at, dtype=float))
    q = np.asarray(points, dtype=float) - pos
    depth = q @ f
    t = math.tan(fov_rad / 2)
    return np.column_stack([(q @ r) / (depth * aspect * t), (q @ u) / (depth * t)])


def ankle_extent(shank_top_m: float, shank_radius_m: float, foot_x_m: tuple[float, float],
                 foot_z_m: tuple[float, float], half_width_m: float,
                 dorsi_max_rad: float, plantar_max_rad: float
                 ) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    """The box holding the shank (a cylinder on the ankle axis up to ``shank_top_m``) and
    the foot (the box ``foot_x_m`` x ``foot_z_m`` in its own frame, turning about y by
    ``-theta``) for every angle from ``-plantar_max_rad`` to ``dorsi_max_rad``."""
    th = np.linspace(-plantar_max_rad, dorsi_max_rad, 73)
    fx = np.array([foot_x_m[0], foot_x_m[1], foot_x_m[0], foot_x_m[1]])
    fz = np.array([foot_z_m[0], foot_z_m[0], foot_z_m[1], foot_z_m[1]])
    c, s = np.cos(-th)[:, None], np.sin(-th)[:, None]
    x = c * fx + s * fz                  # rotation about +y by -theta
    z = -s * fx + c * fz
    lo = (min(float(x.min()), -shank_radius_m), -half_width_m, min(float(z.min()), 0.0))
    hi = (max(float(x.max()), shank_radius_m), half_width_m, max(float(z.max()), shank_top_m))
    return lo, hi
