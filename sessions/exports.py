"""Exports: a session's samples as recording CSV (plus estimates), and a subject's progress.

Samples CSV columns, in this order: the recording contract ``t_s, theta_rad,
theta_dot_rad_s, tau_robot_nm, theta_ref_rad, tau_ext_nm, phase`` (phase = mode
name, empty outside phases), then ``tau_ankle_nm, tau_passive_nm, tau_active_nm,
tau_ankle_std_nm``, the intervals ``tau_ankle_lo_nm, tau_ankle_hi_nm, held,
tau_passive_lo_nm, tau_passive_hi_nm, tau_active_lo_nm, tau_active_hi_nm``, the proven
band ``tau_ankle_min_nm, tau_ankle_max_nm`` (while the joint is held, what the robot's data
prove; while it moves, the 95 % interval; empty for a session recorded before the band)
(:data:`sessions.chunks.ESTIMATE_CHANNELS`; ``held`` 1 where the joint may be held by
friction, 0 where it moves, a share in a decimated answer) and ``seq``. Numbers are
written with 6 decimals (trailing zeros dropped: 1 us, 1 urad, 1 uN m, finer than the
float32 the store keeps); an absent value is an empty field, which
:func:`sessions.recording_csv.read_recording` reads as NaN. The formatter is compiled
(numba, cached) so an hour at 2 kHz takes seconds; :func:`format_table` is also what
:func:`sessions.recording_csv.write_csv_atomic` writes recordings with (9 decimals there).
"""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Iterable, Iterator, Mapping
from typing import Any

import numba
import numpy as np

from estimation.dynamometry import EXPORT_FIELDS
from sessions import chunks
from sessions.csv_safe import neutralise

CSV_COLUMNS = ("t_s", "theta_rad", "theta_dot_rad_s", "tau_robot_nm", "theta_ref_rad",
               "tau_ext_nm", "phase") + chunks.ESTIMATE_CHANNELS + ("seq",)
DECIMALS = 6
_FILL_LIMIT = 1e11  # beyond this magnitude a value is written by the slow general path


def _fill_limit(decimals: int) -> float:
    """The largest magnitude the fixed-point path writes (``x * 10**decimals`` in int64)."""
    return min(_FILL_LIMIT, 1e18 / 10 ** decimals)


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
def _put_text(out, pos, text):
    for w in range(text.size):
        out[pos] = text[w]
        pos += 1
    return pos


@numba.njit(cache=True, nogil=True)
def _format_block(floats, labels, label_len, label_code, ints, kinds, src, decimals, limit,
                  nan_text, out):
    """Write CSV rows into ``out``; returns (bytes used, any value too large for this path).

    ``kinds[k]`` is 0 (float column ``floats[:, src[k]]``), 1 (label column: row ``i``
    holds ``labels[label_code[i, src[k]]]``) or 2 (int column ``ints[:, src[k]]``).
    Floats get ``decimals`` decimals, trailing zeros dropped; a non-finite float is an
    empty field, or with ``nan_text`` ``nan``, ``inf``, ``-inf``."""
    n = floats.shape[0]
    ncol = kinds.size
    scale = 10 ** decimals
    nan_b = np.array([110, 97, 110], dtype=np.uint8)
    inf_b = np.array([105, 110, 102], dtype=np.uint8)
    pos = 0
    big = False
    for i in range(n):
        for k in range(ncol):
            kind = kinds[k]
            if kind == 0:
                x = floats[i, src[k]]
                if math.isfinite(x):
                    a = abs(x)
                    if a >= limit:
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
                elif nan_text:
                    if math.isnan(x):
                        pos = _put_text(out, pos, nan_b)
                    else:
                        if x < 0:
                            out[pos] = 45
                            pos += 1
                        pos = _put_text(out, pos, inf_b)
            elif kind == 1:
                c = label_code[i, src[k]]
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


def factorize(values: np.ndarray) -> tuple[list[str], np.ndarray]:
    """(distinct texts, code of each value) of a text (or any) column."""
    uniq, code = np.unique(np.asarray(values).astype(str), return_inverse=True)
    return [str(u) for u in uniq], code.reshape(-1)


def format_table(columns: list[tuple[str, Any]], decimals: int = DECIMALS, *,
                 nan_text: bool = False) -> bytes:
    """CSV rows (no header) of equal-length columns, compiled: the one formatter of the
    samples export and of recording CSV files.

    Each column is ``("f", floats)``, ``("i", ints)`` or ``("l", (texts, codes))`` (codes
    index ``texts``). Floats get ``decimals`` decimals with trailing zeros dropped; one too
    large for fixed point (>= 1e11, or 1e18 / 10**decimals) is written ``%.10g``; a
    non-finite one is an empty field, or ``nan``/``inf``/``-inf`` with ``nan_text``.
    Commas and newlines in texts become ``_`` and a space."""
    if not columns:
        return b""
    n = len(columns[0][1][1]) if columns[0][0] == "l" else len(columns[0][1])
    if n == 0:
        return b""
    fcols = [np.asarray(v, dtype=np.float64) for kind, v in columns if kind == "f"]
    icols = [np.asarray(v, dtype=np.int64) for kind, v in columns if kind == "i"]
    lcols = [v for kind, v in columns if kind == "l"]
    floats = np.empty((n, max(len(fcols), 1)), dtype=np.float64)
    for j, c in enumerate(fcols):
        floats[:, j] = c
    ints = np.empty((n, max(len(icols), 1)), dtype=np.int64)
    for j, c in enumerate(icols):
        ints[:, j] = c
    enc: list[bytes] = []
    codes = np.zeros((n, max(len(lcols), 1)), dtype=np.int64)
    for j, (texts, code) in enumerate(lcols):
        codes[:, j] = np.asarray(code, dtype=np.int64) + len(enc)
        enc += [str(u).replace(",", "_").replace("\n", " ").encode() for u in texts]
    lw = max([len(e) for e in enc] + [1])
    labels = np.zeros((max(len(enc), 1), lw), dtype=np.uint8)
    for i, e in enumerate(enc):
        labels[i, :len(e)] = np.frombuffer(e, dtype=np.uint8)
    label_len = np.array([len(e) for e in enc] or [0], dtype=np.int64)
    kind_code = {"f": 0, "l": 1, "i": 2}
    kinds = np.array([kind_code[k] for k, _ in columns], dtype=np.int64)
    seen = {"f": 0, "l": 0, "i": 0}
    src = np.empty(len(columns), dtype=np.int64)
    for k, (kind, _) in enumerate(columns):
        src[k] = seen[kind]
        seen[kind] += 1
    out = np.empty(n * (len(columns) * (decimals + 16) + lw + 2), dtype=np.uint8)
    used, big = _format_block(floats, labels, label_len, codes, ints, kinds, src, decimals,
                              _fill_limit(decimals), nan_text, out)
    body = out[:used].tobytes()
    if big:
        body = _slow_fix(body, floats, kinds, src, ints, codes, enc, decimals, nan_text)
    return body


def format_rows(data: Mapping[str, np.ndarray], names: Iterable[str] = CSV_COLUMNS) -> bytes:
    """CSV rows (no header) of the columns ``names`` of ``data`` (6 decimals; ``phase`` a
    text, empty outside phases, ``seq`` an integer, an absent value an empty field)."""
    names = list(names)
    n = int(np.asarray(data["t_s"]).size)
    if n == 0:
        return b""
    cols: list[tuple[str, Any]] = []
    for c in names:
        if c == "phase":
            if "phase_code" in data:   # fast path: codes into phase_names, -1 for none
                uniq = [neutralise(str(u)) for u in data["phase_names"]] + [""]
                code = np.where(data["phase_code"] < 0, len(uniq) - 1, data["phase_code"])
            else:
                uniq, code = factorize(data.get("phase", np.full(n, "", dtype=object)))
                uniq = [neutralise(str(u)) for u in uniq]
            cols.append(("l", (uniq, code)))
        elif c == "seq":
            cols.append(("i", data["seq"]))
        else:
            cols.append(("f", data[c]))
    return format_table(cols, DECIMALS)


def _slow_fix(text: bytes, floats, kinds, src, ints, codes, enc, decimals: int,
              nan_text: bool) -> bytes:
    """Rewrite the rare rows holding a value too large for the fast path (``%.10g``)."""
    limit = _fill_limit(decimals)
    fl = floats[:, [src[k] for k in range(kinds.size) if kinds[k] == 0]]
    big = (np.isfinite(fl) & (np.abs(fl) >= limit)).any(axis=1)
    lines = text.split(b"\n")
    for i in np.flatnonzero(big):
        cells = []
        for k in range(kinds.size):
            if kinds[k] == 1:
                cells.append(enc[codes[i, src[k]]].decode())
            elif kinds[k] == 2:
                cells.append(str(int(ints[i, src[k]])))
            else:
                x = float(floats[i, src[k]])
                cells.append(f"{x:.10g}" if math.isfinite(x) or nan_text else "")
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
                    "observable_share", "coverage_95", "mean_width_95_nm",
                    "mean_width_proven_nm", "coverage_proven", "profile_version",
                    "stiffness_nm_per_rad", *EXPORT_FIELDS)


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
            "peak_passive_nm", "mean_passive_nm", "rom_rad", "observable_share", "coverage_95",
            "mean_width_95_nm", "mean_width_proven_nm", "coverage_proven")
    out = {k: m.get(k) for k in keys}
    dyn = m.get("dynamometry") or {}       # estimation.dynamometry, stored per phase
    out.update({k: dyn.get(k) for k in EXPORT_FIELDS})
    out["t_start_s"] = m.get("t_start_s", phase["t_start_s"] if phase else None)
    out["t_end_s"] = m.get("t_end_s", phase["t_end_s"] if phase else None)
    return out


def progress_csv(rows: list[dict[str, Any]]) -> str:
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=PROGRESS_COLUMNS, lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow({k: ("" if r.get(k) is None else neutralise(r.get(k)))
                    for k in PROGRESS_COLUMNS})
    return buf.getvalue()


AUDIT_COLUMNS = ("id", "at", "user_id", "username", "action", "target", "detail")


def audit_csv(rows: Iterable[Mapping[str, Any]]) -> str:
    """Audit entries as CSV: ``at`` in ISO 8601 (UTC), ``detail`` as compact JSON."""
    import json
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(AUDIT_COLUMNS)
    for r in rows:
        w.writerow([r["id"], r["at"].isoformat(), "" if r["user_id"] is None else r["user_id"],
                    r["username"], r["action"], r["target"],
                    json.dumps(r["detail"], separators=(",", ":"), sort_keys=True)])
    return buf.getvalue()
