"""Build a co-simulation FMU (FMI 2.0 or 3.0) from a control law written in C, with the system C compiler.

What the tests, the FMU example (examples/fmu/) and anyone trying ``[controller] type = "fmu"`` without a
modelling tool use: the law is C, the FMI around it is written here, once. The FMU holds ``modelDescription.xml``
and ``binaries/<platform>/<model>.<so|dylib|dll>`` (``linux64`` for FMI 2.0, ``x86_64-linux`` for FMI 3.0 on
Linux), compiled against the FMI headers that fmpy ships (``fmpy/c-code``). It needs a C compiler on ``PATH``
(``cc`` by default: gcc or clang); without one :func:`build_fmu` says so (:class:`NoCompiler`).

The law file defines two functions and may read and write every variable by name through ``V(name)`` (a double):

.. code-block:: c

    static int law_reset(Model *m);                     /* start values are set; m->s[] (states) is zero */
    static int law_step(Model *m, double t, double h);  /* one control period from t to t + h (s) */

Each returns 0, or anything else for an error (a failing ``law_reset`` fails the instantiation, a failing
``law_step`` is doStep's error status). ``m->s`` holds ``states`` doubles of the law's own (its discrete states);
``V(time)`` is the FMU's time (the communication point), its independent variable. Every variable is a Float64
(``Real`` in FMI 2.0): inputs are set before each doStep, outputs read after it.

The FMI functions a law does not need (model exchange, FMU states, derivatives, other types) are generated from the
headers' ``...TYPE`` declarations and return an error: fmpy loads every function of the standard.
"""

from __future__ import annotations

import dataclasses
import re
import shutil
import subprocess
import tempfile
import uuid
import zipfile
from pathlib import Path
from typing import Iterable, Literal
from xml.sax.saxutils import quoteattr

__all__ = ["Variable", "NoCompiler", "build_fmu", "fmi_headers", "binary_folder"]


class NoCompiler(RuntimeError):
    """There is no C compiler of that name on ``PATH`` (the tests that build FMUs skip on it)."""


Causality = Literal["input", "output", "parameter", "local"]


@dataclasses.dataclass(frozen=True)
class Variable:
    """One Float64 variable of the FMU: ``name`` (a C identifier), ``causality``, ``start`` value, ``unit``."""

    name: str
    causality: Causality
    start: float = 0.0
    unit: str = ""
    description: str = ""

    def __post_init__(self):
        if not re.fullmatch(r"[A-Za-z_]\w*", self.name) or self.name == "time":
            raise ValueError(f"variable name {self.name!r} must be a C identifier other than 'time'")
        if self.causality not in ("input", "output", "parameter", "local"):
            raise ValueError(f"variable {self.name!r}: causality {self.causality!r} is not one of input, output, ...")


def fmi_headers() -> Path:
    """The folder of the FMI 2.0 and 3.0 headers that fmpy ships."""
    import fmpy

    return Path(fmpy.__file__).parent / "c-code"


def binary_folder(fmi_version: int) -> str:
    """This platform's folder under ``binaries/`` for ``fmi_version`` (2 or 3), as fmpy looks for it."""
    import fmpy

    return fmpy.platform if fmi_version == 2 else fmpy.platform_tuple


def _stubs(prefix: str, header: str, implemented: set[str]) -> str:
    """A definition returning an error for every ``<prefix>...TYPE`` function of ``header`` not in ``implemented``."""
    out = []
    for ret, name, args in re.findall(r"typedef\s+([\w\s\*]+?)\s*\b(" + prefix + r"\w+)TYPE\s*\(([^;]*)\)\s*;", header):
        if name in implemented:
            continue
        ret = " ".join(ret.split())
        if ret == "void":
            body = ""
        elif "*" in ret or ret.endswith(("Instance", "Component")):
            body = "return NULL;"
        else:
            body = f"return {prefix}Error;"
        out.append(f"{ret} {name}({' '.join(args.split())}) {{ {body} }}")  # the header names every parameter
    return "\n".join(out)


_PRELUDE = """\
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include "{header}"

#define N_VARS {n_vars}
#define N_STATES {n_states}  /* the law's states, m->s */
enum {{ {enum} }};
static const double START[N_VARS] = {{ {starts} }};
static const char *TOKEN = "{token}";

typedef struct {{
    double v[N_VARS];     /* every variable by value reference; v[0] is the time */
    double s[N_STATES > 0 ? N_STATES : 1];
    char *name;
    void *env;
    void *log;
}} Model;

#define V(name) (m->v[VR_##name])

static int law_reset(Model *m);
static int law_step(Model *m, double t, double h);

static int model_reset(Model *m) {{
    memcpy(m->v, START, sizeof m->v);
    memset(m->s, 0, sizeof m->s);
    return law_reset(m);
}}

#line 1 "{law_name}"
"""

_FMI2 = """
#line 1 "tsfnn.controllers.fmu_build: fmi2"
static void fmu_log(Model *m, fmi2Status status, const char *message) {
    fmi2CallbackLogger log = (fmi2CallbackLogger)m->log;
    if (log) log(m->env, m->name, status, "logStatusError", "%s", message);
}
const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }
fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean on, size_t n, const fmi2String categories[]) {
    return fmi2OK;
}
fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                              fmi2String fmuResourceLocation, const fmi2CallbackFunctions *functions,
                              fmi2Boolean visible, fmi2Boolean loggingOn) {
    if (fmuType != fmi2CoSimulation || !fmuGUID || strcmp(fmuGUID, TOKEN) != 0) return NULL;
    Model *m = calloc(1, sizeof(Model));
    if (!m) return NULL;
    m->name = strdup(instanceName ? instanceName : "");
    m->env = functions ? functions->componentEnvironment : NULL;
    m->log = functions ? (void *)functions->logger : NULL;
    if (model_reset(m) != 0) { free(m->name); free(m); return NULL; }
    return m;
}
void fmi2FreeInstance(fmi2Component c) {
    Model *m = c;
    if (m) { free(m->name); free(m); }
}
fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean toleranceDefined, fmi2Real tolerance,
                               fmi2Real startTime, fmi2Boolean stopTimeDefined, fmi2Real stopTime) {
    ((Model *)c)->v[VR_time] = startTime;
    return fmi2OK;
}
fmi2Status fmi2EnterInitializationMode(fmi2Component c) { return fmi2OK; }
fmi2Status fmi2ExitInitializationMode(fmi2Component c) { return fmi2OK; }
fmi2Status fmi2Terminate(fmi2Component c) { return fmi2OK; }
fmi2Status fmi2Reset(fmi2Component c) { return model_reset(c) == 0 ? fmi2OK : fmi2Error; }
fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Real value[]) {
    Model *m = c;
    for (size_t i = 0; i < nvr; i++) {
        if (vr[i] >= N_VARS) { fmu_log(m, fmi2Error, "unknown value reference"); return fmi2Error; }
        value[i] = m->v[vr[i]];
    }
    return fmi2OK;
}
fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Real value[]) {
    Model *m = c;
    for (size_t i = 0; i < nvr; i++) {
        if (vr[i] == VR_time || vr[i] >= N_VARS) { fmu_log(m, fmi2Error, "not settable"); return fmi2Error; }
        m->v[vr[i]] = value[i];
    }
    return fmi2OK;
}
fmi2Status fmi2DoStep(fmi2Component c, fmi2Real t, fmi2Real h, fmi2Boolean noSetFMUStatePriorToCurrentPoint) {
    Model *m = c;
    m->v[VR_time] = t;
    if (law_step(m, t, h) != 0) { fmu_log(m, fmi2Error, "the law failed"); return fmi2Error; }
    m->v[VR_time] = t + h;
    return fmi2OK;
}
"""

_FMI3 = """
#line 1 "tsfnn.controllers.fmu_build: fmi3"
static void fmu_log(Model *m, fmi3Status status, const char *message) {
    fmi3LogMessageCallback log = (fmi3LogMessageCallback)m->log;
    if (log) log(m->env, status, "logStatusError", message);
}
const char *fmi3GetVersion(void) { return fmi3Version; }
fmi3Status fmi3SetDebugLogging(fmi3Instance c, fmi3Boolean on, size_t n, const fmi3String categories[]) {
    return fmi3OK;
}
fmi3Instance fmi3InstantiateCoSimulation(fmi3String instanceName, fmi3String instantiationToken,
                                         fmi3String resourcePath, fmi3Boolean visible, fmi3Boolean loggingOn,
                                         fmi3Boolean eventModeUsed, fmi3Boolean earlyReturnAllowed,
                                         const fmi3ValueReference requiredIntermediateVariables[],
                                         size_t nRequiredIntermediateVariables,
                                         fmi3InstanceEnvironment instanceEnvironment,
                                         fmi3LogMessageCallback logMessage,
                                         fmi3IntermediateUpdateCallback intermediateUpdate) {
    if (eventModeUsed || !instantiationToken || strcmp(instantiationToken, TOKEN) != 0) return NULL;
    Model *m = calloc(1, sizeof(Model));
    if (!m) return NULL;
    m->name = strdup(instanceName ? instanceName : "");
    m->env = instanceEnvironment;
    m->log = (void *)logMessage;
    if (model_reset(m) != 0) { free(m->name); free(m); return NULL; }
    return m;
}
void fmi3FreeInstance(fmi3Instance c) {
    Model *m = c;
    if (m) { free(m->name); free(m); }
}
fmi3Status fmi3EnterInitializationMode(fmi3Instance c, fmi3Boolean toleranceDefined, fmi3Float64 tolerance,
                                       fmi3Float64 startTime, fmi3Boolean stopTimeDefined, fmi3Float64 stopTime) {
    ((Model *)c)->v[VR_time] = startTime;
    return fmi3OK;
}
fmi3Status fmi3ExitInitializationMode(fmi3Instance c) { return fmi3OK; }
fmi3Status fmi3Terminate(fmi3Instance c) { return fmi3OK; }
fmi3Status fmi3Reset(fmi3Instance c) { return model_reset(c) == 0 ? fmi3OK : fmi3Error; }
fmi3Status fmi3GetFloat64(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr, fmi3Float64 values[],
                          size_t nValues) {
    Model *m = c;
    if (nValues != nvr) return fmi3Error;
    for (size_t i = 0; i < nvr; i++) {
        if (vr[i] >= N_VARS) { fmu_log(m, fmi3Error, "unknown value reference"); return fmi3Error; }
        values[i] = m->v[vr[i]];
    }
    return fmi3OK;
}
fmi3Status fmi3SetFloat64(fmi3Instance c, const fmi3ValueReference vr[], size_t nvr, const fmi3Float64 values[],
                          size_t nValues) {
    Model *m = c;
    if (nValues != nvr) return fmi3Error;
    for (size_t i = 0; i < nvr; i++) {
        if (vr[i] == VR_time || vr[i] >= N_VARS) { fmu_log(m, fmi3Error, "not settable"); return fmi3Error; }
        m->v[vr[i]] = values[i];
    }
    return fmi3OK;
}
fmi3Status fmi3EnterStepMode(fmi3Instance c) { return fmi3OK; }
fmi3Status fmi3DoStep(fmi3Instance c, fmi3Float64 t, fmi3Float64 h, fmi3Boolean noSetFMUStatePriorToCurrentPoint,
                      fmi3Boolean *eventHandlingNeeded, fmi3Boolean *terminateSimulation, fmi3Boolean *earlyReturn,
                      fmi3Float64 *lastSuccessfulTime) {
    Model *m = c;
    *eventHandlingNeeded = fmi3False;
    *terminateSimulation = fmi3False;
    *earlyReturn = fmi3False;
    m->v[VR_time] = t;
    if (law_step(m, t, h) != 0) { *lastSuccessfulTime = t; fmu_log(m, fmi3Error, "the law failed"); return fmi3Error; }
    m->v[VR_time] = *lastSuccessfulTime = t + h;
    return fmi3OK;
}
"""

_IMPLEMENTED = {
    2: set(re.findall(r"\b(fmi2\w+)\(", _FMI2)),
    3: set(re.findall(r"\b(fmi3\w+)\(", _FMI3)),
}


def _model_description(model: str, variables: list[Variable], token: str, fmi_version: int) -> str:
    units = sorted({v.unit for v in variables if v.unit})
    unit_defs = "".join(f"    <Unit name={quoteattr(u)}/>\n" for u in units)
    unit_block = f"  <UnitDefinitions>\n{unit_defs}  </UnitDefinitions>\n" if units else ""
    tool = 'generationTool="tsfnn.controllers.fmu_build"'
    cs = (
        f'  <CoSimulation modelIdentifier="{model}" canHandleVariableCommunicationStepSize="true" '
        'canBeInstantiatedOnlyOncePerProcess="false"'
    )
    outputs = [i for i, v in enumerate(variables, start=1) if v.causality == "output"]
    if fmi_version == 2:
        rows = ['    <ScalarVariable name="time" valueReference="0" causality="independent" variability="continuous">'
                "<Real/></ScalarVariable>"]  # fmt: skip
        for vr, v in enumerate(variables, start=1):
            attrs = f'name="{v.name}" valueReference="{vr}" description={quoteattr(v.description)}'
            unit = f" unit={quoteattr(v.unit)}" if v.unit else ""
            if v.causality == "parameter":
                attrs += ' causality="parameter" variability="tunable"'
                real = f'<Real start="{v.start!r}"{unit}/>'
            elif v.causality == "input":
                attrs += ' causality="input" variability="continuous"'
                real = f'<Real start="{v.start!r}"{unit}/>'
            elif v.causality == "output":
                attrs += ' causality="output" variability="continuous" initial="exact"'
                real = f'<Real start="{v.start!r}"{unit}/>'
            else:
                attrs += ' causality="local" variability="continuous" initial="exact"'
                real = f'<Real start="{v.start!r}"{unit}/>'
            rows.append(f"    <ScalarVariable {attrs}>{real}</ScalarVariable>")
        structure = "".join(f'      <Unknown index="{i + 1}"/>\n' for i in outputs)  # index 1 is time
        return (
            '<?xml version="1.0" encoding="UTF-8"?>\n'
            f'<fmiModelDescription fmiVersion="2.0" modelName="{model}" guid="{token}" {tool} '
            'variableNamingConvention="flat" numberOfEventIndicators="0">\n'
            f"{cs}/>\n{unit_block}  <ModelVariables>\n" + "\n".join(rows) + "\n  </ModelVariables>\n"
            f"  <ModelStructure>\n    <Outputs>\n{structure}    </Outputs>\n  </ModelStructure>\n"
            "</fmiModelDescription>\n"
        )
    rows = ['    <Float64 name="time" valueReference="0" causality="independent" variability="continuous"/>']
    for vr, v in enumerate(variables, start=1):
        attrs = f'name="{v.name}" valueReference="{vr}" description={quoteattr(v.description)}'
        unit = f" unit={quoteattr(v.unit)}" if v.unit else ""
        if v.causality == "parameter":
            attrs += f' causality="parameter" variability="tunable" start="{v.start!r}"'
        elif v.causality == "input":
            attrs += f' causality="input" variability="continuous" start="{v.start!r}"'
        else:
            attrs += f' causality="{v.causality}" variability="continuous" initial="exact" start="{v.start!r}"'
        rows.append(f"    <Float64 {attrs}{unit}/>")
    structure = "".join(f'    <Output valueReference="{i}"/>\n' for i in outputs)
    return (
        '<?xml version="1.0" encoding="UTF-8"?>\n'
        f'<fmiModelDescription fmiVersion="3.0" modelName="{model}" instantiationToken="{token}" {tool}>\n'
        f'{cs} hasEventMode="false"/>\n{unit_block}  <ModelVariables>\n' + "\n".join(rows) + "\n  </ModelVariables>\n"
        f"  <ModelStructure>\n{structure}  </ModelStructure>\n</fmiModelDescription>\n"
    )


def build_fmu(
    out: str | Path,
    law: str | Path,
    variables: Iterable[Variable],
    *,
    fmi_version: int = 2,
    states: int = 0,
    model_name: str | None = None,
    compiler: str = "cc",
) -> Path:
    """Compile the C law file ``law`` into the co-simulation FMU ``out`` (FMI ``fmi_version``, 2 or 3).

    ``variables``: the FMU's variables after ``time`` (value reference 0), value references 1, 2, ... in this
    order; ``states``: the number of doubles ``m->s`` the law keeps. ``model_name``: the model identifier (a C
    identifier; default the name of ``out`` without its suffix). ``compiler``: the C compiler's command (gcc,
    clang). Returns ``out``. Raises :class:`NoCompiler` when ``compiler`` is not on ``PATH``, ``RuntimeError`` with
    the compiler's message when the law does not compile.
    """
    import fmpy

    if shutil.which(compiler) is None:
        raise NoCompiler(f"no C compiler {compiler!r} on PATH: building an FMU from C needs one (gcc or clang)")
    if fmi_version not in (2, 3):
        raise ValueError(f"fmi_version must be 2 or 3, got {fmi_version!r}")
    out, law = Path(out), Path(law)
    variables = list(variables)
    model = model_name or out.stem
    if not re.fullmatch(r"[A-Za-z_]\w*", model):
        raise ValueError(f"model name {model!r} must be a C identifier")
    names = ["time", *(v.name for v in variables)]
    if len(set(names)) != len(names):
        raise ValueError(f"variable names must be unique, got {names}")
    token = "{" + str(uuid.uuid5(uuid.NAMESPACE_URL, f"tsfnn:{model}:{','.join(names)}")) + "}"
    headers = fmi_headers()
    header = f"fmi{fmi_version}Functions.h"
    types_header = (headers / f"fmi{fmi_version}FunctionTypes.h").read_text()
    source = _PRELUDE.format(
        header=header,
        n_vars=len(names),
        n_states=int(states),
        enum=", ".join(f"VR_{n} = {i}" for i, n in enumerate(names)),
        starts=", ".join(["0.0", *(repr(float(v.start)) for v in variables)]),
        token=token,
        law_name=law.name,
    )
    source += law.read_text() + (_FMI2 if fmi_version == 2 else _FMI3)
    source += "\n" + _stubs(f"fmi{fmi_version}", types_header, _IMPLEMENTED[fmi_version]) + "\n"
    with tempfile.TemporaryDirectory(prefix="tsfnn-fmu-build-") as tmp:
        tmp = Path(tmp)
        (tmp / f"{model}.c").write_text(source)
        binaries = tmp / "binaries" / binary_folder(fmi_version)
        binaries.mkdir(parents=True)
        cmd = [compiler, "-shared", "-fPIC", "-O2", "-std=gnu99", "-I", str(headers), "-o"]
        cmd += [str(binaries / f"{model}{fmpy.sharedLibraryExtension}"), str(tmp / f"{model}.c"), "-lm"]
        done = subprocess.run(cmd, capture_output=True, text=True)
        if done.returncode != 0:
            raise RuntimeError(f"{compiler} could not compile {law}: {done.stderr.strip()}")
        (tmp / "modelDescription.xml").write_text(_model_description(model, variables, token, fmi_version))
        out.parent.mkdir(parents=True, exist_ok=True)
        part = out.with_name(out.name + ".part")
        with zipfile.ZipFile(part, "w", zipfile.ZIP_DEFLATED) as zf:
            for p in sorted(tmp.rglob("*")):
                if p.is_file() and p.name != f"{model}.c":
                    zf.write(p, p.relative_to(tmp).as_posix())
        part.replace(out)
    return out
