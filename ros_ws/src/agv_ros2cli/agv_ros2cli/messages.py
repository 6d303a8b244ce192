"""ROS message types by name and messages to and from plain data (no node needed): what `topic
echo`, `topic pub` and `service call` need, without rosidl_runtime_py (not on the registries)."""

from __future__ import annotations

import importlib

import yaml


class TypeNameError(ValueError):
    pass


def type_class(name: str):
    """The Python class of 'pkg/msg/Type' (or 'pkg/Type', 'pkg/srv/Type')."""
    parts = name.split("/")
    if len(parts) == 2:
        parts = [parts[0], "msg", parts[1]]
    if len(parts) != 3 or not all(parts):
        raise TypeNameError(f"'{name}' is not a type name such as std_msgs/msg/String")
    pkg, kind, typ = parts
    try:
        return getattr(importlib.import_module(f"{pkg}.{kind}"), typ)
    except (ImportError, AttributeError) as exc:
        raise TypeNameError(f"unknown type '{name}' ({exc})") from None


def to_data(msg):
    """A message as nested dicts, lists and numbers (field order kept)."""
    if hasattr(msg, "get_fields_and_field_types"):
        return {field: to_data(getattr(msg, field)) for field in msg.get_fields_and_field_types()}
    if isinstance(msg, (bytes, bytearray)):
        return list(msg)
    if isinstance(msg, (list, tuple)) or type(msg).__name__ == "ndarray" or hasattr(msg, "typecode"):
        return [to_data(v) for v in msg]
    if hasattr(msg, "item"):            # numpy scalars
        return msg.item()
    return msg


def to_yaml(msg) -> str:
    """What `ros2 topic echo` prints for one message (then '---')."""
    return yaml.safe_dump(to_data(msg), sort_keys=False, default_flow_style=False, width=1000)


def fill(msg, values: dict):
    """Set the fields of ``msg`` from ``values`` (nested dicts for nested messages)."""
    if values is None:
        return msg
    if not isinstance(values, dict):
        raise TypeNameError(f"expected a mapping of fields for {type(msg).__name__}, got {values!r}")
    fields = msg.get_fields_and_field_types()
    for key, value in values.items():
        if key not in fields:
            raise TypeNameError(f"{type(msg).__name__} has no field '{key}' (fields: {', '.join(fields)})")
        current = getattr(msg, key)
        if hasattr(current, "get_fields_and_field_types"):
            fill(current, value)
        else:
            setattr(msg, key, value)
    return msg


def from_yaml(cls, text: str):
    """A message of ``cls`` from YAML such as "{data: 'hello'}" (empty: all defaults)."""
    try:
        values = yaml.safe_load(text) if text else {}
    except yaml.YAMLError as exc:
        raise TypeNameError(f"the values are not YAML: {exc}") from None
    return fill(cls(), values or {})


def field(msg, path: str):
    """The value at a dotted field path ('header.stamp.sec'); for `topic echo --field`."""
    value = msg
    for part in filter(None, path.split(".")):
        if not hasattr(value, part):
            raise TypeNameError(f"no field '{part}' in {type(value).__name__}")
        value = getattr(value, part)
    return value


def flatten(data, prefix="") -> list:
    """(name, value) of every leaf of ``to_data`` output, in order (for --csv)."""
    if isinstance(data, dict):
        out = []
        for k, v in data.items():
            out += flatten(v, f"{prefix}{k}.")
        return out
    if isinstance(data, list):
        out = []
        for i, v in enumerate(data):
            out += flatten(v, f"{prefix}{i}.")
        return out
    return [(prefix[:-1], data)]
