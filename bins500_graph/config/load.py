"""Configuration: one YAML file with a section per stage; defaults < file < command-line overrides.

Every section's defaults live in ``bins500_graph/data/config/<section>.yaml`` (package data); the
sections are discovered from the files found there, so a stage adds its section by adding a file.
The defaults *are* the schema:

- a key absent from the defaults is unknown and rejected (one line naming the file and dotted key);
- a value must have the type of its default: ``int`` is accepted where a ``float`` is expected (never
  ``bool``), a ``float`` with an integral value where an ``int`` is expected is rejected; strings,
  booleans and ``null`` must match; numbers must be finite;
- a list default is a vector: a value must be a list of the same length with elements of the
  defaults' types (an empty default list accepts any list);
- a mapping default is a nested section, validated recursively; an empty mapping default is
  free-form (any mapping is accepted and kept verbatim);
- keys keep their unit suffixes (``imu_rate_hz``); each section is converted to SI once, by the
  ``from_config`` classmethod of its settings in this package (``config/<section>.py``).

A defaults file may carry one reserved mapping ``_schema`` that refines the rules for some keys
(dotted keys inside the section), for what a default value alone cannot say::

    _schema:
      method: {choices: [rate, two_sample, high_order]}
      imu_rate_hz: {type: float, nullable: true, min: 0.0}   # default null: says what else is valid
      outage_lengths_s: {length: any}                        # a list of any length

(``type``: float, int, str, bool, list, mapping, or ``switch``: a string or a boolean, for keys such as
``enabled: auto`` whose ``choices`` are ``[auto, true, false]``; ``nullable``; ``choices``; ``min``/``max``;
``length: any``).  A ``null`` default without a ``_schema`` entry accepts ``null`` or any finite
scalar.  The ``_schema`` mapping is not part of the loaded configuration.

A configuration file is a mapping ``{section: {key: value}}`` plus an optional top-level
``provenance:`` mapping that is kept verbatim but not validated (and not hashed by
:func:`config_hash`).  Overrides (command-line flags) are a nested dict or dotted keys
(``{"strapdown.method": "rate"}``), validated like the file; ``None`` values in overrides mean
"flag not given" and are skipped.

References
----------
The "defaults define the schema" pattern follows Hydra's structured configs and OmegaConf's
merge semantics (Yadan, O. (2019). Hydra - a framework for elegantly configuring complex
applications. GitHub, facebookresearch/hydra).
"""

from __future__ import annotations

import copy
import hashlib
import json
import math
import os
from functools import lru_cache
from pathlib import Path
from typing import Any, Mapping

import yaml

from bins500_graph.base.errors import Bins500Error
from bins500_graph.base.files import atomic_write_text

CONFIG_DATA_DIR = Path(__file__).resolve().parents[1] / "data" / "config"
PROVENANCE_KEY = "provenance"
SCHEMA_KEY = "_schema"
_TYPES = {"float": float, "int": int, "str": str, "bool": bool, "list": list, "mapping": dict, "switch": (str, bool)}
_SCHEMA_FIELDS = ("type", "nullable", "choices", "min", "max", "length")
_CLI = "command line"


MAX_YAML_DEPTH = 64  # nesting levels (after alias expansion); real files use fewer than 8
MAX_YAML_NODES = 100_000  # scalars + collections after alias expansion; real files hold a few hundred


class _BoundedSafeLoader(yaml.SafeLoader):
    """``yaml.SafeLoader`` that refuses documents which would expand without bound.

    Deep nesting would overflow Python's recursion (a ``RecursionError``, not a ``YAMLError``),
    and aliases of collections (the "billion laughs" pattern) or a collection that contains itself
    build a small object graph that every later walk (copy, JSON, hashing) expands exponentially
    or forever.  Both are refused at load time with a ``yaml.composer.ComposerError``.
    """

    _depth = 0

    def compose_node(self, parent, index):
        if self._depth >= MAX_YAML_DEPTH:
            raise yaml.composer.ComposerError(None, None, f"nested deeper than {MAX_YAML_DEPTH} levels",
                                              self.peek_event().start_mark)
        self._depth += 1
        try:
            return super().compose_node(parent, index)
        finally:
            self._depth -= 1

    def compose_document(self):
        node = super().compose_document()
        _check_expanded_size(node)
        return node


def _yaml_children(node) -> list:
    if isinstance(node, yaml.SequenceNode):
        return list(node.value)
    if isinstance(node, yaml.MappingNode):
        return [x for pair in node.value for x in pair]
    return []


def _check_expanded_size(root) -> None:
    """Size and depth of the node graph as a tree (aliases expanded), without expanding it."""
    done: dict[int, tuple[int, int]] = {}  # id(node) -> (expanded nodes, depth)
    on_path: set[int] = set()
    stack = [(root, False)]
    while stack:
        node, leaving = stack.pop()
        key = id(node)
        if leaving:
            children = _yaml_children(node)
            size = 1 + sum(done[id(c)][0] for c in children)
            depth = 1 + max((done[id(c)][1] for c in children), default=0)
            on_path.discard(key)
            done[key] = (size, depth)
            if size > MAX_YAML_NODES or depth > MAX_YAML_DEPTH:
                raise yaml.composer.ComposerError(
                    None, None, f"expands (through aliases) to more than {MAX_YAML_NODES} nodes or "
                    f"{MAX_YAML_DEPTH} levels", node.start_mark)
            continue
        if key in done:
            continue
        if key in on_path:
            raise yaml.composer.ComposerError(None, None, "a collection contains itself (recursive alias)",
                                              node.start_mark)
        on_path.add(key)
        stack.append((node, True))
        stack.extend((c, False) for c in _yaml_children(node) if id(c) not in done)


def safe_load_yaml(text: str) -> Any:
    """``yaml.safe_load`` with bounds: refuses nesting deeper than :data:`MAX_YAML_DEPTH`, documents
    that expand through aliases to more than :data:`MAX_YAML_NODES` nodes, and recursive aliases.

    Raises ``yaml.YAMLError`` (a ``ComposerError``) like ``yaml.safe_load`` does for bad YAML.
    Python tags (``!!python/object``) are refused as by ``yaml.safe_load``.
    """
    return yaml.load(text, Loader=_BoundedSafeLoader)  # noqa: S506 - a SafeLoader subclass


def read_yaml(path: Path, what: str) -> Any:
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise Bins500Error(f"{what} not found", path) from None
    except OSError as exc:
        raise Bins500Error(f"cannot read {what}: {exc.strerror}", path) from None
    try:
        return safe_load_yaml(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}" if mark is not None else ""
        raise Bins500Error(f"not valid YAML{where}: {getattr(exc, 'problem', exc)}", path) from None


@lru_cache(maxsize=8)
def _load_defaults(folder: str) -> tuple[dict[str, Any], dict[str, dict[str, dict]]]:
    """Defaults and ``_schema`` refinements of every section found in ``folder``."""
    defaults: dict[str, Any] = {}
    schemas: dict[str, dict[str, dict]] = {}
    for path in sorted(Path(folder).glob("*.yaml")):
        section = path.stem
        if section == PROVENANCE_KEY:
            raise Bins500Error("a defaults section may not be called 'provenance'", path)
        content = read_yaml(path, "configuration defaults")
        content = {} if content is None else content
        if not isinstance(content, Mapping):
            raise Bins500Error("configuration defaults must be a mapping", path)
        content = dict(content)
        schema = content.pop(SCHEMA_KEY, None) or {}
        if not isinstance(schema, Mapping):
            raise Bins500Error(f"{SCHEMA_KEY} must be a mapping", path)
        for key, rule in schema.items():
            if not isinstance(rule, Mapping) or any(f not in _SCHEMA_FIELDS for f in rule):
                raise Bins500Error(f"{SCHEMA_KEY}.{key}: rule must be a mapping of {_SCHEMA_FIELDS}", path)
            if rule.get("type") is not None and rule["type"] not in _TYPES:
                raise Bins500Error(f"{SCHEMA_KEY}.{key}: unknown type {rule['type']!r}", path)
            _lookup(content, key.split("."), path, f"{section}.{SCHEMA_KEY}.{key}")
        defaults[section] = content
        schemas[section] = {str(k): dict(v) for k, v in schema.items()}
        # the defaults must satisfy their own schema
        _validate_section(content, content, schemas[section], section, "", path)
    return defaults, schemas


def _lookup(tree: Mapping, parts: list[str], path, dotted: str) -> Any:
    node: Any = tree
    for part in parts:
        if not isinstance(node, Mapping) or part not in node:
            raise Bins500Error(f"{dotted}: no such key in the defaults", path)
        node = node[part]
    return node


def section_names(folder: str | os.PathLike | None = None) -> tuple[str, ...]:
    """Names of the configuration sections (one per defaults file), sorted."""
    return tuple(_load_defaults(str(folder or CONFIG_DATA_DIR))[0])


def default_config(folder: str | os.PathLike | None = None) -> dict[str, Any]:
    """The defaults of every section (a fresh deep copy)."""
    return copy.deepcopy(_load_defaults(str(folder or CONFIG_DATA_DIR))[0])


def _type_name(value: Any) -> str:
    if value is None:
        return "null"
    if isinstance(value, bool):
        return "bool"
    if isinstance(value, int):
        return "int"
    if isinstance(value, float):
        return "float"
    if isinstance(value, str):
        return "str"
    if isinstance(value, (list, tuple)):
        return "list"
    if isinstance(value, Mapping):
        return "mapping"
    return type(value).__name__


def _check_scalar(value: Any, expected: str, dotted: str, source) -> Any:
    """Check a scalar against an expected type name; returns the normalised value."""
    got = _type_name(value)
    if expected == "float":
        if got not in ("float", "int"):
            raise Bins500Error(f"{dotted}: expected a number, got {got} {value!r}", source)
        out = float(value)
        if not math.isfinite(out):
            raise Bins500Error(f"{dotted}: non-finite number {value!r}", source)
        return out
    if got != expected:
        raise Bins500Error(f"{dotted}: expected {expected}, got {got} {value!r}", source)
    return value


def _validate_value(value: Any, default: Any, rule: Mapping, dotted: str, source,
                    schema: Mapping, section: str, prefix: str) -> Any:
    expected = rule.get("type") or _type_name(default)
    if value is None:
        if default is None or rule.get("nullable"):
            return None
        raise Bins500Error(f"{dotted}: null is not allowed (expected {expected})", source)
    if expected == "null":  # null default without a rule: any finite scalar
        got = _type_name(value)
        if got not in ("float", "int", "str", "bool"):
            raise Bins500Error(f"{dotted}: expected a scalar or null, got {got}", source)
        out = _check_scalar(value, "float", dotted, source) if got in ("float", "int") else value
    elif expected == "switch":  # a string or a boolean (``enabled: auto | true | false``)
        if _type_name(value) not in ("str", "bool"):
            raise Bins500Error(f"{dotted}: expected a string or a boolean, got {_type_name(value)} {value!r}", source)
        out = value
    elif expected == "mapping":
        if not isinstance(value, Mapping):
            raise Bins500Error(f"{dotted}: expected a mapping, got {_type_name(value)}", source)
        if isinstance(default, Mapping) and default:
            out = _validate_section(value, default, schema, section, prefix, source)
        else:
            out = copy.deepcopy(dict(value))
    elif expected == "list":
        if not isinstance(value, (list, tuple)):
            raise Bins500Error(f"{dotted}: expected a list, got {_type_name(value)}", source)
        default_list = list(default) if isinstance(default, (list, tuple)) else []
        if default_list and rule.get("length") != "any" and len(value) != len(default_list):
            raise Bins500Error(f"{dotted}: expected a list of {len(default_list)}, got {len(value)}",
                               source)
        if default_list:
            elem = _type_name(default_list[0])
            out = [_check_scalar(v, elem, f"{dotted}[{n}]", source) if elem in ("float", "int", "str", "bool")
                   else copy.deepcopy(v) for n, v in enumerate(value)]
        else:
            out = copy.deepcopy(list(value))
    else:
        out = _check_scalar(value, expected, dotted, source)
    if "choices" in rule and out not in rule["choices"]:
        raise Bins500Error(f"{dotted}: {out!r} is not one of {', '.join(map(str, rule['choices']))}", source)
    if "min" in rule and isinstance(out, (int, float)) and out < rule["min"]:
        raise Bins500Error(f"{dotted}: {out!r} is below the minimum {rule['min']!r}", source)
    if "max" in rule and isinstance(out, (int, float)) and out > rule["max"]:
        raise Bins500Error(f"{dotted}: {out!r} is above the maximum {rule['max']!r}", source)
    return out


def _validate_section(values: Mapping, defaults: Mapping, schema: Mapping, section: str, prefix: str,
                      source) -> dict[str, Any]:
    """Validate ``values`` against ``defaults`` (recursively); returns the normalised values."""
    out: dict[str, Any] = {}
    for key, value in values.items():
        local = f"{prefix}{key}"
        dotted = f"{section}.{local}"
        if key not in defaults:
            allowed = ", ".join(str(k) for k in defaults)
            raise Bins500Error(f"unknown key {dotted!r} (allowed: {allowed})", source)
        out[key] = _validate_value(value, defaults[key], schema.get(local, {}), dotted, source,
                                   schema, section, f"{local}.")
    return out


def _merge(base: dict, update: Mapping) -> dict:
    """Deep merge: mappings merge key by key (nested sections), everything else replaces."""
    out = dict(base)
    for key, value in update.items():
        if isinstance(value, Mapping) and isinstance(out.get(key), Mapping) and out.get(key):
            out[key] = _merge(dict(out[key]), value)
        else:
            out[key] = copy.deepcopy(value)
    return out


def _expand_dotted(overrides: Mapping[str, Any]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in overrides.items():
        if value is None:
            continue  # flag not given
        parts = str(key).split(".")
        if isinstance(value, Mapping):
            value = _expand_dotted(value)
            if not value:
                continue
        node = out
        for part in parts[:-1]:
            node = node.setdefault(part, {})
            if not isinstance(node, dict):
                raise Bins500Error(f"override {key!r} conflicts with another override", _CLI)
        if isinstance(value, dict) and isinstance(node.get(parts[-1]), dict):
            node[parts[-1]] = _merge(node[parts[-1]], value)
        else:
            node[parts[-1]] = value
    return out


def _validate_tree(tree: Any, source, defaults: Mapping, schemas: Mapping, allow_provenance: bool) -> dict:
    if tree is None:
        return {}
    if not isinstance(tree, Mapping):
        raise Bins500Error(f"a configuration must be a mapping of sections, got {_type_name(tree)}", source)
    out: dict[str, Any] = {}
    for section, values in tree.items():
        if section == PROVENANCE_KEY and allow_provenance:
            if not isinstance(values, Mapping):
                raise Bins500Error("provenance: expected a mapping", source)
            out[PROVENANCE_KEY] = copy.deepcopy(dict(values))
            continue
        if section not in defaults:
            raise Bins500Error(f"unknown section {section!r} (sections: {', '.join(defaults)})", source)
        if values is None:
            continue
        if not isinstance(values, Mapping):
            raise Bins500Error(f"{section}: expected a mapping, got {_type_name(values)}", source)
        out[section] = _validate_section(values, defaults[section], schemas[section], section, "", source)
    return out


def load_config(path: str | os.PathLike | None = None, overrides: Mapping[str, Any] | None = None,
                *, defaults_dir: str | os.PathLike | None = None) -> dict[str, Any]:
    """The merged, validated configuration: defaults < file ``path`` < ``overrides``.

    Parameters
    ----------
    path : path-like, optional
        Configuration YAML (sections and an optional ``provenance`` mapping).
    overrides : dict, optional
        Command-line values, nested (``{"strapdown": {"method": "rate"}}``) or dotted
        (``{"strapdown.method": "rate"}``); ``None`` values are skipped.
    defaults_dir : path-like, optional
        Folder of the section defaults (tests); default the package data folder.

    Returns
    -------
    dict
        ``{section: {key: value}}`` for every section (keys keep their unit suffixes), plus
        ``provenance`` when the file has one.

    Raises
    ------
    Bins500Error
        Unreadable file, unknown section or key, wrong type or length; one line naming the file
        (or "command line") and the dotted key.
    """
    defaults, schemas = _load_defaults(str(defaults_dir or CONFIG_DATA_DIR))
    cfg = copy.deepcopy(defaults)
    if path is not None:
        content = read_yaml(Path(path), "configuration file")
        cfg = _merge(cfg, _validate_tree(content, path, defaults, schemas, allow_provenance=True))
    if overrides:
        expanded = _expand_dotted(overrides)
        cfg = _merge(cfg, _validate_tree(expanded, _CLI, defaults, schemas, allow_provenance=False))
    return cfg


def validate_config(cfg: Mapping[str, Any], source: str = "configuration",
                    *, defaults_dir: str | os.PathLike | None = None) -> dict[str, Any]:
    """Validate an in-memory configuration (e.g. a sweep variant) and merge it over the defaults."""
    defaults, schemas = _load_defaults(str(defaults_dir or CONFIG_DATA_DIR))
    return _merge(copy.deepcopy(defaults), _validate_tree(cfg, source, defaults, schemas, allow_provenance=True))


def _canonical(cfg: Mapping[str, Any]) -> str:
    content = {k: v for k, v in cfg.items() if k != PROVENANCE_KEY}
    return json.dumps(content, sort_keys=True, separators=(",", ":"), allow_nan=False, ensure_ascii=True)


def config_hash(cfg: Mapping[str, Any]) -> str:
    """Stable sha256 (hex) of the configuration's canonical JSON (sorted keys; provenance excluded).

    Ints and floats hash differently; :func:`load_config` normalises numbers to the defaults'
    types, so configurations that load equal hash equal.
    """
    return hashlib.sha256(_canonical(cfg).encode("ascii")).hexdigest()


def dump_config(cfg: Mapping[str, Any], path: str | os.PathLike, *, overwrite: bool = True) -> None:
    """Write a configuration as YAML atomically (temp file in the same folder + ``os.replace``).

    Raises :class:`Bins500Error` (exit code 3) if ``path`` exists and ``overwrite`` is false.
    """
    text = yaml.safe_dump(json.loads(json.dumps(dict(cfg))), sort_keys=False, default_flow_style=None,
                          width=110, allow_unicode=True)
    atomic_write_text(path, f"# bins500-graph configuration (config_hash {config_hash(cfg)[:12]})\n" + text,
                      overwrite=overwrite)
