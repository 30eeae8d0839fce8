"""ROS 2 parameter files without ROS: read, flatten to dotted names, nest back.

A ROS 2 parameter file maps node names (``/**``, ``/controller``, ...) to
``ros__parameters`` mappings; nested mappings are dotted parameter names
(``estimator: {q_gyro: 1e-6}`` is the parameter ``estimator.q_gyro``). The plant, the sensor
models, the flight software and the SIL configuration all read and write such files, so this
one module does it for all of them (no rclpy import: the cores use it in-process too).
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import yaml

__all__ = ["flatten", "load_yaml", "load_yaml_file", "nest", "read_param_file"]

#: libyaml's parser when PyYAML has it (about 10x faster on our files; the same safe
#: constructor and resolver as ``yaml.SafeLoader``, so the same values and types).
_LOADER = getattr(yaml, "CSafeLoader", yaml.SafeLoader)


def load_yaml(text: str) -> Any:
    """``yaml.safe_load(text)``, with libyaml's parser when available."""
    return yaml.load(text, Loader=_LOADER)


def flatten(d: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """``{"a": {"b": 1}, "c": 2}`` -> ``{"a.b": 1, "c": 2}`` (insertion order kept)."""
    out: dict[str, Any] = {}
    for key, value in d.items():
        name = f"{prefix}.{key}" if prefix else str(key)
        if isinstance(value, Mapping):
            out.update(flatten(value, name))
        else:
            out[name] = value
    return out


def nest(flat: Mapping[str, Any]) -> dict[str, Any]:
    """Inverse of :func:`flatten`; tuples become lists (what a YAML file holds)."""
    out: dict[str, Any] = {}
    for key, value in flat.items():
        node = out
        *parents, leaf = key.split(".")
        for p in parents:
            child = node.setdefault(p, {})
            if not isinstance(child, dict):
                raise ValueError(f"{key}: {p!r} is both a parameter and a group of parameters")
            node = child
        node[leaf] = list(value) if isinstance(value, tuple) else value
    return out


def load_yaml_file(path: str | Path, what: str) -> Any:
    """The YAML document of a file; ``ValueError`` with one line naming ``what``, the file and,
    for broken YAML, the line and column."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        why = getattr(exc, "strerror", None) or str(exc)
        raise ValueError(f"{what} {p}: cannot be read ({why})") from exc
    try:
        return load_yaml(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        raise ValueError(f"{what} {p}: not valid YAML{where}: {problem}") from exc


def read_param_file(
    path: str | Path, what: str = "parameter file", *, allow_plain: bool = False
) -> dict[str, Any]:
    """Read a ROS 2 parameter file and return its parameters flattened to dotted names.

    Every ``ros__parameters`` section is merged in file order (later ones win), whatever node
    key it sits under. ``allow_plain`` also accepts a bare mapping of parameters (no node key).
    Raises ``ValueError`` with one line naming ``what``, the file and, for broken YAML, the line
    and column.
    """
    p = Path(path)
    doc = load_yaml_file(p, what)
    if doc is None:
        doc = {}
    if not isinstance(doc, dict):
        raise ValueError(
            f"{what} {p}: expected a mapping '<node>: ros__parameters: ...' at the top level, "
            f"got {type(doc).__name__}"
        )
    sections = [
        body for body in doc.values() if isinstance(body, dict) and "ros__parameters" in body
    ]
    if not sections and allow_plain:
        return flatten(doc)
    out: dict[str, Any] = {}
    for node, body in doc.items():
        if not isinstance(body, dict) or "ros__parameters" not in body:
            raise ValueError(f"{what} {p}: node entry {node!r} has no 'ros__parameters' mapping")
        params = body["ros__parameters"] or {}
        if not isinstance(params, dict):
            raise ValueError(f"{what} {p}: 'ros__parameters' of {node!r} is not a mapping")
        out.update(flatten(params))
    return out
