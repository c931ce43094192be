"""Packs: many cases in one MuJoCo model, each case's car its own independent trees.

MuJoCo's cost for one quarter car is mostly per call, not per degree of freedom, so K cars stepped by one
``mj_step`` cost far less than K steps of one car (``benchmarks/pack.py`` prints the figures). A pack is built from
K plants already configured for their cases (``tsfnn.plant.QuarterCar``: its masses, springs, dampers, force limit
written into its compiled model): the model file is attached K times into one :class:`mujoco.MjSpec` with the
prefixes ``c0/``, ``c1/``, ... (``MjSpec.attach``, each copy on a frame of its own at the origin: independent trees),
compiled, and every per-element number of case k's compiled model (``body_*``, ``jnt_*``, ``tendon_*``,
``actuator_*``, ``geom_*``, ``sensor_*``) copied into its prefixed elements. The flat arrays are copied, not the
named views: a two-column field such as ``tendon_lengthspring`` reads the wrong row through a view.

A case in a pack is its own run bit for bit (``tests/test_pack.py``: K cars of other masses, gains and faults,
40,000 RK4 steps each): the trees are independent and MuJoCo's operations on them elementwise or per tree.

This module builds the pack and says where each case lives (:class:`Pack`, :func:`case_addresses`), and steps
K :class:`tsfnn.sim.Simulation` objects in one (:class:`SimulationPack`, :func:`simulate_pack`): each case keeps
its own controller, road, faults and logs, and the compiled loop (``tsfnn._numba``) runs every case's row before
one ``mj_step`` of them all. A case that stops (a state past ``sim.divergence_limit``, a NaN command) is that case's
divergence: it is held at rest from then on and the others go on, their rows unchanged (a held case still costs its
physics: put to sleep by MuJoCo's sleeping instead, it would cost 0.85 to 0.96 of an awake case with RK4, 1.3 to
1.5 with Euler, ``benchmarks/pack_sleep.py``, so it is not). MuJoCo's instability warning (it resets the whole
model) stops the pack (:class:`tsfnn.sim.PackReset`): :func:`simulate_pack` then runs its cases
again alone. The cases of a pack share what one step shares: the vehicle and its model file, the plant's structure
(each case's child is its plant's edited file, ``plant.spec()``: an actuator lag, a dead time, a contact tire, bump
stops, a rate limit, ``[sensors]`` each there in every case or in none, with their own contact bits, rates and
sensors' numbers per case), the time step, integrator, control period and duration, and a
controller whose compute is a compiled kernel of one kind (:func:`pack_key` says which cases may share a pack).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Sequence

import mujoco
import numpy as np

from .numba_switch import NUMBA
from .vehicle_interface import CORNERS, vehicle_type

__all__ = [
    "DEFAULT_PACK",
    "PACK_MIN_ROWS",
    "Pack",
    "SimulationPack",
    "case_addresses",
    "pack_key",
    "pack_models",
    "prefix",
    "simulate_pack",
]

#: Element kinds whose per-element arrays are copied: array-name prefix -> (object type, count attribute).
_KINDS = {
    "body": (mujoco.mjtObj.mjOBJ_BODY, "nbody"),
    "jnt": (mujoco.mjtObj.mjOBJ_JOINT, "njnt"),
    "tendon": (mujoco.mjtObj.mjOBJ_TENDON, "ntendon"),
    "actuator": (mujoco.mjtObj.mjOBJ_ACTUATOR, "nu"),
    "geom": (mujoco.mjtObj.mjOBJ_GEOM, "ngeom"),
    "sensor": (mujoco.mjtObj.mjOBJ_SENSOR, "nsensor"),
}
#: Floating-point arrays not copied: none today (each copy hangs on a frame at the origin, so a body's position in the
#: pack is its position in its own model: a vehicle's wheelbase and track are copied with the rest).
_LAYOUT: set[str] = set()
#: The options every case of a pack must share (one mj_step steps them all).
_SHARED_OPTIONS = ("timestep", "integrator", "gravity", "tolerance", "iterations", "solver", "jacobian")


DEFAULT_PACK = 16
"""The batch's pack size by default (``tsfnn batch --pack``): at 16 cars a step costs about a third of a car's alone
and a 64-car pack gains less than twice more (``benchmarks/pack.py``), while a batch's cases fill fewer packs."""


PACK_MIN_ROWS = 100_000
"""The fewest case-rows a batch's pack steps by default (``tsfnn batch`` without ``--pack``): fewer, and its cases
run alone. A pack's set-up in a worker process is at most 0.1 s for a kind's first pack (its typed lists and the
loop for them, from the disk cache; its model) and 0.25 s more for a process's first pack of a Python controller
(numba compiles the loop's call into Python in each process); it is paid back at about 2 us a case-row (the
passive car: 5.3 us a row alone, 3.4 in a pack of 8, 3.2 in one of 16: ``benchmarks/pack.py --loop``), so from
50,000 case-rows for a closed-form law to 170,000 for a Python controller's first pack; 100,000 is two and a half
20 s paper cases. An explicit ``--pack K`` packs whatever the length."""


def prefix(k: int) -> str:
    """The name prefix of case k's elements in a pack: ``c{k}/``."""
    return f"c{k}/"


@dataclass(frozen=True)
class Pack:
    """A compiled pack: the model, and per case the qpos and qvel addresses of each named joint and the actuator
    index of each named actuator (``qpos[case][joint]``, ``dof[case][joint]``, ``ctrl[case][actuator]``)."""

    model: mujoco.MjModel
    qpos: tuple[dict[str, int], ...]
    dof: tuple[dict[str, int], ...]
    ctrl: tuple[dict[str, int], ...]

    def __len__(self) -> int:
        return len(self.qpos)

    def write(self, case: int, model: mujoco.MjModel) -> None:
        """Write ``model``'s numbers (a case's plant changed at run time: a fault) into case ``case``'s elements."""
        _copy_elements(model, self.model, prefix(case))


def _names(model: mujoco.MjModel, obj, count: int) -> list[str]:
    return [mujoco.mj_id2name(model, obj, i) or "" for i in range(count)]


#: The contact bits a pack may use (contype, conaffinity: MjSpec takes them as signed 32-bit ints, so bit 31, 1 << 31,
#: does not fit): case k's bits are its own model's shifted by k times the bits one case uses, so that no case's geom
#: meets another case's.
CONTACT_BITS = 31


def contact_bits(model: mujoco.MjModel) -> int:
    """How many contact bits (contype, conaffinity) ``model`` uses: 0 without contacts, 1 for the quarter car's
    contact tire, one per corner for a vehicle's."""
    return int(np.bitwise_or.reduce(np.concatenate([model.geom_contype, model.geom_conaffinity, [0]]))).bit_length()


def pack_models(source: str | Path | Sequence[mujoco.MjSpec], models: Sequence[mujoco.MjModel]) -> Pack:
    """The pack of ``models``, each compiled from ``source`` (with any values written into it since): a model file
    (each case's child is that file), or one :class:`mujoco.MjSpec` per model, the spec it was compiled from (a
    non-ideal plant's edited file: ``plant.spec()``). Case k's contact bits are its model's shifted by k times the
    bits one case uses (:func:`contact_bits`).

    Raises ValueError when the models do not share the file's structure (their named elements, flags and types) or
    the options one step shares (time step, integrator, gravity, solver settings), or when their contacts need more
    than :data:`CONTACT_BITS` bits in all.
    """
    if not models:
        raise ValueError("a pack needs at least one model")
    first = models[0]
    structure = {k: _names(first, obj, getattr(first, n)) for k, (obj, n) in _KINDS.items()}
    for i, m in enumerate(models):
        if {k: _names(m, obj, getattr(m, n)) for k, (obj, n) in _KINDS.items()} != structure:
            raise ValueError(f"case {i}: its model's named elements differ from case 0's; a pack holds one structure")
        for f in _integer_fields(first):  # flags and types (a contact tire's contype): only numbers are per case
            if not np.array_equal(getattr(m, f), getattr(first, f)):
                raise ValueError(f"case {i}: its model's {f} differs from case 0's; a pack holds one structure")
        for opt in _SHARED_OPTIONS:
            if not np.array_equal(getattr(m.opt, opt), getattr(first.opt, opt)):
                raise ValueError(f"case {i}: opt.{opt} differs from case 0's; one step steps every case of a pack")
    bits = contact_bits(first)
    if bits * len(models) > CONTACT_BITS:
        raise ValueError(
            f"a pack of {len(models)} cases whose contacts use {bits} bits each needs {bits * len(models)} contact "
            f"bits, more than MuJoCo's {CONTACT_BITS}: at most {CONTACT_BITS // bits} such cases share a pack"
        )
    spec = mujoco.MjSpec()
    if isinstance(source, (str, Path)):
        children = [mujoco.MjSpec.from_file(str(source)) for _ in models]
    else:
        children = list(source)
        if len(children) != len(models):
            raise ValueError(f"{len(children)} specs for {len(models)} models: one each")
    for k, child in enumerate(children):  # each case its own contact bits
        for g in child.geoms:
            g.contype, g.conaffinity = int(g.contype) << (k * bits), int(g.conaffinity) << (k * bits)
    for opt in ("timestep", "integrator", "gravity"):  # the file's, so that attaching it finds no conflict
        setattr(spec.option, opt, getattr(children[0].option, opt))
    for k, child in enumerate(children):
        spec.attach(child, prefix=prefix(k), frame=spec.worldbody.add_frame())
    pack = spec.compile()
    for opt in _SHARED_OPTIONS:
        setattr(pack.opt, opt, getattr(first.opt, opt))
    for k, single in enumerate(models):
        _copy_elements(single, pack, prefix(k))
    mujoco.mj_setConst(pack, mujoco.MjData(pack))
    joints = [n for n in structure["jnt"] if n]
    actuators = [n for n in structure["actuator"] if n]
    return Pack(
        pack,
        tuple({j: int(pack.joint(prefix(k) + j).qposadr[0]) for j in joints} for k in range(len(models))),
        tuple({j: int(pack.joint(prefix(k) + j).dofadr[0]) for j in joints} for k in range(len(models))),
        tuple({a: int(pack.actuator(prefix(k) + a).id) for a in actuators} for k in range(len(models))),
    )


def _integer_fields(model: mujoco.MjModel) -> list[str]:
    """The per-element integer arrays (types, flags, addresses) of the copied kinds."""
    return [
        f
        for f in dir(model)
        if f.startswith(tuple(k + "_" for k in _KINDS))
        and isinstance(getattr(model, f), np.ndarray)
        and getattr(model, f).dtype.kind in "iub"
    ]


def _copy_elements(single: mujoco.MjModel, pack: mujoco.MjModel, pre: str) -> None:
    """Every per-element floating-point number of ``single`` into the elements ``pre + name`` of ``pack``."""
    for kind, (obj, count) in _KINDS.items():
        n = getattr(single, count)
        fields = [f for f in dir(single) if f.startswith(kind + "_") and f not in _LAYOUT]
        arrays = [(getattr(single, f), getattr(pack, f)) for f in fields]
        arrays = [(a, b) for a, b in arrays if isinstance(a, np.ndarray) and a.ndim and a.shape[0] == n]
        for i in range(n):
            name = mujoco.mj_id2name(single, obj, i)
            j = mujoco.mj_name2id(pack, obj, pre + name) if name else -1
            if j < 0:  # the world body (the pack's own), an unnamed element
                continue
            for a, b in arrays:
                if a.dtype.kind == "f":
                    b[j] = a[i]
            if kind == "tendon":  # its path's wrap parameters (a vehicle's lever arms): unnamed, so by position
                adr, num, to = int(single.tendon_adr[i]), int(single.tendon_num[i]), int(pack.tendon_adr[j])
                pack.wrap_prm[to : to + num] = single.wrap_prm[adr : adr + num]


# --------------------------------------------------------------------------------------------- addresses


def case_addresses(pack: Pack, case: int, single: mujoco.MjModel):
    """Maps of ``single``'s (a case's own model's) addresses to the pack's for case ``case``: (qpos, dof, sensordata,
    actuator), each an integer array indexed by the single model's address."""
    pre, m, p = prefix(case), single, pack.model
    qpos, dof = np.full(m.nq, -1, dtype=np.int64), np.full(m.nv, -1, dtype=np.int64)
    for j in range(m.njnt):
        jp = p.joint(pre + m.joint(j).name)
        nq = (m.jnt_qposadr[j + 1] if j + 1 < m.njnt else m.nq) - m.jnt_qposadr[j]
        nv = (m.jnt_dofadr[j + 1] if j + 1 < m.njnt else m.nv) - m.jnt_dofadr[j]
        qpos[m.jnt_qposadr[j] : m.jnt_qposadr[j] + nq] = jp.qposadr[0] + np.arange(nq)
        dof[m.jnt_dofadr[j] : m.jnt_dofadr[j] + nv] = jp.dofadr[0] + np.arange(nv)
    sensors = np.full(m.nsensordata, -1, dtype=np.int64)
    for i in range(m.nsensor):
        a, d = int(m.sensor_adr[i]), int(m.sensor_dim[i])
        sensors[a : a + d] = p.sensor(pre + m.sensor(i).name).adr[0] + np.arange(d)
    actuators = np.array([p.actuator(pre + m.actuator(i).name).id for i in range(m.nu)], dtype=np.int64)
    return qpos, dof, sensors, actuators


# --------------------------------------------------------------------------------------------- stepping packs


def pack_key(config) -> tuple:
    """What the cases of one pack share, read off an experiment's config (before anything is built): equal keys may
    share a pack. The plant's structure is part of it: whether it has an actuator lag, a dead
    time (and its history's length in steps), a contact tire (the contact and the rolling tire are one structure,
    on other roads), bump stops, a rate limit, each at each corner (a rate's number, like every other number, is
    the case's own), and ``[sensors]`` (its noise, quantization, delay and sample period the case's own)."""
    from .plant import history_samples

    s, c, a = config.sim, config.controller, config.actuator
    vehicle = vehicle_type(config)

    corners = CORNERS.get(vehicle, ("",))  # each corner's actuator its axle's (the quarter car's: the section)
    lags = tuple(a.at_corner(c).time_constant > 0 for c in corners)
    delays = tuple(history_samples(a.at_corner(c), s) if a.at_corner(c).delay > 0 else 0 for c in corners)
    stops = tuple(config.suspension.at_corner(c).travel_limit is not None for c in corners)  # an axle may have none
    rates = tuple(a.at_corner(c).rate_limit is not None for c in corners)  # slewed or not (the rates are per case)
    structure = (lags, delays, config.tire.model in ("contact", "rolling"), stops, rates, config.sensors.active)
    return (vehicle, s.dt, s.integrator, s.control_every, s.n_steps, c.TYPE, getattr(c, "design", "corner"), structure)


def pack_capacity(config) -> int | None:
    """The most cases of ``config``'s kind one pack holds: :data:`CONTACT_BITS` // the contact bits one case uses
    with a contact or rolling tire (31 quarter cars, 15 half cars, 7 full cars), else None (no limit)."""
    if config.tire.model not in ("contact", "rolling"):
        return None
    return CONTACT_BITS // len(CORNERS.get(vehicle_type(config), ("",)))  # a contact bit per wheel


class SimulationPack:
    """K :class:`tsfnn.sim.Simulation` objects (built, not yet stepped) stepped in one MuJoCo model.

    Raises ValueError, naming the case, when they cannot share one: a controller without a compiled kernel (or
    numba off), kernels of other kinds or shapes, other vehicles, model structures, time steps, control periods or
    durations. After :meth:`run` each simulation holds its own rows, as if run alone (``sim.trajectory()``), bit
    for bit (tests/test_pack.py); ``wall_time_s`` is the pack's shared among its running cases.
    """

    def __init__(self, sims: Sequence):
        from . import sim as sim_module

        sims = list(sims)
        if not sims:
            raise ValueError("a pack needs at least one simulation")
        s0 = sims[0]
        self.sims = sims
        kerns, self.calls = [], []
        for i, s in enumerate(sims):
            self._check(i, s, s0)
            kern, call = self._kernel(i, s)
            kerns.append(kern)
            self.calls.append(call)
        self.pack = pack = pack_models([s.plant.spec() for s in sims], [s.plant.model for s in sims])
        self.data = mujoco.MjData(pack.model)
        self._maps = [case_addresses(pack, c, s.plant.model) for c, s in enumerate(sims)]
        from . import _numba

        self.codes = _numba
        views = []
        for c, s in enumerate(sims):
            self._start(c, s)
            qpos, dof, sensors, actuators = self._maps[c]
            p, nq = s.plant, s.plant.model.nq
            state = [qpos[a] if a < nq else pack.model.nq + dof[a - nq] for a in p.state_adr]
            road = (qpos[np.arange(nq)[p.road_adr[0]]], dof[np.arange(p.model.nv)[p.road_adr[1]]])
            acc, act = sensors[np.asarray(p.acceleration_sel)], actuators[: len(p.input_names)]
            forces = [
                np.where(np.asarray(a) >= 0, sensors[np.asarray(a, dtype=np.int64)], -1)  # -1: none at that corner
                for a in sim_module._CompiledChunks.force_sensors(s)
            ]
            views.append(_numba.mj_view(pack.model, self.data, state, road, acc, act, forces))
        import numba

        kinds = {numba.typeof(k) for k in kerns}
        if len(kinds) > 1:
            self.close()
            raise ValueError(f"the cases' kernels differ in kind or shape ({len(kinds)} types); a pack holds one")
        self._kind = kinds.pop()
        self._loop = sim_module._CompiledChunks(sims, kerns, views, self.calls, lists=True)
        for c, s in enumerate(sims):
            s._impl = _Member(self._loop, c)
        self.k = 0

    def _check(self, i: int, s, s0) -> None:
        for what in ("n_rows", "every"):
            if getattr(s, what) != getattr(s0, what):
                self.close()
                raise ValueError(f"case {i}: its {what} differs from case 0's; a pack steps its cases together")
        if type(s.plant) is not type(s0.plant) or s.plant.model_path != s0.plant.model_path:
            self.close()
            raise ValueError(f"case {i}: its plant differs from case 0's (the vehicle, its model file)")

    def _kernel(self, i: int, s):
        """(the kernel the loop runs for simulation ``s``, its PythonCall or None)."""
        from . import sim as sim_module

        kern = sim_module._CompiledChunks.kernel(s) if s.compiled else None
        call = None
        if kern is None and NUMBA.enabled:  # a Python controller: called from the loop
            call = sim_module.PythonCall(s)
            kern = call.kernel
        if kern is None:
            self.close()
            raise ValueError(f"case {i}: numba is off: it runs alone in the Python loop")
        return kern, call

    def _start(self, c: int, s, write: bool = False) -> None:
        """The state case ``c``'s run starts from (its plant's reset) into the pack, and with ``write`` its numbers
        (the model's constants then computed again, on a data of their own: the cases' states stay), its actuators'
        states (a lag's filter) and the solver's warm start (a new episode in a case's place)."""
        qpos, dof, _, actuators = self._maps[c]
        p, d = s.plant.model, s.plant.data
        if write:
            self.pack.write(c, p)
            mujoco.mj_setConst(self.pack.model, mujoco.MjData(self.pack.model))
        self.data.qpos[qpos] = d.qpos
        self.data.qvel[dof] = d.qvel
        self.data.qacc_warmstart[dof] = d.qacc_warmstart
        for i, j in enumerate(actuators):
            a, b, n = int(p.actuator_actadr[i]), int(self.pack.model.actuator_actadr[j]), int(p.actuator_actnum[i])
            self.data.act[b : b + n] = d.act[a : a + n]

    def replace(self, case: int, sim) -> None:
        """Put ``sim`` (built, not stepped) in case ``case``'s place: a vector environment's next episode. It must
        be what the case's was (the same vehicle and model file, rows, control period, kernel kind and shape);
        ValueError otherwise, the pack unchanged. The simulation it replaces is the caller's to close."""
        import numba

        self._check(case, sim, self.sims[0] if case else self.sims[-1])
        kern, call = self._kernel(case, sim)
        if numba.typeof(kern) != self._kind:
            if call is not None:
                call.release()
            raise ValueError(f"case {case}: its kernel differs in kind or shape from the pack's")
        old = self.calls[case]
        if old is not None:
            old.release()
        self.calls[case] = call  # the loop's lists too
        self.sims[case] = sim
        self._start(case, sim, write=True)
        loop = self._loop
        self.codes.set_item(loop.kerns, case, kern)
        self.codes.set_item(loop.logs, case, loop.logs_of(sim))
        loop.states[case] = 0.0
        loop.x_reached[case] = sim.plant.state()  # where its run starts, as the loop reads it off the pack
        loop.stops[case] = 0
        sim._impl = _Member(loop, case)

    def __len__(self) -> int:
        return len(self.sims)

    def close(self) -> None:
        """Forget the Python controllers' calls (their cases' runs are over; the simulations close themselves)."""
        for call in getattr(self, "calls", ()):
            if call is not None:
                call.release()
        self.calls = []

    @property
    def done(self) -> bool:
        """Every case simulated to its last row, or stopped."""
        return all(s.done for s in self.sims)

    def run_chunk(self, k1: int) -> int:
        """Rows from the pack's row reached to ``k1`` - 1 of every case still running (the faults due applied
        between chunks, per case); returns the row reached. Raises :class:`tsfnn.sim.PackReset` (see the module)."""
        k1 = min(int(k1), self.sims[0].n_rows)
        while self.k < k1:
            n = self.step({c: k1 - self.k for c, s in enumerate(self.sims) if not s.done})
            if n == 0:
                self.k = k1
                break
            self.k += n
        return self.k

    def step(self, rows: dict[int, int]) -> int:
        """Advance each case ``c`` of ``rows`` by ``rows[c]`` rows at most, from its own row (the cases at their
        own rows: a vector environment's episodes), all of them by one number of rows, the fewest any of them
        takes before its next fault: each case then is at its row plus that, or stopped (its ``divergence``).
        The other cases do not move (held where they are). Returns the number of rows stepped."""
        from .sim import _compile_time

        loop, stops = self._loop, self._loop.stops
        running = [c for c in rows if not self.sims[c].done]
        if not running:
            return 0
        t0, compile0 = time.perf_counter(), _compile_time()
        n = None
        for c in running:
            s = self.sims[c]
            if s.apply_faults(s.k):
                self.pack.write(c, s.plant.model)
            end = s.chunk_end(s.k + rows[c]) - s.k
            n = end if n is None else min(n, end)
        for c, s in enumerate(self.sims):  # the cases not stepped now are held where they are
            if s.divergence is None:
                stops[c, 0] = self.codes.DONE if c in running else self.codes.PAUSED
            loop.rows[c] = s.k
        loop.run_pack(n)
        for c in running:
            s = self.sims[c]
            stop, row = (int(v) for v in stops[c])
            if stop:
                s.k, s.divergence = row, loop.divergence(c, row, stop)
            else:
                s.k = int(loop.rows[c])
        share = (time.perf_counter() - t0 - (_compile_time() - compile0)) / len(running)
        for c in running:
            self.sims[c]._wall_s += share
        return n

    def run(self, progress: Callable[[float], None] | None = None) -> None:
        """Every row of every case (or up to its stop); ``progress`` as :meth:`tsfnn.sim.Simulation.run`'s."""
        from .sim import stepping

        n = self.sims[0].n_rows
        step = max(1, n // 100) if progress is not None else n
        if progress is not None:
            progress(0.0)
        with stepping():
            while not self.done:
                self.run_chunk(self.k + step)
                if progress is not None and self.k < n:
                    progress(self.k / n)
        if progress is not None:
            progress(1.0)


class _Member:
    """A pack's case seen from its Simulation: its observation; its rows are stepped by the pack alone."""

    packed = True  #: its rows run in the pack's model, not in its plant's (Simulation.state, show_state)

    def __init__(self, loop, case: int):
        self.loop, self.case = loop, case

    def observation(self, k: int) -> np.ndarray:
        return self.loop.observation(k, self.case)

    def state(self, k: int) -> np.ndarray:
        return self.loop.state(k, self.case)

    def run(self, k0: int, k1: int):
        raise RuntimeError("a case of a pack is stepped by its SimulationPack (run_chunk), not alone")


def simulate_pack(configs: Sequence, progress: Callable[[float], None] | None = None) -> list:
    """The trajectories of ``configs`` stepped in one MuJoCo model, each :func:`tsfnn.simulate`'s bit for bit.

    Parameters
    ----------
    configs
        Resolved experiments that can share a pack (equal :func:`pack_key`: the same vehicle, plant structure, time
        step, integrator, control period, duration and controller type); when they cannot, each runs alone.
    progress
        Called with the fraction done (0..1) of the pack, as ``simulate``'s.

    Returns
    -------
    list of Trajectory
        In the order of ``configs``. After MuJoCo's instability warning in the pack (it resets the whole model:
        :class:`tsfnn.sim.PackReset`) every case runs again alone.
    """
    from .sim import PackReset, Simulation, simulate

    sims = []
    try:
        sims = [Simulation(c) for c in configs]
        try:
            pack = SimulationPack(sims)
        except ValueError:
            pack = None
        if pack is not None:
            try:
                pack.run(progress)
                return [s.trajectory() for s in sims]
            except PackReset:
                pass
            finally:
                pack.close()
    finally:
        for s in sims:
            s.close()
    return [simulate(c, progress=progress) for c in configs]
