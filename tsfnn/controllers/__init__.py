"""Controllers behind one small interface, and the registry that turns ``[controller] type`` into one.

The interface (``compute(t, x, u_prev) -> force``, ``reset``, ``signal_names``, ``signals``, the road preview
``attach_road``, the sign convention) is :mod:`tsfnn.controllers.base`.

How a ``type`` string is resolved (one door for the built-ins and everyone else's):

- ``"package.module:ClassName"`` (any type with a ``:``): the module is imported from ``sys.path`` (PYTHONPATH, an
  installed package); when it is not there, from the folder of the experiment or sweep file that names it (that
  folder is then appended to ``sys.path`` and handed to batch workers: :func:`search_dirs`).
- a short name: the entry point of that name in the group ``tsfnn.controllers`` (``[project.entry-points]`` in a
  package's pyproject.toml). tsfnn registers its built-ins there (:data:`CONTROLLER_TYPES`).

What the name points to is a controller class, built as ``ClassName(params, plant, control_period)``, or a module
with ``Config`` and ``build(config, plant, control_period)`` (how the built-ins are written; the same call).
``params`` is the rest of ``[controller]``: an instance of the class's nested ``Config`` dataclass when it has one,
validated like the built-ins' configs (types, unknown keys, ``validate()``), else a read-only mapping.
"""

from __future__ import annotations

import dataclasses
import difflib
import functools
import hashlib
import importlib
import importlib.metadata
import importlib.util
import inspect
import keyword
import math
import sys
import types
import warnings
from pathlib import Path
from typing import Any, Callable, Iterable

from ..configtools import ConfigError, from_mapping, to_mapping
from .base import Controller

__all__ = [
    "Controller",
    "CONTROLLER_TYPES",
    "DEFAULT_TYPE",
    "ENTRY_POINT_GROUP",
    "build_controller",
    "controller_config_from_mapping",
    "controller_source",
    "default_controller_config",
    "instance_config",
    "search_dirs",
    "add_search_dir",
    "shipped_modules",
    "check_buildable",
    "module_root",
    "signal_units",
]

#: The entry-point group that maps short ``[controller] type`` names to controllers.
ENTRY_POINT_GROUP = "tsfnn.controllers"
#: The built-in types, each registered in pyproject.toml as ``<type> = "tsfnn.controllers.<type>"``.
CONTROLLER_TYPES = ("tsfnn", "passive", "skyhook", "lqr", "backstepping", "constant", "mpc", "hinf", "fmu")
#: The type of a ``[controller]`` table that names none: the paper's.
DEFAULT_TYPE = "tsfnn"


# --------------------------------------------------------------------------------------------- resolution


@dataclasses.dataclass(frozen=True)
class _Spec:
    """What a type string resolved to."""

    type_name: str
    factory: Callable[..., Any]  # (params, plant, control_period) -> controller
    config_cls: type  # a dataclass with TYPE = type_name: the [controller] table's keys
    mapping_params: bool  # no Config: params is a read-only mapping of the config's fields
    builtin: bool
    source: str | None  # the file that defines the controller (None for a built-in)


_SEARCH_DIRS: list[str] = []


def search_dirs() -> tuple[str, ...]:
    """The experiment and sweep folders appended to ``sys.path`` to find controller modules (for batch workers)."""
    return tuple(_SEARCH_DIRS)


def add_search_dir(folder: str | Path) -> None:
    """Append ``folder`` to ``sys.path`` (after what is there: an installed module of the same name wins)."""
    folder = str(Path(folder).resolve())
    if folder not in sys.path:
        sys.path.append(folder)
        importlib.invalidate_caches()
    if folder not in _SEARCH_DIRS:
        _SEARCH_DIRS.append(folder)


@functools.cache
def _entry_points() -> dict[str, importlib.metadata.EntryPoint]:
    return {ep.name: ep for ep in importlib.metadata.entry_points(group=ENTRY_POINT_GROUP)}


def _short_names() -> list[str]:
    return list(dict.fromkeys([*CONTROLLER_TYPES, *_entry_points()]))


def _fail(key: str, type_name: str, reason: str) -> ConfigError:
    return ConfigError(key, f"{type_name!r}: {reason}")


def _import_module(module_name: str, type_name: str, dirs: Iterable[Path], key: str):
    top = module_name.split(".")[0]
    if not module_name or not all(part.isidentifier() for part in module_name.split(".")):
        raise _fail(key, type_name, f'{module_name!r} is not a module name; expected "package.module:ClassName"')
    if top == "__main__":  # what a run of a controller object defined in a script records (docs/api.md)
        raise _fail(key, type_name, "a class defined in a script cannot be imported again; put it in a module")
    try:
        spec = importlib.util.find_spec(top)
    except (ImportError, ValueError) as err:  # a module in sys.modules without a __spec__, a broken package
        raise _fail(key, type_name, f"cannot look up module {top!r}: {type(err).__name__}: {err}") from None
    if spec is None:
        for d in dirs:
            if (d / f"{top}.py").is_file() or (d / top).is_dir():
                add_search_dir(d)
                break
    try:
        return importlib.import_module(module_name)
    except ModuleNotFoundError as err:
        if err.name is not None and (module_name == err.name or module_name.startswith(err.name + ".")):
            where = ", ".join(["sys.path", *(str(d) for d in dirs)])
            raise _fail(key, type_name, f"no module named {err.name!r} (searched {where})") from None
        raise _fail(key, type_name, f"importing {module_name!r} raised ModuleNotFoundError: {err}") from None
    except Exception as err:  # noqa: BLE001 - the user's module failed to import: one line, not a traceback
        raise _fail(key, type_name, f"importing {module_name!r} raised {type(err).__name__}: {err}") from None


def _import_path(type_name: str, dirs: Iterable[Path], key: str) -> Any:
    module_name, _, attr = type_name.partition(":")
    module = _import_module(module_name.strip(), type_name, dirs, key)
    obj: Any = module
    for part in attr.split("."):
        if not part.isidentifier() or not hasattr(obj, part):
            names = [n for n, v in vars(module).items() if inspect.isclass(v) and not n.startswith("_")]
            close = difflib.get_close_matches(part, names, n=1)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            where = getattr(module, "__file__", None) or module_name
            raise _fail(key, type_name, f"module {module_name!r} ({where}) has no {attr!r}{hint}")
        obj = getattr(obj, part)
    return obj


def _typed(config_cls: type, type_name: str) -> type:
    """``config_cls`` with ``TYPE = type_name`` (a subclass when it says otherwise): what the experiment holds."""
    if getattr(config_cls, "TYPE", None) == type_name:
        return config_cls
    return _config_subclass(config_cls, type_name)


@functools.cache
def _config_subclass(config_cls: type, type_name: str) -> type:
    return type(config_cls.__name__, (config_cls,), {"TYPE": type_name, "__reduce__": _reduce_config})


def _finite(value: Any) -> bool:
    """No NaN or infinity in ``value`` (a number, or a table or array of them)."""
    if isinstance(value, float):
        return math.isfinite(value)
    if isinstance(value, dict):
        return all(_finite(v) for v in value.values())
    if isinstance(value, (list, tuple)):
        return all(_finite(v) for v in value)
    return True


@functools.cache
def _mapping_config(type_name: str, keys: tuple[str, ...]) -> type:
    """A frozen dataclass of exactly ``keys`` (values as read from TOML) for a controller class without Config."""
    cls = dataclasses.make_dataclass("Params", [(k, Any) for k in keys], frozen=True)
    cls.TYPE = type_name
    cls.__reduce__ = _reduce_config
    return cls


@functools.cache
def _unimported_config(type_name: str, keys: tuple[str, ...]) -> type:
    """A frozen dataclass of exactly ``keys`` (values as read) for a controller named by a folder that was not
    trusted: its module is never imported, so its parameters are data, kept as read, never built into a
    controller (:func:`build_controller` refuses it). A key that is not a Python name is a field ``_<i>`` whose
    TOML key is the key, so that :func:`tsfnn.configtools.to_mapping` gives the table back as read."""
    fields = []
    for i, k in enumerate(keys):
        name = k if k.isidentifier() and not keyword.iskeyword(k) and not k.startswith("_") else f"_{i}"
        fields.append((name, Any, dataclasses.field(metadata={"key": k})))
    cls = dataclasses.make_dataclass("UnimportedParams", fields, frozen=True)
    cls.TYPE = type_name
    cls.UNIMPORTED = True
    cls.__reduce__ = _reduce_unimported
    return cls


def _reduce_unimported(self):
    return _rebuild_unimported, (to_mapping(self),)


def _rebuild_unimported(mapping: dict[str, Any]):
    return controller_config_from_mapping(mapping, trust=False)


def _reduce_config(self):  # a generated config class is not importable: pickle it as (type, parameters)
    return _rebuild_config, (to_mapping(self),)


def _rebuild_config(mapping: dict[str, Any]):
    return controller_config_from_mapping(mapping)


@functools.cache
def _resolve_cached(type_name: str, dirs: tuple[Path, ...]) -> _Spec:
    return _resolve(type_name, dirs, "controller.type")


def _resolve(type_name: str, dirs: tuple[Path, ...], key: str) -> _Spec:
    builtin = False
    if ":" in type_name:
        obj = _import_path(type_name, dirs, key)
    else:
        ep = _entry_points().get(type_name)
        if ep is not None:
            try:
                obj = ep.load()
            except Exception as err:  # noqa: BLE001 - an installed plugin that does not load: one line
                raise _fail(key, type_name, f"entry point {ep.value!r} raised {type(err).__name__}: {err}") from None
        elif type_name in CONTROLLER_TYPES:  # a source checkout on PYTHONPATH has no install metadata
            obj = importlib.import_module(f"{__name__}.{type_name}")
        else:
            close = difflib.get_close_matches(type_name, _short_names(), n=1)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            raise ConfigError(
                key,
                f"unknown controller {type_name!r}{hint}; allowed: {', '.join(_short_names())}, "
                'or an import path "package.module:ClassName"',
            )
        builtin = getattr(obj, "__name__", "").startswith(__name__ + ".")

    if inspect.ismodule(obj):
        config_cls, factory = getattr(obj, "Config", None), getattr(obj, "build", None)
        if not dataclasses.is_dataclass(config_cls) or not callable(factory):
            raise _fail(key, type_name, "a controller module must define a Config dataclass and build()")
        source = None if builtin else _source_file(obj)
        return _Spec(type_name, factory, _typed(config_cls, type_name), False, builtin, source)
    if not inspect.isclass(obj):
        raise _fail(key, type_name, f"is a {type(obj).__name__}, not a class")
    if not callable(getattr(obj, "compute", None)):
        raise _fail(key, type_name, f"class {obj.__name__} has no compute(t, x, u_prev) method")
    config_cls = getattr(obj, "Config", None)
    if config_cls is not None and not (inspect.isclass(config_cls) and dataclasses.is_dataclass(config_cls)):
        raise _fail(key, type_name, f"{obj.__name__}.Config must be a dataclass, got {config_cls!r}")
    typed = _typed(config_cls, type_name) if config_cls is not None else None
    return _Spec(type_name, obj, typed, config_cls is None, builtin, _source_file(obj))


def module_root(type_name: str, module_file: str) -> Path:
    """The folder from which ``type_name``'s module (``pkg.mod:Class``) imports, given the module's file."""
    module = type_name.partition(":")[0].strip()
    root = Path(module_file).parent
    for _ in range(module.count(".") + (Path(module_file).name == "__init__.py")):
        root = root.parent
    return root


def _source_file(obj: Any) -> str | None:
    try:
        path = inspect.getsourcefile(obj)
    except (TypeError, OSError):  # a class of the interpreter's or defined at the prompt
        return None
    return str(Path(path).resolve()) if path else None


def _freeze(value: Any) -> Any:
    if isinstance(value, dict):
        return types.MappingProxyType({k: _freeze(v) for k, v in value.items()})
    if isinstance(value, list):
        return tuple(_freeze(v) for v in value)
    return value


# --------------------------------------------------------------------------------------------- public


def controller_config_from_mapping(
    data: Any, prefix: str = "controller", *, base_dirs: Iterable[Path] = (), trust: bool = True
):
    """Build the config of the controller that ``data["type"]`` names (default ``"tsfnn"``).

    ``base_dirs``: the folders of the experiment and sweep files, searched for an import path's module after
    ``sys.path``. Every error is a :class:`ConfigError` naming ``<prefix>.type`` or the parameter's key.

    ``trust=False`` (reading a run or batch folder someone else may have written): no module is imported for it.
    tsfnn's own controllers (:data:`CONTROLLER_TYPES`) are validated as ever; any other type (an import path, an
    installed plugin's short name) is kept as data, its parameters as read, and cannot be built.
    """
    if not isinstance(data, dict):
        raise ConfigError(prefix, f"must be a table, got {data!r}")
    data = dict(data)
    type_name = data.pop("type", DEFAULT_TYPE)
    if not isinstance(type_name, str) or not type_name.strip():
        raise ConfigError(
            f"{prefix}.type", f'must be a controller name or "package.module:ClassName", got {type_name!r}'
        )
    if not trust and type_name not in CONTROLLER_TYPES:
        cls = _unimported_config(type_name, tuple(data))
        return cls(**{f.name: data[f.metadata["key"]] for f in dataclasses.fields(cls)})
    dirs = tuple(Path(d).resolve() for d in base_dirs)
    try:
        spec = _resolve_cached(type_name, dirs)
    except ConfigError as err:
        raise ConfigError(f"{prefix}.type" if err.key == "controller.type" else err.key, err.reason) from None
    if spec.mapping_params:
        for key, value in data.items():
            if not key.isidentifier() or keyword.iskeyword(key):
                raise ConfigError(
                    f"{prefix}.{key}",
                    "must be a name (letters, digits, _) that is not a Python keyword: "
                    f"{type_name} has no nested Config dataclass, so each key is an attribute of its params",
                )
            if not _finite(value):  # as every number of tsfnn's own sections; a batch's case files are JSON
                raise ConfigError(f"{prefix}.{key}", f"must be finite, got {value!r}")
        return _mapping_config(type_name, tuple(data))(**data)
    try:
        resolve_paths = getattr(spec.config_cls, "resolve_paths", None)  # files named relative to the experiment
        if resolve_paths is not None:
            data = resolve_paths(data, dirs or (Path.cwd(),), prefix)
        return from_mapping(spec.config_cls, data, prefix)
    except ConfigError:
        raise
    except Exception as err:  # noqa: BLE001 - the user's Config or validate() raised: one line (tsfnn.require names a key)
        raise ConfigError(prefix, f"{type_name}: {type(err).__name__}: {err}") from None


def default_controller_config():
    return controller_config_from_mapping({"type": "tsfnn"})


def _spec_of(config) -> _Spec:
    if getattr(config, "UNIMPORTED", False):
        raise ConfigError(
            "controller.type",
            f"{config.TYPE!r} was read from a folder without trusting it, so its module was not imported "
            "(--trust imports it)",
        )
    return _resolve_cached(config.TYPE, ())


def build_controller(config, plant, control_period: float) -> Controller:
    """The controller that ``config`` describes, designed on the nominal ``plant``.

    A class's constructor that raises is a :class:`ConfigError` on ``controller.type`` (one line, exit 2).
    """
    instance = getattr(config, "_instance", None)
    if instance is not None:
        return instance
    spec = _spec_of(config)
    if spec.builtin:
        # A numerical design (Riccati, H-infinity) that fails for valid but extreme parameters is one line; the
        # warnings on the way to it (overflow) are dropped with it, and passed on when the design succeeds.
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            try:
                controller = spec.factory(config, plant, control_period)
            except (ValueError, ArithmeticError) as err:
                if isinstance(err, ConfigError):
                    raise
                reason = (
                    "the design failed for these parameters (" + " ".join(f"{type(err).__name__}: {err}".split())[:300]
                )
                raise _fail("controller", spec.type_name, reason + ")") from None
        for w in caught:
            warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)
        return controller
    if spec.mapping_params:
        params = types.MappingProxyType({f.name: _freeze(getattr(config, f.name)) for f in dataclasses.fields(config)})
    else:
        params = config
    try:
        controller = spec.factory(params, plant, control_period)
    except ConfigError:
        raise
    except BaseException as err:  # noqa: BLE001 - the user's constructor: one line naming the type and the cause
        from ..interrupts import from_signal

        if from_signal(err):  # a Ctrl-C, not the constructor's own SystemExit or KeyboardInterrupt
            raise
        raise _fail("controller.type", spec.type_name, f"the constructor raised {type(err).__name__}: {err}") from None
    if not callable(getattr(controller, "compute", None)):
        raise _fail("controller.type", spec.type_name, "the built object has no compute(t, x, u_prev) method")
    return controller


def controller_source(config) -> dict[str, str] | None:
    """``{"controller_module": file, "controller_sha256": hex}`` of a controller from outside tsfnn, else None."""
    instance = getattr(config, "_instance", None)
    source_file = getattr(config, "source_file", None)  # a built-in that runs a file from outside (an FMU)
    if source_file is not None:
        path = source_file()
    else:
        path = _source_file(type(instance)) if instance is not None else _spec_of(config).source
    if path is None or Path(path).resolve().is_relative_to(Path(__file__).resolve().parent.parent):
        return None
    return {"controller_module": path, "controller_sha256": hashlib.sha256(Path(path).read_bytes()).hexdigest()}


@dataclasses.dataclass(frozen=True)
class _InstanceConfig:
    """The ``[controller]`` of a run whose controller object was given in Python: its class's import path."""

    TYPE = "instance"  # per object, set by instance_config

    def __reduce__(self):
        raise TypeError(f"a controller object ({self.TYPE}) cannot be sent to another process; name its class")


def instance_config(controller: Any):
    """A controller config that names ``controller``'s class (``module:QualName``) and builds that very object."""
    if not callable(getattr(controller, "compute", None)):
        raise ConfigError("controller", f"{controller!r} has no compute(t, x, u_prev) method")
    cls = type(controller)
    config = _InstanceConfig()
    object.__setattr__(config, "TYPE", f"{cls.__module__}:{cls.__qualname__}")
    object.__setattr__(config, "_instance", controller)
    return config


def shipped_modules(configs: Iterable[Any]) -> list[str]:
    """The files and package folders a Ray worker needs for these controller configs (``runtime_env`` py_modules):
    the top-level module of each import-path controller that is not an installed package."""
    out: dict[str, None] = {}
    files: list[str] = []
    for config in configs:
        files.extend(getattr(config, "shipped_files", tuple)())  # an FMU: a file beside no module
        type_name = getattr(config, "TYPE", "")
        if ":" not in type_name:
            continue
        module = sys.modules.get(type_name.partition(":")[0].strip().split(".")[0])
        if module is None:
            continue
        paths = list(getattr(module, "__path__", ()))
        path = Path(paths[0]) if paths else Path(module.__file__ or "")
        if path.name and not {"site-packages", "dist-packages"} & set(path.parts):
            out[str(path.resolve())] = None
    if files:
        from .fmu import files_package

        out[files_package(files)] = None
    return list(out)


def signal_units(config) -> dict[str, str]:
    """The units of a controller's signals that its config declares (``signal_units()``; an FMU's model
    description), by signal name; the rest have none known."""
    units = getattr(config, "signal_units", None)
    return dict(units()) if units is not None else {}


def check_buildable(configs: Iterable[Any], make_plant: Callable[[Any], Any]) -> None:
    """Build each distinct controller from outside tsfnn once (``configs``: experiments), so that a constructor
    that raises is a ConfigError before a batch starts; the built-ins are checked by their configs, except those
    whose config says ``BUILD_CHECK`` (an FMU, which only its instantiation checks whole). ``make_plant(config)``
    builds the vehicle a whole-vehicle design is built on (``tsfnn.vehicles.make_plant``, given by the caller so
    that the controllers do not import the vehicles, which import the config, which imports the controllers)."""
    seen = set()
    for config in configs:
        c = config.controller
        if getattr(c, "_instance", None) is not None or (_spec_of(c).builtin and not getattr(c, "BUILD_CHECK", False)):
            continue
        whole = getattr(c, "design", "corner") == "vehicle" and config.vehicle.type != "quarter_car"
        key = (repr(to_mapping(c)), config.plant, config.vehicle if whole else None, config.sim.control_period)
        if key not in seen:
            seen.add(key)
            if whole:  # designed on the whole vehicle: its module's build_vehicle, as the run builds it
                module = sys.modules[type(c).__module__]
                module.build_vehicle(c, make_plant(config), config.sim.control_period)
            else:
                build_controller(c, config.plant, config.sim.control_period)
