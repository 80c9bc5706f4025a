"""Talus wire protocol v1: the binary frames on Zenoh and the JSON messages beside them.

Long because it is the whole byte-level contract in one place: every frame kind's layout,
its encoder and its decoder, and the JSON messages, checked against each other by the
tests; split, a reader of one kind would lose the header and the other kinds it shares
fields and checks with.

Every binary frame is little-endian: a 16-byte header, then ``count`` fixed-size records::

    offset  size  field
    0       1     version    u8   = 1
    1       1     kind       u8   1 samples | 2 estimates | 3 raw actuator | 4 load-cell volts
                                  | 5 estimates with intervals | 6 the same with the proven band
    2       2     count      u16  1..1000 records
    4       4     flags      u32  = 0 (reserved)
    8       8     first_seq  u64  sequence number of the first record; record i has first_seq + i
    16      ...   count records of f64, layout by kind (below)

Record layouts (all ``<f8``; NaN where a channel is absent):

- kind 1, samples (48 bytes): ``t_s, theta_rad, theta_dot_rad_s, tau_robot_nm, theta_ref_rad,
  tau_ext_nm``; the first four are required (finite).
- kind 2, estimates (40 bytes): ``t_s, tau_ankle_nm, tau_passive_nm, tau_active_nm,
  tau_ankle_std_nm`` (std NaN for estimators without a covariance); ``first_seq`` is the seq of
  the samples the estimates belong to.
- kind 5, estimates with intervals (96 bytes), on their own key
  ``talus/robots/{id}/estimates2``: kind 2's five fields (``tau_ankle_nm`` the point of
  the interval: kept inside the friction band at rest), then ``tau_ankle_lo_nm,
  tau_ankle_hi_nm`` (the 95 % interval), ``tau_passive_lo_nm, tau_passive_hi_nm,
  tau_active_lo_nm, tau_active_hi_nm`` (the split's bands) and ``flags`` (``u64``, bit 0
  :data:`FLAG_HELD`: the joint may be held by friction). Kind 2 stays as it was on
  ``talus/robots/{id}/estimates``; the worker publishes both.
- kind 6, estimates with intervals and the proven band (112 bytes), on the same key
  ``talus/robots/{id}/estimates2``: kind 5's eleven float fields, then ``tau_ankle_min_nm,
  tau_ankle_max_nm``, then kind 5's ``flags``. Two levels of honesty about the ankle
  torque: the 95 % interval says where it lies with 95 % confidence; the *proven band* says
  what the robot's data prove. While static friction holds the joint the torque can be
  anything the friction can balance, so the data prove only a band (the friction band
  widened by what the profile does not know), usually wider than the interval; while the
  joint moves the two are the same. Always ``min <= lo <= point <= hi <= max`` (NaN where
  the worker has no band). The worker publishes kind 6 where it published kind 5; every
  reader still reads kind 5 (an older worker's frames), as kind 6 without a band
  (:func:`decode_interval_estimates`: ``tau_ankle_min_nm``, ``tau_ankle_max_nm`` NaN).
- kind 3, raw actuator (72 bytes): ``t_s, x_left_m, x_right_m, v_left_m_s, v_right_m_s,
  f_left_n, f_right_n, theta_ref_rad, tau_ext_nm``; converted to kind 1 with a
  :class:`RobotGeometry` by eq. 3.1-3.2::

      tau_robot = (F_R + F_L) * x_length                       (3.1)
      theta     = theta_offset + atan((X_R + X_L) / x_length)  (3.2)
      theta_dot = ((V_R + V_L) / x_length) / (1 + ((X_R + X_L) / x_length)^2)   (d/dt of 3.2)

- kind 4, load-cell volts (48 bytes): kind 1's layout with the last field the load-cell
  voltage ``load_cell_v``, converted by eq. 4.1-4.2::

      F_s = 48.577 * V - 97.487      (4.2)
      tau_ext = F_s * 0.15           (4.1)

A frame that cannot be used raises :class:`FrameError` whose ``reason`` is one of
:data:`REASONS` (the worker counts rejections per reason). Decoding never loops over records
in Python: the payload is viewed as a numpy structured array.

Alerts and status travel as UTF-8 JSON (see ``docs/protocol.md``): :func:`alert_message`,
:func:`status_message`.
"""

from __future__ import annotations

import json
import math
import struct
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from estimation import loadcell
from sessions.ids import ROBOT_ID_PATTERN, ROBOT_ID_RE

VERSION = 1
KIND_SAMPLES = 1
KIND_ESTIMATES = 2
KIND_RAW_ACTUATOR = 3
KIND_LOAD_CELL_VOLTS = 4
KIND_ESTIMATES_V2 = 5
KIND_ESTIMATES_V3 = 6
#: The estimate frames with intervals (kinds 5 and 6), both read on ``estimates2``.
INTERVAL_KINDS = (KIND_ESTIMATES_V2, KIND_ESTIMATES_V3)
#: Bit 0 of a kind-5 or kind-6 record's ``flags``: the joint may be held by friction (the
#: ankle torque is then only known within the interval). The other bits are 0; receivers
#: ignore them.
FLAG_HELD = 1
MAX_COUNT = 1000

HEADER_DTYPE = np.dtype([("version", "u1"), ("kind", "u1"), ("count", "<u2"),
                         ("flags", "<u4"), ("first_seq", "<u8")])
HEADER_SIZE = HEADER_DTYPE.itemsize  # 16
_HEADER = struct.Struct("<BBHIQ")

SAMPLE_FIELDS = ("t_s", "theta_rad", "theta_dot_rad_s", "tau_robot_nm", "theta_ref_rad",
                 "tau_ext_nm")
#: Fields of a sample that must be finite.
REQUIRED_SAMPLE_FIELDS = SAMPLE_FIELDS[:4]
ESTIMATE_FIELDS = ("t_s", "tau_ankle_nm", "tau_passive_nm", "tau_active_nm", "tau_ankle_std_nm")
RAW_ACTUATOR_FIELDS = ("t_s", "x_left_m", "x_right_m", "v_left_m_s", "v_right_m_s",
                       "f_left_n", "f_right_n", "theta_ref_rad", "tau_ext_nm")
LOAD_CELL_FIELDS = SAMPLE_FIELDS[:5] + ("load_cell_v",)
#: Kind 5's float fields: kind 2's, then the intervals (the record ends with ``u8 flags``).
ESTIMATE_V2_FIELDS = ESTIMATE_FIELDS + ("tau_ankle_lo_nm", "tau_ankle_hi_nm",
                                        "tau_passive_lo_nm", "tau_passive_hi_nm",
                                        "tau_active_lo_nm", "tau_active_hi_nm")
#: The proven band of the ankle torque (module docstring, kind 6).
BAND_FIELDS = ("tau_ankle_min_nm", "tau_ankle_max_nm")
#: Kind 6's float fields: kind 5's, then the proven band (the record ends with ``u8 flags``
#: as kind 5's, whose float fields keep their offsets).
ESTIMATE_V3_FIELDS = ESTIMATE_V2_FIELDS + BAND_FIELDS


def _record_dtype(fields: tuple[str, ...]) -> np.dtype:
    return np.dtype([(name, "<f8") for name in fields])


SAMPLE_DTYPE = _record_dtype(SAMPLE_FIELDS)            # 48 bytes
ESTIMATE_DTYPE = _record_dtype(ESTIMATE_FIELDS)        # 40 bytes
RAW_ACTUATOR_DTYPE = _record_dtype(RAW_ACTUATOR_FIELDS)  # 72 bytes
LOAD_CELL_DTYPE = _record_dtype(LOAD_CELL_FIELDS)      # 48 bytes
ESTIMATE_V2_DTYPE = np.dtype([(name, "<f8") for name in ESTIMATE_V2_FIELDS]
                             + [("flags", "<u8")])    # 96 bytes
ESTIMATE_V3_DTYPE = np.dtype([(name, "<f8") for name in ESTIMATE_V3_FIELDS]
                             + [("flags", "<u8")])    # 112 bytes

RECORD_DTYPES = {
    KIND_SAMPLES: SAMPLE_DTYPE,
    KIND_ESTIMATES: ESTIMATE_DTYPE,
    KIND_RAW_ACTUATOR: RAW_ACTUATOR_DTYPE,
    KIND_LOAD_CELL_VOLTS: LOAD_CELL_DTYPE,
    KIND_ESTIMATES_V2: ESTIMATE_V2_DTYPE,
    KIND_ESTIMATES_V3: ESTIMATE_V3_DTYPE,
}
_REQUIRED = {
    KIND_SAMPLES: 4,            # t_s, theta, theta_dot, tau_robot
    KIND_ESTIMATES: 1,          # t_s
    KIND_RAW_ACTUATOR: 7,       # t_s, X_L, X_R, V_L, V_R, F_L, F_R
    KIND_LOAD_CELL_VOLTS: 4,
    KIND_ESTIMATES_V2: 1,       # t_s
    KIND_ESTIMATES_V3: 1,       # t_s
}

#: Rejection reasons (``FrameError.reason``), stable strings used as counter names.
REASONS = ("short", "version", "kind", "count", "length", "flags", "seq", "non_finite",
           "geometry", "robot_id")

# Zenoh keys (docs/protocol.md).
SAMPLES_KEY = "talus/robots/{robot_id}/samples"
ESTIMATES_KEY = "talus/robots/{robot_id}/estimates"
ESTIMATES2_KEY = "talus/robots/{robot_id}/estimates2"
ALIVE_KEY = "talus/robots/{robot_id}/alive"
STATUS_KEY = "talus/robots/{robot_id}/status"
ALERTS_KEY = "talus/robots/{robot_id}/alerts"
WORKER_STATUS_KEY = "talus/workers/{worker_id}/status"
ALL_SAMPLES = "talus/robots/*/samples"
ALL_ALIVE = "talus/robots/*/alive"

# Load cell, eq. 4.1-4.2 (the thesis's calibration; estimation.loadcell).
LOAD_CELL_GAIN_N_PER_V = loadcell.GAIN_N_PER_V
LOAD_CELL_OFFSET_N = loadcell.OFFSET_N
LOAD_CELL_LEVER_ARM_M = loadcell.LEVER_ARM_M


class FrameError(ValueError):
    """A frame that cannot be used; ``reason`` is one of :data:`REASONS`."""

    def __init__(self, reason: str, message: str):
        super().__init__(f"{reason}: {message}")
        self.reason = reason


def check_robot_id(robot_id: str) -> str:
    """Return ``robot_id`` if it matches :data:`ROBOT_ID_PATTERN`, else raise FrameError."""
    if not isinstance(robot_id, str) or not ROBOT_ID_RE.fullmatch(robot_id):
        raise FrameError("robot_id", f"robot id {robot_id!r} does not match {ROBOT_ID_PATTERN}")
    return robot_id


def robot_id_from_key(key: str) -> str:
    """``talus/robots/{id}/...`` -> ``id``, checked."""
    parts = str(key).split("/")
    if len(parts) != 4 or parts[0] != "talus" or parts[1] != "robots":
        raise FrameError("robot_id", f"key {key!r} is not talus/robots/<id>/<topic>")
    return check_robot_id(parts[2])


def key(template: str, robot_id: str) -> str:
    return template.format(robot_id=check_robot_id(robot_id))


# --- header -------------------------------------------------------------------------------

@dataclass(frozen=True)
class Header:
    version: int
    kind: int
    count: int
    flags: int
    first_seq: int


def encode_header(kind: int, count: int, first_seq: int) -> bytes:
    return _HEADER.pack(VERSION, kind, count, 0, first_seq)


def decode_header(payload: bytes | bytearray | memoryview, *,
                  kinds: tuple[int, ...] | None = None) -> Header:
    """Check the header and the total length; raise FrameError on any mismatch."""
    size = len(payload)
    if size < HEADER_SIZE:
        raise FrameError("short", f"{size} bytes is shorter than the {HEADER_SIZE}-byte header")
    version, kind, count, flags, first_seq = _HEADER.unpack_from(payload)
    if version != VERSION:
        raise FrameError("version", f"version {version} is not {VERSION}")
    if kind not in RECORD_DTYPES or (kinds is not None and kind not in kinds):
        raise FrameError("kind", f"kind {kind} is not accepted here")
    if not 1 <= count <= MAX_COUNT:
        raise FrameError("count", f"count {count} is outside 1..{MAX_COUNT}")
    expected = HEADER_SIZE + count * RECORD_DTYPES[kind].itemsize
    if size != expected:
        raise FrameError("length", f"{size} bytes for {count} records of kind {kind}, "
                                   f"expected {expected}")
    if flags != 0:
        raise FrameError("flags", f"flags {flags:#x} must be 0")
    if first_seq + count - 1 >= 2**64:
        raise FrameError("seq", f"first_seq {first_seq} + count {count} overflows u64")
    return Header(version, kind, count, flags, first_seq)


def _records(payload, header: Header) -> np.ndarray:
    dtype = RECORD_DTYPES[header.kind]
    records = np.frombuffer(payload, dtype, count=header.count, offset=HEADER_SIZE)
    # every field is 8 bytes wide, so the records are a (count, fields) matrix of f8
    matrix = records.view("<f8").reshape(header.count, len(dtype.names))
    required = matrix[:, :_REQUIRED[header.kind]]
    # Fast path: a finite sum means every value is finite (one reduction, no temporaries).
    if not math.isfinite(required.sum()) and not np.isfinite(required).all():
        bad = np.argwhere(~np.isfinite(required))[0]
        raise FrameError("non_finite", f"record {int(bad[0])} field "
                                       f"{dtype.names[int(bad[1])]!r} is not finite")
    return records


# --- robot geometry (kind 3) --------------------------------------------------------------

@dataclass(frozen=True)
class RobotGeometry:
    """The Anklebot's sagittal geometry for eq. 3.1-3.2, and the load cell of eq. 4.1-4.2.

    JSON: ``{"x_length_m": 0.1, "theta_offset_rad": 0.0, "load_cell": {"gain_n_per_v":
    48.577, "offset_n": -97.487, "lever_arm_m": 0.15}}`` (``load_cell`` and
    ``theta_offset_rad`` optional).
    """

    x_length_m: float
    theta_offset_rad: float = 0.0
    load_cell_gain_n_per_v: float = LOAD_CELL_GAIN_N_PER_V
    load_cell_offset_n: float = LOAD_CELL_OFFSET_N
    load_cell_lever_arm_m: float = LOAD_CELL_LEVER_ARM_M

    @classmethod
    def from_dict(cls, obj: Any) -> RobotGeometry:
        if not isinstance(obj, Mapping):
            raise ValueError(f"robot geometry must be a JSON object, got {type(obj).__name__}")

        def number(src: Mapping, name: str, path: str, default: float | None,
                   positive: bool = False) -> float:
            if name not in src:
                if default is None:
                    raise ValueError(f"robot geometry field {path!r} is missing")
                return default
            value = src[name]
            if isinstance(value, bool) or not isinstance(value, (int, float)) \
                    or not math.isfinite(value):
                raise ValueError(f"robot geometry field {path!r} must be a finite number, "
                                 f"got {value!r}")
            if positive and value <= 0:
                raise ValueError(f"robot geometry field {path!r} must be > 0, got {value!r}")
            return float(value)

        cell = obj.get("load_cell", {})
        if not isinstance(cell, Mapping):
            raise ValueError(f"robot geometry field 'load_cell' must be an object, got {cell!r}")
        return cls(
            x_length_m=number(obj, "x_length_m", "x_length_m", None, positive=True),
            theta_offset_rad=number(obj, "theta_offset_rad", "theta_offset_rad", 0.0),
            load_cell_gain_n_per_v=number(cell, "gain_n_per_v", "load_cell.gain_n_per_v",
                                          LOAD_CELL_GAIN_N_PER_V),
            load_cell_offset_n=number(cell, "offset_n", "load_cell.offset_n",
                                      LOAD_CELL_OFFSET_N),
            load_cell_lever_arm_m=number(cell, "lever_arm_m", "load_cell.lever_arm_m",
                                         LOAD_CELL_LEVER_ARM_M, positive=True),
        )

    @classmethod
    def from_json(cls, text: str) -> RobotGeometry:
        return cls.from_dict(json.loads(text))


def actuator_to_samples(raw: np.ndarray, geometry: RobotGeometry) -> np.ndarray:
    """Eq. 3.1-3.2 (and their time derivative) over a kind-3 record array -> kind-1 records."""
    out = np.empty(len(raw), SAMPLE_DTYPE)
    x_len = geometry.x_length_m
    u = (raw["x_right_m"] + raw["x_left_m"]) / x_len
    out["t_s"] = raw["t_s"]
    out["theta_rad"] = geometry.theta_offset_rad + np.arctan(u)                 # (3.2)
    out["theta_dot_rad_s"] = (raw["v_right_m_s"] + raw["v_left_m_s"]) / x_len / (1.0 + u * u)
    out["tau_robot_nm"] = (raw["f_right_n"] + raw["f_left_n"]) * x_len          # (3.1)
    out["theta_ref_rad"] = raw["theta_ref_rad"]
    out["tau_ext_nm"] = raw["tau_ext_nm"]
    return out


def load_cell_torque_nm(volts, geometry: RobotGeometry | None = None):
    """Eq. 4.2 then 4.1: ``tau_ext = (48.577 V - 97.487) * 0.15``."""
    g = geometry or _DEFAULT_CELL
    return loadcell.load_cell_torque_nm(volts, g.load_cell_gain_n_per_v, g.load_cell_offset_n,
                                        g.load_cell_lever_arm_m)


_DEFAULT_CELL = RobotGeometry(x_length_m=1.0)


def load_cell_to_samples(raw: np.ndarray, geometry: RobotGeometry | None = None) -> np.ndarray:
    """A kind-4 record array -> kind-1 records (the volts become ``tau_ext_nm``)."""
    out = np.empty(len(raw), SAMPLE_DTYPE)
    for name in SAMPLE_FIELDS[:5]:
        out[name] = raw[name]
    out["tau_ext_nm"] = load_cell_torque_nm(raw["load_cell_v"], geometry)
    return out


# --- samples ------------------------------------------------------------------------------

class _Frame:
    """What every decoded frame (``first_seq`` and its ``records``) tells."""

    first_seq: int
    records: np.ndarray

    @property
    def count(self) -> int:
        return len(self.records)

    @property
    def end_seq(self) -> int:
        """One past the last record's seq."""
        return self.first_seq + len(self.records)


@dataclass(frozen=True)
class SampleFrame(_Frame):
    """A decoded sample frame: ``records`` is a SAMPLE_DTYPE array (read-only when viewed)."""

    first_seq: int
    records: np.ndarray
    kind: int = KIND_SAMPLES


def decode_samples(payload, geometry: RobotGeometry | None = None) -> SampleFrame:
    """Decode a kind 1 (or 3, 4: converted to kind 1's records) frame; raise FrameError.

    For kind 1 the records are a zero-copy view of ``payload``.
    """
    header = decode_header(payload, kinds=(KIND_SAMPLES, KIND_RAW_ACTUATOR,
                                           KIND_LOAD_CELL_VOLTS))
    if header.kind == KIND_RAW_ACTUATOR and geometry is None:
        raise FrameError("geometry", "a raw-actuator frame needs a robot geometry profile")
    records = _records(payload, header)
    if header.kind == KIND_RAW_ACTUATOR:
        records = actuator_to_samples(records, geometry)
    elif header.kind == KIND_LOAD_CELL_VOLTS:
        records = load_cell_to_samples(records, geometry)
    return SampleFrame(header.first_seq, records, header.kind)


def sample_records(count: int) -> np.ndarray:
    """An empty SAMPLE_DTYPE array of ``count`` records, every channel NaN."""
    out = np.empty(count, SAMPLE_DTYPE)
    out.view("<f8")[:] = np.nan
    return out


def encode_records(kind: int, first_seq: int, records: np.ndarray) -> bytes:
    """Header + records of ``kind`` (a structured array of that kind's dtype)."""
    dtype = RECORD_DTYPES[kind]
    records = np.asarray(records)
    if records.dtype != dtype:
        raise ValueError(f"records have dtype {records.dtype}, kind {kind} needs {dtype}")
    if not 1 <= len(records) <= MAX_COUNT:
        raise ValueError(f"{len(records)} records: a frame holds 1..{MAX_COUNT}")
    if first_seq < 0 or first_seq + len(records) - 1 >= 2**64:
        raise ValueError(f"first_seq {first_seq} out of u64 range")
    return encode_header(kind, len(records), first_seq) + records.tobytes()


def encode_samples(first_seq: int, t_s, theta_rad, theta_dot_rad_s, tau_robot_nm,
                   theta_ref_rad=np.nan, tau_ext_nm=np.nan) -> bytes:
    """A kind-1 frame from column arrays (scalars broadcast; NaN for an absent channel)."""
    t_s = np.atleast_1d(np.asarray(t_s, dtype=float))
    records = np.empty(len(t_s), SAMPLE_DTYPE)
    for name, column in zip(SAMPLE_FIELDS, (t_s, theta_rad, theta_dot_rad_s, tau_robot_nm,
                                            theta_ref_rad, tau_ext_nm), strict=True):
        records[name] = column
    return encode_records(KIND_SAMPLES, first_seq, records)


# --- estimates ----------------------------------------------------------------------------

@dataclass(frozen=True)
class EstimateFrame(_Frame):
    first_seq: int
    records: np.ndarray  # ESTIMATE_DTYPE


def encode_estimates(first_seq: int, t_s, tau_ankle_nm, tau_passive_nm, tau_active_nm,
                     tau_ankle_std_nm=np.nan) -> bytes:
    """A kind-2 frame from column arrays."""
    t_s = np.atleast_1d(np.asarray(t_s, dtype=float))
    records = np.empty(len(t_s), ESTIMATE_DTYPE)
    records["t_s"] = t_s
    records["tau_ankle_nm"] = tau_ankle_nm
    records["tau_passive_nm"] = tau_passive_nm
    records["tau_active_nm"] = tau_active_nm
    records["tau_ankle_std_nm"] = tau_ankle_std_nm
    return encode_records(KIND_ESTIMATES, first_seq, records)


def decode_estimates(payload) -> EstimateFrame:
    header = decode_header(payload, kinds=(KIND_ESTIMATES,))
    return EstimateFrame(header.first_seq, _records(payload, header))


def encode_estimates_v2(first_seq: int, t_s, tau_ankle_nm, tau_passive_nm, tau_active_nm,
                        tau_ankle_std_nm, tau_ankle_lo_nm, tau_ankle_hi_nm,
                        tau_passive_lo_nm, tau_passive_hi_nm, tau_active_lo_nm,
                        tau_active_hi_nm, held) -> bytes:
    """A kind-5 frame from column arrays; ``held`` (bool per sample) sets :data:`FLAG_HELD`."""
    return _encode_intervals(KIND_ESTIMATES_V2, first_seq, (
        t_s, tau_ankle_nm, tau_passive_nm, tau_active_nm, tau_ankle_std_nm, tau_ankle_lo_nm,
        tau_ankle_hi_nm, tau_passive_lo_nm, tau_passive_hi_nm, tau_active_lo_nm,
        tau_active_hi_nm), held)


def encode_estimates_v3(first_seq: int, t_s, tau_ankle_nm, tau_passive_nm, tau_active_nm,
                        tau_ankle_std_nm, tau_ankle_lo_nm, tau_ankle_hi_nm,
                        tau_passive_lo_nm, tau_passive_hi_nm, tau_active_lo_nm,
                        tau_active_hi_nm, tau_ankle_min_nm, tau_ankle_max_nm, held) -> bytes:
    """A kind-6 frame from column arrays: kind 5's columns, then the proven band."""
    return _encode_intervals(KIND_ESTIMATES_V3, first_seq, (
        t_s, tau_ankle_nm, tau_passive_nm, tau_active_nm, tau_ankle_std_nm, tau_ankle_lo_nm,
        tau_ankle_hi_nm, tau_passive_lo_nm, tau_passive_hi_nm, tau_active_lo_nm,
        tau_active_hi_nm, tau_ankle_min_nm, tau_ankle_max_nm), held)


def _encode_intervals(kind: int, first_seq: int, columns: tuple, held) -> bytes:
    """A kind-5 or kind-6 frame: its float ``columns`` in field order, and the held flag."""
    dtype = RECORD_DTYPES[kind]
    t_s = np.atleast_1d(np.asarray(columns[0], dtype=float))
    records = np.empty(len(t_s), dtype)
    for name, column in zip(dtype.names[:-1], (t_s, *columns[1:]), strict=True):
        records[name] = column
    records["flags"] = np.where(np.asarray(held, dtype=bool), FLAG_HELD, 0)
    return encode_records(kind, first_seq, records)


def decode_estimates_v2(payload) -> EstimateFrame:
    """A kind-5 frame; ``records`` is an :data:`ESTIMATE_V2_DTYPE` view of ``payload``."""
    header = decode_header(payload, kinds=(KIND_ESTIMATES_V2,))
    return EstimateFrame(header.first_seq, _records(payload, header))


def decode_estimates_v3(payload) -> EstimateFrame:
    """A kind-6 frame; ``records`` is an :data:`ESTIMATE_V3_DTYPE` view of ``payload``."""
    header = decode_header(payload, kinds=(KIND_ESTIMATES_V3,))
    return EstimateFrame(header.first_seq, _records(payload, header))


def decode_interval_estimates(payload) -> EstimateFrame:
    """A frame of either kind on ``estimates2`` (5 or 6) as :data:`ESTIMATE_V3_DTYPE`
    records: a kind-6 frame's are a view of ``payload``; a kind-5 frame (an older worker)
    has no proven band, so its records get ``tau_ankle_min_nm``, ``tau_ankle_max_nm`` NaN
    (:func:`upgrade_estimates`)."""
    header = decode_header(payload, kinds=INTERVAL_KINDS)
    records = _records(payload, header)
    return EstimateFrame(header.first_seq, upgrade_estimates(records))


def upgrade_estimates(records: np.ndarray) -> np.ndarray:
    """Kind-5 records as kind-6 ones, the proven band NaN (unknown); kind-6 records as they
    are."""
    if records.dtype == ESTIMATE_V3_DTYPE:
        return records
    out = np.empty(len(records), ESTIMATE_V3_DTYPE)
    for name in records.dtype.names:
        out[name] = records[name]
    for name in BAND_FIELDS:
        out[name] = np.nan
    return out


def held_flags(records: np.ndarray) -> np.ndarray:
    """Bit 0 of each kind-5 or kind-6 record's ``flags``, as bools."""
    return (records["flags"] & FLAG_HELD).astype(bool)


# --- JSON messages ------------------------------------------------------------------------

#: Alert kinds: what limit was crossed.
ALERT_KINDS = ("rom_dorsiflexion", "rom_plantarflexion", "robot_torque", "active_torque",
               "stalled", "kv_limit", "mode_change")


def alert_message(robot_id: str, kind: str, state: str, seq: int, t_s: float, value: float,
                  limit: float, unit: str, session_id: str | None = None,
                  message: str = "", **extra: Any) -> bytes:
    """The alert JSON (docs/protocol.md): ``state`` is ``raised`` or ``cleared``; ``extra``
    adds fields (``certain`` and ``interval`` of an ``active_torque`` alert)."""
    if kind not in ALERT_KINDS:
        raise ValueError(f"unknown alert kind {kind!r}")
    if state not in ("raised", "cleared"):
        raise ValueError(f"alert state must be raised or cleared, got {state!r}")
    return json.dumps({
        "v": 1, "type": "alert", "robot_id": robot_id, "kind": kind, "state": state,
        "seq": int(seq), "t_s": _json_float(t_s), "value": _json_float(value),
        "limit": _json_float(limit), "unit": unit, "session_id": session_id,
        "message": message, **extra,
    }, separators=(",", ":")).encode()


def status_message(robot_id: str | None, **fields: Any) -> bytes:
    """The status JSON (docs/protocol.md), about once a second per robot (``robot_id``) or
    per worker (``robot_id`` None: ``type`` is ``worker_status``)."""
    body: dict[str, Any] = ({"v": 1, "type": "status", "robot_id": robot_id} if robot_id
                            else {"v": 1, "type": "worker_status"})
    body.update(fields)
    return json.dumps(body, separators=(",", ":"), default=_json_default).encode()


def decode_json(payload) -> dict[str, Any]:
    return json.loads(bytes(payload).decode("utf-8"))


def json_float(x: float) -> float | None:
    """``x`` as a JSON number, None when it is not finite."""
    x = float(x)
    return x if math.isfinite(x) else None


_json_float = json_float


def _json_default(obj: Any) -> Any:
    if isinstance(obj, np.generic):
        return obj.item()
    raise TypeError(f"{type(obj).__name__} is not JSON serializable")
