"""``fmu``: a controller in a Functional Mock-up Unit (FMI 2.0 or 3.0 co-simulation), run through fmpy.

.. code-block:: toml

    [controller]
    type = "fmu"
    path = "skyhook.fmu"                    # relative to the experiment file
    inputs = { v_body = "dz_s" }            # FMU input variable -> what tsfnn gives it
    output = "force"                        # the FMU output that is the force (N)
    parameters = { c_sky = 8000.0 }         # start values of the FMU's parameters

The tsfnn names an input may take: ``t`` (s), ``z_s``, ``dz_s``, ``z_u``, ``dz_u`` (m, m/s: the state given to
``compute``, the corner's on a vehicle) and ``u_prev`` (N, the force applied over the last period).

**One control period.** ``compute(t, x, u_prev)`` sets the inputs, calls ``doStep(t, T)`` (T the control period)
and reads the outputs at ``t + T``: the force the FMU gives for the step from t is applied, held, from t to
t + T. A law without dynamics (a gain, skyhook) is therefore the same law as a Python ``compute``; a discrete law
that samples its inputs at the start of its step, x(k+1) = A x(k) + B y(k), u(k) = C x(k) + D y(k), computes u(k)
during the step from t_k and gives it at its end, also the Python law's u(k) at t_k.

**Per run.** The FMU is instantiated and initialised (``fmi2SetupExperiment`` / ``fmi3EnterInitializationMode``
at start time 0, the ``parameters`` set before) when the controller is built, once per run (a batch case, an
environment's episode each build their own); ``reset()`` resets and initialises it again when it has stepped.
On a half or full car each corner runs its own instance (tsfnn.controllers.base.PerCorner).

**The whole vehicle** (``design = "vehicle"`` on a half or full car): one instance sees the whole car. ``inputs``
may then name ``t``, the vehicle's state columns (``z``, ``theta``, ``phi`` on the full car, ``z_u_<corner>`` and
their rates ``dz``, ``dtheta``, ``dphi``, ``dz_u_<corner>``: m, rad, m/s, rad/s), each corner's body point
``z_s_<corner>``, ``dz_s_<corner>`` (m, m/s) and ``u_prev_<corner>`` (N) (:func:`vehicle_inputs`); ``output`` is a
table, one FMU output per corner (``output = { f = "force_front", r = "force_rear" }``, every corner named).

.. code-block:: toml

    [vehicle]
    type = "half_car"

    [controller]
    type = "fmu"
    design = "vehicle"
    path = "vehicle_law.fmu"
    inputs = { v_front = "dz_s_f", v_rear = "dz_s_r", pitch_rate = "dtheta" }
    output = { f = "force_front", r = "force_rear" }

**Signals.** Every other Float64 (FMI 2.0: Real) output of the FMU is a signal of the run, named as in the model
description, with its unit (signals.parquet's column metadata, the recording's label).

**Errors.** What the model description or the archive says is wrong is a ConfigError (exit 2, one line naming the
key): not a zip, no modelDescription.xml, FMI 1.0, a model-exchange-only FMU, no binary for this platform, an
input or output that the FMU lacks or that has another causality or type, a parameter that is unknown, of another
type, or not a parameter; an instantiation that fails. An error status from ``doStep`` and a non-finite output are
raised from ``compute`` (:class:`FMUError`): the run stops there as for any controller that raises (exit 3, the
rows so far kept).

The FMU file is the controller's source in the provenance (``controller_module``, ``controller_sha256``). A batch
on a Ray cluster ships it to the workers with the job (:func:`files_package`, :func:`shipped_path`).
"""

from __future__ import annotations

import atexit
import dataclasses
import functools
import hashlib
import importlib.util
import itertools
import json
import math
import shutil
import tempfile
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar, Literal

import numpy as np

from ..configtools import ConfigError
from .base import Controller

__all__ = [
    "Config",
    "FMUController",
    "FMUError",
    "QUARTER_INPUTS",
    "build",
    "build_vehicle",
    "describe",
    "files_package",
    "vehicle_inputs",
]

#: What an FMU input may be given on the quarter car (and on a corner of a vehicle): t, the state, u_prev.
QUARTER_INPUTS = ("t", "z_s", "dz_s", "z_u", "dz_u", "u_prev")
#: Their units, for the docs and the error messages.
INPUT_UNITS = {"t": "s", "z_s": "m", "dz_s": "m/s", "z_u": "m", "dz_u": "m/s", "u_prev": "N"}

_FLOAT_TYPES = ("Real", "Float64")
#: The setter of each parameter type, by FMI version (fmpy's FMU2Slave and FMU3Slave methods).
_SETTERS = {
    2: {
        "Real": "setReal",
        "Integer": "setInteger",
        "Enumeration": "setInteger",
        "Boolean": "setBoolean",
        "String": "setString",
    },
    3: {
        "Float64": "setFloat64",
        "Float32": "setFloat32",
        "Int8": "setInt8",
        "UInt8": "setUInt8",
        "Int16": "setInt16",
        "UInt16": "setUInt16",
        "Int32": "setInt32",
        "UInt32": "setUInt32",
        "Int64": "setInt64",
        "UInt64": "setUInt64",
        "Enumeration": "setInt64",
        "Boolean": "setBoolean",
        "String": "setString",
    },
}
#: The name of the package of FMU files a Ray job ships to its workers (files_package).
SHIPPED_PACKAGE = "tsfnn_shipped_fmus"


class FMUError(RuntimeError):
    """An FMU's doStep returned an error status, or gave a non-finite output (raised from ``compute``)."""


@dataclass(frozen=True)
class Description:
    """What tsfnn reads from an FMU before running it."""

    path: str
    sha256: str
    fmi_version: int  # 2 or 3
    model_identifier: str
    guid: str  # FMI 2.0's guid, FMI 3.0's instantiationToken
    variables: dict[str, Any]  # name -> fmpy ModelVariable

    def float_outputs(self) -> list[str]:
        return [
            n for n, v in self.variables.items() if v.causality == "output" and v.type in _FLOAT_TYPES and not v.shape
        ]


def _unit(variable) -> str:
    unit = variable.unit or (variable.declaredType.unit if variable.declaredType is not None else None)
    return unit or ""


@functools.cache
def _describe(path: str, mtime_ns: int, size: int) -> Description:
    import fmpy
    from fmpy.model_description import read_model_description

    key = "path"  # under [controller]: from_mapping puts the prefix in front
    if not zipfile.is_zipfile(path):
        raise ConfigError(key, f"{path} is not an FMU: not a zip archive")
    try:
        with zipfile.ZipFile(path) as zf:
            names = set(zf.namelist())
    except (zipfile.BadZipFile, OSError) as err:
        raise ConfigError(key, f"{path} is not an FMU: {err}") from None
    if "modelDescription.xml" not in names:
        raise ConfigError(key, f"{path} is not an FMU: it has no modelDescription.xml")
    try:
        md = read_model_description(path, validate=True)
    except Exception as err:  # noqa: BLE001 - fmpy's schema and consistency checks: one line
        raise ConfigError(key, f"{path}: invalid modelDescription.xml: {' '.join(str(err).split())[:300]}") from None
    version = {"2.0": 2}.get(md.fmiVersion, 3 if str(md.fmiVersion).startswith("3.") else None)
    if version is None:
        raise ConfigError(key, f"{path} is an FMI {md.fmiVersion} FMU; tsfnn runs FMI 2.0 and 3.0 co-simulation FMUs")
    if md.coSimulation is None:
        kind = "model-exchange" if md.modelExchange is not None else "scheduled-execution"
        raise ConfigError(
            key, f"{path} is a {kind}-only FMU; tsfnn runs co-simulation FMUs (FMI 2.0 or 3.0, <CoSimulation>) only"
        )
    identifier = md.coSimulation.modelIdentifier
    folder = fmpy.platform if version == 2 else fmpy.platform_tuple
    binary = f"binaries/{folder}/{identifier}{fmpy.sharedLibraryExtension}"
    if binary not in names:
        others = sorted({n.split("/")[1] for n in names if n.startswith("binaries/") and n.count("/") >= 2})
        has = f"it has binaries for {', '.join(others)}" if others else "it has no binaries"
        raise ConfigError(key, f"{path} has no binary for this platform ({binary}); {has}")
    sha = hashlib.sha256(Path(path).read_bytes()).hexdigest()
    variables = {v.name: v for v in md.modelVariables}
    return Description(path, sha, version, identifier, md.guid or "", variables)


def describe(path: str | Path) -> Description:
    """The FMU at ``path``, read once per process while the file is unchanged (ConfigError naming ``path``)."""
    p = Path(path)
    try:
        st = p.stat()
    except OSError as err:
        raise ConfigError("path", f"cannot read {path}: {err.strerror or err}") from None
    return _describe(str(p), st.st_mtime_ns, st.st_size)


_UNZIPPED: dict[str, str] = {}


def _unzipped(desc: Description) -> str:
    """The folder this process extracted the FMU into (once per file content; removed at exit)."""
    folder = _UNZIPPED.get(desc.sha256)
    if folder is None:
        from fmpy import extract

        folder = str(extract(desc.path, tempfile.mkdtemp(prefix="tsfnn-fmu-")))
        if not _UNZIPPED:
            atexit.register(lambda: [shutil.rmtree(f, ignore_errors=True) for f in _UNZIPPED.values()])
        _UNZIPPED[desc.sha256] = folder
    return folder


# --------------------------------------------------------------------------------------------- shipping


def files_package(paths: list[str]) -> str:
    """A package folder holding copies of the FMU files ``paths`` and an index of them, for a Ray job's
    ``py_modules``: a worker on another machine finds each file there by the path the driver resolved
    (:func:`shipped_path`). Made once per set of paths in this process (a temporary folder, removed at exit)."""
    root = Path(tempfile.mkdtemp(prefix="tsfnn-ship-"))
    atexit.register(shutil.rmtree, root, True)
    pkg = root / SHIPPED_PACKAGE
    pkg.mkdir()
    index = {}
    for i, p in enumerate(dict.fromkeys(paths)):
        name = f"{i}_{Path(p).name}"
        shutil.copyfile(p, pkg / name)
        index[p] = name
    (pkg / "__init__.py").write_text('"""FMU files shipped by tsfnn to the workers of a Ray job."""\n')
    (pkg / "index.json").write_text(json.dumps(index))
    return str(pkg)


def shipped_path(path: str) -> str | None:
    """The shipped copy of the driver's FMU file ``path`` on this worker, or None (no package, not in it)."""
    try:
        spec = importlib.util.find_spec(SHIPPED_PACKAGE)
    except (ImportError, ValueError):
        return None
    if spec is None or not spec.submodule_search_locations:
        return None
    pkg = Path(list(spec.submodule_search_locations)[0])
    try:
        index = json.loads((pkg / "index.json").read_text())
    except (OSError, ValueError):
        return None
    name = index.get(path)
    return str(pkg / name) if name and (pkg / name).is_file() else None


# --------------------------------------------------------------------------------------------- config


def _table(value: Any, key: str) -> dict[str, Any]:
    if value is None:
        return {}
    if not isinstance(value, dict):
        raise ConfigError(key, f"must be a table, got {value!r}")
    return dict(value)


@dataclass(frozen=True)
class Config:
    TYPE: ClassVar[str] = "fmu"
    #: fmu.py checks the FMU when the experiment is read; the batch also instantiates it once before it starts
    BUILD_CHECK: ClassVar[bool] = True
    path: str = ""  # the .fmu file; relative to the experiment file, absolute once read
    inputs: Any = None  # {fmu input variable = tsfnn name}
    output: Any = ""  # the FMU output variable that is the force, N; {corner = variable} for design = "vehicle"
    parameters: Any = None  # {fmu parameter = start value}
    design: Literal["corner", "vehicle"] = "corner"  # a half or full car: one FMU per corner, or one on the whole car

    def resolved_keys(self) -> tuple[str, ...]:
        """Every key; ``design`` only when it is "vehicle" (a per-corner or quarter-car FMU reads as before)."""
        return ("path", "inputs", "output", "parameters") + (("design",) if self.design != "corner" else ())

    def force_outputs(self) -> tuple[str, ...]:
        """The FMU outputs that are forces: ``output``, or the values of its per-corner table."""
        return tuple(self.output.values()) if isinstance(self.output, dict) else (self.output,)

    @classmethod
    def resolve_paths(cls, data: dict[str, Any], base_dirs: tuple[Path, ...], prefix: str) -> dict[str, Any]:
        """``data`` with ``path`` made absolute: the first of ``base_dirs`` (the experiment's folder, then the
        working folder) where it is a file; on a Ray worker the copy the job shipped (:func:`shipped_path`)."""
        path = data.get("path")
        if not isinstance(path, str) or not path:
            raise ConfigError(f"{prefix}.path", f"must be the FMU file (a string), got {path!r}")
        p = Path(path).expanduser()
        candidates = [p] if p.is_absolute() else [Path(d) / p for d in base_dirs] or [Path.cwd() / p]
        for c in candidates:
            if c.is_file():
                return {**data, "path": str(c.resolve())}
        shipped = shipped_path(str(p))
        if shipped is not None:
            return {**data, "path": shipped}
        where = ", ".join(str(c.parent) for c in candidates)
        raise ConfigError(f"{prefix}.path", f"no FMU file {path!r} (looked in {where})")

    def validate(self) -> None:
        desc = describe(self.path)
        v = desc.variables
        inputs = _table(self.inputs, "inputs")
        for name, source in inputs.items():
            key = f"inputs.{name}"
            if name not in v:
                raise ConfigError(key, f"{_name(desc)} has no variable {name!r}; its inputs: {_inputs(desc)}")
            var = v[name]
            if var.causality != "input" or var.type not in _FLOAT_TYPES or var.shape:
                raise ConfigError(key, f"{_name(desc)}'s {name!r} is a {_kind(var)}, not a Float64 input")
            if self.design == "vehicle":  # the vehicle's names: checked when it is built (build_vehicle)
                if not isinstance(source, str):
                    raise ConfigError(key, f"must name what tsfnn gives it (a string), got {source!r}")
            elif source not in QUARTER_INPUTS:
                raise ConfigError(key, f"must be one of {', '.join(QUARTER_INPUTS)}, got {source!r}")
        if self.design == "vehicle":
            if not isinstance(self.output, dict) or not self.output:
                raise ConfigError(
                    "output", f"with design = 'vehicle': a table {{corner = FMU output}}, got {self.output!r}"
                )
            outputs = [(f"output.{c}", name) for c, name in self.output.items()]
        else:
            outputs = [("output", self.output)]
        for key, name in outputs:
            if not isinstance(name, str) or not name:
                raise ConfigError(key, f"must name the FMU output that is the force; its outputs: {_outputs(desc)}")
            if name not in v:
                raise ConfigError(key, f"{_name(desc)} has no variable {name!r}; its outputs: {_outputs(desc)}")
            var = v[name]
            if var.causality != "output" or var.type not in _FLOAT_TYPES or var.shape:
                raise ConfigError(key, f"{_name(desc)}'s {name!r} is a {_kind(var)}, not a Float64 output")
        for name, value in _table(self.parameters, "parameters").items():
            key = f"parameters.{name}"
            if name not in v:
                params = [n for n, x in v.items() if x.causality == "parameter"]
                raise ConfigError(key, f"{_name(desc)} has no variable {name!r}; its parameters: {_list(params)}")
            var = v[name]
            if var.causality != "parameter" or var.variability not in ("fixed", "tunable"):
                raise ConfigError(key, f"{_name(desc)}'s {name!r} is a {_kind(var)}: only a parameter takes a value")
            if var.shape or var.type not in _SETTERS[desc.fmi_version]:
                raise ConfigError(key, f"{_name(desc)}'s {name!r} is a {_kind(var)}, which tsfnn cannot set")
            _check_value(value, var.type, key)

    def source_file(self) -> str:
        """The file that defines this controller (the provenance's ``controller_module``)."""
        return self.path

    def shipped_files(self) -> tuple[str, ...]:
        """The files a worker on another machine needs (tsfnn.controllers.shipped_modules)."""
        return (self.path,)

    def signal_units(self) -> dict[str, str]:
        """The unit of each signal (the FMU's other Float64 outputs), as its model description gives it."""
        desc = describe(self.path)
        forces = self.force_outputs()
        return {n: _unit(desc.variables[n]) for n in desc.float_outputs() if n not in forces}


def _check_value(value: Any, fmi_type: str, key: str) -> None:
    if fmi_type in ("Real", "Float64", "Float32"):
        ok = isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
        want = "a finite number"
    elif fmi_type == "Boolean":
        ok, want = isinstance(value, bool), "true or false"
    elif fmi_type == "String":
        ok, want = isinstance(value, str), "a string"
    else:
        ok, want = isinstance(value, int) and not isinstance(value, bool), "an integer"
    if not ok:
        raise ConfigError(key, f"is a {fmi_type} of the FMU: must be {want}, got {value!r}")


def _name(desc: Description) -> str:
    return f"FMU {Path(desc.path).name}"


def _kind(var) -> str:
    shape = f" array {list(var.shape)}" if var.shape else ""
    return f"{var.type}{shape} of causality {var.causality!r} and variability {var.variability!r}"


def _list(names) -> str:
    return ", ".join(names) or "none"


def _inputs(desc: Description) -> str:
    return _list(n for n, v in desc.variables.items() if v.causality == "input")


def _outputs(desc: Description) -> str:
    return _list(desc.float_outputs())


# --------------------------------------------------------------------------------------------- controller

_INSTANCES = itertools.count()


class FMUController(Controller):
    """The FMU's law, one ``doStep`` per control period (module docstring)."""

    def __init__(self, config: Config, control_period: float, sources: tuple[str, ...] = QUARTER_INPUTS):
        """``sources``: the names an input may take, in the order of the values ``compute`` gathers."""
        from fmpy.fmi2 import FMU2Slave
        from fmpy.fmi3 import FMU3Slave

        try:
            self.desc = desc = describe(config.path)
        except ConfigError as err:  # the file changed since its config was read
            raise err.under("controller") from None
        self.period = float(control_period)
        self._version = desc.fmi_version
        v = desc.variables
        inputs = _table(config.inputs, "inputs")
        self._in_vr = [v[n].valueReference for n in inputs]
        self._in_src = [sources.index(s) for s in inputs.values()]  # into (t, z_s, dz_s, z_u, dz_u, u_prev)
        self.forces = forces = config.force_outputs()
        self.output = forces[0]
        self.signal_names = tuple(n for n in desc.float_outputs() if n not in forces)
        self._n_forces = len(forces)
        self._out_vr = [v[n].valueReference for n in (*forces, *self.signal_names)]
        self._parameters = [(v[n], value) for n, value in _table(config.parameters, "parameters").items()]
        self._last = np.zeros(len(self.signal_names))
        if self.signal_names:  # signals() only with outputs to name (the controller contract)
            self.signals = self._signals
        cls = FMU2Slave if self._version == 2 else FMU3Slave
        try:
            self._fmu = cls(
                guid=desc.guid,
                unzipDirectory=_unzipped(desc),
                modelIdentifier=desc.model_identifier,
                instanceName=f"tsfnn_{next(_INSTANCES)}",
            )
            self._fmu.instantiate()
        except Exception as err:  # noqa: BLE001 - fmpy raises Exception for a library or instance it cannot make
            self._fmu = None
            raise ConfigError(
                "controller.path", f"{_name(desc)} could not be instantiated: {' '.join(str(err).split())}"
            ) from None
        if self._version == 2:
            self._set, self._get = self._fmu.setReal, self._fmu.getReal
        else:
            self._set, self._get = self._fmu.setFloat64, self._fmu.getFloat64
        self._step = self._fmu.doStep
        self._stepped = False
        self._initialise()

    def _initialise(self) -> None:
        fmu = self._fmu
        try:
            if self._version == 2:
                fmu.setupExperiment(startTime=0.0)
            for var, value in self._parameters:
                getattr(fmu, _SETTERS[self._version][var.type])([var.valueReference], [value])
            if self._version == 2:
                fmu.enterInitializationMode()
            else:
                fmu.enterInitializationMode(startTime=0.0)
            fmu.exitInitializationMode()
        except Exception as err:  # noqa: BLE001 - an FMI call's error status (fmpy's FMICallException)
            raise ConfigError("controller", f"fmu: {_name(self.desc)} could not be initialised: {err}") from None
        self._stepped = False

    def reset(self) -> None:
        """Initialise the FMU again (``fmi2Reset`` / ``fmi3Reset``) when it has stepped since it was."""
        if self._stepped:
            self._fmu.reset()
            self._initialise()

    def compute(self, t: float, x: np.ndarray, u_prev: float) -> float:
        u = self._do_step(t, (t, *x.tolist(), u_prev))
        return u[0]

    def _do_step(self, t: float, src) -> list[float]:
        """Set the inputs from ``src`` (the values of ``sources``), one doStep from t, the forces (checked finite)."""
        self._stepped = True
        try:
            if self._in_vr:
                self._set(self._in_vr, [float(src[i]) for i in self._in_src])
            self._step(t, self.period)
            out = self._get(self._out_vr)
        except Exception as err:  # noqa: BLE001 - an FMI call's error status
            raise FMUError(f"{_name(self.desc)}: {err} (at t = {t:.6g} s)") from None
        n = self._n_forces
        for name, u in zip(self.forces, out[:n]):
            if not math.isfinite(u):
                raise FMUError(f"{_name(self.desc)}: its output {name!r} is {u} at t = {t:.6g} s")
        self._last = out[n:]
        return out[:n]

    def _signals(self) -> np.ndarray:
        """The FMU's other outputs after the last doStep (``signal_names``)."""
        return np.array(self._last, dtype=float)

    def close(self) -> None:
        """Terminate and free the FMU instance (also when the controller is garbage collected)."""
        fmu, self._fmu = getattr(self, "_fmu", None), None
        if fmu is not None:
            try:
                fmu.terminate()
            except Exception:  # noqa: BLE001 - an FMU in an error state may refuse to terminate; free it anyway
                pass
            fmu.freeInstance()

    def __del__(self):
        self.close()


def vehicle_inputs(vehicle) -> tuple[str, ...]:
    """What an FMU input may be given on the whole ``vehicle`` (``design = "vehicle"``), in the order
    :class:`VehicleFMUController` gathers them: ``t``, the state columns, each corner's ``z_s_<c>``, ``dz_s_<c>``,
    then ``u_prev_<c>``."""
    corners = vehicle.corner_names
    body = tuple(name for c in corners for name in (f"z_s_{c}", f"dz_s_{c}"))
    return ("t", *vehicle.state_names, *body, *(f"u_prev_{c}" for c in corners))


class VehicleFMUController(FMUController):
    """One FMU on the whole half or full car (``design = "vehicle"``): one force per corner, ``corner_names`` order."""

    def __init__(self, config: Config, vehicle, control_period: float):
        corners = tuple(vehicle.corner_names)
        sources = vehicle_inputs(vehicle)
        for name, source in _table(config.inputs, "inputs").items():
            if source not in sources:
                raise ConfigError(
                    f"controller.inputs.{name}",
                    f"must be one of {', '.join(sources)} on the {vehicle.TYPE}, got {source!r}",
                )
        table = config.output
        if set(table) != set(corners):
            raise ConfigError(
                "controller.output",
                f"must name one FMU output for each corner of the {vehicle.TYPE} ({', '.join(corners)}), "
                f"got {', '.join(table) or 'none'}",
            )
        config = dataclasses.replace(config, output={c: table[c] for c in corners})  # the corners' order
        super().__init__(config, control_period, sources)
        self._body = any(s.startswith(("z_s_", "dz_s_")) for s in _table(config.inputs, "inputs").values())
        self._corner_states = vehicle.corner_states

    def compute(self, t: float, x: np.ndarray, u_prev) -> np.ndarray:
        body = self._corner_states(x)[:, :2].ravel().tolist() if self._body else [0.0] * (2 * self._n_forces)
        up = np.asarray(u_prev, dtype=float).tolist() if np.ndim(u_prev) else [float(u_prev)] * self._n_forces
        return np.array(self._do_step(t, (t, *x.tolist(), *body, *up)))


def build(config: Config, plant, control_period: float) -> FMUController:
    if config.design == "vehicle":
        raise ConfigError("controller.design", "'vehicle' needs a [vehicle] half_car or full_car, not the quarter car")
    return FMUController(config, control_period)


def build_vehicle(config: Config, vehicle, control_period: float) -> VehicleFMUController:
    """One FMU on the whole half or full car (``design = "vehicle"``), given the plant itself."""
    return VehicleFMUController(config, vehicle, control_period)
