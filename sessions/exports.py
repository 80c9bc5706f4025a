"""Exports: a session's samples as recording CSV (plus estimates), and a subject's progress.

Samples CSV columns, in this order: the recording contract ``t_s, theta_rad,
theta_dot_rad_s, tau_robot_nm, theta_ref_rad, tau_ext_nm, phase`` (phase = mode
name, empty outside phases), then ``tau_ankle_nm, tau_passive_nm, tau_active_nm,
tau_ankle_std_nm`` and ``seq``. Numbers are written with 6 decimals (trailing zeros
dropped: 1 us, 1 urad, 1 uN m, finer than the float32 the store keeps); an absent
value is an empty field, which :func:`sessions.recording_csv.read_recording` reads as
NaN. The formatter is compiled (numba, cached) so an hour at 2 kHz takes seconds.
"""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Iterable, Iterator, Mapping
from typing import Any

import numba
import numpy as np

from sessions import chunks

CSV_COLUMNS = ("t_s", "theta_rad", "theta_dot_rad_s", "tau_robot_nm", "theta_ref_rad",
               "tau_ext_nm", "phase") + chunks.ESTIMATE_CHANNELS + ("seq",)
DECIMALS = 6
_FILL_LIMIT = 1e11  # beyond this magnitude a value is written by the slow general path


@numba.njit(cache=True, nogil=True)
def _put_uint(out, pos, x):
    """Write the decimal digits of non-negative int ``x`` at ``out[pos]``; new position."""
    if x == 0:
        out[pos] = 48
        return pos + 1
    start = pos
    while x > 0:
        out[pos] = 48 + x % 10
        x //= 10
        pos += 1
    i, j = start, pos - 1
    while i < j:
        out[i], out[j] = out[j], out[i]
        i += 1
        j -= 1
    return pos


@numba.njit(cache=True, nogil=True)
def _format_block(floats, labels, label_len, label_code, ints, kinds, src, decimals, out):
    """Write CSV rows into ``out``; returns (bytes used, any value too large for this path).

    ``kinds[k]`` is 0 (float column ``floats[:, src[k]]``), 1 (the label column) or 2
    (int column ``ints[:, src[k]]``)."""
    n = floats.shape[0]
    ncol = kinds.size
    scale = 10 ** decimals
    pos = 0
    big = False
    for i in range(n):
        for k in range(ncol):
            kind = kinds[k]
            if kind == 0:
                x = floats[i, src[k]]
                if math.isfinite(x):
                    a = abs(x)
                    if a >= 1e11:
                        big = True
                    else:
                        scaled = np.int64(math.floor(a * scale + 0.5))
                        if x < 0 and scaled > 0:
                            out[pos] = 45
                            pos += 1
                        ip = scaled // scale
                        fp = scaled - ip * scale
                        pos = _put_uint(out, pos, ip)
                        if fp > 0:
                            out[pos] = 46
                            pos += 1
                            width = decimals
                            while fp % 10 == 0:
                                fp //= 10
                                width -= 1
                            end = pos + width
                            for w in range(width):
                                out[end - 1 - w] = 48 + fp % 10
                                fp //= 10
                            pos = end
            elif kind == 1:
                c = label_code[i]
                for w in range(label_len[c]):
                    out[pos] = labels[c, w]
                    pos += 1
            else:
                x = ints[i, src[k]]
                if x < 0:
                    out[pos] = 45
                    pos += 1
                    x = -x
                pos = _put_uint(out, pos, x)
            out[pos] = 44 if k < ncol - 1 else 10
            pos += 1
    return pos, big


def format_rows(data: Mapping[str, np.ndarray], names: Iterable[str] = CSV_COLUMNS) -> bytes:
    """CSV rows (no header) of the columns ``names`` of ``data``."""
    names = list(names)
    n = int(np.asarray(data["t_s"]).size)
    if n == 0:
        return b""
    float_names = [c for c in names if c not in ("phase", "seq")]
    floats = np.empty((n, max(len(float_names), 1)), dtype=np.float64)
    for j, c in enumerate(float_names):
        floats[:, j] = data[c]
    ints = np.asarray(data["seq"], dtype=np.int64).reshape(n, 1) if "seq" in names else \
        np.zeros((n, 1), dtype=np.int64)
    if "phase_code" in data:   # fast path: codes into phase_names, -1 for none
        uniq = list(data["phase_names"]) + [""]
        code = np.where(data["phase_code"] < 0, len(uniq) - 1, data["phase_code"])
    else:
        phase = np.asarray(data.get("phase", np.full(n, "", dtype=object))).astype(str)
        uniq, code = np.unique(phase, return_inverse=True)
    enc = [str(u).replace(",", "_").replace("\n", " ").encode() for u in uniq]
    lw = max([len(e) for e in enc] + [1])
    labels = np.zeros((len(enc), lw), dtype=np.uint8)
    for i, e in enumerate(enc):
        labels[i, :len(e)] = np.frombuffer(e, dtype=np.uint8)
    label_len = np.array([len(e) for e in enc], dtype=np.int64)
    kinds = np.array([1 if c == "phase" else 2 if c == "seq" else 0 for c in names],
                     dtype=np.int64)
    src = np.array([float_names.index(c) if c in float_names else 0 for c in names],
                   dtype=np.int64)
    out = np.empty(n * (len(names) * 22 + lw + 2), dtype=np.uint8)
    used, big = _format_block(floats, labels, label_len, code.astype(np.int64).reshape(-1),
                              ints, kinds, src, DECIMALS, out)
    body = out[:used].tobytes()
    return _slow_fix(body, data, names) if big else body


def _slow_fix(text: bytes, data: Mapping[str, np.ndarray], names: list[str]) -> bytes:
    """Rewrite the rare rows holding a value too large for the fast path (``%.10g``)."""
    big = np.zeros(np.asarray(data["t_s"]).size, dtype=bool)
    for name in names:
        if name not in ("phase", "seq"):
            col = np.asarray(data[name], dtype=float)
            big |= np.isfinite(col) & (np.abs(col) >= _FILL_LIMIT)
    lines = text.split(b"\n")
    for i in np.flatnonzero(big):
        cells = []
        for name in names:
            x = data[name][i] if name in data else ""
            if name == "phase":
                cells.append(str(x))
            elif name == "seq":
                cells.append(str(int(x)))
            else:
                cells.append("" if not math.isfinite(float(x)) else f"{float(x):.10g}")
        lines[i] = ",".join(cells).encode()
    return b"\n".join(lines)


def iter_csv(batches: Iterable[Mapping[str, np.ndarray]],
             names: Iterable[str] = CSV_COLUMNS) -> Iterator[bytes]:
    """Header, then the rows of each batch (for a streaming response or a file)."""
    names = list(names)
    yield (",".join(names) + "\n").encode()
    for batch in batches:
        out = format_rows(batch, names)
        if out:
            yield out


# -- progress -------------------------------------------------------------------------------

PROGRESS_COLUMNS = ("session_id", "date", "started_at", "robot_id", "estimator", "status",
                    "phase_index", "mode", "k_v_nm_per_rad", "b_v_nm_s_per_rad", "t_start_s",
                    "t_end_s", "n_samples", "rmse_nm", "e_percent", "lag_s", "peak_active_nm",
                    "mean_active_nm", "peak_passive_nm", "mean_passive_nm", "rom_rad",
                    "profile_version", "stiffness_nm_per_rad")


def progress_rows(sessions: Iterable[Mapping[str, Any]]) -> list[dict[str, Any]]:
    """One row per session and phase (and one ``all`` row per completed session)."""
    rows = []
    for sess in sessions:
        profile = sess.get("profile") or {}
        base = {"session_id": sess["id"], "date": sess["started_at"].date().isoformat(),
                "started_at": sess["started_at"].isoformat(), "robot_id": sess["robot_id"],
                "estimator": sess["estimator"], "status": sess["status"],
                "profile_version": sess.get("profile_version"),
                "stiffness_nm_per_rad": profile.get("stiffness_nm_per_rad")}
        metrics = {m["phase_id"]: m for m in sess["metrics"]}
        for p in sess["phases"]:
            m = metrics.get(p["id"], {})
            rows.append({**base, "phase_index": p["index"], "mode": p["mode"],
                         "k_v_nm_per_rad": p["k_v"], "b_v_nm_s_per_rad": p["b_v"],
                         **_metric_cells(m, p)})
        if None in metrics:
            rows.append({**base, "phase_index": None, "mode": "all", "k_v_nm_per_rad": None,
                         "b_v_nm_s_per_rad": None, **_metric_cells(metrics[None], None)})
    return rows


def _metric_cells(m: Mapping[str, Any], phase: Mapping[str, Any] | None) -> dict[str, Any]:
    keys = ("n_samples", "rmse_nm", "e_percent", "lag_s", "peak_active_nm", "mean_active_nm",
            "peak_passive_nm", "mean_passive_nm", "rom_rad")
    out = {k: m.get(k) for k in keys}
    out["t_start_s"] = m.get("t_start_s", phase["t_start_s"] if phase else None)
    out["t_end_s"] = m.get("t_end_s", phase["t_end_s"] if phase else None)
    return out


def progress_csv(rows: list[dict[str, Any]]) -> str:
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=PROGRESS_COLUMNS, lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow({k: ("" if r.get(k) is None else r.get(k)) for k in PROGRESS_COLUMNS})
    return buf.getvalue()
