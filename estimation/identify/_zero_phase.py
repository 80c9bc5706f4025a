"""Zero-phase low-pass as a finite symmetric kernel (the friction-aware fits' filter).

The kernel is the impulse response of a 2nd-order Butterworth run forward and back
(``filtfilt``, 4th-order magnitude, no phase), cut at ``SPAN_S`` either side, where it has
decayed below 1e-4 of its peak for cut-offs of 50 Hz and up. As a kernel it filters a
whole recording and a short online window alike, with the same numbers away from the ends.
"""

from __future__ import annotations

import functools

import numpy as np
from scipy import signal

SPAN_S = 0.03


@functools.lru_cache(maxsize=16)
def kernel(cutoff_hz: float, fs_hz: float) -> np.ndarray:
    """The filtfilt impulse response, ``2 round(SPAN_S fs) + 1`` taps, unit DC gain."""
    half = int(round(SPAN_S * fs_hz))
    sos = signal.butter(2, min(cutoff_hz, 0.45 * fs_hz), fs=fs_hz, output="sos")
    impulse = np.zeros(8 * half + 1)
    impulse[4 * half] = 1.0
    h = signal.sosfiltfilt(sos, impulse)[3 * half:5 * half + 1]
    return h / h.sum()


def lowpass(x: np.ndarray, cutoff_hz: float, fs_hz: float) -> np.ndarray:
    """``x`` (1-D, or 2-D with time last) through the kernel; ends zero-padded."""
    k = kernel(float(cutoff_hz), float(fs_hz))
    x = np.asarray(x, dtype=float)
    if x.ndim == 1:
        return np.convolve(x, k, mode="same") if x.size >= k.size else \
            signal.oaconvolve(x, k, mode="same")
    return signal.oaconvolve(x, k[None, :], mode="same", axes=-1)
