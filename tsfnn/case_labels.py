"""Names of runs in words, and the id of a resolved configuration.

:func:`case_labels` says what differs between several runs ("skyhook, ISO C, seed 3"); :func:`run_label` names one run
on its own; :func:`config_hash` is the 16-hex-digit id of a resolved configuration (a batch's case id). Used by the
recordings (their names and properties), the comparison recording and the report.
"""

from __future__ import annotations

import json
from typing import Any

from .configtools import config_hash, to_mapping

__all__ = ["case_labels", "run_label", "config_hash"]  # config_hash: configtools', re-exported


_MISSING = object()


def _flat(value: Any, prefix: str = "") -> dict[str, Any]:
    """Dotted keys of a nested mapping; lists of tables (faults, road segments) by index (``faults.0.time``)."""
    out: dict[str, Any] = {}
    if isinstance(value, dict):
        for k, v in value.items():
            out.update(_flat(v, f"{prefix}{k}."))
    elif isinstance(value, list) and value and all(isinstance(v, dict) for v in value):
        out[prefix + "len"] = len(value)
        for i, v in enumerate(value):
            out.update(_flat(v, f"{prefix}{i}."))
    else:
        out[prefix[:-1]] = tuple(value) if isinstance(value, list) else value
    return out


def _differing(flats: list[dict[str, Any]]) -> list[str]:
    """The keys whose values differ between the cases. A key inside a table with a ``type`` (``controller.k``) is
    compared only between cases whose table has the same type: skyhook's c_sky does not tell skyhook from LQR."""
    keys = list(dict.fromkeys(k for f in flats for k in f))
    out = []
    for k in keys:
        typed = [k[: i + 1] + "type" for i in range(len(k)) if k[i] == "." and k[: i + 1] + "type" in keys]
        typed = [p for p in typed if p != k]
        groups: dict[Any, list[Any]] = {}
        for f in flats:
            group = tuple(f.get(p, _MISSING) for p in typed)
            groups.setdefault(group, []).append(f.get(k, _MISSING))
        # a missing key is a value of its own ("-": no such key), so that one case's extra key is a difference
        if any(
            len({"-" if v is _MISSING else json.dumps(v, default=str) for v in vals}) > 1 for vals in groups.values()
        ):
            out.append(k)
    return out


def _fmt(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:g}"
    if isinstance(v, tuple):
        return "[" + ", ".join(_fmt(x) for x in v) + "]"
    return str(v)


def _road_words(road: dict[str, Any]) -> str:
    kind = road.get("type", "flat")
    if kind == "iso8608":
        return f"ISO {road.get('road_class', 'C')}"
    if kind == "sequence":
        return "road " + " + ".join(_road_words(s) for s in road.get("segments", []))
    return {"flat": "flat road"}.get(kind, kind)


def _fault_words(faults: list[dict[str, Any]]) -> str:
    if not faults:
        return "no fault"
    parts = []
    for f in faults:
        factors = [f"{k[:-7]} x{v:g}" for k, v in f.items() if k.endswith("_factor") and v != 1.0]
        parts.append(f"{', '.join(factors) or 'no change'} at {f.get('time', 0.0):g} s")
    return "fault " + "; ".join(parts)


def _words(mapping: dict[str, Any], keys: list[str]) -> str:
    """The differing ``keys`` of one case as a phrase, in this order: the controller type, the road, the faults, the
    seed, then every other key as ``name = value`` (its last part, or the whole key when that is ambiguous)."""
    flat = _flat(mapping)
    words: dict[int, list[str]] = {0: [], 1: [], 2: [], 3: [], 4: []}
    rest = []
    for k in keys:
        if k == "controller.type":
            words[0].append(str(flat.get(k, "?")))
        elif k.startswith("road.") and (k in ("road.type", "road.road_class") or k.startswith("road.segments")):
            words[1].append(_road_words(mapping.get("road", {})))
        elif k == "faults" or k.startswith("faults."):
            words[2].append(_fault_words(mapping.get("faults", [])))
        elif k.endswith("seed"):
            if k in flat:
                words[3].append(f"seed {flat[k]}")
        else:
            rest.append(k)
    tails = [k.split(".")[-1] for k in rest]
    for k, tail in zip(rest, tails):
        name = tail if tails.count(tail) == 1 else k
        words[4].append(f"{name} = {_fmt(flat[k])}" if k in flat else f"no {name}")
    return ", ".join(dict.fromkeys(w for rank in sorted(words) for w in words[rank]))


def case_labels(mappings: list[dict[str, Any]]) -> list[str] | None:
    """A label per case in words from what differs between their resolved configurations (``to_mapping``), or
    None when nothing differs. Two cases that would read the same (a difference the words leave out) get the
    differing keys' values in full."""
    if len(mappings) < 2:
        return None
    keys = _differing([_flat(m) for m in mappings])
    if not keys:
        return None
    out = [_words(m, keys) for m in mappings]
    if len(set(out)) < len(out):
        out = [", ".join(f"{k} = {_fmt(_flat(m).get(k, '-'))}" for k in keys) for m in mappings]
    return out


def run_label(config) -> str:
    """The label of one run on its own: the controller, the road and the faults ("tsfnn, road bump + pothole,
    fault K_a x50, K_t x50 at 10.05 s"); a random road adds its seed."""
    m = to_mapping(config)
    road = m.get("road", {})
    parts = [str(m.get("controller", {}).get("type", "?")), _road_words(road)]
    random = road.get("type") == "iso8608" or any(s.get("type") == "iso8608" for s in road.get("segments", []))
    if random:
        parts.append(f"seed {road.get('seed', 0)}")
    if m.get("faults"):
        parts.append(_fault_words(m["faults"]))
    return ", ".join(parts)
