"""The mock-up's load cell (thesis eq. 4.1-4.2): one home for its equations and constants.

The load cell measures the force at a lever arm ``d`` from the ankle axis; its amplifier
gives a voltage ``V`` linear in that force::

    F_N     = gain_n_per_v * V + offset_n        (4.2)
    tau_ext = F_N * d                            (4.1)

with the thesis's calibration ``gain = 48.577 N/V``, ``offset = -97.487 N`` and
``d = 0.15 m``, so ``tau_ext = (48.577 V - 97.487) * 0.15`` N m. The simulator uses the
inverse to write the voltage a recording would hold; the live wire (kind-4 frames) and
the recordings' ``load_cell_v`` column use the forward form.
"""

from __future__ import annotations

import numpy as np

#: Calibration of eq. 4.2 and the lever arm of eq. 4.1 (thesis, sec. 4.1).
GAIN_N_PER_V = 48.577
OFFSET_N = -97.487
LEVER_ARM_M = 0.15


def load_cell_force_n(volts_v, gain_n_per_v: float = GAIN_N_PER_V,
                      offset_n: float = OFFSET_N):
    """Eq. 4.2: the force on the load cell, in N, from its voltage."""
    return gain_n_per_v * np.asarray(volts_v) + offset_n


def load_cell_torque_nm(volts_v, gain_n_per_v: float = GAIN_N_PER_V,
                        offset_n: float = OFFSET_N, lever_arm_m: float = LEVER_ARM_M):
    """Eq. 4.2 then 4.1: the external ankle torque, in N m, from the voltage."""
    return load_cell_force_n(volts_v, gain_n_per_v, offset_n) * lever_arm_m


def load_cell_volts(tau_ext_nm, gain_n_per_v: float = GAIN_N_PER_V,
                    offset_n: float = OFFSET_N, lever_arm_m: float = LEVER_ARM_M):
    """Eq. 4.1-4.2 inverted: the voltage that reads ``tau_ext_nm``."""
    return (tau_ext_nm / lever_arm_m - offset_n) / gain_n_per_v
