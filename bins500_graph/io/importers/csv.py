"""Import of IMU and GNSS CSV logs described by a small YAML mapping.

The mapping names the files (paths relative to the YAML file), how to read them, which column holds
each quantity and in which unit.  Every quantity needs its unit; unknown keys are rejected::

    schema_version: 1
    sensor: {model: "...", serial: "...", gnss_receiver: "..."}      # optional
    installation: installation.yaml        # optional: a path (relative to this file) or inline mapping
    imu:
      file: imu.csv
      delimiter: ","                       # optional (default ",")
      header: true                         # true: columns by name (or 0-based index); false: by index
      skip_rows: 0                         # optional lines to skip before the header/data
      comment: "#"                         # optional comment character
      time: {column: t, unit: s, epoch: gps}          # unit s|ms|us|ns; epoch gps|relative
      gyro: {columns: [gx, gy, gz], unit: deg/s}      # deg/s|rad/s|deg/h (rates) or rad|deg (increments)
      accel: {columns: [ax, ay, az], unit: g}         # g|mg|m/s^2 (rates) or m/s (increments)
      temperature: {column: temp, unit: degC}         # optional
    gnss:                                             # optional
      file: gnss.csv
      time: {column: t, unit: s, epoch: gps}          # the same epoch kind as the IMU
      lat: {column: lat, unit: deg}                   # deg|rad
      lon: {column: lon, unit: deg}
      height: {column: h, unit: m, reference: ellipsoid}   # or reference: msl, geoid_undulation_m: N
      velocity: {columns: [vn, ve, vd], unit: m/s, frame: ned}   # optional; frame ned|enu
      position_sd: {columns: [sn, se, sd], unit: m, frame: ned}  # optional
      velocity_sd: {columns: [svn, sve, svd], unit: m/s, frame: ned}  # optional
      fix: {column: q, codes: {1: rtk_fixed, 2: rtk_float, 5: single}}  # or {value: rtk_fixed}
      num_sats: {column: ns}                          # optional
    odometer:                                         # optional: wheel speed of the vehicle reference point
      file: odo.csv
      time: {column: t, unit: s, epoch: gps}          # the same epoch kind as the IMU
      speed: {column: v, unit: m/s}                   # m/s|km/h|mph, signed along the vehicle's forward axis
      speed_sd: {column: sv, unit: m/s}               # optional (default: the filter's odometer.sd_mps)

Conventions.  IMU axes are taken as they are in the file (the body frame ``b``, forward-right-down
after the mounting given by the installation).  ``epoch: gps`` means time since the GPS epoch
1980-01-06T00:00:00 GPST; ``epoch: relative`` means an arbitrary zero shared by both files (the
recording's ``time_system`` is then "relative").  ``t0_ns`` is the first IMU sample's time.  Rates
become increments ``rate * dt`` over the interval ending at the sample (first sample: the median
interval); increments are kept.  ENU vectors map to NED as ``(n, e, d) = (y, x, -z)``.  Without a
``fix`` entry every fix is "single".  Heights follow the GNSS ``height`` block (the installation's
height block is not used by this importer).  ``g`` is standard gravity, 9.80665 m/s^2.

References
----------
Groves, P. D. (2013). *Principles of GNSS, Inertial, and Multisensor Integrated Navigation
Systems*, 2nd ed., sections 2.1 (frames: ENU and NED) and 4.1 (inertial sensor outputs).
"""

from __future__ import annotations

import dataclasses
import logging
import os
from pathlib import Path
from typing import Any, Mapping

import numpy as np
import pandas as pd

from bins500_graph._version import __version__
from bins500_graph.io.importers.gnss import (SPEED_UNITS, repair, repair_gnss,
                                             velocity_from_speed_course)
from bins500_graph.io.importers.installation import (Installation, record_repairs,
                                           check_accel_magnitude, check_increasing, check_keys, fail,
                                           file_sha256, identity_calibration_dict,
                                           increments_from_rates, installation_from_dict,
                                           load_installation, load_yaml, median_rate_hz, parse_height,
                                           require_file)
from bins500_graph.base.tables import (DTHETA_COLUMNS, DV_COLUMNS, FIX_DGNSS, FIX_NONE, FIX_RTK_FIXED,
                                     FIX_RTK_FLOAT, FIX_SINGLE, Recording, RecordingMeta, empty_gnss,
                                     make_table)
from bins500_graph.base.units import DEG_TO_RAD, DPH_TO_RPS, G0, MG_TO_MPS2

log = logging.getLogger(__name__)

SCHEMA_VERSION = 1
# unit -> (factor to SI, kind) ; kind "rate" or "increment"
GYRO_UNITS = {"deg/s": (DEG_TO_RAD, "rate"), "rad/s": (1.0, "rate"), "deg/h": (DPH_TO_RPS, "rate"),
              "rad": (1.0, "increment"), "deg": (DEG_TO_RAD, "increment")}
ACCEL_UNITS = {"g": (G0, "rate"), "mg": (MG_TO_MPS2, "rate"), "m/s^2": (1.0, "rate"),
               "m/s": (1.0, "increment")}
TIME_UNITS_NS = {"s": 1_000_000_000, "ms": 1_000_000, "us": 1_000, "ns": 1}
TIME_EPOCHS = ("gps", "relative")
ANGLE_UNITS = {"deg": DEG_TO_RAD, "rad": 1.0}
FRAMES = ("ned", "enu")
FIX_CODES = {"none": FIX_NONE, "single": FIX_SINGLE, "dgnss": FIX_DGNSS, "rtk_float": FIX_RTK_FLOAT,
             "rtk_fixed": FIX_RTK_FIXED}

_TOP_KEYS = ("schema_version", "sensor", "installation", "imu", "gnss", "odometer")
_READ_KEYS = ("file", "delimiter", "header", "skip_rows", "comment")
_IMU_KEYS = _READ_KEYS + ("time", "gyro", "accel", "temperature")
_GNSS_KEYS = _READ_KEYS + ("time", "lat", "lon", "height", "velocity", "speed", "course", "climb",
                           "position_sd", "velocity_sd", "fix", "num_sats")
_TIME_KEYS = ("column", "unit", "epoch")
_ODOMETER_KEYS = _READ_KEYS + ("time", "speed", "speed_sd")
ODOMETER_SPEED_UNITS = {"m/s": 1.0, "km/h": 1.0 / 3.6, "mph": 0.44704}


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def _fields(line: str, delimiter: str, comment: str | None) -> list[str]:
    if comment is not None:
        line = line.split(comment, 1)[0]
    parts = line.split() if delimiter.isspace() else line.split(delimiter)
    return [p.strip() for p in parts]


def _row_problem(row: list[str], neighbour: list[str], expected: int, names: list[str] | None) -> str | None:
    """Why an end row looks cut (wrong field count, or text where its neighbour has a number), else None."""
    if len(row) != expected:
        return f"it has {len(row)} columns, expected {expected}"
    for j, (text, other) in enumerate(zip(row, neighbour)):
        if text and _is_number(other) and not _is_number(text):
            name = names[j] if names is not None and j < len(names) else str(j)
            return f"column {name!r} is not a number: {text!r}"
    return None


def _cut_rows(path: Path, delimiter: str, header: bool, skip_rows: int,
              comment: str | None) -> list[tuple[int, str]]:
    """The first and last data rows of a CSV that were cut mid-row, as (1-based file line, problem).

    A logger that starts or stops in the middle of a row leaves a partial first or last row: one
    with another field count than the header (or than its neighbour, without a header), or with
    text where its neighbour row has a number.  Only these two rows are examined; a bad row
    anywhere else is left to the parser (and refused with its line number).  Files with quotes are
    left to the parser entirely.
    """
    raw = path.read_bytes()
    if b'"' in raw:
        return []
    lines = raw.decode("utf-8", errors="replace").split("\n")

    def usable(i: int) -> bool:
        text = lines[i].strip()
        return bool(text) and not (comment is not None and text.startswith(comment))

    head: list[int] = []
    for i in range(skip_rows, len(lines)):
        if usable(i):
            head.append(i)
            if len(head) == (3 if header else 2):
                break
    tail: list[int] = []
    for i in range(len(lines) - 1, skip_rows - 1, -1):
        if usable(i):
            tail.append(i)
            if len(tail) == 2:
                break
    names = None
    if header:
        if not head:
            return []
        names = _fields(lines[head[0]], delimiter, comment)
        head = head[1:]
    if len(head) < 2 or len(tail) < 2 or tail[1] <= head[0]:
        return []  # too few rows to tell a cut row from the rest
    rows = {i: _fields(lines[i].rstrip("\r"), delimiter, comment) for i in (head[0], head[1], tail[0], tail[1])}
    cut: list[tuple[int, str]] = []
    for row_i, nb_i in ((head[0], head[1]), (tail[0], tail[1])):
        if cut and row_i + 1 == cut[0][0]:
            continue  # a single data row is both ends
        expected = len(names) if names is not None else len(rows[nb_i])
        problem = _row_problem(rows[row_i], rows[nb_i], expected, names)
        if problem is not None:
            cut.append((row_i + 1, problem))
    return cut


class _Table:
    """One CSV file read as strings-to-numbers on demand, with row numbers for messages."""

    def __init__(self, section: Mapping[str, Any], where: str, base: Path, mapping_path):
        self.where = where
        file_name = section.get("file")
        if not isinstance(file_name, str) or not file_name:
            fail(f"{where}.file must name a CSV file", mapping_path)
        self.path = require_file(base / file_name, f"{where} CSV")
        delimiter = section.get("delimiter", ",")
        header = section.get("header", True)
        skip_rows = section.get("skip_rows", 0)
        comment = section.get("comment")
        if not isinstance(delimiter, str) or len(delimiter) != 1:
            fail(f"{where}.delimiter must be one character, got {delimiter!r}", mapping_path)
        if not isinstance(header, bool):
            fail(f"{where}.header must be true or false", mapping_path)
        if isinstance(skip_rows, bool) or not isinstance(skip_rows, int) or skip_rows < 0:
            fail(f"{where}.skip_rows must be a non-negative integer", mapping_path)
        if comment is not None and (not isinstance(comment, str) or len(comment) != 1):
            fail(f"{where}.comment must be one character", mapping_path)
        self.header = header
        self.first_line = skip_rows + (2 if header else 1)  # file line of the first data row (1-based)
        self.cut = _cut_rows(self.path, delimiter, header, skip_rows, comment)
        if self.cut and self.cut[0][0] == self.first_line:  # the first data row was dropped
            self.first_line += 1
        for line_no, problem in self.cut:
            log.warning("%s: line %d dropped: %s (a row cut when logging started or stopped)",
                        self.path, line_no, problem)
        try:
            self.frame = pd.read_csv(self.path, sep=delimiter, header=0 if header else None,
                                     skiprows=sorted(set(range(skip_rows)) | {n - 1 for n, _ in self.cut}),
                                     comment=comment, dtype=str, engine="c",
                                     keep_default_na=False, skipinitialspace=True)
        except pd.errors.EmptyDataError:
            fail("CSV file has no data", self.path)
        except (pd.errors.ParserError, UnicodeDecodeError) as exc:
            fail(f"cannot read CSV ({' '.join(str(exc).split())})", self.path)
        if len(self.frame) == 0:
            fail("CSV file has a header but no data rows", self.path)
        if header:
            self.frame.columns = [str(c).strip() for c in self.frame.columns]

    def repairs(self) -> list[dict[str, Any]]:
        """Repair records of the rows dropped at the ends of the file (for ``meta.source``)."""
        return [repair("csv_row_cut", f"{self.path.name} line {line_no} dropped: {problem} (a row cut "
                       "when logging started or stopped)", 1, table=self.where) for line_no, problem in self.cut]

    def column(self, ref: Any, where: str, mapping_path, *, integer_time: bool = False,
               allow_missing: bool = False) -> np.ndarray:
        """Numeric values of the column ``ref`` (name or 0-based index); bad values name their row.

        Empty or NaN cells are refused (naming the first) unless ``allow_missing`` (then NaN).
        """
        if isinstance(ref, bool):
            fail(f"{where}: column must be a name or an index, got {ref!r}", mapping_path)
        if isinstance(ref, int):
            if not 0 <= ref < self.frame.shape[1]:
                fail(f"{where}: column index {ref} outside the {self.frame.shape[1]} columns", self.path)
            raw = self.frame.iloc[:, ref]
        elif isinstance(ref, str):
            if not self.header:
                fail(f"{where}: column {ref!r} given by name but {self.where}.header is false", mapping_path)
            if ref not in self.frame.columns:
                fail(f"{where}: no column {ref!r} (columns: {list(self.frame.columns)})", self.path)
            raw = self.frame[ref]
        else:
            fail(f"{where}: column must be a name or an index, got {ref!r}", mapping_path)
        text = raw.astype(str).str.strip()
        values = pd.to_numeric(text, errors="coerce")
        is_nan_text = text.str.lower().isin(["nan", ""]).to_numpy()
        bad = np.flatnonzero(values.isna().to_numpy() & ~is_nan_text)
        if len(bad):
            fail(f"line {int(bad[0]) + self.first_line}: {where} is not a number: {text.iloc[bad[0]]!r}", self.path)
        if integer_time and pd.api.types.is_integer_dtype(values.dtype):
            return values.to_numpy(dtype=np.int64)
        out = values.to_numpy(dtype=np.float64, copy=True)
        nan_rows = np.flatnonzero(~np.isfinite(out))
        if len(nan_rows) and allow_missing:
            out[nan_rows] = np.nan  # (inf too: a missing value, not a number to use)
        elif len(nan_rows):
            fail(f"line {int(nan_rows[0]) + self.first_line}: {where} is NaN or missing "
                 f"({len(nan_rows)} such rows)", self.path)
        return out

    def columns3(self, section: Mapping[str, Any], where: str, mapping_path, *,
                 allow_missing: bool = False) -> np.ndarray:
        """A (k, 3) block from ``columns: [c1, c2, c3]``."""
        cols = section.get("columns")
        if not isinstance(cols, list) or len(cols) != 3:
            fail(f"{where}.columns must list 3 columns", mapping_path)
        return np.column_stack([self.column(c, f"{where} column {c!r}", mapping_path, allow_missing=allow_missing)
                                for c in cols])


def _unit(section: Mapping[str, Any], table: Mapping[str, Any], where: str, mapping_path):
    unit = section.get("unit")
    if unit is None:
        fail(f"{where} has no unit (one of {list(table)})", mapping_path)
    if not isinstance(unit, str) or unit not in table:  # (a list or mapping is unhashable)
        fail(f"{where}.unit {unit!r} not one of {list(table)}", mapping_path)
    return unit, table[unit]


def _time_ns(table: _Table, section: Any, where: str, mapping_path) -> tuple[np.ndarray, str]:
    check_keys(section, _TIME_KEYS, where, mapping_path)
    unit, scale_ns = _unit(section, TIME_UNITS_NS, where, mapping_path)
    epoch = section.get("epoch")
    if epoch not in TIME_EPOCHS:
        fail(f"{where}.epoch must be one of {list(TIME_EPOCHS)}, got {epoch!r}", mapping_path)
    if "column" not in section:
        fail(f"{where} has no column", mapping_path)
    raw = table.column(section["column"], f"{where} column", mapping_path, integer_time=True)
    with np.errstate(over="ignore"):  # int64 ns overflow (inf compares as too big)
        too_big = np.flatnonzero(np.abs(raw.astype(np.float64)) * scale_ns >= 9.2e18)
    if len(too_big):
        fail(f"line {int(too_big[0]) + table.first_line}: {where} {raw[too_big[0]]!r} {unit} is out of "
             f"range (beyond year 2262 in ns)", table.path)
    if raw.dtype == np.int64:
        t_ns = raw * scale_ns
    else:
        t_ns = np.round(raw * scale_ns).astype(np.int64)
    check_increasing(t_ns, f"{table.where}", table.path, first_row=table.first_line - 1, label="line")
    return t_ns, epoch


def _frame_ned(block: np.ndarray, section: Mapping[str, Any], where: str, mapping_path, *,
               sigma: bool = False) -> np.ndarray:
    frame = section.get("frame")
    if frame not in FRAMES:
        fail(f"{where}.frame must be one of {list(FRAMES)}, got {frame!r}", mapping_path)
    if frame == "ned":
        return block
    # ENU -> NED: n = y, e = x, d = -z (a sigma keeps its sign)
    return np.column_stack([block[:, 1], block[:, 0], block[:, 2] if sigma else -block[:, 2]])


def _read_odometer(section: Any, base: Path, mapping_path, t0_ns: int, epoch: str):
    """The ``odometer`` section: a table ``speed_mps, sd_mps`` on the recording's time axis."""
    check_keys(section, _ODOMETER_KEYS, "odometer", mapping_path)
    for key in ("file", "time", "speed"):
        if key not in section:
            fail(f"odometer lacks {key!r}", mapping_path)
    table = _Table(section, "odometer", base, mapping_path)
    t_ns, o_epoch = _time_ns(table, section["time"], "odometer.time", mapping_path)
    if o_epoch != epoch:
        fail(f"odometer.time.epoch {o_epoch!r} differs from imu.time.epoch {epoch!r}", mapping_path)
    sub = check_keys(section["speed"], ("column", "unit"), "odometer.speed", mapping_path)
    _, factor = _unit(sub, ODOMETER_SPEED_UNITS, "odometer.speed", mapping_path)
    speed = table.column(sub.get("column"), "odometer.speed column", mapping_path) * factor
    sd = np.full(len(speed), np.nan)
    if "speed_sd" in section:
        sub = check_keys(section["speed_sd"], ("column", "unit"), "odometer.speed_sd", mapping_path)
        _, factor_sd = _unit(sub, ODOMETER_SPEED_UNITS, "odometer.speed_sd", mapping_path)
        sd = table.column(sub.get("column"), "odometer.speed_sd column", mapping_path, allow_missing=True) * factor_sd
        if np.any(sd[np.isfinite(sd)] <= 0.0):
            fail("odometer.speed_sd must be positive", table.path)
    return table, make_table((t_ns - t0_ns) * 1e-9, {"speed_mps": speed, "sd_mps": sd}, t0_ns)


def _read_imu(section: Any, base: Path, mapping_path):
    check_keys(section, _IMU_KEYS, "imu", mapping_path)
    for key in ("file", "time", "gyro", "accel"):
        if key not in section:
            fail(f"imu lacks {key!r}", mapping_path)
    table = _Table(section, "imu", base, mapping_path)
    t_ns, epoch = _time_ns(table, section["time"], "imu.time", mapping_path)
    quantities = {}
    for name, units in (("gyro", GYRO_UNITS), ("accel", ACCEL_UNITS)):
        sub = check_keys(section[name], ("columns", "unit"), f"imu.{name}", mapping_path)
        unit, (factor, kind) = _unit(sub, units, f"imu.{name}", mapping_path)
        quantities[name] = (table.columns3(sub, f"imu.{name}", mapping_path) * factor, kind, unit)
    kinds = {q[1] for q in quantities.values()}
    if len(kinds) != 1:
        fail("imu.gyro and imu.accel must both be rates or both increments", mapping_path)
    temp_c = None
    if "temperature" in section:
        sub = check_keys(section["temperature"], ("column", "unit"), "imu.temperature", mapping_path)
        _unit(sub, {"degC": 1.0}, "imu.temperature", mapping_path)
        temp_c = table.column(sub.get("column"), "imu.temperature column", mapping_path)
    return table, t_ns, epoch, quantities, kinds.pop(), temp_c


def _read_gnss(section: Any, base: Path, mapping_path, t0_ns: int, epoch_imu: str):
    check_keys(section, _GNSS_KEYS, "gnss", mapping_path)
    for key in ("file", "time", "lat", "lon", "height"):
        if key not in section:
            fail(f"gnss lacks {key!r}", mapping_path)
    table = _Table(section, "gnss", base, mapping_path)
    t_ns, epoch = _time_ns(table, section["time"], "gnss.time", mapping_path)
    if epoch != epoch_imu:
        fail(f"gnss.time.epoch {epoch!r} differs from imu.time.epoch {epoch_imu!r}", mapping_path)
    k = len(t_ns)
    cols: dict[str, np.ndarray] = {}
    notes: list[str] = []
    # empty or NaN positions are rows without a fix: kept as NaN here, dropped by repair_gnss
    for name in ("lat", "lon"):
        sub = check_keys(section[name], ("column", "unit"), f"gnss.{name}", mapping_path)
        _, factor = _unit(sub, ANGLE_UNITS, f"gnss.{name}", mapping_path)
        cols[name] = table.column(sub.get("column"), f"gnss.{name} column", mapping_path,
                                  allow_missing=True) * factor
    if np.any(np.abs(cols["lat"]) > np.pi / 2) or np.any(np.abs(cols["lon"]) > 2 * np.pi):
        fail("gnss latitude/longitude out of range for the unit given", table.path)
    sub = check_keys(section["height"], ("column", "unit", "reference", "geoid_undulation_m"),
                     "gnss.height", mapping_path)
    _unit(sub, {"m": 1.0}, "gnss.height", mapping_path)
    height = parse_height({k2: v for k2, v in sub.items() if k2 in ("reference", "geoid_undulation_m")},
                          "gnss.height", mapping_path)
    cols["h"], height_note = height.to_ellipsoidal(table.column(sub.get("column"), "gnss.height column",
                                                                mapping_path, allow_missing=True))
    if "velocity" in section and ("speed" in section or "course" in section):
        fail("give gnss.velocity or gnss.speed + gnss.course, not both", mapping_path)
    if ("speed" in section) != ("course" in section):
        fail("gnss.speed and gnss.course go together (course: clockwise from north)", mapping_path)
    for name, names, unit_table in (("velocity", ("vel_n", "vel_e", "vel_d"), {"m/s": 1.0}),
                                    ("position_sd", ("sd_n", "sd_e", "sd_d"), {"m": 1.0}),
                                    ("velocity_sd", ("sd_vel_n", "sd_vel_e", "sd_vel_d"), {"m/s": 1.0})):
        if name in section:
            sub = check_keys(section[name], ("columns", "unit", "frame"), f"gnss.{name}", mapping_path)
            _unit(sub, unit_table, f"gnss.{name}", mapping_path)
            block = _frame_ned(table.columns3(sub, f"gnss.{name}", mapping_path, allow_missing=True), sub,
                               f"gnss.{name}", mapping_path, sigma=name.endswith("_sd"))
            if name.endswith("_sd") and np.any(block < 0):
                fail(f"gnss.{name} has negative sigmas", table.path)
        else:
            block = np.full((k, 3), np.nan)
        cols.update({c: block[:, i] for i, c in enumerate(names)})
    if "speed" in section:
        sub = check_keys(section["speed"], ("column", "unit"), "gnss.speed", mapping_path)
        speed_unit, factor = _unit(sub, SPEED_UNITS, "gnss.speed", mapping_path)
        speed = table.column(sub.get("column"), "gnss.speed column", mapping_path, allow_missing=True) * factor
        sub = check_keys(section["course"], ("column", "unit"), "gnss.course", mapping_path)
        _, course_factor = _unit(sub, ANGLE_UNITS, "gnss.course", mapping_path)
        course = table.column(sub.get("column"), "gnss.course column", mapping_path,
                              allow_missing=True) * course_factor
        climb = None
        if "climb" in section:
            sub = check_keys(section["climb"], ("column", "unit"), "gnss.climb", mapping_path)
            _unit(sub, {"m/s": 1.0}, "gnss.climb", mapping_path)
            climb = table.column(sub.get("column"), "gnss.climb column", mapping_path, allow_missing=True)
        vel, sd_vel_d = velocity_from_speed_course(speed, course, None if climb is None else -climb)
        cols.update({"vel_n": vel[:, 0], "vel_e": vel[:, 1], "vel_d": vel[:, 2]})
        if climb is None:
            cols["sd_vel_d"] = np.where(np.isfinite(cols["sd_vel_d"]), cols["sd_vel_d"], sd_vel_d)
            notes.append(f"GNSS velocity from speed [{speed_unit}] and course (clockwise from north): "
                         f"vel_n = speed cos(course), vel_e = speed sin(course); no vertical velocity in the "
                         f"file: vel_d = 0 with sd_vel_d {sd_vel_d[0] if k else float('nan'):g} m/s")
        else:
            notes.append(f"GNSS velocity from speed [{speed_unit}], course (clockwise from north) and climb "
                         "(up): vel_n = speed cos(course), vel_e = speed sin(course), vel_d = -climb")
    elif "climb" in section:
        fail("gnss.climb needs gnss.speed and gnss.course", mapping_path)
    fix = np.full(k, FIX_SINGLE, dtype=np.int8)
    if "fix" in section:
        sub = check_keys(section["fix"], ("column", "codes", "value"), "gnss.fix", mapping_path)
        if "value" in sub:
            if not isinstance(sub["value"], str) or sub["value"] not in FIX_CODES or len(sub) != 1:
                fail(f"gnss.fix.value must be one of {list(FIX_CODES)} (and alone)", mapping_path)
            fix[:] = FIX_CODES[sub["value"]]
        else:
            codes = sub.get("codes")
            if not isinstance(codes, Mapping) or not codes:
                fail("gnss.fix needs codes: {file value: none|single|dgnss|rtk_float|rtk_fixed}", mapping_path)
            raw = table.column(sub.get("column"), "gnss.fix column", mapping_path, allow_missing=True)
            fix[:] = FIX_NONE
            known = ~np.isfinite(raw)  # an empty fix cell: no fix
            for code, name in codes.items():
                if (not isinstance(name, str) or name not in FIX_CODES or isinstance(code, bool)
                        or not isinstance(code, (int, float))):
                    fail(f"gnss.fix.codes: {code!r}: {name!r} is not number: one of {list(FIX_CODES)}",
                         mapping_path)
                hit = raw == code
                fix[hit] = FIX_CODES[name]
                known |= hit
            if not known.all():
                i = int(np.flatnonzero(~known)[0])
                fail(f"line {i + table.first_line}: fix value {raw[i]!r} not listed in gnss.fix.codes",
                     table.path)
    cols["fix"] = fix
    if "num_sats" in section:
        sub = check_keys(section["num_sats"], ("column",), "gnss.num_sats", mapping_path)
        sats = table.column(sub.get("column"), "gnss.num_sats column", mapping_path, allow_missing=True)
        cols["num_sats"] = np.where(np.isfinite(sats), sats, 0).astype(np.int16)
    else:
        cols["num_sats"] = np.zeros(k, dtype=np.int16)
    gnss, repairs = repair_gnss(make_table((t_ns - t0_ns) * 1e-9, cols, t0_ns), path=table.path, what="GNSS CSV")
    return table, gnss, height_note, notes, table.repairs() + repairs


def import_csv(mapping: str | os.PathLike) -> Recording:
    """Build a :class:`~bins500_graph.base.tables.Recording` from CSV files described by ``mapping``.

    Parameters
    ----------
    mapping : path
        The YAML mapping (schema in the module docstring).

    Returns
    -------
    Recording
    """
    mapping_path = Path(mapping)
    content = load_yaml(mapping_path, "CSV mapping")
    check_keys(content, _TOP_KEYS, "CSV mapping", mapping_path)
    version = content.get("schema_version", SCHEMA_VERSION)
    if version != SCHEMA_VERSION:
        fail(f"schema_version {version!r} not supported (expected {SCHEMA_VERSION})", mapping_path)
    if "imu" not in content:
        fail("CSV mapping lacks 'imu'", mapping_path)
    base = mapping_path.resolve().parent

    inst_spec = content.get("installation")
    if inst_spec is None:
        inst = Installation()
    elif isinstance(inst_spec, str):
        inst = load_installation(base / inst_spec)
    elif isinstance(inst_spec, Mapping):
        inst = installation_from_dict(inst_spec, mapping_path)
    else:
        fail("installation must be a path or a mapping", mapping_path)
    sensor_names = dict(inst.sensor)
    if "sensor" in content:
        check_keys(content["sensor"], ("model", "serial", "gnss_receiver"), "sensor", mapping_path)
        sensor_names.update({k: str(v) for k, v in content["sensor"].items()})

    imu_table, t_ns, epoch, quantities, kind, temp_c = _read_imu(content["imu"], base, mapping_path)
    t_ns = t_ns + int(round(inst.imu_time_offset_s * 1e9))
    t0_ns = int(t_ns[0])
    if epoch == "gps":
        if t0_ns <= 0:
            fail("imu.time with epoch gps must be positive (time since 1980-01-06)", imu_table.path)
    t_s = (t_ns - t0_ns) * 1e-9

    gyro, _, gyro_unit = quantities["gyro"]
    accel, _, accel_unit = quantities["accel"]
    if kind == "rate":
        dt, dtheta, _ = increments_from_rates(t_s, gyro)
        _, dv, _ = increments_from_rates(t_s, accel)
        check_accel_magnitude(accel, accel_unit, imu_table.path)
    else:
        dt, _, _ = increments_from_rates(t_s, np.zeros((len(t_s), 3)))
        dtheta, dv = gyro, accel
        check_accel_magnitude(dv / dt[:, None], accel_unit + " increments", imu_table.path)
    columns = {"dt": dt}
    columns.update({c: dtheta[:, i] for i, c in enumerate(DTHETA_COLUMNS)})
    columns.update({c: dv[:, i] for i, c in enumerate(DV_COLUMNS)})
    imu = make_table(t_s, columns, t0_ns)
    temperature = None if temp_c is None else make_table(t_s, {"temp_c": temp_c}, t0_ns)

    files = {"imu_csv": {"name": imu_table.path.name, "sha256": file_sha256(imu_table.path)}}
    height_note = "no GNSS"
    repairs = imu_table.repairs()
    notes: list[str] = []
    if "gnss" in content:
        gnss_table, gnss, height_note, notes, gnss_repairs = _read_gnss(content["gnss"], base, mapping_path,
                                                                        t0_ns, epoch)
        repairs += gnss_repairs
        files["gnss_csv"] = {"name": gnss_table.path.name, "sha256": file_sha256(gnss_table.path)}
    else:
        gnss = empty_gnss(t0_ns)
    odometer = None
    if "odometer" in content:
        odo_table, odometer = _read_odometer(content["odometer"], base, mapping_path, t0_ns, epoch)
        files["odometer_csv"] = {"name": odo_table.path.name, "sha256": file_sha256(odo_table.path)}
        repairs += odo_table.repairs()
    files["mapping"] = {"name": mapping_path.name, "sha256": file_sha256(mapping_path)}
    inst = dataclasses.replace(inst, sensor=sensor_names)
    sensor = inst.sensor_meta(median_rate_hz(t_s), "rates" if kind == "rate" else "increments")
    source = {
        "kind": "imported:csv",
        "software": f"bins500-graph {__version__}",
        "files": files,
        "mapping": content,
        "units": f"gyro {gyro_unit}, accel {accel_unit} -> SI (g = standard gravity 9.80665 m/s^2)"
                 + ("; increments = rate * dt" if kind == "rate" else ""),
        "height_conversion": height_note,
        "time": {"epoch": epoch, "t0": "time of the first IMU sample"
                 + (", ns since 1980-01-06T00:00:00 GPST" if epoch == "gps" else " (relative)"),
                 "imu_time_offset_s": inst.imu_time_offset_s},
        "installation": inst.provenance(),
        "notes": notes,
    }
    source = record_repairs(source, repairs)
    meta = RecordingMeta(source=source, sensor=sensor, installation=inst.meta(),
                         factory_calibration=identity_calibration_dict(sensor),
                         gnss_rate_hz=median_rate_hz(gnss.index.to_numpy()), t0_ns=t0_ns,
                         time_system="gps" if epoch == "gps" else "relative", height_reference="ellipsoid")
    return Recording(imu=imu, gnss=gnss, meta=meta, temperature=temperature, odometer=odometer)


__all__ = ["import_csv", "GYRO_UNITS", "ACCEL_UNITS", "TIME_UNITS_NS", "FIX_CODES"]
