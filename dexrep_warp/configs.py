"""The one override path for every config (env, agent): typed ``key=value`` assignments, and round trips to JSON.

    cfg = apply_overrides(cfg, ["env.scene.solver.nconmax=150", "agent.algorithm.gamma=0.99"])
    saved = dataclasses.asdict(cfg)                 # run_config.json
    cfg = from_dict(type(cfg), saved)               # back (lists -> tuples, nested dataclasses rebuilt)

A key walks dataclass fields, dict keys and tuple indices (``env.scene.hands.0.drive.wrist_stiffness``). A value is a
Python literal (a bare word is a string) checked against the field's type: a string for a float, 1.5 for an int or a
3-tuple for a 2-tuple is a one-line ``ConfigError`` naming the key. Frozen dataclasses are rebuilt with the change.
"""

from __future__ import annotations

import ast
import dataclasses
import math
import types
import typing
from typing import Any


class ConfigError(ValueError):
    """A bad override or a saved config that does not fit: the message names the key and what it takes."""


def _hints(cls) -> dict[str, Any]:
    return typing.get_type_hints(cls)


def _describe(tp) -> str:
    return getattr(tp, "__name__", None) or str(tp).replace("typing.", "")


def _split_optional(tp):
    """(inner type, whether None is allowed) of ``X | None``."""
    args = typing.get_args(tp)
    if typing.get_origin(tp) in (typing.Union, types.UnionType) and type(None) in args:
        rest = [a for a in args if a is not type(None)]
        inner = rest[0]
        for r in rest[1:]:
            inner = inner | r
        return inner, True
    return tp, False


def check_value(tp, value, key: str):
    """``value`` converted to ``tp`` (int -> float, list -> tuple), or a ConfigError naming ``key``."""
    inner, optional = _split_optional(tp)
    if value is None:
        if optional or tp is Any:
            return None
        raise ConfigError(f"{key}: None is not a {_describe(tp)}")
    tp = inner
    if tp is Any:
        return value
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        for option in typing.get_args(tp):
            try:
                return check_value(option, value, key)
            except ConfigError:
                continue
        raise ConfigError(f"{key}: {value!r} is none of {_describe(tp)}")
    if tp is bool:
        if isinstance(value, bool):
            return value
        raise ConfigError(f"{key}: {value!r} is not a bool; use True or False")
    if tp is int:
        if isinstance(value, int) and not isinstance(value, bool):
            return value
        raise ConfigError(f"{key}: {value!r} is not an int")
    if tp is float:
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            if not math.isfinite(value):
                raise ConfigError(f"{key}: {value!r} is not a finite number")
            return float(value)
        raise ConfigError(f"{key}: {value!r} is not a number")
    if tp is str:
        if isinstance(value, str):
            return value
        raise ConfigError(f"{key}: {value!r} is not a string")
    if origin is tuple:
        args = typing.get_args(tp)
        if not isinstance(value, (tuple, list)):
            raise ConfigError(f"{key}: {value!r} is not a tuple")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(check_value(args[0], v, f"{key}.{i}") for i, v in enumerate(value))
        if len(value) != len(args):
            raise ConfigError(f"{key}: {value!r} has {len(value)} items, the field takes {len(args)}")
        return tuple(check_value(a, v, f"{key}.{i}") for i, (a, v) in enumerate(zip(args, value)))
    if origin is list:
        (arg,) = typing.get_args(tp) or (Any,)
        if not isinstance(value, (tuple, list)):
            raise ConfigError(f"{key}: {value!r} is not a list")
        return [check_value(arg, v, f"{key}.{i}") for i, v in enumerate(value)]
    if origin is dict or tp is dict:
        if not isinstance(value, dict):
            raise ConfigError(f"{key}: {value!r} is not a dict")
        return dict(value)
    if dataclasses.is_dataclass(tp):
        if isinstance(value, tp):
            return value
        if isinstance(value, dict):
            return from_dict(tp, value, key)
        names = [f.name for f in dataclasses.fields(tp)]
        raise ConfigError(f"{key} is a group of settings ({tp.__name__}); set one of its fields: {names}")
    return value


def from_dict(cls, data: dict, where: str = "config"):
    """An instance of the dataclass ``cls`` from ``dataclasses.asdict`` output (e.g. run_config.json)."""
    if not isinstance(data, dict):
        raise ConfigError(f"{where}: expected the fields of {cls.__name__}, got {data!r}")
    hints = _hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - names)
    if unknown:
        raise ConfigError(f"{where}: unknown field(s) {unknown} for {cls.__name__} (a run of another version?)")
    values = {k: check_value(hints[k], v, f"{where}.{k}") for k, v in data.items()}
    return cls(**values)


def _parse(raw: str):
    try:
        return ast.literal_eval(raw)
    except (ValueError, SyntaxError):
        return raw  # a bare word: a string


def _set(node, path: list[str], value, key: str):
    """``node`` with ``path`` set to ``value`` (checked); dataclasses mutated in place or, if frozen, rebuilt."""
    head, rest = path[0], path[1:]
    if dataclasses.is_dataclass(node):
        fields = {f.name: f for f in dataclasses.fields(node)}
        if head not in fields:
            where = key[: len(key) - len(".".join(path))].rstrip(".") or "the root"
            raise ConfigError(f"{key}: {type(node).__name__} ({where}) has no field {head!r}; fields: {list(fields)}")
        tp = _hints(type(node))[head]
        child = getattr(node, head)
        new = check_value(tp, value, key) if not rest else _set(child, rest, value, key)
        if node.__dataclass_params__.frozen:
            return dataclasses.replace(node, **{head: new})
        setattr(node, head, new)
        return node
    if isinstance(node, dict):
        if not rest:
            node = dict(node)
            node[head] = value
            return node
        if head not in node:
            raise ConfigError(f"{key}: no entry {head!r}; entries: {list(node)}")
        node = dict(node)
        node[head] = _set(node[head], rest, value, key)
        return node
    if isinstance(node, (tuple, list)):
        if not head.isdigit() or int(head) >= len(node):
            raise ConfigError(f"{key}: {head!r} is not an index of these {len(node)} items")
        items = list(node)
        if not rest:
            raise ConfigError(f"{key}: set the whole tuple ({key.rsplit('.', 1)[0]}=(...)) or a field of an item")
        items[int(head)] = _set(items[int(head)], rest, value, key)
        return type(node)(items)
    raise ConfigError(f"{key}: {path[0]!r} is below a plain value ({node!r})")


def apply_overrides(root, assignments, prefix: str = ""):
    """``key=value`` overrides applied to the dataclass ``root`` (in place where mutable); returns the root."""
    for item in assignments:
        if "=" not in item:
            raise ConfigError(f"--set {item!r}: use key=value, e.g. env.scene.solver.nconmax=150")
        key, raw = item.split("=", 1)
        key = key.strip()
        if not key:
            raise ConfigError(f"--set {item!r}: the key is empty")
        root = _set(root, key.split("."), _parse(raw), prefix + key)
    return root
