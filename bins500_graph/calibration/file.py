"""Calibration files: schema-versioned YAML with human units, sigma per parameter, provenance.

A calibration file describes one IMU unit (``calib/SCHEMA.md`` is the reference for users)::

    schema_version: 1
    unit: {model: "BINS-500 (GIUS-500 FOG IMU)", serial: "DEMO-0001"}
    provenance: {kind: factory, created_utc: ..., software: ..., source_recording_sha256: null, ...}
    gyro:
      temp_ref_c: 25.0
      bias_dph: {x: .., y: .., z: ..}            bias_sd_dph: {x: .., y: .., z: ..}
      scale_ppm: {x: .., y: .., z: ..}           scale_sd_ppm: ...
      misalign_arcsec: {xy: .., xz: .., yx: .., yz: .., zx: .., zy: ..}   misalign_sd_arcsec: ...
      bias_temp_dph_per_c: ...                   bias_temp_sd_dph_per_c: ...
      scale_temp_ppm_per_c: ...                  scale_temp_sd_ppm_per_c: ...
    accel:  (the same with mg in place of dph)
    observability: {}     # refined files: per flat parameter name a mapping (verdict, sd_ratio, ...)

The model behind the numbers is :mod:`bins500_graph.calibration.model`: ``E(T) = diag(s + s_T dT) + M``,
``b(T) = b + b_T dT``; misalignment key ``ij`` is ``M[i, j]``, the sensitivity of sensor axis ``i``
to body axis ``j``.  Units are converted exactly once, here, with the constants of
:mod:`bins500_graph.base.units`.

Loading is strict: unknown keys, wrong shapes (a missing axis), keys without their unit, booleans or
strings where numbers belong, and non-finite numbers all raise :class:`Bins500Error` with one line
naming the file and the dotted key.  ``bias``, ``scale`` and ``misalign`` are required; thermal terms
default to zero (with a logged warning: a file cut at a line end loses exactly these blocks); every
sigma block is optional (a parameter without a sigma has no entry in ``Calibration.sd``), but a sigma,
when given, must be finite and non-negative.  YAML is read with
:func:`bins500_graph.config.safe_load_yaml` (safe, bounded in depth and alias expansion).

The flat parameter names (:data:`PARAMETER_NAMES`) are those of ``summary.json`` (DESIGN.md):
``gyro_bias_x_dph``, ``gyro_scale_z_ppm``, ``gyro_misalign_xy_arcsec``, ``accel_bias_x_mg``,
``gyro_bias_temp_x_dph_per_c``, ``accel_scale_temp_y_ppm_per_c`` ...

References
----------
Groves, P. D. (2013). *Principles of GNSS, Inertial, and Multisensor Integrated Navigation
Systems*, 2nd ed., section 4.4 (the inertial sensor error model).
IEEE Std 952-1997, Specification format guide and test procedure for single-axis interferometric
fiber optic gyros (bias, scale factor, misalignment and temperature sensitivity terms).
"""

from __future__ import annotations

import copy
import dataclasses
import datetime as _dt
import logging
import math
import os
from pathlib import Path
from typing import Any, Mapping

import numpy as np
import yaml

from bins500_graph._version import __version__
from bins500_graph.calibration.model import (AXIS_NAMES, IDENTITY, MISALIGN_PAIRS, TRIADS, Calibration,
                                             TriadCalibration)
from bins500_graph.config import safe_load_yaml
from bins500_graph.base.errors import Bins500Error
from bins500_graph.base.files import atomic_write_text
from bins500_graph.base.units import (ARCSEC_TO_RAD, DPH_TO_RPS, MG_TO_MPS2, MPS2_TO_MG, PPM_TO_UNIT,
                                 RAD_TO_ARCSEC, RPS_TO_DPH, UNIT_TO_PPM)

log = logging.getLogger(__name__)

SCHEMA_VERSION = 1
MISALIGN_KEYS = tuple(AXIS_NAMES[i] + AXIS_NAMES[j] for i, j in MISALIGN_PAIRS)  # xy xz yx yz zx zy

# human unit of each triad's bias and its SI factor (file value * factor = SI)
_BIAS_UNIT = {"gyro": "dph", "accel": "mg"}
_BIAS_TO_SI = {"gyro": DPH_TO_RPS, "accel": MG_TO_MPS2}
_BIAS_FROM_SI = {"gyro": RPS_TO_DPH, "accel": MPS2_TO_MG}

# parameter groups in file order: (group, file key stem, kind of components)
_GROUPS = (("bias", "bias", "axis"), ("scale", "scale", "axis"), ("misalign", "misalign", "pair"),
           ("bias_temp", "bias_temp", "axis"), ("scale_temp", "scale_temp", "axis"))
_REQUIRED_GROUPS = ("bias", "scale", "misalign")

_TOP_KEYS = ("schema_version", "unit", "provenance", "gyro", "accel", "observability")
_UNIT_KEYS = ("model", "serial")
PROVENANCE_KINDS = ("factory", "refined", "simulated", "manual")
# significant digits written to files: far below any sigma, and hides SI round-trip noise
_FILE_DIGITS = 12


def _unit_suffix(triad: str, group: str) -> str:
    """Unit suffix of a parameter group in file keys and flat names."""
    return {"bias": _BIAS_UNIT[triad], "scale": "ppm", "misalign": "arcsec",
            "bias_temp": f"{_BIAS_UNIT[triad]}_per_c", "scale_temp": "ppm_per_c"}[group]


def _file_key(triad: str, group: str, sd: bool = False) -> str:
    """``bias_dph``, ``bias_sd_dph``, ``scale_temp_sd_ppm_per_c`` ..."""
    return f"{group}{'_sd' if sd else ''}_{_unit_suffix(triad, group)}"


def _components(kind: str) -> tuple[str, ...]:
    return AXIS_NAMES if kind == "axis" else MISALIGN_KEYS


def _flat_name(triad: str, group: str, component: str) -> str:
    return f"{triad}_{group}_{component}_{_unit_suffix(triad, group)}"


def _si_factor(triad: str, group: str) -> float:
    """Multiply a file value by this to get SI (per deg C for thermal groups)."""
    return {"bias": _BIAS_TO_SI[triad], "scale": PPM_TO_UNIT, "misalign": ARCSEC_TO_RAD,
            "bias_temp": _BIAS_TO_SI[triad], "scale_temp": PPM_TO_UNIT}[group]


def _from_si_factor(triad: str, group: str) -> float:
    return {"bias": _BIAS_FROM_SI[triad], "scale": UNIT_TO_PPM, "misalign": RAD_TO_ARCSEC,
            "bias_temp": _BIAS_FROM_SI[triad], "scale_temp": UNIT_TO_PPM}[group]


PARAMETER_NAMES: tuple[str, ...] = tuple(
    _flat_name(triad, group, comp)
    for triad in TRIADS for group, _, kind in _GROUPS for comp in _components(kind))
"""Every flat parameter name, in a fixed order: per triad (gyro, accel) bias x..z, scale x..z,
misalign xy xz yx yz zx zy, bias_temp x..z, scale_temp x..z (36 names)."""

def _repeatability_key(triad: str) -> str:
    """``bias_repeatability_dph`` / ``bias_repeatability_mg``: the unit's run-to-run bias repeatability."""
    return f"bias_repeatability_{_BIAS_UNIT[triad]}"


def _triad_keys(triad: str) -> tuple[str, ...]:
    return ("temp_ref_c",) + tuple(_file_key(triad, g, sd) for g, _, _ in _GROUPS for sd in (False, True)) + (
        _repeatability_key(triad),)


# ----------------------------------------------------------------------------------------------
# validation helpers


def _fail(message: str, path) -> None:
    raise Bins500Error(message, path)


def _number(value: Any, key: str, path, *, nonneg: bool = False) -> float:
    """A finite float from a YAML scalar (int accepted; bool and strings rejected)."""
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        _fail(f"{key}: expected a number, got {type(value).__name__} {value!r}", path)
    out = float(value)
    if not math.isfinite(out):
        _fail(f"{key}: non-finite number {value!r}", path)
    if nonneg and out < 0.0:
        _fail(f"{key}: a standard deviation must be >= 0, got {out!r}", path)
    return out


def _mapping(value: Any, key: str, path) -> Mapping:
    if not isinstance(value, Mapping):
        _fail(f"{key}: expected a mapping, got {type(value).__name__}", path)
    return value


def _hint_for(key: str, allowed: tuple[str, ...]) -> str:
    """A short hint for an unknown key: the allowed key it probably meant (missing unit etc.)."""
    stem = str(key).split("_")[0]
    close = [a for a in allowed if a == key or a.startswith(f"{key}_") or a.split("_")[0] == stem]
    if close:
        return f" (keys carry their unit; did you mean {close[0]!r}?)"
    return f" (allowed: {', '.join(allowed)})"


def _check_keys(section: Mapping, allowed: tuple[str, ...], prefix: str, path) -> None:
    for key in section:
        if key not in allowed:
            dotted = f"{prefix}.{key}" if prefix else str(key)
            _fail(f"unknown key {dotted!r}{_hint_for(str(key), allowed)}", path)


def _vector(section: Mapping, key: str, components: tuple[str, ...], prefix: str, path,
            *, nonneg: bool = False) -> np.ndarray:
    block = _mapping(section[key], f"{prefix}.{key}", path)
    for comp in block:
        if comp not in components:
            _fail(f"unknown key {prefix}.{key}.{comp!r} (expected {', '.join(components)})", path)
    missing = [c for c in components if c not in block]
    if missing:
        _fail(f"{prefix}.{key}: missing components {missing} (expected {', '.join(components)})", path)
    return np.array([_number(block[c], f"{prefix}.{key}.{c}", path, nonneg=nonneg) for c in components])


def _triad_from_dict(triad: str, section: Any, path, sd_out: dict[str, float],
                     rep_out: dict[str, float] | None = None) -> TriadCalibration:
    section = _mapping(section, triad, path)
    _check_keys(section, _triad_keys(triad), triad, path)
    temp_ref_c = _number(section.get("temp_ref_c", 25.0), f"{triad}.temp_ref_c", path)
    values: dict[str, np.ndarray] = {}
    for group, _, kind in _GROUPS:
        comps = _components(kind)
        key = _file_key(triad, group)
        if key not in section:
            if group in _REQUIRED_GROUPS:
                _fail(f"missing key {triad}.{key}", path)
            # optional, but never silently: a file cut at a line end loses exactly these blocks
            log.warning("%s: no %s.%s: taken as zero", path if path is not None else "calibration", triad, key)
            human = np.zeros(len(comps))
        else:
            human = _vector(section, key, comps, triad, path)
        values[group] = human * _si_factor(triad, group)
        sd_key = _file_key(triad, group, sd=True)
        if sd_key in section and section[sd_key] is not None:
            sd = _vector(section, sd_key, comps, triad, path, nonneg=True)
            for comp, s in zip(comps, sd):
                sd_out[_flat_name(triad, group, comp)] = float(s)
    rep_key = _repeatability_key(triad)
    if rep_out is not None and section.get(rep_key) is not None:
        rep = _vector(section, rep_key, AXIS_NAMES, triad, path, nonneg=True)
        for comp, r in zip(AXIS_NAMES, rep):
            rep_out[_flat_name(triad, "bias", comp)] = float(r)
    misalign = np.zeros((3, 3))
    for (i, j), m in zip(MISALIGN_PAIRS, values["misalign"]):
        misalign[i, j] = m
    return TriadCalibration(bias=values["bias"], scale=values["scale"], misalign=misalign,
                            bias_temp=values["bias_temp"], scale_temp=values["scale_temp"],
                            temp_ref_c=temp_ref_c)


def _plain(value: Any, key: str, path) -> Any:
    """Provenance/observability values as plain YAML/JSON types (copied)."""
    if value is None or isinstance(value, (bool, str)):
        return value
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        return float(value)
    if isinstance(value, (_dt.datetime, _dt.date)):
        return value.isoformat()
    if isinstance(value, Mapping):
        return {str(k): _plain(v, f"{key}.{k}", path) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v, f"{key}[{n}]", path) for n, v in enumerate(value)]
    _fail(f"{key}: unsupported value of type {type(value).__name__}", path)


# ----------------------------------------------------------------------------------------------
# public API


def calibration_from_dict(d: Mapping[str, Any], path: str | os.PathLike | None = None) -> Calibration:
    """Validate the file form of a calibration and convert it to SI.

    Parameters
    ----------
    d : mapping
        The YAML content (human units in the keys), as written by :func:`calibration_to_dict`.
    path : path-like, optional
        Named in error messages.

    Returns
    -------
    Calibration

    Raises
    ------
    Bins500Error
        Unknown key, missing key or component, wrong type, non-finite number, unsupported
        schema version; one line naming ``path`` and the dotted key.
    """
    d = _mapping(d, "calibration file", path)
    _check_keys(d, _TOP_KEYS, "", path)
    if "schema_version" not in d:
        _fail("missing key 'schema_version'", path)
    version = d["schema_version"]
    if isinstance(version, bool) or version != SCHEMA_VERSION:
        _fail(f"schema_version: unsupported {version!r} (this software reads {SCHEMA_VERSION})", path)

    unit = _mapping(d.get("unit", {}), "unit", path)
    _check_keys(unit, _UNIT_KEYS, "unit", path)
    for key in _UNIT_KEYS:
        if key in unit and not isinstance(unit[key], (str, int)):
            _fail(f"unit.{key}: expected a string, got {type(unit[key]).__name__}", path)
    serial = str(unit.get("serial", "unknown"))

    provenance = _plain(_mapping(d.get("provenance", {}) or {}, "provenance", path), "provenance", path)
    kind = provenance.get("kind")
    if kind is not None and kind not in PROVENANCE_KINDS:
        _fail(f"provenance.kind: {kind!r} is not one of {', '.join(PROVENANCE_KINDS)}", path)
    # Calibration has no model field: the unit model travels in provenance["unit_model"]
    if "model" in unit and str(unit["model"]) != "unknown":
        provenance.setdefault("unit_model", str(unit["model"]))

    sd: dict[str, float] = {}
    rep: dict[str, float] = {}
    triads = {}
    for triad in TRIADS:
        if triad not in d:
            _fail(f"missing section {triad!r}", path)
        triads[triad] = _triad_from_dict(triad, d[triad], path, sd, rep)

    observability = _plain(_mapping(d.get("observability", {}) or {}, "observability", path),
                           "observability", path)
    for name, entry in observability.items():
        if name not in PARAMETER_NAMES:
            _fail(f"unknown key observability.{name!r} (expected a parameter name such as "
                  f"'gyro_scale_z_ppm')", path)
        _mapping(entry, f"observability.{name}", path)

    sd_ordered = {name: sd[name] for name in PARAMETER_NAMES if name in sd}
    return Calibration(gyro=triads["gyro"], accel=triads["accel"], unit_serial=serial,
                       sd=sd_ordered, provenance=provenance, observability=observability, bias_repeatability=rep)


def _round(value: float) -> float:
    out = float(f"{float(value):.{_FILE_DIGITS}g}")
    return 0.0 if out == 0.0 else out  # no "-0.0" in files


def calibration_to_dict(cal: Calibration) -> dict[str, Any]:
    """The file form of a calibration (human units in the keys, plain Python types).

    The inverse of :func:`calibration_from_dict`; values are rounded to 12 significant digits.
    The dict is what the MCAP metadata snapshot and the simulator's truth record hold.
    """
    provenance = copy.deepcopy(dict(cal.provenance))
    model = provenance.pop("unit_model", "unknown")
    out: dict[str, Any] = {"schema_version": SCHEMA_VERSION,
                           "unit": {"model": str(model), "serial": str(cal.unit_serial)},
                           "provenance": _plain(provenance, "provenance", None)}
    for triad in TRIADS:
        tc = cal.triad(triad)
        misalign = np.array([tc.misalign[i, j] for i, j in MISALIGN_PAIRS])
        si = {"bias": tc.bias, "scale": tc.scale, "misalign": misalign,
              "bias_temp": tc.bias_temp, "scale_temp": tc.scale_temp}
        section: dict[str, Any] = {"temp_ref_c": _round(tc.temp_ref_c)}
        for group, _, kind in _GROUPS:
            comps = _components(kind)
            factor = _from_si_factor(triad, group)
            section[_file_key(triad, group)] = {c: _round(v * factor) for c, v in zip(comps, si[group])}
            names = [_flat_name(triad, group, c) for c in comps]
            present = [n in cal.sd for n in names]
            if all(present):
                section[_file_key(triad, group, sd=True)] = {
                    c: _round(cal.sd[n]) for c, n in zip(comps, names)}
            elif any(present):
                missing = [n for n, p in zip(names, present) if not p]
                raise Bins500Error(f"calibration sd gives part of {triad}.{group} but lacks {missing}")
        rep_names = [_flat_name(triad, "bias", c) for c in AXIS_NAMES]
        if all(n in cal.bias_repeatability for n in rep_names):
            section[_repeatability_key(triad)] = {c: _round(cal.bias_repeatability[n])
                                                  for c, n in zip(AXIS_NAMES, rep_names)}
        elif any(n in cal.bias_repeatability for n in rep_names):
            raise Bins500Error(f"calibration bias_repeatability gives part of {triad} but not every axis")
        out[triad] = section
    out["observability"] = _plain(dict(cal.observability), "observability", None)
    return out


def flat_parameters(cal: Calibration) -> dict[str, float]:
    """Every parameter in its human unit under its flat name, in :data:`PARAMETER_NAMES` order."""
    d = calibration_to_dict(cal)
    out: dict[str, float] = {}
    for triad in TRIADS:
        for group, _, kind in _GROUPS:
            block = d[triad][_file_key(triad, group)]
            for comp in _components(kind):
                out[_flat_name(triad, group, comp)] = block[comp]
    return out


def calibration_from_flat(values: Mapping[str, float], *, base: Calibration | None = None,
                          sd: Mapping[str, float] | None = None, **fields: Any) -> Calibration:
    """Build a calibration from flat human-unit parameters over ``base`` (default: identity).

    Unknown names raise :class:`Bins500Error`; names absent keep the value of ``base``.
    ``sd`` replaces the sigmas given; further keyword arguments (``unit_serial``, ``provenance``,
    ``observability``) replace those fields.
    """
    base = base if base is not None else Calibration()
    d = calibration_to_dict(base)
    d["observability"] = {}
    for name, value in values.items():
        if name not in PARAMETER_NAMES:
            raise Bins500Error(f"unknown calibration parameter {name!r}")
        triad, rest = name.split("_", 1)
        for group, _, kind in _GROUPS:
            suffix = _unit_suffix(triad, group)
            for comp in _components(kind):
                if rest == f"{group}_{comp}_{suffix}":
                    d[triad][_file_key(triad, group)][comp] = float(value)
    cal = calibration_from_dict(d)
    new_sd = dict(base.sd)
    for name, value in (sd or {}).items():
        if name not in PARAMETER_NAMES:
            raise Bins500Error(f"unknown calibration parameter {name!r} in sd")
        new_sd[name] = float(value)
    changes = {"sd": {n: new_sd[n] for n in PARAMETER_NAMES if n in new_sd},
               "unit_serial": base.unit_serial, "provenance": dict(base.provenance),
               "observability": dict(base.observability)}
    changes.update(fields)
    return dataclasses.replace(cal, **changes)


def load_calibration(path: str | os.PathLike) -> Calibration:
    """Read and validate a calibration file (``yaml.safe_load`` only).

    Raises
    ------
    Bins500Error
        File missing or unreadable, not YAML, or failing validation (see :func:`calibration_from_dict`).
    """
    path = Path(path)

    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise Bins500Error("calibration file not found", path) from None
    except OSError as exc:
        raise Bins500Error(f"cannot read calibration file: {exc.strerror}", path) from None
    try:
        content = safe_load_yaml(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}" if mark is not None else ""
        raise Bins500Error(f"not valid YAML{where}: {getattr(exc, 'problem', exc)}", path) from None
    if content is None:
        raise Bins500Error("calibration file is empty", path)
    return calibration_from_dict(content, path)


class _FileDumper(yaml.SafeDumper):
    """Safe dumper that keeps key order and writes None as ``null``."""


def _represent_none(dumper, _value):
    return dumper.represent_scalar("tag:yaml.org,2002:null", "null")


class _Inline(dict):
    """A mapping written in flow style (``{x: 1.0, y: 2.0, z: 3.0}``)."""


def _represent_inline(dumper, value):
    return dumper.represent_mapping("tag:yaml.org,2002:map", value.items(), flow_style=True)


_FileDumper.add_representer(type(None), _represent_none)
_FileDumper.add_representer(_Inline, _represent_inline)


def _inline_leaves(value: Any) -> Any:
    """Mark mappings of numbers only (the parameter vectors) for flow style."""
    if isinstance(value, Mapping):
        if value and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value.values()):
            return _Inline(value)
        return {k: _inline_leaves(v) for k, v in value.items()}
    return value


def dump_yaml_text(content: Mapping[str, Any]) -> str:
    """YAML text of a calibration dict: block layout, parameter vectors inline (``{x: .., y: ..}``)."""
    content = _inline_leaves(dict(content))
    content["unit"] = _Inline(content["unit"]) if isinstance(content.get("unit"), dict) else content.get("unit")
    return yaml.dump(content, Dumper=_FileDumper, sort_keys=False, default_flow_style=False,
                     width=110, allow_unicode=True)


def save_calibration(cal: Calibration, path: str | os.PathLike, *, overwrite: bool = False,
                     header: str | None = None) -> None:
    """Write a calibration file atomically.

    Parameters
    ----------
    cal : Calibration
    path : path-like
    overwrite : bool
        Without it an existing file is refused with :class:`Bins500Error` (exit code 3).
    header : str, optional
        Comment lines written above the content (each prefixed with ``# ``).
    """
    content = calibration_to_dict(cal)
    text = dump_yaml_text(content)
    if header:
        text = "".join(f"# {line}\n" for line in header.splitlines()) + text
    atomic_write_text(path, text, overwrite=overwrite)


def new_provenance(kind: str, *, source_recording_sha256: str | None = None,
                   parent_calibration_sha256: str | None = None, notes: str | None = None,
                   **extra: Any) -> dict[str, Any]:
    """A provenance mapping with creation time (UTC, ISO 8601) and software version filled in."""
    if kind not in PROVENANCE_KINDS:
        raise Bins500Error(f"provenance kind {kind!r} is not one of {', '.join(PROVENANCE_KINDS)}")
    out = {"kind": kind,
           "created_utc": _dt.datetime.now(_dt.timezone.utc).replace(microsecond=0).isoformat(),
           "software": f"bins500-graph {__version__}",
           "source_recording_sha256": source_recording_sha256,
           "parent_calibration_sha256": parent_calibration_sha256,
           "notes": notes}
    out.update(extra)
    return out


def demo_factory_path() -> Path:
    """Path of the demo unit's factory calibration shipped as package data."""
    return Path(__file__).resolve().parents[1] / "data" / "calib" / "demo-unit-factory.yaml"


def load_demo_factory() -> Calibration:
    """The demo unit's factory calibration (package data)."""
    return load_calibration(demo_factory_path())


def calibration_for(rec, calibration: Calibration | None = None) -> Calibration:
    """The calibration the prefilter applies to a recording: ``calibration`` when given, else the
    factory snapshot the recording carries, else the identity (with a warning)."""
    if calibration is not None:
        return calibration
    if rec.meta.factory_calibration:
        return calibration_from_dict(rec.meta.factory_calibration)
    log.warning("no calibration given and the recording has no factory snapshot: identity calibration")
    return IDENTITY
