"""The closed loop: physics steps, a zero-order-hold controller, saturation, the fault schedule.

This is the only module that knows both the plant (MuJoCo) and the controllers. :class:`Simulation` is one run,
stepped in chunks of rows (``run_chunk(k0, k1)``); ``simulate(config)`` runs it whole and returns its
:class:`Trajectory`. Writing files, figures and recordings happens after, from the trajectory.

Timing of one physics step k (t_k = k dt), which is one row of the trajectory:

1. faults due at t_k are applied (coefficients and rest lengths change before the step);
2. the road is placed: z_r(t_k), dz_r(t_k);
3. the state x_k is read; on a control step (k a multiple of control_period / dt) the controller is called with
   (t_k, x_k, u_prev: its own saturated command of the last period, which is the applied force on the ideal
   plant) and its command is saturated at +-u_max and held;
4. ``mj_step``; the chassis accelerometer then holds ddz_s at t_k (sensors are evaluated at the start of the step).

The row stores x_k, z_r, dz_r, ddz_s, u_cmd, u, F_z of eq. (2) and the coefficients in force during the step.

A half or full car (``[vehicle]``, :mod:`tsfnn.vehicles`) runs in the same loop through the plant's addresses: the
road under each wheel (the front wheels at t, the rear ones (a + b) / speed later, on their tracks), the state
[q, dq], one force per actuator (each corner's controller through ``PerCorner``, or a whole-vehicle design), the
chassis accelerations; its rows are the columns of :func:`tsfnn.trajectory.vehicle_columns`. The compiled loop below
runs it too when every corner's controller is a compiled kernel of one kind (``PerCorner.compiled_kernel``: the
per-corner T-S FNN or hinf; tsfnn._numba's ``Corners``), the corners' states summed as the vehicle's
``corner_states`` sums them.

Events are handled outside the step loop: faults in ``run_chunk`` between inner chunks (a chunk ends at each fault
row), progress between the chunks of ``run``. The inner loop (steps 2-4) has two implementations, chosen once per
run: Python (:class:`_PythonChunks`), and, when the controller's ``compute`` is a compiled kernel (the T-S FNN's
grid, ``hinf``'s linear law, the Gymnasium environment's held action: ``compiled_kernel()``), on any plant (the
ideal plant, MuJoCo's lag, dead time, contact tire and bump stops, their forces logged as 4' says, the measured
path, 3', and the rate limit, 3''), the same loop compiled whole with MuJoCo's ``mj_step``
(:func:`tsfnn._numba.closed_loop`): the same steps in the same order on the same memory, bit for bit the Python
rows (tests/test_fastloop.py); the T-S FNN's paper run about 1.5x the bare physics loop instead of 1.9x
(benchmarks/closed_loop.py), hinf's about 1.0x instead of 1.85x.
``TSFNN_NUMBA=0`` turns numba off. The compiled loop has a case axis: it steps the cases of one MuJoCo model, each
at its own row (a pack, :mod:`tsfnn.pack`; a run alone is the pack of one), and in a pack a Python controller is
called from it (:class:`PythonCall`: the Python loop's control step, bit for bit).

The non-ideal plant (``[actuator]``, ``[sensors]``, ``[tire]``, ``[suspension]``; ``docs/fidelity.md``) adds to the
Python loop:

3'. on a sampling step (every ``sensors.sample_period``) the MuJoCo sensors are evaluated at x_k
    (``mj_sensorPos``/``mj_sensorVel``: after ``mj_step`` sensordata holds the start of the last step, not x_k) and
    the sample y_j = quantize(x_k + noise_j) is stored; the controller sees the latest sample taken at or before
    t_k - ``sensors.delay`` (the t = 0 sample before that), and ``u_prev`` is its own saturated command (what it
    knows; the force is not measured); the compiled loop reads x_k off qpos, qvel instead (what the ``jointpos``
    and ``jointvel`` sensors copy: the same numbers), and quantizes with ``np.rint`` (``np.round``'s to 0 decimals);
3''. every physics step the saturated command is slewed toward by at most ``rate_limit`` dt (ctrl_k =
    ctrl_{k-1} + clip(u_sat - ctrl_{k-1}, +-rate_limit dt), ctrl_{-1} = 0; a vehicle's actuator at its axle's
    rate, unslewed where its axle has none); MuJoCo then applies the dead time (actuator ``delay``, zero-order
    hold) and the lag (``dyntype="filter"``);
4'. after ``mj_step`` the force sensors hold their values at t_k: ``u`` is the applied force (``actuatorfrc``),
    ``F_z`` the contact force (``touch``) with the contact tire, ``F_bump`` the bump stop force (``tendonlimitfrc``,
    > 0 pushes the chassis up and the wheel down, like u).
"""

from __future__ import annotations

import dataclasses
import math
import operator
import struct
import sys
import time as _time
from contextlib import contextmanager
from typing import Callable

import mujoco
import numpy as np

from .config import ExperimentConfig, fault_sets
from .controllers import build_controller, instance_config
from .controllers.base import RUN_PERIODS, PerCorner, check_declared
from .controllers.contract import ContractError, force, signal_values
from .diagnostics import diagnose
from .interrupts import from_signal
from .plant import COEFFICIENTS
from .road import make_road
from .rolling_tire import RollingRoad
from .trajectory import (
    BUMP_COLUMN,
    COLUMNS,
    MEASURED_COLUMNS,
    Divergence,
    Trajectory,
    measured_columns,
    vehicle_columns,
)
from .vehicle_interface import CORNER_TRACK, apply_fault_set, corner_column, tire_load_N, vehicle_type
from .vehicles import design_plant, make_plant

#: Trajectory, Divergence and the column names live in tsfnn.trajectory; re-exported here, where runs come from.
__all__ = ["Simulation", "simulate", "Trajectory", "Divergence", "COLUMNS", "MEASURED_COLUMNS", "BUMP_COLUMN"]

#: Why a run stopped (the reasons both implementations give, the compiled one by its return code).
_NAN_COMMAND = "the controller returned NaN"
_BAD_QACC = "MuJoCo reported a bad acceleration (mjWARN_BADQACC)"


def _state_limit(lim: float) -> str:
    return f"|state| exceeds sim.divergence_limit = {lim:g}"


def _raised(err: Exception, t: float, x, names) -> Divergence:
    """The divergence of a ``compute`` that raised at ``t``: the exception, and where in the controller's code."""
    import traceback

    from .provenance import import_name

    frame = traceback.extract_tb(err.__traceback__)[-1]
    reason = f"the controller raised {type(err).__name__}: {err}".replace("\n", " ")
    hint = f"raised at {import_name(frame.filename)}:{frame.lineno} in {frame.name}"  # no install path or user name
    if isinstance(err, ContractError):  # a refused return: where the user's method is, not the check
        reason, hint = f"the controller broke its contract: {err}", f"see {err.hint}" if err.hint else None
    return Divergence(t, tuple(float(v) for v in x), reason, hint=hint, state_names=names)


def fault_label(factors: dict[str, float], corner="all") -> str:
    changed = [f"{k} x{v:g}" for k, v in factors.items() if v != 1.0]
    where = "" if corner == "all" else " at " + (corner if isinstance(corner, str) else ", ".join(corner))
    return "fault: " + (", ".join(changed) if changed else "none") + where


def corner_roads(road, vehicle, corners: tuple[str, ...]):
    """``sample(c, t) -> (z_r, dz_r)``: the road under wheel c at times t: the front wheels (and the quarter car's
    one, ``""``) at t, the rear ones at t - (a + b) / speed; fl, rl (and the half car's and the quarter car's
    wheels) on the left track, fr, rr on the right one (``Road.sample_track``)."""
    lag = vehicle.rear_lag_s

    def sample(c: str, t):
        tc = np.asarray(t, dtype=float) - (lag if c.startswith("r") else 0.0)
        return road.sample_track(tc, CORNER_TRACK[c])

    return sample


def _road_ahead(sample, n: int, dt: float, preview_s: float):
    """``road_ahead(t, tau_s)`` of tsfnn.controllers.base: the profile ``sample(t)`` sampled once on the physics time
    grid over the run plus ``preview_s`` and interpolated linearly (exact at the step times, where the loop samples it
    too; one direct evaluation of a random road at arbitrary times costs tens of ms, far too much every control
    period)."""
    tt = np.arange(n + int(math.ceil(preview_s / dt)) + 2) * dt
    zz, dzz = sample(tt)

    def road_ahead(t: float, tau_s) -> tuple[np.ndarray, np.ndarray]:
        at = t + np.asarray(tau_s, dtype=float)
        return np.interp(at, tt, zz), np.interp(at, tt, dzz)

    return road_ahead


class Simulation:
    """One run of an experiment, stepped in chunks of rows (physics steps); :func:`simulate` runs it whole.

    Args:
        config: the resolved experiment.
        controller: overrides the one ``config.controller`` describes (that one is designed on the nominal plant).
            Any object with ``compute(t, x, u_prev)`` (tsfnn.controllers.base); an environment that steps the run
            one control period at a time gives one whose ``compute`` returns the agent's action.

    ``run_chunk(k0, k1)`` simulates rows k0 .. k1 - 1 (k0 = ``k``, the row reached) and applies the faults due at
    those rows; it stops early at a divergence (``divergence``). ``observation()`` is the x the controller will be
    given at row ``k``; ``trajectory()`` the rows simulated so far. Rows and their order do not depend on how the
    run is cut into chunks: any cut gives the trajectory of one whole run, bit for bit.
    """

    def __init__(self, config: ExperimentConfig, controller=None):
        t0 = _time.perf_counter()
        compile0 = _compile_time()
        self.config = config
        sim_cfg, plant_cfg = config.sim, config.plant  # the nominal plant, what the controller is designed on
        self.plant = plant = make_plant(config)  # the truth: [plant] or [vehicle] with the [mismatch] factors
        # what a vehicle's controllers are designed on: the nominal [vehicle] (the truth itself when it is that)
        nominal = design_plant(config) if config.mismatch.active and plant.TYPE != "quarter_car" else plant
        one_corner = len(plant.corner_names) == 1  # the quarter car: its controller is a quarter car's itself
        # a vehicle's two tracks are track_front apart; the quarter car drives on the left one alone
        quarter = vehicle_type(config) == "quarter_car"
        road = make_road(config.road, None if quarter else config.vehicle.track_front)
        if config.tire.model == "rolling":  # each wheel rides the locus of its rolling circle (tsfnn.rolling_tire)
            road = RollingRoad(road, config.tire.radius, config.road.speed if quarter else config.vehicle.speed)
        self.ran = config  # the trajectory's config: a controller object given here is named by its class
        whole = getattr(config.controller, "design", "corner") == "vehicle"
        self._owns_controller = controller is None  # built here, so closed here (close); a given one is the caller's
        check_memory(config)  # before the controller, which may hold a row per control period too
        if controller is None:
            building = RUN_PERIODS.set(-(-sim_cfg.n_steps // sim_cfg.control_every))  # the control rows of the run
            try:
                if one_corner:
                    controller = build_controller(config.controller, plant_cfg, sim_cfg.control_period)
                elif whole:  # designed on the whole vehicle (its build_vehicle)
                    module = sys.modules[type(config.controller).__module__]
                    controller = module.build_vehicle(config.controller, nominal, sim_cfg.control_period)
                else:  # each corner's quarter-car controller on its corner
                    controller = PerCorner(
                        lambda p, T: build_controller(config.controller, p, T),
                        nominal,
                        sim_cfg.control_period,
                        type_name=config.controller.TYPE,
                    )
            finally:
                RUN_PERIODS.reset(building)
        else:
            self.ran = dataclasses.replace(config, controller=instance_config(controller))
        self.controller = controller
        check_declared(controller, self.ran.controller.TYPE)  # signals() and signal_names come together
        reset = getattr(controller, "reset", None)
        if reset is not None:
            reset()
        self.n_rows = n = sim_cfg.n_steps
        dt = sim_cfg.dt
        self.every = sim_cfg.control_every  # rows per control period
        corners = plant.corner_names
        sample = corner_roads(road, config.vehicle, corners)
        attach_road = getattr(controller, "attach_road", None)
        if attach_road is not None:
            preview_s = float(getattr(controller, "preview_s", 0.0))
            ahead = tuple(_road_ahead(lambda tt, c=c: sample(c, tt), n, dt, preview_s) for c in corners)
            attach_road(ahead[0] if one_corner else ahead)  # one per corner for PerCorner (tsfnn.controllers.base)
        self.signal_names = tuple(getattr(controller, "signal_names", ()))
        check_memory(config, len(self.signal_names))

        self.t = t = np.arange(n) * dt
        roads = [sample(c, t) for c in corners]  # (n,) the quarter car's, else (n, n_corners): column c wheel c's
        self.z_r = roads[0][0] if one_corner else np.column_stack([z for z, _ in roads])
        self.dz_r = roads[0][1] if one_corner else np.column_stack([dz for _, dz in roads])
        self._faults = fault_sets(config)  # (row, faults): the first physics step at or after their time
        self._next_fault = 0
        self.events = sorted(road.events() + [(f.time, fault_label(f.factors, f.corner)) for f in config.faults])
        # what begins after the last row never happened (a fault there is never applied, a feature never sampled)
        self.events = [e for e in self.events if sim_cfg.first_row(e[0]) < n]

        plant.reset(sim_cfg.initial_state)
        self.k = 0
        self.divergence: Divergence | None = None
        self._coef_from = [(0, plant.coefficient_vector())]  # (first row, coefficients in force from there)
        self._logs = _Logs(n, len(self.signal_names), plant)
        self.ideal = ideal = ideal_plant(config)
        self._sensing = _Sensing(self) if config.sensors.active else None
        self._impl = _CompiledChunks.for_simulation(self)
        if self._impl is None:
            self._impl = _PythonChunks(self, ideal)
        self._wall_s = _time.perf_counter() - t0 - (_compile_time() - compile0)

    def close(self) -> None:
        """End the run: the controller built from ``config.controller`` is closed (its ``close()``, when it has one);
        a controller given to the constructor belongs to the caller and is left open."""
        close = getattr(self.controller, "close", None) if self._owns_controller else None
        self._owns_controller = False
        if close is not None:
            close()

    @property
    def done(self) -> bool:
        """Every row simulated, or stopped at a divergence."""
        return self.k >= self.n_rows or self.divergence is not None

    @property
    def compiled(self) -> bool:
        """Whether the rows run in the compiled loop (tsfnn._numba) rather than the Python one."""
        return isinstance(self._impl, _CompiledChunks)

    def run_chunk(self, k0: int, k1: int) -> int:
        """Simulate rows k0 .. k1 - 1 (``k0`` must be the row reached, ``k``); returns the row reached after.

        The faults due at these rows are applied here, between the inner loop's chunks (each chunk ends at a fault
        row), so the inner loop is the physics and control step alone.
        """
        if k0 != self.k:
            raise ValueError(f"run_chunk: row {k0} requested, the run is at row {self.k}")
        k1 = min(int(k1), self.n_rows)
        t0 = _time.perf_counter()
        compile0 = _compile_time()
        while self.k < k1 and self.divergence is None:
            k = self.k
            self.apply_faults(k)
            self.k, self.divergence = self._impl.run(k, self.chunk_end(k1))
        self._wall_s += _time.perf_counter() - t0 - (_compile_time() - compile0)
        return self.k

    def apply_faults(self, k: int) -> bool:
        """Apply the faults due at row ``k`` (the row about to be simulated) to the plant; whether there were any."""
        faults, plant = self._faults, self.plant
        if not (self._next_fault < len(faults) and faults[self._next_fault][0] == k):
            return False
        apply_fault_set(plant, faults[self._next_fault][1])
        self._next_fault += 1
        self._coef_from.append((k, plant.coefficient_vector()))
        return True

    def chunk_end(self, k1: int) -> int:
        """Where a chunk that should end at ``k1`` ends: at the next fault's row, if it comes first."""
        faults = self._faults
        return min(faults[self._next_fault][0], k1) if self._next_fault < len(faults) else k1

    def run(self, progress: Callable[[float], None] | None = None) -> None:
        """Every row (or up to a divergence); ``progress`` called with the fraction done about every 1 %, first with
        0.0 when stepping starts (after the set-up and any one-time compilation: a clock for the ETA starts there)."""
        n = self.n_rows
        step = max(1, n // 100) if progress is not None else n
        if progress is not None:
            progress(0.0)
        with stepping():
            while not self.done:
                self.run_chunk(self.k, self.k + step)
                if progress is not None and self.k < n:
                    progress(self.k / n)
        if progress is not None:
            progress(1.0)

    @property
    def logs(self) -> _Logs:
        """The run's columns as the loop fills them, rows 0 .. ``k`` - 1 final (read them; only the loop writes):
        ``x`` (n, 4) the state, ``acc`` the accelerometer's z (m/s^2, + g at rest), ``u_cmd`` and ``u`` (N), ``F_z``
        (N) when the contact tire measures it, else None (eq. (2) with :attr:`coefficient_changes`, as
        :meth:`trajectory`). The road is ``z_r``, ``dz_r``. For a reader of a few rows at a time (the Gymnasium
        environment's reward) without building the trajectory."""
        return self._logs

    @property
    def coefficient_changes(self) -> list[tuple[int, np.ndarray]]:
        """``(first row, coefficients)`` of each set in force so far, in row order (the plant's
        ``coefficient_vector``: K_a, C_a, K_t, C_t); a fault adds one at its row. Read only."""
        return self._coef_from

    def observation(self) -> np.ndarray:
        """The x the controller will be given at row ``k`` if it is a control row: the state, or with ``[sensors]``
        the sample it will see; a new array (the plant's ``state_names``)."""
        return self._impl.observation(self.k)

    def state(self) -> np.ndarray:
        """The plant's state at row ``k`` (``state_names``), a new array: read where the rows run (a case of a pack
        runs in the pack's model, not in its plant's)."""
        return self._impl.state(self.k) if getattr(self._impl, "packed", False) else self.plant.state()

    def show_state(self) -> None:
        """Put the state at row ``k`` and the road there into the plant's own model data (``mj_forward``): what a
        renderer of ``plant`` shows; a no-op where the rows run in the plant itself."""
        if not getattr(self._impl, "packed", False):
            return
        k = min(self.k, self.n_rows - 1)
        self.plant.set_state(self.state())
        self.plant.set_road(self.z_r[k], self.dz_r[k])
        mujoco.mj_forward(self.plant.model, self.plant.data)

    def _coefficients(self, m: int) -> np.ndarray:
        """(m, 4 n_corners): the coefficients in force at each row (:meth:`plant.coefficient_vector` order)."""
        width = len(self._coef_from[0][1])
        coef = np.empty((width, m)).T
        for (k0, c0), (k1, _) in zip(self._coef_from, self._coef_from[1:] + [(m, None)]):
            coef[k0:k1] = c0
        return coef

    def _assemble(self, cols: dict[str, np.ndarray], names, wall_time_s: float) -> Trajectory:
        """The Trajectory of rows 0 .. k - 1: ``cols`` in the order of ``names``, the signals, events and divergence."""
        m, sig = self.k, self._logs.sig
        return Trajectory(
            columns={c: np.ascontiguousarray(cols[c]) for c in names},
            signals={s: np.ascontiguousarray(sig[:m, i]) for i, s in enumerate(self.signal_names)},
            events=list(self.events),
            divergence=self.divergence,
            wall_time_s=wall_time_s,
            warnings=self.plant.warnings(),
            config=self.ran,
        )

    def trajectory(self) -> Trajectory:
        """The rows simulated so far (:func:`tsfnn.trajectory.vehicle_columns` of the vehicle, then the non-ideal
        plant's columns), with the divergence (and its hint) when the run stopped at one.

        One assembly for every vehicle: t, the chassis' own coordinates and rates (none on the quarter car), the
        accelerations (the first, the accelerometer's proper one, with g removed), then each corner's columns
        (suffixed ``_c``; the quarter car's one corner ``""`` adds no suffix): its state, road, commands, F_z (the
        contact tire's measured force, else eq. (2) with the corner's static load and the coefficients in force at
        each row), coefficients.
        """
        m, logs, plant = self.k, self._logs, self.plant
        x = logs.x[:m]
        n = len(plant.state_adr) // 2
        cols = {"t": self.t[:m]}
        for i, s in enumerate(plant.chassis_names):
            cols[s] = x[:, i]
            cols["d" + s] = x[:, n + i]
        for j, (s, a) in enumerate(zip(plant.acceleration_names, _columns(logs.acc, m))):
            cols[s] = a - plant.gravity_mps2 if j == 0 else a  # the accelerometer reads proper acceleration
        coef = self._coefficients(m)
        static = plant.static_tire_loads_N
        z_r, dz_r = _columns(self.z_r, m), _columns(self.dz_r, m)
        u_cmd, u = _columns(logs.u_cmd, m), _columns(logs.u, m)
        F_z = _columns(logs.F_z, m) if logs.F_z is not None else None
        for i, (c, (zs, dzs, zu, dzu)) in enumerate(zip(plant.corner_names, plant.corner_state_columns(x))):
            corner = {"z_s": zs, "dz_s": dzs, "z_u": zu, "dz_u": dzu, "z_r": z_r[i], "dz_r": dz_r[i]}
            corner.update(u_cmd=u_cmd[i], u=u[i])
            K = {k: coef[:, 4 * i + j] for j, k in enumerate(COEFFICIENTS)}
            if logs.F_z is not None:  # measured by MuJoCo: the contact's normal force, never negative
                corner["F_z"] = F_z[i]
            else:
                corner["F_z"] = tire_load_N(static[i], K["K_t"], K["C_t"], zu, z_r[i], dzu, dz_r[i])
            corner.update(K)
            for k, val in corner.items():
                cols[corner_column(k, c)] = val
        for c, v in logs.extra.items():
            cols[c] = v[:m]
        bumps = ()  # after the measured columns: the trajectory's column order (tsfnn.trajectory)
        if logs.bump is not None:
            bumps = tuple(corner_column(BUMP_COLUMN, c) for c in plant.corner_names)
            cols.update(zip(bumps, _columns(logs.bump, m)))
        names, _ = vehicle_columns(plant.TYPE)
        traj = self._assemble(cols, names + tuple(logs.extra) + bumps, self._wall_s)
        # the divergence's one-line hint, and a divergence MuJoCo's reset would hide
        diagnose(traj, self.config, plant, lambda: passive_passes_limit(self.config, traj.divergence.time_s))
        self.divergence = traj.divergence
        return traj


def simulate(
    config: ExperimentConfig,
    *,
    controller=None,
    progress: Callable[[float], None] | None = None,
) -> Trajectory:
    """Run one experiment and return its trajectory (a :class:`Simulation` run whole).

    Args:
        config: the resolved experiment.
        controller: overrides the one ``config.controller`` describes (it is designed on the nominal plant).
        progress: called now and then with the fraction done (0..1).

    A run that diverges (a state beyond ``sim.divergence_limit``, or not finite, or a MuJoCo instability warning)
    stops there; the trajectory keeps the rows simulated so far and ``divergence`` says when and why, with a hint
    (``diagnostics.diagnose``: the stiffest mode against the integrator's limit, or the controller's gains).
    ``wall_time_s`` is the time spent building and stepping it, one-time compilation (tsfnn._numba) excluded.
    """
    sim = Simulation(config, controller)
    try:
        sim.run(progress)
    finally:
        sim.close()
    return sim.trajectory()


def ideal_plant(config: ExperimentConfig) -> bool:
    """Whether the experiment's plant is the ideal one (no ``[actuator]`` dynamics, ``[sensors]``, contact or rolling
    tire, bump stops): the plant the compiled loop runs."""
    return (
        config.actuator.ideal
        and not config.sensors.active
        and config.tire.model == "tendon"
        and not config.suspension.limited
    )


def passive_passes_limit(config: ExperimentConfig, time_s: float, margin_s: float = 0.5) -> float | None:
    """The time (s) at which the passive car of ``config`` (the same plant, road and faults, no force) passes
    ``sim.divergence_limit``, simulated up to ``time_s + margin_s``; None when it does not (the divergence hint:
    did the plant itself diverge?)."""
    from .controllers import controller_config_from_mapping

    sim_cfg = dataclasses.replace(config.sim, duration=min(config.sim.duration, time_s + margin_s))
    passive = dataclasses.replace(config, controller=controller_config_from_mapping({"type": "passive"}), sim=sim_cfg)
    div = simulate(passive).divergence
    return None if div is None else div.time_s


def memory_available_bytes() -> int | None:
    """What this process may still allocate: the system's MemAvailable, or less where a cgroup (a container, a
    batch scheduler's job) caps it; None where neither can be read."""
    limits = []
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    limits.append(int(line.split()[1]) * 1024)
    except (OSError, ValueError, IndexError):
        pass
    try:
        with open("/sys/fs/cgroup/memory.max") as f:
            cap = f.read().strip()
        with open("/sys/fs/cgroup/memory.current") as f:
            used = int(f.read().strip())
        if cap != "max":
            limits.append(max(0, int(cap) - used))
    except (OSError, ValueError):
        pass
    return min(limits) if limits else None


def check_memory(config: ExperimentConfig, n_signals: int = 0) -> None:
    """Refuse (ConfigError on ``sim.duration``, one line with both numbers) a run whose trajectory cannot be held:
    rows x columns x 8 bytes beyond :func:`memory_available_bytes`. Checked before stepping, so such a run ends at
    once rather than in a MemoryError (or the OOM killer) minutes in."""
    from .configtools import ConfigError

    available = memory_available_bytes()
    rows, columns = config.sim.n_steps, len(vehicle_columns(vehicle_type(config))[0]) + n_signals
    need = rows * columns * 8
    if available is not None and need > available:
        raise ConfigError(
            "sim.duration",
            f"{config.sim.duration:g} s is {rows} rows x {columns} columns x 8 bytes = {need / 1e9:.3g} GB of "
            f"trajectory, more than the {available / 1e9:.3g} GB of memory available here; shorten it",
        )


@contextmanager
def stepping():
    """The context every run steps in (:meth:`Simulation.run`, :meth:`tsfnn.pack.SimulationPack.run`): BLAS on one
    thread (:func:`one_blas_thread`) and MuJoCo's stage timers off
    (:func:`tsfnn.mujoco_library.stage_timers_off`), both restored after."""
    from .mujoco_library import stage_timers_off

    with one_blas_thread(), stage_timers_off():
        yield


def one_blas_thread():
    """A context in which BLAS (OpenBLAS, MKL: every library numpy, scipy and numba's kernels loaded) runs on one
    thread, restored after. The loop's only BLAS work is small (the T-S FNN's deferred-update flush, (16, 32) by
    (32, 3125) every 32 control periods), where OpenBLAS's thread pool costs more than it gives: measured on the
    2-core machine, a full car's per-corner T-S FNN took 1.6-2.2 s of CPU for 2 s simulated with the pool and
    0.42-0.44 s on one thread, and the quarter car's 20 s paper run 0.85-1.1 s instead of 1.6-4.1 s (load 2.5-3.5).
    :meth:`Simulation.run` (so ``simulate``, ``tsfnn run`` and every batch case) runs inside it; a caller that steps
    ``run_chunk`` itself (the Gymnasium environment) may use it around its episodes."""
    from threadpoolctl import threadpool_limits

    return threadpool_limits(limits=1, user_api="blas")


def _columns(a: np.ndarray, m: int) -> list[np.ndarray]:
    """The first ``m`` rows of a log as one column per corner (or sensor): the one-corner quarter car's logs are
    (n,), a vehicle's (n, n_corners)."""
    return [a[:m]] if a.ndim == 1 else [a[:m, j] for j in range(a.shape[1])]


def _compile_time() -> float:
    """Seconds spent compiling numba code in this process so far (0 when the numba module is not loaded)."""
    mod = sys.modules.get("tsfnn._numba")
    return mod.COMPILE_TIME[0] if mod is not None else 0.0


class _Logs:
    """The run's columns as the loops fill them. (n, 4) and (n, n_sig) logs are stored column-major: each column is
    already the contiguous array the trajectory returns, so building it copies little (the peak memory of a run
    stays close to the trajectory's own). The quarter car's acceleration and forces are (n,); a vehicle's (n, n_acc)
    and (n, n_actuators)."""

    def __init__(self, n: int, n_sig: int, plant):
        self.x = np.empty((len(plant.state_adr), n)).T
        n_act = len(plant.input_names)
        acc = plant.acceleration_sel  # the quarter car's one accelerometer z (+ g at rest), or a list of them
        self.acc = np.empty((len(acc), n)).T if isinstance(acc, list) else np.empty(n)
        self.u_cmd = np.empty((n_act, n)).T if n_act > 1 else np.empty(n)
        self.u = np.empty((n_act, n)).T if n_act > 1 else np.empty(n)
        self.sig = np.empty((n_sig, n)).T
        self.F_z = self.corners(n, n_act) if plant.contact_tire else None  # measured by the contact tire
        self.bump = self.corners(n, n_act) if plant.bump_stops else None  # the bump stops' forces, measured
        if self.bump is not None and not all(getattr(plant, "corner_stops", (True,))):
            self.bump[:] = 0.0  # a corner without stops (its axle's travel unlimited): 0
        self.extra: dict[str, np.ndarray] = {}  # columns of the non-ideal plant after COLUMNS (the bump forces after)

    @staticmethod
    def corners(n: int, n_corners: int) -> np.ndarray:
        """A log of one value per corner: (n,) for the quarter car, else (n, n_corners) column-major."""
        return np.empty(n) if n_corners == 1 else np.empty((n_corners, n)).T


def _slews(sim: Simulation) -> list[float] | None:
    """The rate limit's slew per actuator (3''): the most its ctrl moves in one physics step (N; each corner's
    axle's rate_limit dt, inf where its axle has none: v - s > inf never holds, ctrl = u exactly); None without a
    rate limit."""
    rates = [sim.config.actuator.at_corner(c).rate_limit for c in sim.plant.corner_names]
    if all(r is None for r in rates):
        return None
    dt = sim.config.sim.dt
    return [r * dt if r is not None else math.inf for r in rates]


class _Sensing:
    """The measured path of a run with ``[sensors]`` (3'), what both loops read and fill: ``ps`` rows per sample,
    ``noise`` (n_samples, n_x) drawn once per run, ``quant`` per state (0: none), ``samples`` (n_samples, n_x) as
    taken, ``seen`` (n,) the sample the controller sees at each row (the latest taken at or before t_k - delay,
    sample 0 before that), ``meas`` (n, n_x) the measured columns (the trajectory's ``<state>_meas``, logged per
    control period)."""

    def __init__(self, sim: Simulation):
        cfg, plant, sen = sim.config, sim.plant, sim.config.sensors
        n, dt, n_x = sim.n_rows, cfg.sim.dt, len(plant.state_adr)
        self.ps = ps = int(round(sen.sample_period / dt)) if sen.sample_period > 0 else sim.every  # rows per sample
        n_samples = (n - 1) // ps + 1
        # per state: a vehicle's default (four zeros) is zero for every state (tsfnn.config.SensorConfig)
        per_state = lambda v: np.asarray(v if len(v) == n_x else np.zeros(n_x), dtype=float)  # noqa: E731
        rng = np.random.default_rng(cfg.sim.seed)  # the run's one Generator: sensor noise is its only use here
        self.noise = rng.standard_normal((n_samples, n_x)) * per_state(sen.noise_std)  # (n_samples, n_x)
        self.quant = per_state(sen.quantization)
        self.samples = np.empty((n_samples, n_x))
        self.seen = np.floor(np.maximum(sim.t - sen.delay, 0.0) / (ps * dt) + 1e-9).astype(np.int64)  # (n,)
        self.meas = meas = np.empty((n_x, n)).T
        for i, c in enumerate(measured_columns(plant.TYPE)):
            sim._logs.extra[c] = meas[:, i]
        self.quantized = bool(np.any(self.quant > 0))
        self.q_safe = np.where(self.quant > 0, self.quant, 1.0)

    def take(self, j: int, x: np.ndarray) -> None:
        """Sample j of the state ``x`` (3'): x + its noise, quantized per state where a resolution is set."""
        v = x + self.noise[j]
        if self.quantized:
            v = np.where(self.quant > 0, np.round(v / self.q_safe) * self.q_safe, v)
        self.samples[j] = v

    @property
    def logs(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(samples, seen, meas): what the loops fill or index per row."""
        return self.samples, self.seen, self.meas


class _PythonChunks:
    """Rows of the loop in Python: the steps of the module docstring, with 3', 3'' and 4' where the plant has them.

    Per row: the road, the state, the limit check; on a control row the controller, saturation, the NaN check, the
    command held and logged for the period, the MuJoCo warning check; ``mj_step``; the row's logs.
    """

    def __init__(self, sim: Simulation, ideal: bool):
        cfg, plant = sim.config, sim.plant
        self.sim = sim
        self.ideal = ideal
        self.compute = sim.controller.compute
        self.signals = getattr(sim.controller, "signals", None) if sim.signal_names else None
        self.type_name = sim.ran.controller.TYPE  # for the contract's refusals (tsfnn.controllers.contract)
        n_act = len(plant.input_names)
        self.u_prev = self.u_cmd = self.u = 0.0 if n_act == 1 else np.zeros(n_act)
        self.x = np.empty(len(plant.state_adr))
        # The plant's public addresses, bound once (an environment runs a chunk of 2 rows at a time): the road joints
        # (an index, or a slice of one per wheel), the state in qpos ++ qvel, the actuators, the acceleration
        # sensors (an index, or a list of them).
        self.road_q, self.road_v = plant.road_adr
        self.get_x = operator.itemgetter(*plant.state_adr)
        self.set_x = struct.Struct(f"{len(plant.state_adr)}d").pack_into  # x[:] = xs, without numpy's sequence path
        self.single = n_act == 1  # one actuator: forces are floats, as the quarter car's controllers give
        self.act = 0 if self.single else slice(0, n_act)
        if not self.single:  # a vehicle: its roads written and qpos, qvel, sensors read as runs of doubles
            data, m = plant.data, plant.model
            self.buffers = [memoryview(a).cast("B") for a in (data.qpos, data.qvel, data.sensordata)]
            self.road_at = (8 * self.road_q.start, 8 * self.road_v.start)  # byte offsets of the road joints (slices)
            self.put_road = struct.Struct(f"{len(plant.corner_names)}d").pack_into
            self.read_q, self.read_v = struct.Struct(f"{m.nq}d").unpack_from, struct.Struct(f"{m.nv}d").unpack_from
            self.read_sensors = struct.Struct(f"{m.nsensordata}d").unpack_from
        # MuJoCo's warning counter, bound once: building the view costs about as much as the rest of a short chunk
        self.badqacc = plant.data.warning[int(mujoco.mjtWarning.mjWARN_BADQACC)]
        # the non-ideal plant (module docstring, 3', 3'', 4')
        sen = cfg.sensors
        slews = _slews(sim)
        self.rate = slews is not None
        self.slew = (slews or [0.0])[0] if self.single else slews  # N per physics step, per actuator
        self.slewed = 0.0 if self.single else [0.0] * n_act  # ctrl_{k-1} per actuator: the actuators start at rest
        self.sensing = sen.active
        if self.sensing:
            s = sim._sensing  # the run's noise, samples, seen and measured columns (_Sensing)
            self.ps, self.take, self.samples, self.seen, self.meas = s.ps, s.take, *s.logs
            self.taken = -1  # the last sample taken
            # the quarter car reads its jointpos/jointvel sensors; a vehicle its state (qpos, qvel) itself
            self.sadr = np.array(plant.state_sensor_adr) if self.single else None
        self.bumps = plant.bump_stops
        if self.bumps and not self.single:
            # the corners with stops (an axle may have none: its force is 0, _Logs) and their sensors
            on = [i for i, a in enumerate(plant.bump_sensor_adr) if a >= 0]
            self.bump_on = on
            self.bump_adr = [plant.bump_sensor_adr[i] for i in on]
            self.travel_adr = [plant.travel_sensor_adr[i] for i in on]

    def _sample(self, j: int) -> None:
        """Take sample j at the current state (module docstring, 3')."""
        plant = self.sim.plant
        model, data = plant.model, plant.data
        if self.sadr is None:  # a vehicle: x_k is its qpos, qvel
            self.take(j, plant.state())
        else:
            mujoco.mj_sensorPos(model, data)  # jointpos, jointvel read x_k now (sensordata is otherwise a step old)
            mujoco.mj_sensorVel(model, data)
            self.take(j, data.sensordata[self.sadr])
        self.taken = j

    def observation(self, k: int) -> np.ndarray:
        if not self.sensing:
            return self.sim.plant.state()
        if k % self.ps == 0 and k < self.sim.n_rows and self.taken < k // self.ps:  # past the last row: no sample
            self._sample(k // self.ps)  # the sample row k takes; the loop takes it again there, to the same values
        return self.samples[self.seen[min(k, self.sim.n_rows - 1)]].copy()

    #: rows per block of the inner loop: the road is read from, and the state and accelerations logged to, Python
    #: lists of one block (a list index and an append cost a fraction of a numpy scalar read or row write)
    BLOCK = 4096

    def run(self, k0: int, k1: int) -> tuple[int, Divergence | None]:
        k, divergence = k0, None
        while k < k1 and divergence is None:
            k, divergence = self._block(k, min(k + self.BLOCK, k1))
        return k, divergence

    def _block(self, k0: int, k1: int) -> tuple[int, Divergence | None]:
        sim, plant, logs = self.sim, self.sim.plant, self.sim._logs
        model, data = plant.model, plant.data
        qpos, qvel, ctrl, sensordata = data.qpos, data.qvel, data.ctrl, data.sensordata
        road_q, road_v, get_x, set_x = self.road_q, self.road_v, self.get_x, self.set_x
        single, act = self.single, self.act
        names, n_act, acc_sel = plant.state_names, len(plant.input_names), plant.acceleration_sel
        t, every = sim.t, sim.every
        tl = t[k0:k1].tolist()
        # this block's road, row k at k - k0: the quarter car's as Python floats, a vehicle's as lists (one per wheel)
        z_r, dz_r = sim.z_r[k0:k1].tolist(), sim.dz_r[k0:k1].tolist()
        if not single:  # a vehicle's rows (__init__): its road joints, qpos, qvel and sensordata as bytes
            put_road, read_q, read_v, read_sensors = self.put_road, self.read_q, self.read_v, self.read_sensors
            (bq, bv, bs), (rq, rv) = self.buffers, self.road_at
        xs_log, acc_log = [], []  # this block's states and accelerations (a vehicle's sensordata), logged at its end
        control_rows, u_cmds, us = [], [], []  # its control rows and their commands and forces, held for a period
        u_cmd_log, u_log, sig_log = logs.u_cmd, logs.u, logs.sig
        u_max, lim = plant.config.u_max, sim.config.sim.divergence_limit
        nlim = -lim
        badqacc = self.badqacc
        step, compute, signals = mujoco.mj_step, self.compute, self.signals
        controller, type_name, n_sig = sim.controller, self.type_name, len(sim.signal_names)
        x = self.x
        u_prev, u_cmd, u = self.u_prev, self.u_cmd, self.u
        ideal, rate, slew, slewed, sensing = self.ideal, self.rate, self.slew, self.slewed, self.sensing
        frc_adr, tire_adr, bump_adr = plant.force_sensor_adr, plant.tire_sensor_adr, plant.bump_sensor_adr
        F_z_log, bumps, bump_log, travel_adr = logs.F_z, self.bumps, logs.bump, plant.travel_sensor_adr
        contact = F_z_log is not None
        if bumps and not single:
            bump_on, bump_adr, travel_adr = self.bump_on, self.bump_adr, self.travel_adr
        if sensing:
            ps, seen, samples, meas = self.ps, self.seen, self.samples, self.meas
        divergence = None
        k = k0
        for k in range(k0, k1):
            if single:
                qpos[road_q] = z_r[k - k0]
                qvel[road_v] = dz_r[k - k0]
                xs = get_x(qpos.tolist() + qvel.tolist())  # Python floats: cheaper to compare and pass on than numpy's
            else:
                put_road(bq, rq, *z_r[k - k0])
                put_road(bv, rv, *dz_r[k - k0])
                xs = get_x(read_q(bq) + read_v(bv))
            # |x| <= lim; a NaN fails it at the first place, and MuJoCo's own checks reset a non-finite state
            # (reported by tsfnn.diagnostics), so min and max are the whole test
            if not (nlim <= min(xs) and max(xs) <= lim):
                divergence = Divergence(float(t[k]), xs, _state_limit(lim), state_names=names)
                break
            if sensing and k % ps == 0:
                self._sample(k // ps)
            if k % every == 0:
                set_x(x, 0, *xs)
                obs = samples[seen[k]] if sensing else x
                try:
                    u_cmd = force(compute(tl[k - k0], obs, u_prev), n_act, controller, type_name)
                except BaseException as err:  # noqa: BLE001 - the run stops as at a divergence; the rows so far are kept
                    if from_signal(err):  # a Ctrl-C, not the controller's own SystemExit or KeyboardInterrupt
                        raise
                    divergence = _raised(err, float(t[k]), xs, names)
                    break
                if single:
                    u = u_max if u_cmd > u_max else (-u_max if u_cmd < -u_max else u_cmd)
                    nan = u != u
                else:  # the same saturation per actuator (a NaN passes it, and the sum shows it)
                    ul = [u_max if v > u_max else (-u_max if v < -u_max else v) for v in u_cmd.tolist()]
                    nan = math.isnan(math.fsum(ul))
                    u = np.array(ul)
                if nan:  # NaN command
                    divergence = Divergence(float(t[k]), xs, _NAN_COMMAND, state_names=names)
                    break
                if signals is not None:  # after the NaN command, which is the loop's own message as compiled
                    try:
                        sig = signal_values(signals, n_sig, controller, type_name)
                    except BaseException as err:  # noqa: BLE001 - as a raising compute
                        if from_signal(err):
                            raise
                        divergence = _raised(err, float(t[k]), xs, names)
                        break
                if not rate:
                    ctrl[act] = u
                u_prev = u
                held = slice(k, k + every)
                control_rows.append(k)
                u_cmds.append(u_cmd)
                us.append(u)
                if signals is not None:
                    sig_log[held] = sig
                if sensing:
                    meas[held] = obs
                if badqacc.number:
                    divergence = Divergence(float(t[k]), xs, _BAD_QACC, state_names=names)
                    break
            if rate:
                if single:
                    du = u - slewed
                    slewed = slewed + slew if du > slew else (slewed - slew if du < -slew else u)
                    ctrl[0] = slewed
                else:  # each actuator its own slew, its own rate
                    slewed = [
                        s + r if v - s > r else (s - r if v - s < -r else v)
                        for s, v, r in zip(slewed, u.tolist(), slew)
                    ]
                    ctrl[act] = slewed
            step(model, data)
            xs_log.append(xs)
            acc_log.append(sensordata[acc_sel] if single else read_sensors(bs))
            if single and not ideal:  # (a vehicle's: from its sensordata rows at the block's end)
                u_log[k] = sensordata[frc_adr]  # the force applied at t_k (actuatorfrc: evaluated at the step's start)
                if contact:
                    F_z_log[k] = sensordata[tire_adr]
                if bumps:
                    # tendonlimitfrc is the limit's magnitude; a stretched suspension (L_a = z_s - z_u > 0, its
                    # tendonpos sensor) is pulled together (the chassis down: < 0), a compressed one pushed apart
                    bump_log[k] = -sensordata[bump_adr] if sensordata[travel_adr] > 0 else sensordata[bump_adr]
        else:
            k = k1
        if xs_log:  # the rows stepped: k0 .. k0 + len - 1
            rows = slice(k0, k0 + len(xs_log))
            logs.x[rows] = xs_log
            if single:
                logs.acc[rows] = acc_log
            else:  # a vehicle's sensordata at the start of each step: accelerations, and the non-ideal forces
                sensed = np.array(acc_log)
                logs.acc[rows] = sensed[:, acc_sel]
                if not ideal:
                    u_log[rows] = sensed[:, frc_adr]  # the forces applied (actuatorfrc)
                    if contact:
                        F_z_log[rows] = sensed[:, tire_adr]
                    if bumps:  # against each corner's L_a_c = z_s_c - z_u_c (its tendonpos sensor), as above
                        f = sensed[:, bump_adr]
                        bump_log[rows, bump_on] = np.where(sensed[:, travel_adr] > 0, -f, f)
        # each control row's command held over its period: one slice per control row in a short block (an
        # environment's chunk of a control period or two), else each row of the periods at once
        if len(control_rows) <= 64:
            for r, c, f in zip(control_rows, u_cmds, us):
                u_cmd_log[r : r + every] = c
                if ideal:
                    u_log[r : r + every] = f
        else:
            rows, u_cmds, us = np.array(control_rows), np.array(u_cmds), np.array(us)
            for j in range(every):
                keep = rows + j < sim.n_rows  # the rows past the run's end dropped
                u_cmd_log[rows[keep] + j] = u_cmds[keep]
                if ideal:
                    u_log[rows[keep] + j] = us[keep]
        self.u_prev, self.u_cmd, self.u, self.slewed = u_prev, u_cmd, u, slewed
        return k, divergence


class _CompiledChunks:
    """Rows of the loop in tsfnn._numba's compiled loop (the same steps on the same memory, bit for bit the Python
    rows; the plant ideal, or non-ideal: the measured path as 3' says, the rate limit slewed
    as 3'' says, its forces logged from the sensors the Python loop reads, 4'), offered when the controller's
    ``compute`` is a compiled kernel itself (its ``compiled_kernel()`` returns the kernel's arrays, of any kind that
    :func:`tsfnn._numba.control_step` knows).

    The loop steps the cases of one MuJoCo model (:mod:`tsfnn.pack`): ``sims``, ``kerns`` and ``views`` are each
    case's simulation (its logs the loop's), kernel and MuJoCo view, and ``calls`` the :class:`PythonCall` of a case
    whose kernel is its Python controller's call (else None); the lists are kept, not copied (a pack puts a new
    case in them); a run alone is the pack of one (:meth:`for_simulation`)."""

    @staticmethod
    def kernel(sim: Simulation):
        """The kernel the compiled loop runs for ``sim``'s controller, or None (a kind the loop cannot compile, a
        vehicle without corner levers, signals the kernel does not carry, mj_step not bound here)."""
        kernel = getattr(sim.controller, "compiled_kernel", None)
        kern = kernel() if kernel is not None else None
        if kern is None:
            return None
        from . import _numba  # loaded by the controller already

        if not _numba.registered(kern[0] if type(kern) is tuple else kern):  # a kind the loop cannot compile
            return None
        if type(kern) is tuple:  # PerCorner on a vehicle: one kernel per corner, all of one kind (a plain tuple)
            lever = getattr(sim.plant, "corner_levers", None)  # how the vehicle sums its corner states
            if lever is None:
                return None
            kern = _numba.corners_kernel(kern, lever)
        if len(sim.signal_names) != kern.sig.size or _numba.closed_loop(kern) is None:
            return None
        return kern

    @classmethod
    def for_simulation(cls, sim: Simulation):
        kern = cls.kernel(sim)
        if kern is None:
            return None
        from . import _numba

        p = sim.plant
        acc, act = p.acceleration_sel, range(len(p.input_names))
        view = _numba.mj_view(p.model, p.data, p.state_adr, p.road_adr, acc, act, cls.force_sensors(sim))
        return cls([sim], [kern], [view])

    @staticmethod
    def force_sensors(sim: Simulation) -> tuple[list[int], ...]:
        """The sensordata addresses in ``sim``'s plant of the forces its loop logs (tsfnn._numba.MjView's frc, tire,
        bump, travel; what the Python loop reads, 4'): the applied forces on a non-ideal plant, the contact tires'
        loads, the bump stops' forces and the suspension lengths; empty lists where it has none."""
        p = sim.plant
        each = lambda adr, on: [int(a) for a in np.atleast_1d(adr)] if on else []  # noqa: E731
        return (
            each(p.force_sensor_adr, not sim.ideal),
            each(p.tire_sensor_adr, p.contact_tire),
            each(p.bump_sensor_adr, p.bump_stops),
            each(p.travel_sensor_adr, p.bump_stops),
        )

    def __init__(self, sims: list, kerns: list, views: list, calls: list | None = None, lists: bool = False):
        from . import _numba

        self.sims, self.codes = sims, _numba
        self.calls = calls if calls is not None else [None] * len(sims)  # PythonCall: its error, read here
        plant0 = sims[0].plant
        n_act, n_x = len(plant0.input_names), len(plant0.state_adr)
        logs = [self.logs_of(sim) for sim in sims]
        # one numba type for every case (tsfnn.pack checks): a run alone passes tuples of one, a pack typed lists
        # (a tuple's length is its type: one compile per K), built by compiled code cached on disk
        group = _numba.typed_list if lists else tuple
        self.mjs, self.kerns, self.logs = group(views), group(kerns), group(logs)
        self.xs = np.empty((len(sims), n_x))
        # u_prev, u, u_cmd, slewed (ctrl after the rate limit) per actuator, carried between chunks, then the plant's
        # x at the row reached, per case
        self.states = np.zeros((len(sims), 4 * n_act + n_x))
        self.x_reached = self.states[:, 4 * n_act :]
        self.rows = np.zeros(len(sims), dtype=np.int64)  # the row each case is at
        self.stops = np.zeros((len(sims), 2), dtype=np.int64)  # (code, row) of each case: (DONE, 0) while it runs
        args = (self.mjs, self.kerns, self.logs, 0, self.rows, self.xs, self.states, self.stops)
        run = _numba.closed_loop(kerns[0])
        # compile (or load) the loop for this kernel's kind now, with an empty chunk: not counted as simulation time
        with _numba.compiling(run, *args):
            run(*args)
        # always these arrays: the call skips numba's typing of them (an environment's chunk is two rows)
        self.run_rows = _numba.entry_point(run, *args)

    @staticmethod
    def logs_of(sim: Simulation):
        """The loop's view of ``sim``'s time base, road and logs (tsfnn._numba.Logs)."""
        from . import _numba

        rows = lambda a: a.reshape(len(a), -1)  # noqa: E731 (the quarter car's (n,) columns as (n, 1) views)
        n_c = len(sim.plant.corner_names)
        stand_in = lambda a: rows(a if a is not None else _Logs.corners(2, n_c))  # noqa: E731 (of the same type)
        return _numba.Logs(
            sim.t,
            rows(sim.z_r),
            rows(sim.dz_r),
            sim._logs.x,
            rows(sim._logs.acc),
            rows(sim._logs.u_cmd),
            rows(sim._logs.u),
            sim._logs.sig,
            stand_in(sim._logs.F_z),
            stand_in(sim._logs.bump),
            min(sim.every, sim.n_rows + 1),  # a control period past the run's end: row 0 alone (and int64 holds it)
            float(sim.plant.config.u_max),
            float(sim.config.sim.divergence_limit),
            np.array(_slews(sim) or [], dtype=np.float64),  # none without a rate limit
            *_CompiledChunks.sensing_of(sim),
        )

    @staticmethod
    def sensing_of(sim: Simulation) -> tuple:
        """The loop's view of ``sim``'s measured path (tsfnn._numba.Logs' ps noise quant samples seen meas: its
        :class:`_Sensing`), or stand-ins of the same types (ps 0) without ``[sensors]``."""
        s = sim._sensing
        if s is not None:
            return s.ps, s.noise, s.quant, *s.logs
        n_x = len(sim.plant.state_adr)
        none = np.zeros((1, n_x))  # no noise, no samples (never read: ps 0)
        return 0, none, np.zeros(n_x), none, np.zeros(1, dtype=np.int64), _Logs.corners(2, n_x)

    def state(self, k: int, case: int = 0) -> np.ndarray:
        return self.x_reached[case].copy()  # plant.state() at row k, the row reached, as the loop left it

    def observation(self, k: int, case: int = 0) -> np.ndarray:
        """The x the controller is given at row ``k`` (the row reached): the state, or with ``[sensors]`` the
        sample it sees there, sample k // ps taken first on a sampling row (as _PythonChunks.observation; the loop
        takes it again there, from the same state: the same values)."""
        s = self.sims[case]._sensing
        if s is None:
            return self.state(k, case)
        n = self.sims[case].n_rows
        if k % s.ps == 0 and k < n:
            s.take(k // s.ps, self.x_reached[case])
        return s.samples[s.seen[min(k, n - 1)]].copy()

    def run(self, k0: int, k1: int) -> tuple[int, Divergence | None]:
        """Rows k0 .. k1 - 1 of a run alone: (the row reached, its divergence or None)."""
        self.rows[0] = k0
        code = self.run_rows(self.mjs, self.kerns, self.logs, k1 - k0, self.rows, self.xs, self.states, self.stops)
        k = int(self.rows[0])
        if code == self.codes.BAD_QACC:
            return k, self.divergence(0, k, code)
        stop, row = self.stops[0]
        return (k, None) if stop == self.codes.DONE else (int(row), self.divergence(0, int(row), int(stop)))

    def run_pack(self, n: int) -> None:
        """``n`` rows of every case not stopped (each from its ``rows``); ``stops`` says which stopped where.
        Raises :class:`PackReset` when MuJoCo reset the model (its instability warning): every case's rows from
        there are lost (run them alone)."""
        code = self.run_rows(self.mjs, self.kerns, self.logs, n, self.rows, self.xs, self.states, self.stops)
        if code == self.codes.BAD_QACC:
            raise PackReset("MuJoCo's instability warning (it reset the model)")

    def divergence(self, case: int, k: int, code: int) -> Divergence:
        """The divergence of ``case`` stopped at row ``k`` with ``code`` (tsfnn._numba's return codes)."""
        sim, c = self.sims[case], self.codes
        lim, t_k, names = sim.config.sim.divergence_limit, float(sim.t[k]), sim.plant.state_names
        if code == c.STATE_LIMIT:  # stopped before the control step: the state it reached
            return Divergence(t_k, tuple(self.x_reached[case].tolist()), _state_limit(lim), state_names=names)
        if code == c.RAISED:  # its Python controller raised (PythonCall)
            return _raised(self.calls[case].error, t_k, self.xs[case], names)
        reason = _NAN_COMMAND if code == c.NAN_COMMAND else _BAD_QACC
        return Divergence(t_k, tuple(float(v) for v in self.xs[case]), reason, state_names=names)


class PackReset(RuntimeError):
    """MuJoCo reset a pack's model (its instability warning, from one case's step): the pack's rows from there are
    not its cases' own; each case is run again alone."""


class PythonCall:
    """A Python controller called from the compiled loop, a case of a pack (:mod:`tsfnn.pack`): the Python loop's
    control step (:class:`_PythonChunks`: ``compute`` with the contract's checks, then ``signals`` unless the
    command is NaN) as the call of a :class:`tsfnn._numba.PyCompute` kernel (``kernel``), bit for bit the Python
    loop's rows. What it raised is ``error`` (the loop stops its case: its divergence names it, as the Python loop's
    does); a Ctrl-C goes on up. :meth:`release` when its run ends."""

    def __init__(self, sim: Simulation):
        from . import _numba

        controller = sim.controller
        self.compute, self.controller, self.type_name = controller.compute, controller, sim.ran.controller.TYPE
        self.signals = getattr(controller, "signals", None) if sim.signal_names else None
        self.n_act, self.n_sig = len(sim.plant.input_names), len(sim.signal_names)
        self.error: BaseException | None = None
        self.kernel = _numba.python_slot(self, self.n_sig)

    def __call__(self, t, x, u_prev, u_cmd, sig) -> int:
        try:
            prev = float(u_prev[0]) if self.n_act == 1 else u_prev.copy()  # as the Python loop passes its u_prev
            u = force(self.compute(float(t), x, prev), self.n_act, self.controller, self.type_name)
            u_cmd[:] = u
            if self.signals is not None and not np.isnan(u_cmd).any():
                sig[:] = signal_values(self.signals, self.n_sig, self.controller, self.type_name)
            return 0
        except BaseException as err:  # noqa: BLE001 - its case stops with it, as in the Python loop
            if from_signal(err):
                raise
            self.error = err
            return 1

    def release(self) -> None:
        from . import _numba

        _numba.release(self.kernel)
