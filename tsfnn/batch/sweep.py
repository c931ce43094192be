"""Sweep files: read one, expand it into cases (the layers of overrides), resolve and validate every case.

The file format is in the docstring of :mod:`tsfnn.batch`.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..config import (
    ConfigError,
    ExperimentConfig,
    apply_overrides,
    experiment_from_mapping,
    read_toml,
    to_mapping,
    wrong_file_hint,
)
from ..configtools import config_hash, mapping_hash, unknown_key
from ..input_files import SWEEP_KEYS
from ..progress import Progress
from ..road import RoadConfig

DEFAULT_SEED_KEYS = ("sim.seed", "road.seed")
"""The keys one value of ``seeds`` sets, unless the sweep says ``seed_keys``."""


def _seed_keys_of(base_mapping: dict, layers: list[tuple[str, Any]], seed_keys: tuple[str, ...]) -> tuple[str, ...]:
    """The seed keys one case takes: ``road.seed`` only where the case's road has a seed (an ISO 8608 road; a key a
    road does not use is an error, and a deterministic road's replicates differ in ``sim.seed`` alone)."""
    if "road.seed" not in seed_keys:
        return seed_keys
    try:
        road = apply_overrides(base_mapping, layers, share=True).get("road") or {}
        uses_seed = "seed" in RoadConfig(type=road.get("type", RoadConfig.type)).resolved_keys()
    except (ConfigError, KeyError, TypeError, AttributeError):  # a bad road: the case's own validation names it
        return seed_keys
    return seed_keys if uses_seed else tuple(k for k in seed_keys if k != "road.seed")


#: Sweep-file keys.
#: Cases in one sweep at most: each is validated before anything runs (benchmarks/sweep_validation.py), and a typo
#: such as repeats = 100000000000 must cost an error, not the memory of the machine.
MAX_CASES = 100_000
#: A sweep of at least this many cases shows a progress bar while it is validated (``progress``).
PROGRESS_MIN_CASES = 1000


#: Per-case keys besides overrides.
_CASE_KEYS = ("name", "grid", "keep")


@dataclass(frozen=True)
class Case:
    """One resolved case of a sweep."""

    case_id: str
    name: str | None
    overrides: dict[str, Any]  # dotted key -> value as given, in the order applied
    config: ExperimentConfig
    mapping: dict[str, Any]  # to_mapping(config): what is hashed and what the worker rebuilds the config from
    keep: str | None = None  # what this case keeps: its [[cases]] keep, else the sweep's keep (--keep overrides)

    @property
    def label(self) -> str:
        """The case's name, else its controller type: the line it belongs to in the report."""
        return self.name or self.config.controller.TYPE


@dataclass(frozen=True)
class Sweep:
    """A sweep file, read and expanded. ``cases`` are every case's resolved and validated configuration."""

    path: Path | None
    name: str
    description: str
    base: Path
    raw: dict[str, Any]  # the sweep file's mapping as read (for sweep.resolved.toml)
    override_keys: tuple[str, ...]  # every key any case overrides, first-seen order
    seed_keys: tuple[str, ...]  # the keys seeds set (empty without seeds)
    cases: tuple[Case, ...] = field(repr=False)
    keep: str | None = None  # the sweep file's ``keep``: what to keep per case when --keep does not say
    case_timeout_s: float | None = None  # the sweep file's wall-time limit per case (s); --case-timeout overrides

    def __len__(self) -> int:
        return len(self.cases)


def case_id(config: ExperimentConfig) -> str:
    """A stable 16-hex-digit id of a resolved configuration: :func:`tsfnn.configtools.config_hash`."""
    return config_hash(config)


def _flatten(table: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    """Nested tables -> dotted keys: TOML's ``sim.duration = 1`` and ``"sim.duration" = 1`` are one override."""
    out: dict[str, Any] = {}
    for k, v in table.items():
        key = f"{prefix}.{k}" if prefix else str(k)
        if isinstance(v, dict) and v:
            out.update(_flatten(v, key))
        else:
            out[key] = v
    return out


def _grid_points(grid: dict[str, Any], where: str) -> list[list[tuple[str, Any]]]:
    """The cartesian product of a [grid] table as override lists (the last key varies fastest)."""
    if not isinstance(grid, dict):
        raise ConfigError(where, f"must be a table of dotted keys to arrays, got {grid!r}")
    flat = _flatten(grid)
    axes = []
    for key, values in flat.items():
        if not isinstance(values, list) or not values:
            raise ConfigError(f"{where}.{key}", f"must be a non-empty array of values, got {values!r}")
        axes.append([(key, v) for v in values])
    n = math.prod(len(a) for a in axes)
    if n > MAX_CASES:
        raise ConfigError(where, f"gives {n:.4g} combinations; a sweep has at most {MAX_CASES} cases")
    return [list(point) for point in itertools.product(*axes)]


def _zip_points(table: dict[str, Any], where: str) -> list[list[tuple[str, Any]]]:
    """A [zip] table: dotted keys to arrays of one length, varied together (one axis of the product)."""
    if not isinstance(table, dict):
        raise ConfigError(where, f"must be a table of dotted keys to arrays, got {table!r}")
    flat = _flatten(table)
    if not flat:
        return [[]]
    lengths = {}
    for key, values in flat.items():
        if not isinstance(values, list) or not values:
            raise ConfigError(f"{where}.{key}", f"must be a non-empty array of values, got {values!r}")
        lengths[key] = len(values)
    if len(set(lengths.values())) > 1:
        first = next(iter(lengths))
        other = next(k for k in lengths if lengths[k] != lengths[first])
        raise ConfigError(
            f"{where}.{other}",
            f"has {lengths[other]} values but {first} has {lengths[first]}; "
            "keys of [zip] vary together and need arrays of one length",
        )
    return [[(k, flat[k][i]) for k in flat] for i in range(lengths[next(iter(flat))])]


def _seed_list(data: dict[str, Any]) -> list[int] | None:
    if "seeds" in data and "repeats" in data:
        raise ConfigError("repeats", "give seeds or repeats, not both")
    if "repeats" in data:
        n = data["repeats"]
        if isinstance(n, bool) or not isinstance(n, int) or not 1 <= n <= MAX_CASES:
            raise ConfigError("repeats", f"must be an integer from 1 to {MAX_CASES}, got {n!r}")
        return list(range(n))
    if "seeds" in data:
        seeds = data["seeds"]
        if not isinstance(seeds, list) or not seeds:
            raise ConfigError("seeds", f"must be a non-empty array of integers >= 0, got {seeds!r}")
        for i, s in enumerate(seeds):
            if isinstance(s, bool) or not isinstance(s, int) or not 0 <= s < 2**63:  # int64 in results.parquet
                raise ConfigError(f"seeds.{i}", f"must be an integer from 0 to 2**63 - 1, got {s!r}")
        if len(set(seeds)) != len(seeds):
            raise ConfigError("seeds", f"has repeated values: {seeds}")
        return list(seeds)
    return None


def _lookup(mapping: Any, key: str) -> tuple[bool, Any]:
    node = mapping
    for part in key.split("."):
        if isinstance(node, dict) and part in node:
            node = node[part]
        elif isinstance(node, list) and part.isdigit() and int(part) < len(node):
            node = node[int(part)]
        else:
            return False, None
    return True, node


def sweep_from_mapping(
    data: dict[str, Any], base_dir: Path, *, path: Path | None = None, progress: bool = False
) -> Sweep:
    """Expand and validate a parsed sweep file; ``base`` is read relative to ``base_dir``. Raises ConfigError.

    ``progress``: a progress bar on stderr while the cases are validated, for a sweep of at least
    :data:`PROGRESS_MIN_CASES` cases."""
    if not isinstance(data, dict):
        raise ConfigError("", "a sweep must be a table")
    for key in data:
        if key not in SWEEP_KEYS:
            raise unknown_key(key, SWEEP_KEYS, "sweep key", wrong_file_hint(data, "sweep"))
    if "base" not in data:
        raise ConfigError("base", "missing: the experiment file the cases start from (relative to the sweep file)")
    if not isinstance(data["base"], str):
        raise ConfigError("base", f"must be a path string, got {data['base']!r}")
    base = (base_dir / data["base"]).resolve()
    if not base.is_file():
        raise ConfigError("base", f"file not found: {base}")
    for key in ("name", "description"):
        if key in data and not isinstance(data[key], str):
            raise ConfigError(key, f"must be a string, got {data[key]!r}")
    name = data.get("name") or (path.stem if path is not None else "sweep")
    keep = data.get("keep")
    if keep is not None and keep not in ("trajectories", "recordings"):
        raise ConfigError("keep", f'must be "trajectories" or "recordings", got {keep!r}')
    case_timeout_s = _check_timeout(data.get("case_timeout_s"), "case_timeout_s")

    base_data = read_toml(base)
    try:
        base_config = experiment_from_mapping(base_data, base_dirs=(base_dir, base.parent), folder=base.parent)
    except ConfigError as err:
        raise ConfigError(err.key, f"{err.reason} (in the base experiment {base})") from None
    base_mapping = to_mapping(base_config)  # canonical: every table's type explicit, every default present

    set_table = data.get("set", {})
    if not isinstance(set_table, dict):
        raise ConfigError("set", f"must be a table of dotted keys to values, got {set_table!r}")
    set_overrides = list(_flatten(set_table).items())
    grid_points, zip_points = _grid_points(data.get("grid", {}), "grid"), _zip_points(data.get("zip", {}), "zip")
    if len(grid_points) * len(zip_points) > MAX_CASES:
        raise ConfigError(
            "zip", f"[grid] x [zip] gives {len(grid_points) * len(zip_points):.4g} cases; at most {MAX_CASES}"
        )
    grid = [g + z for g in grid_points for z in zip_points]

    raw_cases = data.get("cases", [{}])
    if not isinstance(raw_cases, list) or not raw_cases or not all(isinstance(c, dict) for c in raw_cases):
        raise ConfigError("cases", "must be a non-empty array of tables ([[cases]])")
    case_specs = []  # (name, own overrides, own grid points)
    case_keep = []  # each case's keep: its own, else the sweep's
    names = set()
    for i, c in enumerate(raw_cases):
        ckeep = c.get("keep", keep)
        if ckeep is not None and ckeep not in ("trajectories", "recordings"):
            raise ConfigError(f"cases.{i}.keep", f'must be "trajectories" or "recordings", got {ckeep!r}')
        case_keep.append(ckeep)
        cname = c.get("name")
        if cname is not None:
            if not isinstance(cname, str) or not cname:
                raise ConfigError(f"cases.{i}.name", f"must be a non-empty string, got {cname!r}")
            if cname in names:
                raise ConfigError(f"cases.{i}.name", f"{cname!r} names two cases")
            names.add(cname)
        own = {k: v for k, v in c.items() if k not in _CASE_KEYS}
        case_specs.append((cname, list(_flatten(own).items()), _grid_points(c.get("grid", {}), f"cases.{i}.grid")))

    seeds = _seed_list(data)
    seed_keys: tuple[str, ...] = ()
    if seeds is not None:
        sk = data.get("seed_keys", list(DEFAULT_SEED_KEYS))
        if isinstance(sk, str):
            sk = [sk]
        if not isinstance(sk, list) or not sk or not all(isinstance(k, str) for k in sk):
            raise ConfigError("seed_keys", f"must be a non-empty array of dotted keys, got {sk!r}")
        seed_keys = tuple(sk)
    elif "seed_keys" in data:
        raise ConfigError("seed_keys", "needs seeds or repeats")

    total = sum(len(g) for _, _, g in case_specs) * len(grid) * (len(seeds) if seeds is not None else 1)
    if total > MAX_CASES:  # checked before expanding: each case is validated
        raise ConfigError("cases", f"the sweep gives {total:.4g} cases; at most {MAX_CASES} (split it)")
    cases: list[Case] = []
    seen: dict[str, int] = {}
    override_keys: dict[str, None] = {}
    memo: dict = {}  # the sections the cases share, built once (experiment_from_mapping)
    shared: dict = {}  # and their mappings, worked out once (to_mapping)
    bar = Progress("validating", total, unit="cases", enabled=progress and total >= PROGRESS_MIN_CASES)
    for ci, (cname, own, own_grid) in enumerate(case_specs):
        for gpoint in grid:
            for opoint in own_grid:
                point_layers = set_overrides + gpoint + own + opoint
                point_seed_keys = _seed_keys_of(base_mapping, point_layers, seed_keys) if seeds is not None else ()
                for si, seed in enumerate(seeds if seeds is not None else [None]):
                    layers = point_layers
                    if seed is not None:
                        layers = layers + [(k, seed) for k in point_seed_keys]
                    overrides: dict[str, Any] = {}
                    for k, v in layers:  # a later layer wins; keep the key in its first position
                        overrides[k] = v
                    where = _describe(cname, ci, len(case_specs), gpoint + opoint, seed)
                    try:
                        mapping = apply_overrides(base_mapping, list(overrides.items()), share=True)
                        config = experiment_from_mapping(mapping, base_dirs=(base_dir, base.parent), memo=memo)
                    except ConfigError as err:
                        bar.close()
                        raise ConfigError(err.key, f"{err.reason} [in {where}]") from None
                    canonical = to_mapping(config, shared)
                    # The worker rebuilds the config from ``canonical``: checked once a point (the seeds set
                    # integers, which change no config's shape).
                    if si == 0 and experiment_from_mapping(canonical, memo=memo) != config:
                        raise RuntimeError(f"tsfnn bug: the resolved config of {where} does not survive to_mapping")
                    cid = mapping_hash(canonical)
                    if cid in seen:
                        bar.close()
                        other = cases[seen[cid]]
                        raise ConfigError(
                            "cases",
                            f"{where} resolves to the same configuration as case {other.label!r} "
                            f"{other.overrides} (id {cid}); drop one of them",
                        )
                    seen[cid] = len(cases)
                    for k in overrides:
                        override_keys.setdefault(k, None)
                    cases.append(Case(cid, cname, overrides, config, canonical, case_keep[ci]))
                    bar.update(len(cases))
    bar.close()
    from ..controllers import check_buildable
    from ..vehicles import make_plant

    check_buildable((c.config for c in cases), make_plant)  # a constructor from outside that raises: exit 2 now
    return Sweep(
        path=path,
        name=name,
        description=data.get("description", ""),
        base=base,
        raw=data,
        override_keys=tuple(override_keys),
        seed_keys=seed_keys,
        cases=tuple(cases),
        keep=keep,
        case_timeout_s=case_timeout_s,
    )


def _check_timeout(value: Any, key: str) -> float | None:
    """A wall-time limit in seconds: None (no limit) or a finite number > 0, as a float; else ConfigError(key)."""
    if value is None:
        return None
    seconds = math.nan
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        try:
            seconds = float(value)
        except OverflowError:  # an int beyond float
            pass
    if not (math.isfinite(seconds) and seconds > 0):
        raise ConfigError(key, f"must be a finite number of seconds > 0 (leave it out for no limit), got {value!r}")
    return seconds


def _describe(cname, ci, n_specs, point, seed) -> str:
    parts = [f"case {cname!r}" if cname else (f"case {ci}" if n_specs > 1 else "case")]
    if point:
        parts.append(", ".join(f"{k} = {v!r}" for k, v in point))
    if seed is not None:
        parts.append(f"seed {seed}")
    return " ".join(parts[:1]) + (" with " + "; ".join(parts[1:]) if len(parts) > 1 else "")


def load_sweep(path: str | Path, *, progress: bool = False) -> Sweep:
    """Read a sweep file and resolve and validate every case.

    Parameters
    ----------
    path : str or Path
        The sweep file (TOML; its format is this module's docstring). Its ``base`` is relative to it.
    progress : bool
        Show a progress bar while a large sweep validates (as :func:`sweep_from_mapping`).

    Returns
    -------
    Sweep
        The sweep with its cases, each a resolved and validated configuration with its id.

    Raises
    ------
    ConfigError
        One line naming the key (and the case) that is wrong, before anything runs.
    """
    path = Path(path)
    data = read_toml(path)
    return sweep_from_mapping(data, path.resolve().parent, path=path, progress=progress)


def _as_read(raw: dict[str, Any]) -> dict[str, Any]:
    """The sweep file's mapping with its override tables as dotted keys, the way they are applied."""
    out = {k: v for k, v in raw.items() if k not in ("set", "grid", "cases")}
    for k in ("set", "grid"):
        if isinstance(raw.get(k), dict):
            out[k] = _flatten(raw[k])
    if isinstance(raw.get("cases"), list):
        out["cases"] = []
        for c in raw["cases"]:
            item = _flatten({k: v for k, v in c.items() if k != "grid"})
            if isinstance(c.get("grid"), dict):
                item["grid"] = _flatten(c["grid"])
            out["cases"].append(item)
    return out
