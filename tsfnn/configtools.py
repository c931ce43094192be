"""The generic configuration machinery: typed frozen dataclasses from TOML mappings and back, ``--set`` overrides.

Nothing here knows an experiment's sections: :mod:`tsfnn.config` composes them, each concept's module (the road's,
each controller's) defines its own dataclass with this module's :func:`from_mapping` and :func:`require`. This module
imports nothing from tsfnn, so every module can use it without an import cycle.

Every check raises :class:`ConfigError` whose message names the dotted key and the reason, e.g.
``plant.m_s: must be > 0, got -1.0``. The command line prints that one line and exits with code 2.
"""

from __future__ import annotations

import dataclasses
import difflib
import functools
import hashlib
import json
import math
import tomllib
import types
import typing
from pathlib import Path
from typing import Any, Literal, get_args, get_origin

__all__ = [
    "ConfigError",
    "unknown_key",
    "require",
    "require_positive",
    "coerce",
    "from_mapping",
    "to_mapping",
    "config_hash",
    "read_toml",
    "MAX_NESTING",
    "check_nesting",
    "nesting_error",
    "parse_overrides",
    "apply_overrides",
    "dumps_toml",
    "toml_value",
]


class ConfigError(ValueError):
    """An invalid configuration value. ``str(err)`` is one line: ``key: reason``."""

    def __init__(self, key: str, reason: str):
        self.key = key
        self.reason = reason
        super().__init__(f"{key}: {reason}" if key else reason)

    def under(self, prefix: str) -> "ConfigError":
        """The same error with ``prefix.`` in front of its key."""
        if not prefix:
            return self
        return ConfigError(f"{prefix}.{self.key}" if self.key else prefix, self.reason)


def require(condition: bool, key: str, reason: str) -> None:
    """Raise ``ConfigError(key, reason)`` unless ``condition``."""
    if not condition:
        raise ConfigError(key, reason)


def require_positive(obj: Any, *names: str) -> None:
    """Raise ConfigError for the first of ``obj``'s attributes ``names`` that is not > 0."""
    for name in names:
        value = getattr(obj, name)
        require(value > 0, name, f"must be > 0, got {value!r}")


def coerce(value: Any, tp: Any, key: str) -> Any:
    """Convert a TOML value to the annotated type, or raise ConfigError naming ``key``."""
    origin = get_origin(tp)
    if tp is Any:
        return value
    if origin in (typing.Union, types.UnionType):
        args = [a for a in get_args(tp) if a is not type(None)]
        if value is None:
            return None
        errors = []
        for a in args:
            try:
                return coerce(value, a, key)
            except ConfigError as err:
                errors.append(err.reason)
        raise ConfigError(key, "; or ".join(errors))
    if origin is Literal:
        allowed = get_args(tp)
        if value not in allowed:
            hint = ""
            if isinstance(value, str):
                close = [str(a) for a in allowed if str(a).lower() == value.lower()]  # 'c' -> 'C', 'rk4' -> 'RK4'
                close = close or difflib.get_close_matches(value, [str(a) for a in allowed], n=1)
                hint = f" (did you mean {close[0]!r}?)" if close else ""
            raise ConfigError(key, f"must be one of {', '.join(repr(a) for a in allowed)}, got {value!r}{hint}")
        return value
    if dataclasses.is_dataclass(tp):
        if isinstance(value, tp):
            return value
        if not isinstance(value, dict):
            raise ConfigError(key, f"must be a table, got {value!r}")
        return from_mapping(tp, value, key)
    if origin is tuple:
        args = get_args(tp)
        if not isinstance(value, (list, tuple)):
            raise ConfigError(key, f"must be an array, got {value!r}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(coerce(v, args[0], f"{key}.{i}") for i, v in enumerate(value))
        if len(value) != len(args):
            raise ConfigError(key, f"must have {len(args)} items, got {len(value)}")
        return tuple(coerce(v, a, f"{key}.{i}") for i, (v, a) in enumerate(zip(value, args)))
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(key, f"must be a number, got {value!r}")
        value = float(value)
        if not math.isfinite(value):
            raise ConfigError(key, f"must be finite, got {value!r}")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            if isinstance(value, float) and value.is_integer():
                return int(value)
            raise ConfigError(key, f"must be an integer, got {value!r}")
        return value
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(key, f"must be true or false, got {value!r}")
        return value
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(key, f"must be a string, got {value!r}")
        return value
    raise TypeError(f"unsupported config type {tp!r} for {key}")  # a bug in tsfnn, not in the input


def _toml_key(f: dataclasses.Field) -> str:
    """A field's TOML key: its name, or ``metadata["key"]`` where the key cannot be a Python name (``lambda``)."""
    return f.metadata.get("key", f.name)


@functools.cache
def _fields_of(cls: type) -> tuple[dict[str, Any], dict[str, dataclasses.Field]]:
    """The type hints of ``cls`` and its init fields by TOML key, worked out once per class (resolving the string
    annotations was half of a sweep's validation time)."""
    return typing.get_type_hints(cls), {_toml_key(f): f for f in dataclasses.fields(cls) if f.init}


def from_mapping(cls: type, data: dict[str, Any], prefix: str = "") -> Any:
    """Build the frozen dataclass ``cls`` from a mapping, checking names, types and ranges.

    Unknown keys are errors with the nearest valid key suggested. The dataclass's ``validate()`` runs last; its
    errors get ``prefix`` in front of their key.
    """
    hints, fields = _fields_of(cls)
    kwargs = {}
    for key, value in data.items():
        full = f"{prefix}.{key}" if prefix else key
        if key not in fields:
            close = difflib.get_close_matches(key, list(fields), n=1)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            raise ConfigError(full, f"unknown key{hint}; allowed: {', '.join(fields) or 'none'}")
        name = fields[key].name
        kwargs[name] = coerce(value, hints[name], full)
    try:
        obj = cls(**kwargs)
    except ConfigError as err:
        raise err.under(prefix) from None
    validate = getattr(obj, "validate", None)
    if validate is not None:
        try:
            validate()
        except ConfigError as err:
            raise err.under(prefix) from None
    return obj


_SCALARS = frozenset((float, int, str, bool, type(None)))


def to_mapping(obj: Any, shared: dict | None = None) -> Any:
    """A dataclass (recursively) as plain TOML-ready values.

    A dataclass whose fields mean different things per type may define ``resolved_keys()``: the names of the fields
    that mean something for this object; the mapping holds only those (a flat road has no amplitude).

    ``shared``: a dict kept across calls in which the mapping of each dataclass is kept (by the object), so that a
    section many configurations share (a sweep's) is worked out once and its mapping shared, not copied: the
    caller must not change the mappings it gets.
    """
    if type(obj) in _SCALARS:
        return obj
    if shared is not None and dataclasses.is_dataclass(obj):
        seen = shared.get(id(obj))
        if seen is None or seen[0] is not obj:  # (the object itself, held: its id cannot be reused meanwhile)
            seen = shared[id(obj)] = (obj, _to_mapping(obj, shared))
        return seen[1]
    return _to_mapping(obj, shared)


def _to_mapping(obj: Any, shared: dict | None) -> Any:
    if dataclasses.is_dataclass(obj):
        out = {}
        type_name = getattr(obj, "TYPE", None)
        if type_name is not None:
            out["type"] = type_name
        keys = getattr(obj, "resolved_keys", None)
        keep = set(keys()) if keys is not None else None
        for f in dataclasses.fields(obj):
            if f.name == "type" and "type" in out:
                continue
            if keep is not None and f.name not in keep:
                continue
            out[_toml_key(f)] = to_mapping(getattr(obj, f.name), shared)
        return out
    if isinstance(obj, (list, tuple)):
        return [to_mapping(v, shared) for v in obj]
    return obj


def config_hash(obj: Any) -> str:
    """A stable 16-hex-digit hash of a configuration (a dataclass): sha256 of its canonical JSON :func:`to_mapping`.

    Keys are sorted and floats written by repr (exact round trip), so two configurations share a hash exactly when
    their mappings are equal value for value (a batch's case id is this hash of the case's experiment).
    """
    return mapping_hash(to_mapping(obj))


def mapping_hash(mapping: dict[str, Any]) -> str:
    """:func:`config_hash` of the configuration whose :func:`to_mapping` is ``mapping`` (when that is at hand)."""
    text = json.dumps(mapping, sort_keys=True, separators=(",", ":"), allow_nan=True)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


#: Tables and arrays nested deeper than this in a file tsfnn reads are refused: tsfnn's own files nest at most 5
#: deep (``road.segments.<i>.<key>``), and deeper input would only end in a RecursionError somewhere.
MAX_NESTING = 32


def nesting_error(where: str) -> ConfigError:
    return ConfigError(where, f"nested deeper than {MAX_NESTING} tables or arrays (no tsfnn file is)")


def unknown_key(key: str, allowed, what: str = "key", then: str = "") -> ConfigError:
    """The one-line error of an unknown ``key`` of a file's table: the nearest of ``allowed`` to its last dotted part
    suggested, the allowed ones listed, and ``then`` after them (what the file is instead:
    :func:`tsfnn.config.wrong_file_hint`)."""
    allowed = list(allowed)
    close = difflib.get_close_matches(key.rsplit(".", 1)[-1], allowed, n=1)
    hint = f" (did you mean {close[0]!r}?)" if close else ""
    return ConfigError(key, f"unknown {what}{hint}; allowed: {', '.join(allowed)}{then}")


def check_nesting(value: Any, where: str) -> Any:
    """``value`` (parsed JSON or TOML) when its tables and arrays nest at most :data:`MAX_NESTING` deep, else a
    ConfigError naming ``where``. Iterative: the check itself never recurses."""
    stack = [(value, 1)]
    while stack:
        node, depth = stack.pop()
        children = node.values() if isinstance(node, dict) else node if isinstance(node, list) else None
        if children is None:
            continue
        if depth > MAX_NESTING:
            raise nesting_error(where)
        stack.extend((c, depth + 1) for c in children if isinstance(c, (dict, list)))
    return value


def read_toml(path: Path) -> dict[str, Any]:
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise ConfigError(str(path), "file not found") from None
    except IsADirectoryError:
        raise ConfigError(str(path), "is a folder, not a file") from None
    except PermissionError:
        raise ConfigError(str(path), "cannot read: permission denied") from None
    except UnicodeDecodeError:
        raise ConfigError(str(path), "cannot read: not UTF-8 text (a TOML file is)") from None
    except OSError as err:  # a file as a folder on the path, ...
        raise ConfigError(str(path), f"cannot read: {err.strerror or err.__class__.__name__}") from None
    try:
        return check_nesting(tomllib.loads(text), str(path))
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(str(path), f"invalid TOML: {err}") from None
    except RecursionError:  # the parser's own recursion, before check_nesting could say it
        raise nesting_error(str(path)) from None


def parse_overrides(items: list[str]) -> list[tuple[str, Any]]:
    """Parse ``section.key=value`` strings; the value is read as TOML (``2.5``, ``"passive"``, ``[1, 2]``)."""
    out = []
    for item in items:
        key, sep, raw = item.partition("=")
        key = key.strip()
        if not sep or not key or not all(part.strip() for part in key.split(".")):
            raise ConfigError(item, "an override must look like section.key=value")
        try:
            value = check_nesting(tomllib.loads(f"v = {raw.strip()}")["v"], key)
        except RecursionError:
            raise nesting_error(key) from None
        except tomllib.TOMLDecodeError:
            # A bare word is taken as a string, so that --set controller.type=passive works too, and an import
            # path (mine:Groundhook, pkg.mod:Class).
            word = raw.strip()
            if word and word.replace("_", "").replace("-", "").replace(".", "").replace(":", "").isalnum():
                value = word
            else:
                raise ConfigError(key, f'value {word!r} is not a TOML value (quote a string: "...")') from None
        out.append((key, value))
    return out


def _copy_tree(value: Any) -> Any:
    """A copy of parsed TOML or JSON data: every table and array copied, the values (immutable) shared; what
    ``copy.deepcopy`` gives for such data, in a fraction of its time (a sweep copies its base once a case)."""
    if isinstance(value, dict):
        return {k: _copy_tree(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_copy_tree(v) for v in value]
    if isinstance(value, tuple):
        return tuple(_copy_tree(v) for v in value)
    if isinstance(value, (str, int, float, bool, type(None))) or not hasattr(value, "__dict__"):
        return value
    import copy

    return copy.deepcopy(value)


def apply_overrides(
    data: dict[str, Any],
    overrides: list[tuple[str, Any]],
    default_types: dict[str, str] | None = None,
    *,
    share: bool = False,
) -> dict[str, Any]:
    """Return a deep copy of ``data`` with each dotted key set. Integers index lists (``faults.0.time``).

    Setting a table's ``type`` to a different value starts that table afresh: ``--set controller.type="lqr"`` on
    a file whose controller is the T-S FNN drops the T-S FNN's parameters (they mean nothing to LQR) and the LQR
    defaults apply; likewise ``road.type``. ``type`` overrides are applied before the other overrides, so
    ``--set controller.k=5 --set controller.type="tsfnn"`` keeps k. ``default_types``: the type of a table that
    names none, by its dotted path (``*`` for a list index: ``"road.segments.*"``), so that a table which leaves
    its type to the default starts afresh too.

    ``share``: only the tables and arrays on the way to an overridden key are copied; the rest is ``data``'s own
    (the same objects), for a caller that only reads the result (a sweep's cases).
    """
    data = dict(data) if share else _copy_tree(data)
    copied = {id(data)}  # with share: the tables and arrays that are the result's own
    overrides = sorted(overrides, key=lambda kv: kv[0].split(".")[-1] != "type")  # stable: type keys first
    for key, value in overrides:
        parts = key.split(".")
        node: Any = data
        for i, part in enumerate(parts[:-1]):
            where = ".".join(parts[: i + 1])
            if isinstance(node, list):
                if not part.isdigit() or int(part) >= len(node):
                    raise ConfigError(where, f"no list item {part!r} (the list has {len(node)} items)")
                if share and id(node[int(part)]) not in copied and isinstance(node[int(part)], (dict, list)):
                    node[int(part)] = type(node[int(part)])(node[int(part)])
                    copied.add(id(node[int(part)]))
                node = node[int(part)]
            elif isinstance(node, dict):
                nxt = node.get(part)
                if nxt is None and parts[i + 1].isdigit():  # an index into a list the experiment does not have
                    raise ConfigError(
                        f"{where}.{parts[i + 1]}", f"no list item {parts[i + 1]!r} (the list has 0 items)"
                    )
                if nxt is None:
                    nxt = node[part] = {}
                    copied.add(id(nxt))
                elif not isinstance(nxt, (dict, list)):
                    raise ConfigError(where, f"is a value, not a table, cannot set {key}")
                elif share and id(nxt) not in copied:
                    nxt = node[part] = type(nxt)(nxt)
                    copied.add(id(nxt))
                node = nxt
            else:
                raise ConfigError(where, "is a value, not a table")
        last = parts[-1]
        # A copy: a table or array value must not be shared with the caller (a later key such as road.seed would
        # write into it; a sweep's grid value is one object for all its cases).
        value = _copy_tree(value)
        if last == "type" and isinstance(node, dict):
            table = ".".join("*" if p.isdigit() else p for p in parts[:-1])
            if node.get("type", (default_types or {}).get(table, value)) != value:
                node.clear()
        if isinstance(node, list):
            if not last.isdigit() or int(last) >= len(node):
                raise ConfigError(key, f"no list item {last!r} (the list has {len(node)} items)")
            node[int(last)] = value
        else:
            node[last] = value
    return data


# --------------------------------------------------------------------------------------------- TOML output


def dumps_toml(data: dict[str, Any], header: str = "") -> str:
    """``data`` as a TOML document (tomli-w), ``header`` (comment lines) first. None values are left out."""
    import tomli_w

    text = tomli_w.dumps(_without_none(data))
    return f"{header.rstrip()}\n\n{text}" if header else text


def toml_value(v: Any) -> str:
    """One TOML value on one line (a table cell's text): ``[0.0, 0.02]``, ``{ type = "bump" }``, ``"passive"``."""
    import tomli_w

    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        items = [f"{tomli_w.dumps({k: 0})[:-5]} = {toml_value(x)}" for k, x in _without_none(v).items()]
        return "{ " + ", ".join(items) + " }"
    if v is None:
        raise ValueError("TOML has no null")
    return tomli_w.dumps({"v": v})[4:-1]


def _without_none(data: Any) -> Any:
    if isinstance(data, dict):
        return {k: _without_none(v) for k, v in data.items() if v is not None}
    if isinstance(data, (list, tuple)):
        return [_without_none(v) for v in data]
    return data
