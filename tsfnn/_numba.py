"""The ideal closed loop compiled around a controller's compiled kernel, and the registry of kernel kinds.

Private. Imported only when a controller with a kernel is built with numba installed (``tsfnn.numba_switch.NUMBA``)
and by the loop that runs it (``tsfnn.sim``); MuJoCo is not imported here at import time (the loop binds ``mj_step``
on first use, :func:`closed_loop`). numba is optional (the ``speed`` extra); ``TSFNN_NUMBA=0`` turns it off (the
numpy paths run; the tests compare the two).

A kernel is a namedtuple of arrays that a controller binds to its ``compute`` and offers to the loop
(``compiled_kernel()``). Its kind (the namedtuple class) is registered by the module that defines it, with
:func:`register_kernel` and the kind's compiled step ``step(kern, t, x, u_prev) -> command (N)``:

- ``tsfnn.controllers.fuzzy_neural.kernel``: the T-S FNN's rule grid;
- ``tsfnn.controllers.linear_kernel``: a discrete linear state-space law on measurements of the state (``hinf``);
- ``tsfnn.controllers.law_kernels``: the closed-form laws (``passive``, ``skyhook``, ``constant``, ``lqr``);
- ``tsfnn.envs.held_kernel``: a force written from outside between chunks (the Gymnasium environment's action).

:class:`Corners` (one kernel of one kind per corner of a half or full car, ``tsfnn.controllers.base.PerCorner``) is
the loop's own. The loop has one body, for any plant through its addresses (:class:`MjView`: the state, the road
joints, the actuators, the acceleration sensors; the quarter car is the case of one corner); :func:`commands` is its
one call of the controller, and numba picks the registered step (:func:`control_step`) by the kernel's type, so the
loop is compiled (and cached) once per kind.

Everything is compiled on first use and cached on disk next to each file (numba's ``cache=True``). numba keys a
cache on the file of the function cached alone, so the loop's cache is keyed here on this file and on the files of
the built-in kinds (:data:`_KIND_FILES`): editing a built-in kernel recompiles the loop. A kind registered from
elsewhere runs in the same loop compiled in its process alone, never cached (:func:`closed_loop`): the cache's
index pickles the kernel's type, and a later process without that kind's module could not read the cache at all
(measured: every compiled run of the next process ended in ModuleNotFoundError). The first compile takes about
10 s: :func:`compiling` prints an honest line on stderr and measures it, so that it is not counted as simulation
time.

The loop (:func:`closed_loop`): rows of ``tsfnn.sim``'s loop (the steps of its docstring, on the ideal plant or one
whose non-idealities MuJoCo carries or the loop itself slews: then 3'', the rate limit, and 4', the force sensors'
rows) for the cases of one
MuJoCo model (a pack, ``tsfnn.pack``: each case at its own row, one ``mj_step`` for all; a run alone is the pack of
one, given as tuples of one, a pack as typed lists) with
MuJoCo's ``mj_step`` called from the C library the bindings loaded, and the kernel's step called directly: the same
operations in the same order on the same memory (``data.qpos`` etc. are views of MuJoCo's arrays), so the trajectory
is bit for bit the Python loop's (tests/test_fastloop.py). ``mj_step`` is called without the bindings' wrapper, so a
MuJoCo *error* (not a warning; for this fixed-size model only an internal failure such as an exhausted arena) cannot
become a Python exception and would end the process; warnings (mjWARN_BADQACC) are read from ``data.warning`` as in
the Python loop. The GIL stays held: a warning or error handler that MuJoCo calls from mj_step may be Python code.
``mj_step`` is registered with LLVM (``llvmlite.binding.add_symbol``) and called as an ``ExternalFunction``, so that
the loop is cached on disk like the kernel (a ctypes function pointer would forbid the cache).
"""

from __future__ import annotations

import ctypes
import os
import sys
import time
from collections import namedtuple
from contextlib import contextmanager

_IMPORT_T0 = time.perf_counter()

import numba  # noqa: E402
import numpy as np  # noqa: E402
from numba.extending import overload  # noqa: E402

# --------------------------------------------------------------------------------------------- a vehicle's corners

#: One kernel per corner of a vehicle (``tsfnn.controllers.base.PerCorner`` whose corners' controllers all offer a
#: kernel of one kind): kernels (a tuple, corner order), lever (n_corners, n_chassis) the chassis point above each
#: corner as sum_j lever[c, j] q_j (``tsfnn.vehicles``' ``corner_levers``), xs (n_corners, 4) scratch, sig the
#: corners' signals one after the other.
Corners = namedtuple("Corners", "kernels lever xs sig")


def corners_kernel(kernels, lever) -> Corners:
    """The :class:`Corners` kernel of these corners' kernels (all of one kind) and lever arms."""
    lever = np.ascontiguousarray(lever, dtype=np.float64)
    assert lever.shape[0] == len(kernels) and len({type(k) for k in kernels}) == 1
    return Corners(tuple(kernels), lever, np.zeros((len(kernels), 4)), np.zeros(sum(k.sig.size for k in kernels)))


@numba.njit(cache=True, nogil=True, inline="always")
def corner_states(lever, x, xs):
    """Each corner's [z_s_c, dz_s_c, z_u_c, dz_u_c] from the vehicle's x = [q, dq] into xs (n_corners, 4), the
    sums of ``tsfnn.vehicles``' ``corner_states`` term by term in its order."""
    n_c, n_ch = lever.shape
    n = x.size // 2
    for c in range(n_c):
        zs = lever[c, 0] * x[0]
        dzs = lever[c, 0] * x[n]
        for j in range(1, n_ch):
            zs = zs + lever[c, j] * x[j]
            dzs = dzs + lever[c, j] * x[n + j]
        xs[c, 0] = zs
        xs[c, 1] = dzs
        xs[c, 2] = x[n_ch + c]
        xs[c, 3] = x[n + n_ch + c]


# --------------------------------------------------------------------------------------------- one step, any kind


class _Kind:
    """A registered kernel kind: its compiled step, and what else compiling it for a kernel takes (``warm``)."""

    def __init__(self, kind, step, warm):
        self.step, self.warm = step, warm
        #: tsfnn's own kind: its loop is cached on disk (an outside kind's loop is compiled per process)
        self.own = kind.__module__.split(".")[0] == __name__.split(".")[0]


#: kernel kind (the namedtuple class) -> its :class:`_Kind`, filled by :func:`register_kernel`
_KINDS: dict[type, _Kind] = {}

#: The files of the built-in kinds, relative to the package: the loop's disk cache is keyed on them too.
_KIND_FILES = (
    "controllers/fuzzy_neural/kernel.py",
    "controllers/linear_kernel.py",
    "controllers/law_kernels.py",
    "envs/held_kernel.py",
)


def register_kernel(kind: type, step, warm=None) -> None:
    """Make kernels of ``kind`` (a namedtuple class of arrays) runnable in the compiled loop.

    Parameters
    ----------
    kind
        The kernel's namedtuple class; a controller's ``compiled_kernel()`` returns an instance of it.
    step
        A numba-compiled ``step(kern, t, x, u_prev) -> float``: the command (N, before saturation) of one control
        period, which also writes the kernel's ``sig`` array (the controller's signals). It must compute what the
        controller's ``compute`` computes, bit for bit: the loop calls it instead.
    warm
        Optional ``warm(kern)``: compiles what else the kind uses, on a copy of ``kern`` (:func:`warm_kernel`).
    """
    _KINDS[kind] = _Kind(kind, step, warm)


def registered(kern) -> bool:
    """Whether ``kern`` is of a registered kind (:func:`register_kernel`): the compiled loop can run it."""
    return type(kern) in _KINDS


def control_step(kern, t, x, u_prev):
    """The command (N, before saturation) of one control period of ``kern``, of any registered kind
    (:func:`register_kernel`). Compiled code only: the loop's one body calls it, and numba picks the kind's step by
    the kernel's type (the loop is compiled, and cached, once per kind)."""
    raise TypeError("control_step is called from compiled code only")


@overload(control_step, jit_options={"nogil": True})
def _control_step(kern, t, x, u_prev):
    kind = _KINDS.get(getattr(kern, "instance_class", None))
    if kind is None:
        return None
    step = kind.step

    def registered(kern, t, x, u_prev):
        return step(kern, t, x, u_prev)

    return registered


def commands(kern, t, x, u_prev, u_cmd):
    """The commands (N, before saturation) of one control period of ``kern`` into ``u_cmd``, one per actuator, from
    ``u_prev`` (N, one per actuator): a :class:`Corners` kernel steps each corner's kernel on its corner's state
    (:func:`corner_states`) and its own actuator's force; any other kind is the one actuator's
    :func:`control_step`. Compiled code only (the loop's one call of the controller)."""
    raise TypeError("commands is called from compiled code only")


@overload(commands)  # called from compiled code only: a nogil would change nothing, and PyCompute's call holds the GIL
def _commands(kern, t, x, u_prev, u_cmd):
    if getattr(kern, "instance_class", None) is PyCompute:

        def python(kern, t, x, u_prev, u_cmd):
            with numba.objmode(raised="int64"):
                raised = _python_commands(kern.slot[0], t, x, u_prev, u_cmd, kern.sig)
            kern.st[0] = raised

        return python

    if getattr(kern, "instance_class", None) is Corners:

        def corners(kern, t, x, u_prev, u_cmd):
            xs, sig = kern.xs, kern.sig
            corner_states(kern.lever, x, xs)
            o = 0
            for c in range(len(kern.kernels)):
                k = kern.kernels[c]
                u_cmd[c] = control_step(k, t, xs[c], u_prev[c])
                for j in range(k.sig.size):
                    sig[o + j] = k.sig[j]
                o += k.sig.size

        return corners

    def one(kern, t, x, u_prev, u_cmd):
        u_cmd[0] = control_step(kern, t, x, u_prev[0])

    return one


# --------------------------------------------------------------------------------------------- Python controllers

#: A controller whose ``compute`` is Python, called from the compiled loop (a case of a pack: ``tsfnn.pack``):
#: slot (1,) its call's key in the calls registered with :func:`python_slot`; st (1,) 1 after its call raised (the
#: exception is the call's to report), else 0; sig its signals, written by the call.
PyCompute = namedtuple("PyCompute", "slot st sig")

#: slot -> call(t, x, u_prev, u_cmd, sig) -> 0, or 1 when it raised: the Python controllers of the packs in flight
_PYTHON_CALLS: dict[int, object] = {}
_NEXT_SLOT = [0]


def python_slot(call, n_sig: int) -> PyCompute:
    """The :class:`PyCompute` kernel of ``call(t, x, u_prev, u_cmd, sig) -> int`` (the command into ``u_cmd``, the
    signals into ``sig``; 1 when the controller raised); :func:`release` it when its run ends."""
    slot = _NEXT_SLOT[0]
    _NEXT_SLOT[0] += 1
    _PYTHON_CALLS[slot] = call
    return PyCompute(np.array([slot], dtype=np.int64), np.zeros(1), np.zeros(n_sig))


def release(kern: PyCompute) -> None:
    """Forget the call of a :class:`PyCompute` kernel (its run has ended)."""
    _PYTHON_CALLS.pop(int(kern.slot[0]), None)


def _python_commands(slot, t, x, u_prev, u_cmd, sig) -> int:
    return _PYTHON_CALLS[int(slot)](t, x, u_prev, u_cmd, sig)


def raised(kern) -> bool:
    """Whether the last control step of ``kern`` raised (a :class:`PyCompute` kernel's Python controller); False for
    every compiled kind. Compiled code only."""
    raise TypeError("raised is called from compiled code only")


@overload(raised, jit_options={"nogil": True})
def _raised(kern):
    if getattr(kern, "instance_class", None) is PyCompute:
        return lambda kern: kern.st[0] != 0.0
    return lambda kern: False


# --------------------------------------------------------------------------------------------- the loop

#: Return codes of :func:`closed_loop` (why a case, or the pack, stopped); RAISED: a Python controller's call raised
#: (:class:`PyCompute`); PAUSED: a case its caller does not step now, held where it is.
DONE, STATE_LIMIT, NAN_COMMAND, BAD_QACC, RAISED, PAUSED = 0, 1, 2, 3, 4, 5

#: MuJoCo's side of the loop for one case: the struct addresses and live views of its arrays (shared by the cases of
#: a pack), and the case's indices: state entry x[pos_x[j]] = qpos[pos_i[j]] and x[vel_x[j]] = qvel[vel_i[j]]; the
#: road joints ir (qpos), irv (qvel), one per wheel; act the actuators (ctrl), one per input; acc the sensordata
#: addresses of the accelerations logged. qpos0 is the model's reference position (the static equilibrium), where a
#: stopped case of a pack is held; a held case's joints held_q (qpos: pos_i, then ir) and held_v (qvel: vel_i, then
#: irv) are kept at hold_q and hold_v, the solver's warm start of those dofs (qacc_warmstart) at hold_w, its actuator
#: states held_a (actstate, data.act: a lag's filter) at hold_a. The
#: non-ideal plant's force sensors (sensordata addresses, one per corner, empty where the plant has none): frc the
#: applied forces (actuatorfrc: then logged as u instead of the held command), tire the contact tires' normal forces
#: (touch), bump the bump stops' forces (tendonlimitfrc; -1 at a corner without) and travel the suspension lengths
#: (tendonpos, their sign).
MjView = namedtuple(
    "MjView",
    "model_address data_address qpos qvel ctrl sensordata qpos0 warning_number i_badqacc "
    "pos_i pos_x vel_i vel_x ir irv act acc held_q held_v hold_q hold_v warmstart hold_w actstate held_a hold_a "
    "frc tire bump travel",
)
#: A case's time base, road (n, n_wheels) and logs (rows of the trajectory: x_log (n, n_x), acc_log (n, n_acc),
#: u_cmd_log and u_log (n, n_act), sig_log (n, n_sig), F_z_log and bump_log (n, n_corners) where the plant measures
#: them, else a stand-in of the same type), the loop's constants, and slew (n_act,) the most each actuator's ctrl
#: moves toward its saturated command in one physics step (N: ``[actuator] rate_limit`` dt, inf at an actuator
#: without one), empty when no actuator has a rate limit (ctrl is then the command itself). The measured path
#: (``[sensors]``, ``tsfnn.sim``'s 3' and its ``_Sensing``): ps rows per sample (0: none, the controller sees the
#: state), noise (n_samples, n_x), quant (n_x,) the resolution per state (0: none), samples (n_samples, n_x) as
#: taken, seen (n,) the sample seen at each row, meas (n, n_x) the measured columns logged (stand-ins without).
Logs = namedtuple(
    "Logs",
    "t z_r dz_r x_log acc_log u_cmd_log u_log sig_log F_z_log bump_log every u_max lim slew "
    "ps noise quant samples seen meas",
)

_mj_step = numba.types.ExternalFunction("mj_step", numba.types.void(numba.types.uint64, numba.types.uint64))


@numba.njit(cache=True, nogil=True, inline="always")
def _hold(mj):
    """A case of a pack that is not stepped now: its joints put back where :func:`_save` or :func:`_rest` left
    them, every row and after the last (its trees are its own: the other cases' rows do not change)."""
    for j in range(mj.held_q.size):
        mj.qpos[mj.held_q[j]] = mj.hold_q[j]
    for j in range(mj.held_v.size):
        mj.qvel[mj.held_v[j]] = mj.hold_v[j]
        mj.warmstart[mj.held_v[j]] = mj.hold_w[j]
    for j in range(mj.held_a.size):
        mj.actstate[mj.held_a[j]] = mj.hold_a[j]


@numba.njit(cache=True, nogil=True, inline="always")
def _save(mj):
    """Hold a paused case where it is (a vector environment's episode waiting for its first step)."""
    for j in range(mj.held_q.size):
        mj.hold_q[j] = mj.qpos[mj.held_q[j]]
    for j in range(mj.held_v.size):
        mj.hold_v[j] = mj.qvel[mj.held_v[j]]
        mj.hold_w[j] = mj.warmstart[mj.held_v[j]]
    for j in range(mj.held_a.size):
        mj.hold_a[j] = mj.actstate[mj.held_a[j]]


@numba.njit(cache=True, nogil=True, inline="always")
def _rest(mj):
    """Hold a stopped case at the static equilibrium (qpos0), at rest, its actuators' states at zero: whatever
    state it stopped at (the other cases' trees are their own; a delay's history keeps its held ctrl: finite)."""
    for j in range(mj.held_q.size):
        mj.hold_q[j] = mj.qpos0[mj.held_q[j]]
    mj.hold_v[:] = 0.0
    mj.hold_w[:] = 0.0
    mj.hold_a[:] = 0.0


@numba.njit(cache=True)
def _closed_loop(mjs, kerns, logss, n, rows, xs, states, stops):
    """``n`` rows of the cases of one MuJoCo model (a pack; a run is the pack of one), one ``mj_step`` a row.

    Per case c (``mjs[c]``, ``kerns[c]``, ``logss[c]``): ``rows[c]`` the row it is at (each case its own: a vector
    environment's episodes restart apart), advanced in place; ``states[c]`` = (u_prev, u, u_cmd, slewed) per
    actuator (n_act each; slewed: ctrl after the rate limit, ``logs.slew``, at the last row), carried between calls,
    then the plant's state x at the row reached (what ``plant.state()`` reads); ``xs[c]`` the controller's x at the
    last control row; ``stops[c]`` = (code, row): (DONE, 0) while it runs, else why and at which row it stopped,
    after which it is held at rest (:func:`_rest`) and no longer logged (nor slewed: its ctrl stays where it was);
    PAUSED (set by the caller): not stepped by this call, held where it is (:func:`_save`). Every running case must
    have ``n`` rows left. With ``logs.slew`` each running case's ctrl is slewed toward its u every row, after its
    control step (``tsfnn.sim``'s 3'': the same comparisons and sums as the Python loop's).
    Returns DONE, or BAD_QACC when MuJoCo's instability warning is seen on a control row (MuJoCo has then reset the
    whole model: every case of the pack stops there).
    """
    n_cases = len(mjs)
    mj0 = mjs[0]
    xk = np.empty(xs.shape[1])  # a case's state at its row
    code = DONE
    for c in range(n_cases):
        if stops[c, 0] == PAUSED:
            _save(mjs[c])
    for _ in range(n):
        running = 0
        control = False
        for c in range(n_cases):
            mj, logs = mjs[c], logss[c]
            if stops[c, 0] != DONE:
                _hold(mj)
                continue
            k = rows[c]
            qpos, qvel, ctrl = mj.qpos, mj.qvel, mj.ctrl
            pos_i, pos_x, vel_i, vel_x, ir, irv, act = mj.pos_i, mj.pos_x, mj.vel_i, mj.vel_x, mj.ir, mj.irv, mj.act
            x, state = xs[c], states[c]
            n_x, n_act = x.size, act.size
            u_prev, u, u_cmd, slewed, x_reached = (
                state[:n_act],
                state[n_act : 2 * n_act],
                state[2 * n_act : 3 * n_act],
                state[3 * n_act : 4 * n_act],
                state[4 * n_act :],
            )
            for j in range(ir.size):
                qpos[ir[j]] = logs.z_r[k, j]
                qvel[irv[j]] = logs.dz_r[k, j]
            for j in range(pos_i.size):
                xk[pos_x[j]] = qpos[pos_i[j]]
            for j in range(vel_i.size):
                xk[vel_x[j]] = qvel[vel_i[j]]
            lim = logs.lim
            nlim = -lim
            inside = True
            for j in range(n_x):
                inside = inside and nlim <= xk[j] <= lim
            stop = DONE if inside else STATE_LIMIT
            ps = logs.ps
            if ps > 0 and stop == DONE and k % ps == 0:  # sample k // ps: quantize(x_k + noise) (tsfnn.sim's 3')
                j, samples, noise, quant = k // ps, logs.samples, logs.noise, logs.quant
                for i in range(n_x):
                    v = xk[i] + noise[j, i]
                    if quant[i] > 0:
                        v = np.rint(v / quant[i]) * quant[i]  # numpy's round to 0 decimals is rint (half to even)
                    samples[j, i] = v
            every = logs.every
            if stop == DONE and k % every == 0:
                control = True
                for j in range(n_x):
                    x[j] = xk[j]
                obs = logs.samples[logs.seen[k]] if ps > 0 else x  # what the controller sees
                commands(kerns[c], logs.t[k], obs, u_prev, u_cmd)
                u_max = logs.u_max
                nan = False
                for i in range(n_act):
                    v = u_cmd[i]
                    u[i] = u_max if v > u_max else (-u_max if v < -u_max else v)
                    nan = nan or u[i] != u[i]
                if raised(kerns[c]):
                    stop = RAISED
                elif nan:
                    stop = NAN_COMMAND
                else:
                    for i in range(n_act):
                        ctrl[act[i]] = u[i]
                        u_prev[i] = u[i]
                    sig, sig_log, u_cmd_log, u_log = kerns[c].sig, logs.sig_log, logs.u_cmd_log, logs.u_log
                    held = mj.frc.size == 0  # the force logged is the command held, else the sensor's, per row
                    meas = logs.meas
                    for r in range(k, min(k + every, logs.t.size)):
                        for i in range(n_act):
                            u_cmd_log[r, i] = u_cmd[i]
                            if held:
                                u_log[r, i] = u[i]
                        for j in range(sig.size):
                            sig_log[r, j] = sig[j]
                        if ps > 0:
                            for j in range(n_x):
                                meas[r, j] = obs[j]
            if stop != DONE:
                stops[c, 0] = stop
                stops[c, 1] = k
                for j in range(n_x):
                    x_reached[j] = xk[j]
                if n_cases > 1:  # a run alone stops here; its plant keeps the state it stopped at
                    _rest(mj)
                    _hold(mj)
                continue
            slew = logs.slew
            if slew.size:  # the rate limit (tsfnn.sim's 3''): ctrl slews toward u by at most slew, each row
                for i in range(n_act):
                    s, v, r = slewed[i], u[i], slew[i]
                    du = v - s
                    s = s + r if du > r else (s - r if du < -r else v)
                    slewed[i] = s
                    ctrl[act[i]] = s
            x_log = logs.x_log
            for j in range(n_x):
                x_log[k, j] = xk[j]
            running += 1
        if running == 0:
            break
        if control and mj0.warning_number[mj0.i_badqacc] != 0:
            code = BAD_QACC
            break
        _mj_step(mj0.model_address, mj0.data_address)
        for c in range(n_cases):
            if stops[c, 0] == DONE:
                mj, logs, k = mjs[c], logss[c], rows[c]
                sd = mj.sensordata  # evaluated at the step's start: the values at t_k
                for j in range(mj.acc.size):
                    logs.acc_log[k, j] = sd[mj.acc[j]]
                for j in range(mj.frc.size):  # the force applied at t_k
                    logs.u_log[k, j] = sd[mj.frc[j]]
                for j in range(mj.tire.size):
                    logs.F_z_log[k, j] = sd[mj.tire[j]]
                for j in range(mj.bump.size):
                    # the limit's magnitude; a stretched suspension is pulled together (< 0), a compressed one
                    # pushed apart (tsfnn.sim's rule); -1: a corner without stops (its 0 logged already)
                    if mj.bump[j] >= 0:
                        f = sd[mj.bump[j]]
                        logs.bump_log[k, j] = -f if sd[mj.travel[j]] > 0 else f
                rows[c] = k + 1
    for c in range(n_cases):
        if stops[c, 0] != DONE and n_cases > 1:  # after the last step too
            _hold(mjs[c])
        if stops[c, 0] == DONE:
            mj, state = mjs[c], states[c]
            x_reached = state[4 * mj.act.size :]
            for j in range(mj.pos_i.size):
                x_reached[mj.pos_x[j]] = mj.qpos[mj.pos_i[j]]
            for j in range(mj.vel_i.size):
                x_reached[mj.vel_x[j]] = mj.qvel[mj.vel_i[j]]
    return code


class _Binding:
    """Whether ``mj_step`` is bound (``ok``), or why not (``reason``); decided on the first :func:`closed_loop`."""

    tried = False
    ok = False
    reason = ""


_BINDING = _Binding()


def _bind_mj_step() -> None:
    """Register the ``mj_step`` of the MuJoCo library the bindings loaded, and only that instance (``RTLD_NOLOAD``
    fails when it is not loaded under this path): the loop then runs with the bindings' handlers in place."""
    _BINDING.tried = True
    import mujoco

    if not (hasattr(mujoco.MjModel, "_address") and hasattr(mujoco.MjData, "_address")):  # pragma: no cover
        _BINDING.reason = f"mujoco {mujoco.__version__} does not expose the struct addresses (_address)"
        return
    from .mujoco_library import library

    try:
        lib = library()
        import llvmlite.binding as llvm

        llvm.add_symbol("mj_step", ctypes.cast(lib.mj_step, ctypes.c_void_p).value)
    except (OSError, AttributeError, ImportError) as err:  # pragma: no cover - depends on the platform
        _BINDING.reason = f"cannot bind mj_step from the MuJoCo library: {err}"
        return
    _BINDING.ok = True


#: The same loop for kinds registered from outside tsfnn: compiled in each process, never written to the disk cache.
_closed_loop_per_process = numba.njit(cache=False)(_closed_loop.py_func)


def closed_loop(kern):
    """The compiled loop ``run(mjs, kerns, logs, n, rows, xs, states, stops) -> code`` for kernels like ``kern``
    (the disk-cached one for tsfnn's own kinds and :class:`PyCompute`, a per-process one for a kind registered from
    outside), or None when ``mj_step`` cannot be bound here (``loop_unavailable()`` says why)."""
    if not _BINDING.tried:
        _bind_mj_step()
    if not _BINDING.ok:
        return None
    inner = kern.kernels[0] if type(kern) is Corners else kern
    if type(inner) is PyCompute:  # tsfnn's own: a Python controller called from the loop
        return _closed_loop
    return _closed_loop if _KINDS[type(inner)].own else _closed_loop_per_process


def entry_point(dispatcher, *args):
    """The compiled code of ``dispatcher`` for the types of ``args`` (compiled or loaded already), called without
    numba's type dispatch: for a caller that passes the same arrays again and again (the loop's chunks), whose
    typing of a dozen arrays costs more than a short chunk itself. The dispatcher when there is none."""
    cres = dispatcher.overloads.get(tuple(numba.typeof(a) for a in args))
    return dispatcher if cres is None else cres.entry_point


def loop_unavailable() -> str:
    """Why :func:`closed_loop` is None ("" when it is not)."""
    if not _BINDING.tried:
        _bind_mj_step()
    return _BINDING.reason


def mj_view(model, data, state_adr, road_adr, acc, act, forces=((), (), (), ())) -> MjView:
    """The :class:`MjView` of a MuJoCo model and data with a case's addresses (the vehicle interface of
    ``tsfnn.plant.QuarterCar``): ``state_adr`` into qpos ++ qvel, ``road_adr`` (qpos, qvel) an index, a slice or a
    sequence each, ``acc`` a sensordata address or a sequence of them, ``act`` the actuator indices (one per input),
    ``forces`` the sensordata addresses (frc, tire, bump, travel) of the non-ideal plant's force sensors logged
    (:data:`MjView`; empty sequences where there are none)."""
    import mujoco

    sa = np.asarray(state_adr, dtype=np.int64)
    pos_x, vel_x = np.flatnonzero(sa < model.nq), np.flatnonzero(sa >= model.nq)
    joints = lambda adr, size: np.atleast_1d(np.arange(size)[adr]).astype(np.int64)  # noqa: E731
    pos_i, vel_i = sa[pos_x], sa[vel_x] - model.nq
    ir, irv = joints(road_adr[0], model.nq), joints(road_adr[1], model.nv)
    held_q, held_v = np.concatenate([pos_i, ir]), np.concatenate([vel_i, irv])
    act = np.atleast_1d(np.asarray(act, dtype=np.int64))
    held_a = np.array(
        [int(model.actuator_actadr[a]) + j for a in act for j in range(int(model.actuator_actnum[a]))], dtype=np.int64
    )
    adr = lambda a: np.asarray(a, dtype=np.int64).reshape(-1)  # noqa: E731
    return MjView(
        model._address,
        data._address,
        data.qpos,
        data.qvel,
        data.ctrl,
        data.sensordata,
        model.qpos0,
        data.warning.number,
        int(mujoco.mjtWarning.mjWARN_BADQACC),
        pos_i,
        pos_x,
        vel_i,
        vel_x,
        ir,
        irv,
        act,
        np.atleast_1d(np.asarray(acc, dtype=np.int64)),
        held_q,
        held_v,
        np.zeros(held_q.size),
        np.zeros(held_v.size),
        data.qacc_warmstart,
        np.zeros(held_v.size),
        data.act,
        held_a,
        np.zeros(held_a.size),
        *(adr(a) for a in forces),
    )


# --------------------------------------------------------------------------------------------- a pack's lists


def _list_of(item):
    items = numba.typed.List()
    items.append(item)
    return items


def _append(items, item):
    items.append(item)


def _set_item(items, i, item):
    items[i] = item


#: The list's operations compiled here and cached on disk (for tsfnn's own item types), and the same compiled in
#: each process (an outside kind's kernels: the cache's index would pickle their type, as the loop's would).
_LIST_OPS = {
    cached: tuple(numba.njit(cache=cached)(f) for f in (_list_of, _append, _set_item)) for cached in (True, False)
}


def _own_item(item) -> bool:
    """Whether ``item`` is of a type of tsfnn's own (its list operations are cached on disk)."""
    inner = item.kernels[0] if type(item) is Corners else item
    kind = _KINDS.get(type(inner))
    return kind.own if kind is not None else type(inner) in (MjView, Logs, PyCompute)


def typed_list(items) -> numba.typed.List:
    """``numba.typed.List(items)`` (one or more items of one type), built by compiled code cached on disk.

    numba's own ``List`` compiles its operations for each item type in each process and never caches them (about
    0.3 s per item type, 0.9 s for a pack's three lists in a process's first pack); these are compiled once per
    install. The list is ``List(items)`` (tests/test_pack.py compares them); :func:`set_item` writes one item."""
    items = list(items)
    list_of, append, _ = _LIST_OPS[_own_item(items[0])]
    out = list_of(items[0])
    for item in items[1:]:
        append(out, item)
    return out


def set_item(items: numba.typed.List, i: int, item) -> None:
    """``items[i] = item`` on a list of :func:`typed_list`, by its cached compiled code."""
    _LIST_OPS[_own_item(item)][2](items, i, item)


@numba.njit(cache=True, nogil=True)
def reward_terms(x_log, acc, u_log, z_r, dz_r, k0, k1, coef, gs, out):
    """The Gymnasium environment's reward terms over rows k0 .. k1 - 1 (k1 > k0) of the ideal loop's logs, as
    ``tsfnn.envs.suspension.SuspensionEnv._terms`` computes them (the same sums in the same order): mean ddz_s^2,
    mean (z_s - z_u)^2, mean ((F_z - static) / static)^2 with F_z of eq. (2) and the coefficients ``coef`` (the
    plant's coefficient_vector, in force at every one of these rows), mean u; into ``out`` (4,). gs = [g, static]."""
    g, static = gs[0], gs[1]
    K_t, C_t = coef[2], coef[3]
    comfort = travel = tire = u = 0.0
    for k in range(k0, k1):
        z_s, z_u = x_log[k, 0], x_log[k, 2]
        ddz_s = acc[k] - g
        F_z = static - K_t * (z_u - z_r[k]) - C_t * (x_log[k, 3] - dz_r[k])
        dl = (F_z - static) / static
        comfort += ddz_s * ddz_s
        travel += (z_s - z_u) * (z_s - z_u)
        tire += dl * dl
        u += u_log[k]
    m = k1 - k0
    out[0], out[1], out[2], out[3] = comfort / m, travel / m, tire / m, u / m


# --------------------------------------------------------------------------------------------- first use

#: Seconds spent importing numba and compiling (or loading from the disk cache) in this process: one-time start-up,
#: which the loop subtracts from the simulation's wall time.
COMPILE_TIME = [0.0]


def _cached(dispatcher, sig) -> bool:
    """True when the dispatcher's disk cache holds a current entry for these argument types (the index for this
    source; a fresh install or an edited file has none): the first call then loads in well under a second instead of
    compiling."""
    try:  # numba internals: when unsure, say nothing
        return any(tuple(key[0]) == sig for key in dispatcher._cache._cache_file._load_index())
    except Exception:  # noqa: BLE001
        return True


_ANNOUNCED = [False]


def _compiled_for(dispatcher, args) -> bool:
    """Whether the dispatcher holds code for the types of ``args`` in this process."""
    sig = tuple(numba.typeof(a) for a in args)
    return any(tuple(s) == sig for s in dispatcher.signatures)


@contextmanager
def compiling(dispatcher, *args):
    """Around the first call of a compiled function with arguments of these types in this process: one line on
    stderr when its disk cache has none (the compile then takes seconds, once per install), and the time added to
    :data:`COMPILE_TIME`."""
    if _compiled_for(dispatcher, args):
        yield
        return
    t0 = time.perf_counter()
    if not _ANNOUNCED[0] and not _cached(dispatcher, tuple(numba.typeof(a) for a in args)):
        _ANNOUNCED[0] = True
        print(
            "tsfnn: compiling the loop for this vehicle and controller kind, 10-25 s, once per install (cached on "
            "disk afterwards)",
            file=sys.stderr,
            flush=True,
        )
    try:
        yield
    finally:
        COMPILE_TIME[0] += time.perf_counter() - t0


def warm_kernel(kern) -> None:
    """Compile (or load) the registered step of this kernel's kind for these arrays' types, and what its ``warm``
    compiles, on copies (the state of ``kern`` is not touched), so that no control step pays for it."""
    kind = _KINDS[type(kern)]
    args = (kern, 0.0, np.zeros(4), 0.0)
    if _compiled_for(kind.step, args):
        return
    with compiling(kind.step, *args):
        k = type(kern)(*(np.copy(a) for a in kern))
        kind.step(k, *args[1:])
        if kind.warm is not None:
            kind.warm(k)


def _key_loop_cache_on_kinds(dispatcher) -> None:
    """Key ``dispatcher``'s disk cache on this file and on the built-in kinds' files (the module docstring): numba
    compares the stamp it saved with this one and recompiles when they differ. numba internals: when they are not
    there, the cache stays keyed on this file alone."""
    here = os.path.dirname(os.path.abspath(__file__))
    stamps = []
    for rel in _KIND_FILES:
        st = os.stat(os.path.join(here, rel))
        stamps.append((rel, st.st_mtime, st.st_size))
    try:
        cache_file = dispatcher._cache._cache_file
        cache_file._source_stamp = (cache_file._source_stamp, tuple(stamps))
    except AttributeError:  # pragma: no cover - another numba
        pass


_key_loop_cache_on_kinds(_closed_loop)

COMPILE_TIME[0] += time.perf_counter() - _IMPORT_T0  # the import of numba and the decorations above
