"""The quarter car in MuJoCo: ``models/quarter_car.xml`` with the configured Table 1 values written into it.

Physical accessors in the spirit of dm_control's ``Physics``: the plant knows MuJoCo and the physics, nothing of
controllers or scenarios.

States are deviations from static equilibrium, as eq. (4): ``x = [z_s, dz_s, z_u, dz_u]`` (m, m/s, m, m/s).
Gravity stays on; each spring's rest length is set so that its preload carries the weight above it at qpos = 0:

    suspension  K_a (L0_a - 0) = m_s g            ->  L0_a = m_s g / K_a
    tire        K_t (L0_t - 0) = (m_s + m_us) g   ->  L0_t = (m_s + m_us) g / K_t

(MuJoCo's tendon spring force is -K (L - L0), with L = z_s - z_u and z_u - z_r.) A fault multiplies coefficients
at run time and re-anchors the rest length so that the static preload stays: the x50 suspension spring with the
old rest length would add about 192 kN at once (49 m_s g; the tire spring 211 kN more). That keeps the faulted
plant eq. (4) with the new coefficients.

The non-ideal plant (``docs/fidelity.md``) is built by editing the MJCF with :class:`mujoco.MjSpec` before
compiling (MuJoCo fixes ``na`` and the history buffer at compile time); with every section at its default the model
is compiled from the file exactly as before:

- ``[actuator] time_constant``: the motor becomes a ``general`` actuator with ``dyntype="filter"``,
  d(act)/dt = (ctrl - act) / tau, force = act. RK4 integrates act with the mechanics (ctrl held over the step).
- ``[actuator] delay``: MuJoCo's actuator ``delay`` (a ctrl history buffer read with zero-order hold at t - delay).
- ``[actuator] rate_limit`` is not a MuJoCo actuator feature: :mod:`tsfnn.sim` slews ``ctrl`` in the loop.
- ``[tire] model = "contact"``: the sphere ``wheel_contact`` against the box ``road_surface`` (frictionless,
  condim 1, the wheel's parameters win by priority); the tire tendon keeps no spring or damper. MuJoCo's soft
  constraint, as mujoco 4.0.1 computes it (measured: ``efc_KBIP = (k, b, d)``, ``efc_aref = -b v - k d r``, and the
  force ``f = (aref - a0) / (A + R)`` with ``R = A (1 - d) / d``, ``A = 1 / m_eff``), is

      f = d m_eff (aref - a0) = -m_eff d b v - m_eff d^2 k r - d m_eff a0,

  with, for a direct (negative) solref = (-k_ref, -b_ref), b = b_ref / dmax and k = k_ref / dmax^2; r = dist -
  margin (< 0 in contact), v its rate, a0 the unconstrained normal acceleration, m_eff = 1 / (J M^-1 J^T). With a
  constant impedance d = solimp dmin = dmax this is f = -m_eff (b_ref v + k_ref r) - d m_eff a0, so

      solref = (-K_t / m_eff, -C_t / m_eff)   gives   f = -K_t r - C_t v - d m_eff a0,   clipped at f >= 0

  (reading a1 + d (b v + k r) = (1 - d) a0 with k = k_ref / dmax^2 gives solref[0] = -K_t dmax / m_eff instead:
  measured, a tire 1e4 times too soft; the code multiplies k r by d once more, through efc_KBIP[2]). d = 1e-4 is
  MuJoCo's minimum, so the last term is 1e-4 of the
  other forces on the wheel; at rest it is d (m_s + m_us) g, which the anchor cancels:
  ``geom_margin = (1 - d) (m_s + m_us) g / K_t`` makes qpos = 0 the static equilibrium, and a fault re-anchors it.
- ``[suspension] travel_limit``: a range on the suspension tendon (MuJoCo's tendon limit) with the same direct
  solref mapping for ``bump_stiffness`` and ``bump_damping`` (m_eff = m_s m_us / (m_s + m_us)).
"""

from __future__ import annotations

import math
from pathlib import Path

import mujoco
import numpy as np

from .config import ActuatorConfig, PlantConfig, SimConfig, SuspensionConfig, TireConfig
from .linear_model import input_matrix, road_matrix, state_matrix
from .vehicle_interface import MODEL_FILES, MujocoPlant, static_loads_N, tire_radius_m

__all__ = ["QuarterCar", "MODEL_PATH", "COEFFICIENTS", "IMPEDANCE", "quiet_mujoco_log"]

MODEL_PATH = MODEL_FILES["quarter_car"]

#: Names of the coefficients a fault may change, in trajectory column order.
COEFFICIENTS = ("K_a", "C_a", "K_t", "C_t")

#: Constant impedance d (solimp dmin = dmax) of the contact tire and the bump stops: MuJoCo's minimum, so that the
#: d m_eff a0 term of the soft-constraint force is as small as it gets (a fraction of a newton).
IMPEDANCE = 1e-4
#: Mass of the road body in the MJCF (kg); it enters the contact's effective mass.
_ROAD_MASS = 1e9


def quiet_mujoco_log() -> None:
    """Turn MuJoCo's own warning output off in this process: its line on stdout and its MUJOCO_LOG.TXT appended in the
    working directory (a stray file in the user's folder, or a Ray worker's). tsfnn reports every warning itself
    (the divergence's message, ``mujoco_warnings`` in run.json); MuJoCo still counts them in ``data.warning``, which
    is what tsfnn reads. Called by the processes tsfnn runs for its own commands (``tsfnn run``, a batch's cases),
    never on import: a program that uses tsfnn as a library keeps MuJoCo's logging as it set it."""
    log = mujoco.MjLogConfig.get()
    log.logto_file = False
    log.logto_console = False
    log.set()


_INTEGRATORS = {
    "Euler": mujoco.mjtIntegrator.mjINT_EULER,
    "RK4": mujoco.mjtIntegrator.mjINT_RK4,
    "implicit": mujoco.mjtIntegrator.mjINT_IMPLICIT,
    "implicitfast": mujoco.mjtIntegrator.mjINT_IMPLICITFAST,
}


def edit_actuator(act, actuator: ActuatorConfig, sim: SimConfig) -> None:
    """Give the motor ``act`` (an :class:`mujoco.MjsActuator` of a spec) the lag and the dead time of ``actuator``
    (module docstring); the quarter car's one and every corner's of a vehicle (:mod:`tsfnn.vehicles`)."""
    if actuator.time_constant > 0:
        act.dyntype = mujoco.mjtDyn.mjDYN_FILTER  # d(act)/dt = (ctrl - act) / tau; force = gain * act, gain 1
        act.dynprm[0] = actuator.time_constant
    if actuator.delay > 0:
        act.delay = actuator.delay
        act.nsample = history_samples(actuator, sim)
        act.interp = 0  # zero-order hold: the command is piecewise constant anyway


def history_samples(actuator: ActuatorConfig, sim: SimConfig) -> int:
    """The dead time's history buffer (MuJoCo's actuator ``nsample``): the samples back to t - delay, and a spare."""
    return int(math.ceil(actuator.delay / sim.dt - 1e-9)) + 2


class QuarterCar(MujocoPlant):
    """The MuJoCo quarter car, parameterised by a :class:`PlantConfig`: the vehicle of one corner
    (:class:`tsfnn.vehicle_interface.Plant`).

    Args:
        plant: Table 1 values; the single source of truth for masses, stiffness, damping and the force limit.
        sim: time step and integrator.
        model_path: the MJCF file (default ``models/quarter_car.xml``).

    The plant interface (:class:`tsfnn.vehicle_interface.Plant`, which the half and full car implement the same
    way): ``state_names``, ``input_names`` (one per actuator, in the order of the controller's forces) and
    ``road_names`` name the channels of x, u and w; :meth:`linear_model` gives (A, B, E) of dx/dt = A x + B u + E w
    with the coefficients in force; ``corner_names``, :meth:`corner_states` and :meth:`corner_plants` map the vehicle
    to its corners, each a quarter car with the state [z_s_c, dz_s_c, z_u_c, dz_u_c] and its nominal parameters
    (what :class:`tsfnn.controllers.base.PerCorner` runs a quarter-car controller on). The quarter car is the case
    of one corner, named ``""`` (its trajectory columns carry no corner suffix), no chassis coordinates of its own
    (its chassis is its corner's z_s), and one actuator.
    """

    TYPE = "quarter_car"

    #: x = [z_s, dz_s, z_u, dz_u] (m, m/s, m, m/s), deviations from the static equilibrium
    state_names = ("z_s", "dz_s", "z_u", "dz_u")
    #: the actuator forces (N; > 0 pushes the chassis up and the wheel down)
    input_names = ("u",)
    #: the road under each wheel, w = [z_r, dz_r] (m, m/s)
    road_names = ("z_r", "dz_r")
    #: the corners; the quarter car's one corner has the empty name (no column suffix)
    corner_names = ("",)
    #: the chassis' own coordinates: none (the chassis is the corner's z_s)
    chassis_names = ()
    #: the trajectory column of the accelerometer (the proper acceleration, + g at rest; the column has g removed)
    acceleration_names = ("ddz_s",)

    def __init__(
        self,
        plant: PlantConfig,
        sim: SimConfig | None = None,
        model_path: str | Path = MODEL_PATH,
        *,
        actuator: ActuatorConfig | None = None,
        tire: TireConfig | None = None,
        suspension: SuspensionConfig | None = None,
    ):
        sim = sim or SimConfig()
        self.config = plant
        self.model_path = str(model_path)  #: the MJCF file the model was compiled from
        self.actuator_config = actuator = actuator or ActuatorConfig()
        self.tire_config = tire = tire or TireConfig()
        self.suspension_config = suspension = suspension or SuspensionConfig()
        self.contact_tire = tire.model in ("contact", "rolling")  # the rolling tire is the contact tire on its locus
        self.bump_stops = suspension.travel_limit is not None
        self._edits = (sim, actuator, tire, suspension)  # what spec() edits
        if actuator.time_constant == 0 and actuator.delay == 0 and not self.contact_tire and not self.bump_stops:
            self.model = mujoco.MjModel.from_xml_path(str(model_path))  # the ideal plant, exactly as the file says
        else:
            self.model = self.spec().compile()
        self.data = mujoco.MjData(self.model)
        m = self.model
        name = lambda kind, n: mujoco.mj_name2id(m, kind, n)  # noqa: E731
        self.body_id = {b: name(mujoco.mjtObj.mjOBJ_BODY, b) for b in ("road", "wheel", "chassis")}
        joints = {"road": "road_z", "wheel": "wheel_z", "chassis": "chassis_z"}
        self.qpos_adr = {b: int(m.jnt_qposadr[name(mujoco.mjtObj.mjOBJ_JOINT, j)]) for b, j in joints.items()}
        self.dof_adr = {b: int(m.jnt_dofadr[name(mujoco.mjtObj.mjOBJ_JOINT, j)]) for b, j in joints.items()}
        self.tendon_id = {t: name(mujoco.mjtObj.mjOBJ_TENDON, t) for t in ("suspension", "tire")}
        self.actuator_id = name(mujoco.mjtObj.mjOBJ_ACTUATOR, "active_force")
        if min(self.body_id.values()) < 0 or min(self.tendon_id.values()) < 0 or self.actuator_id < 0:
            raise ValueError(
                f"{model_path}: missing a named element (road, wheel, chassis, suspension, tire, active_force)"
            )

        m.opt.timestep = sim.dt
        m.opt.integrator = _INTEGRATORS[sim.integrator]
        m.opt.gravity[:] = (0.0, 0.0, -plant.g)
        m.body_mass[self.body_id["wheel"]] = plant.m_us
        m.body_mass[self.body_id["chassis"]] = plant.m_s
        m.actuator_ctrlrange[self.actuator_id] = (-plant.u_max, plant.u_max)
        m.actuator_ctrllimited[self.actuator_id] = 1
        mujoco.mj_setConst(m, self.data)
        if self.contact_tire or self.bump_stops:
            # The solver's stopping test is scaled by the mean inertia, which the 1e9 kg road makes ~3e8 kg: at the
            # default tolerance (1e-8) it stops with the wheel force ~1 N off (measured: the car sinks at 8e-8
            # m/s^2 on a flat road). With tolerance 0 the solver runs until it stops improving. PGS, not Newton:
            # a single frictionless condim-1 contact row or a limit row is solved exactly by PGS, and a case in a
            # pack (tsfnn.pack) is then its run alone bit for bit; with Newton each case is its own constraint
            # island but its qacc differs from its run alone in the last bit (measured: 1e-17 m in z_u). PGS
            # against Newton on the paper scenario with the contact tire: 5e-17 m in z_u, 5e-10 N in F_z, the same
            # cost (0.98 against 1.04 s CPU). The Jacobian sparse: a dense product sums a constraint row's terms in
            # an order that its dofs' place in the model sets (a case in a pack has other places); a sparse one sums
            # its nonzeros alone, in their order, the same in a pack (measured: a full car's contacts and stops in
            # a pack of 4 differed by up to 5e-10 m dense, none sparse; MuJoCo's "auto" is dense below 60 dofs).
            m.opt.solver = mujoco.mjtSolver.mjSOL_PGS
            m.opt.tolerance = 0.0
            m.opt.jacobian = mujoco.mjtJacobian.mjJAC_SPARSE

        # Static preload of each spring (N): the weight it carries at equilibrium. Faults keep it.
        self.gravity_mps2 = plant.g
        self.static_suspension_loads_N, self.static_tire_loads_N = static_loads_N(plant)
        self._preload = {
            "suspension": float(self.static_suspension_loads_N[0]),
            "tire": float(self.static_tire_loads_N[0]),
        }
        self.coefficients = {}
        self._wheel_geom = name(mujoco.mjtObj.mjOBJ_GEOM, "wheel_contact")
        # Effective mass of the tire contact, 1 / (J M^-1 J^T): the wheel against the (very heavy) road.
        self._contact_mass = 1.0 / (1.0 / plant.m_us + 1.0 / _ROAD_MASS)
        self.set_coefficients(K_a=plant.K_a, C_a=plant.C_a, K_t=plant.K_t, C_t=plant.C_t)
        self._ia, self._ia_v = self.qpos_adr["chassis"], self.dof_adr["chassis"]
        self._iu, self._iu_v = self.qpos_adr["wheel"], self.dof_adr["wheel"]
        self._ir, self._ir_v = self.qpos_adr["road"], self.dof_adr["road"]
        sensor = lambda n: int(m.sensor_adr[name(mujoco.mjtObj.mjOBJ_SENSOR, n)])  # noqa: E731
        #: sensordata addresses: x = [z_s, dz_s, z_u, dz_u] from jointpos/jointvel, and the force sensors
        self.state_sensor_adr = tuple(sensor(n) for n in ("chassis_pos", "chassis_vel", "wheel_pos", "wheel_vel"))
        self.force_sensor_adr = sensor("active_force_applied")
        self.tire_sensor_adr = sensor("tire_load")
        self.bump_sensor_adr = sensor("bump_stop_force") if self.bump_stops else -1
        #: the suspension length L_a = z_s - z_u (tendonpos): which side of its stop the suspension is on
        self.travel_sensor_adr = sensor("suspension_length") if self.bump_stops else -1
        #: sensordata address of the chassis accelerometer's z (proper acceleration, m/s^2: + g at rest)
        self.accelerometer_adr = sensor("chassis_acc") + 2
        # The loop's addresses (tsfnn.sim, the same for every vehicle): the road joint, x in qpos ++ qvel, the
        # acceleration sensor.
        self.road_adr = (self._ir, self._ir_v)
        self.state_adr = (self._ia, m.nq + self._ia_v, self._iu, m.nq + self._iu_v)
        self.acceleration_sel = self.accelerometer_adr
        #: the wheel radius (m), the visual tire's in the model file
        self.wheel_radius_m = tire_radius_m(m, self.TYPE)
        self.reset()

    def spec(self) -> mujoco.MjSpec:
        """The model file as this plant's model is compiled from it, uncompiled: edited for the non-ideal sections
        (``na`` and the history buffer are fixed at compile time), the file itself for the ideal plant. The
        configured numbers are written into the compiled model afterwards (as a pack copies them,
        :mod:`tsfnn.pack`)."""
        sim, actuator, tire, suspension = self._edits
        spec = mujoco.MjSpec.from_file(self.model_path)
        if actuator.time_constant == 0 and actuator.delay == 0 and not self.contact_tire and not self.bump_stops:
            return spec
        plant = self.config
        edit_actuator(spec.actuator("active_force"), actuator, sim)
        if tire.model in ("contact", "rolling"):
            for g in ("wheel_contact", "road_surface"):
                spec.geom(g).contype = 1
                spec.geom(g).conaffinity = 1
        if suspension.travel_limit is not None:
            ten = spec.tendon("suspension")
            ten.limited = mujoco.mjtLimited.mjLIMITED_TRUE
            ten.range = [-suspension.travel_limit, suspension.travel_limit]  # L_a = z_s - z_u, 0 at equilibrium
            m_eff = plant.m_s * plant.m_us / (plant.m_s + plant.m_us)  # 1 / (J M^-1 J^T) with J = [1, -1]
            ten.solref_limit = [-suspension.bump_stiffness / m_eff, -suspension.bump_damping / m_eff]
            ten.solimp_limit = [IMPEDANCE, IMPEDANCE, 0.001, 0.5, 2.0]
            sen = spec.add_sensor()
            sen.name = "bump_stop_force"
            sen.type = mujoco.mjtSensor.mjSENS_TENDONLIMITFRC
            sen.objtype = mujoco.mjtObj.mjOBJ_TENDON
            sen.objname = "suspension"
            sen = spec.add_sensor()
            sen.name = "suspension_length"
            sen.type = mujoco.mjtSensor.mjSENS_TENDONPOS
            sen.objtype = mujoco.mjtObj.mjOBJ_TENDON
            sen.objname = "suspension"
        return spec

    # ----------------------------------------------------------------------------------------- state

    def reset(self, x0=(0.0, 0.0, 0.0, 0.0)) -> None:
        """Static equilibrium plus the deviation ``x0 = [z_s, dz_s, z_u, dz_u]``; the road at rest at 0."""
        mujoco.mj_resetData(self.model, self.data)
        self.set_state(np.asarray(x0, dtype=float))
        self.set_road(0.0, 0.0)
        mujoco.mj_forward(self.model, self.data)

    def set_state(self, x: np.ndarray) -> None:
        d = self.data
        d.qpos[self._ia], d.qvel[self._ia_v], d.qpos[self._iu], d.qvel[self._iu_v] = x

    def state(self) -> np.ndarray:
        """x = [z_s, dz_s, z_u, dz_u] (m, m/s, m, m/s), a new array."""
        qp, qv = self.data.qpos.tolist(), self.data.qvel.tolist()  # Python floats: half the cost of numpy scalars
        return np.array((qp[self._ia], qv[self._ia_v], qp[self._iu], qv[self._iu_v]))

    def set_road(self, z_r: float, dz_r: float) -> None:
        """Place the road under the tire: height (m) and rate (m/s), written before each physics step."""
        self.data.qpos[self._ir] = z_r
        self.data.qvel[self._ir_v] = dz_r

    # ----------------------------------------------------------------------------------------- coefficients

    def set_coefficients(self, **values: float) -> None:
        """Set any of K_a, C_a, K_t, C_t (SI). Spring rest lengths are re-anchored so the static preload stays."""
        m = self.model
        for key, value in values.items():
            if key not in COEFFICIENTS:
                raise KeyError(key)
            self.coefficients[key] = float(value)
            tendon = "suspension" if key.endswith("_a") else "tire"
            i = self.tendon_id[tendon]
            if tendon == "tire" and self.contact_tire:
                # The contact carries the tire: solref in direct mode (module docstring), the anchor re-set so
                # that the static preload stays, as for the tendon; the tire tendon has no spring or damper.
                g = self._wheel_geom
                m.tendon_stiffness[i] = 0.0
                m.tendon_damping[i] = 0.0
                m.tendon_lengthspring[i, :] = 0.0
                if key == "K_t":
                    m.geom_solref[g, 0] = -value / self._contact_mass
                    m.geom_margin[g] = (1.0 - IMPEDANCE) * self._preload["tire"] / value
                else:
                    m.geom_solref[g, 1] = -value / self._contact_mass
                continue
            if key.startswith("K"):
                m.tendon_stiffness[i] = value
                # Both columns of lengthspring: equal values make an ordinary spring (no dead band). The flat
                # array is used because in mujoco 4.0.1 the named view returns the wrong row.
                m.tendon_lengthspring[i, :] = self._preload[tendon] / value
            else:
                m.tendon_damping[i] = value

    def coefficient_vector(self) -> np.ndarray:
        """The current [K_a, C_a, K_t, C_t] (N/m, N s/m), in :data:`COEFFICIENTS` order, as a new array."""
        return np.array([self.coefficients[c] for c in COEFFICIENTS])

    # ----------------------------------------------------------------------------------------- vehicle interface

    def linear_model(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(A (4, 4), B (4, 1), E (4, 2)) of eq. (4), dx/dt = A x + B u + E w, with the coefficients in force (a
        fault included): the channels of ``state_names``, ``input_names`` and ``road_names``."""
        p, c = self.config, self.coefficients
        A = state_matrix(p.m_s, p.m_us, c["K_a"], c["C_a"], c["K_t"], c["C_t"])
        B = input_matrix(p.m_s, p.m_us).reshape(4, 1)
        E = road_matrix(p.m_us, c["K_t"], c["C_t"])
        return A, B, E

    def corner_states(self, x: np.ndarray) -> np.ndarray:
        """Each corner's [z_s_c, dz_s_c, z_u_c, dz_u_c] from the vehicle state x, (n_corners, 4): for the quarter car
        x itself as one row (a view)."""
        return np.asarray(x, dtype=float).reshape(1, 4)

    def corner_state_columns(self, x: np.ndarray) -> list[tuple[np.ndarray, ...]]:
        """The one corner's (z_s, dz_s, z_u, dz_u) columns of logged states x (n, 4): x's own columns (views)."""
        return [(x[:, 0], x[:, 1], x[:, 2], x[:, 3])]

    def corner_plants(self) -> tuple[PlantConfig, ...]:
        """Each corner's nominal quarter-car parameters (what a per-corner controller is designed on)."""
        return (self.config,)

    def apply_fault(self, factors: dict[str, float], corners=None) -> None:
        """Multiply the current coefficients by ``factors`` (e.g. ``{"K_a": 50, "K_t": 50}``); ``corners`` is the
        vehicle interface's (the quarter car has one corner, always the one broken)."""
        self.set_coefficients(**{k: self.coefficients[k] * f for k, f in factors.items() if f != 1.0})
