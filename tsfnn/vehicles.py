"""The half car and the full car in MuJoCo: ``models/half_car.xml`` and ``models/full_car.xml`` with the configured
``[vehicle]`` values written into them, on the plant interface of :class:`tsfnn.vehicle_interface.Plant` (as
:class:`tsfnn.plant.QuarterCar`, the vehicle of one corner).

Coordinates (x forward, y left, z up; all from static equilibrium): the chassis heaves z (m), pitches theta about +y
and rolls phi about +x (rad, full car), about its centre of gravity (CG); wheel c moves z_u_c on its own vertical
slide under the corner at (x_c, y_c): fl, fr at (a, +-track_front / 2), rl, rr at (-b, +-track_rear / 2); the half
car's f, r at x = a, -b. The state is

    full car  x = [z, theta, phi, z_u_fl, z_u_fr, z_u_rl, z_u_rr] and their rates (14)
    half car  x = [z, theta, z_u_f, z_u_r] and their rates (8)

Per corner two fixed tendons whose coefficients are the small-angle lever arms, so that their lengths are exactly
linear in the joint coordinates:

    suspension  L_a_c = z - x_c theta + y_c phi - z_u_c     K_a_c, C_a_c, and the actuator u_c (> 0 pushes the
                                                            chassis up and the wheel down)
    tire        L_t_c = z_u_c - z_r_c                       K_t_c, C_t_c

The generalized forces are then exactly J^T f with constant J, and the chassis' joints are at its CG, so gravity
exerts no moment. What is nonlinear in MuJoCo is the chassis' mass matrix and Coriolis terms of the nested hinges
(pitch, then roll): with body inertia diag(I_xx, I_yy, I_zz) the kinetic energy is
1/2 (I_xx dphi^2 + (I_yy cos^2 phi + I_zz sin^2 phi) dtheta^2); the model takes the yaw inertia I_zz = I_yy (yaw is
no degree of freedom here; a sedan's yaw inertia is close to its pitch inertia), which makes that exactly
1/2 (I_xx dphi^2 + I_yy dtheta^2): the mass matrix constant, no Coriolis terms, and the MuJoCo model the linear
ODE of :meth:`linear_model` to the integrator's error (tests/test_vehicles.py measures it). What stays "small angle"
is the reading of the coordinates: the chassis point above wheel c is at z - x_c theta + y_c phi to first order
(the exact rigid-body height would be z - x_c sin theta cos phi + y_c sin phi ...); the bench, as the 7-DOF
literature, takes the linear kinematics as the model.

Static equilibrium: the suspension preload F_a_c of corner c carries the sprung mass's share, from the force and
moment balance of the chassis (no moment about the CG): the front axle carries m_s g b / (a + b), the rear
m_s g a / (a + b), each split equally between left and right (the CG on the centre line); the half car carries
half the sprung mass, m_s / 2, with the same split. The tire preload is F_t_c = F_a_c + m_us_c g. The rest
lengths L0 = F / K make qpos = 0 the equilibrium (MuJoCo's tendon spring force is -K (L - L0)); a fault re-anchors
them so that the preload stays, as the quarter car's (:mod:`tsfnn.plant`).

The accelerations (trajectory columns ddz, ddtheta, ddphi) are MuJoCo sensors at the start of each step:
``framelinacc`` at the CG (world z; + g at rest: g is removed) and ``frameangacc`` (world y, x), the body's angular
acceleration, which a rotation metric weighs. With the roll hinge nested in the pitch one, its world y component is
the pitch acceleration ddtheta exactly and its x component ddphi cos(theta) - dphi dtheta sin(theta), the roll
acceleration to second order in the angles.

The non-ideal plant (``[actuator]``, ``[sensors]``, ``[tire] model = "contact"`` or ``"rolling"`` (the contact tire on
each wheel's locus, :mod:`tsfnn.rolling_tire`), ``[suspension]`` bump stops;
``docs/fidelity.md``) is the quarter car's (:mod:`tsfnn.plant`) at every corner, with its axle's values of
``[actuator]`` and ``[suspension]`` (their ``<key>_front``, ``<key>_rear`` overrides), edited into the MJCF with
:class:`mujoco.MjSpec` before compiling (``_Vehicle.spec``); ``[mismatch]`` gives the truth's
``[vehicle]`` (:func:`make_plant`) while the controllers are designed on the nominal one (:func:`design_plant`).
"""

from __future__ import annotations

from pathlib import Path

import mujoco
import numpy as np

from .config import (
    CORNERS,
    ActuatorConfig,
    PlantConfig,
    SensorConfig,
    SimConfig,
    SuspensionConfig,
    TireConfig,
    VehicleConfig,
)
from .plant import _INTEGRATORS, _ROAD_MASS, COEFFICIENTS, IMPEDANCE, QuarterCar, edit_actuator
from .vehicle_interface import MODEL_FILES, MujocoPlant, corner_positions, static_loads_N, tire_radius_m

__all__ = [
    "HalfCar",
    "FullCar",
    "make_plant",
    "design_plant",
    "vehicle_matrices",
    "MODELS",
    "trajectory_state",
    "exact_per_step",
    "linearise_fd",
]

MODELS = {kind: MODEL_FILES[kind] for kind in ("half_car", "full_car")}


class _Vehicle(MujocoPlant):
    """A vehicle of several corners in MuJoCo (module docstring), on the plant interface
    (:class:`tsfnn.vehicle_interface.Plant`); :class:`HalfCar` and :class:`FullCar` fix which.

    Args:
        vehicle: the ``[vehicle]`` values, the single source of truth for masses, geometry, springs, dampers (the
            truth's: a ``[mismatch]`` is applied by the caller, :func:`make_plant`).
        sim: time step and integrator.
        model_path: the MJCF file (default ``models/<type>.xml``).
        actuator, sensors, tire, suspension: the non-ideal plant, at every corner (module docstring; the
            actuator's and the bump stops' values of the corner's axle); with every one at its default the model
            is compiled from the file exactly as before.
    """

    TYPE = ""
    #: the chassis' coordinates (their rates follow in the state)
    chassis_names: tuple[str, ...] = ()
    corner_names: tuple[str, ...] = ()

    def __init__(
        self,
        vehicle: VehicleConfig,
        sim: SimConfig | None = None,
        model_path: str | Path | None = None,
        *,
        actuator: ActuatorConfig | None = None,
        sensors: SensorConfig | None = None,
        tire: TireConfig | None = None,
        suspension: SuspensionConfig | None = None,
    ):
        sim = sim or SimConfig()
        self.config = vehicle
        actuator, sensors = actuator or ActuatorConfig(), sensors or SensorConfig()
        tire, suspension = tire or TireConfig(), suspension or SuspensionConfig()
        self.contact_tire = tire.model in ("contact", "rolling")  # the rolling tire is the contact tire on its locus
        #: whether each corner has bump stops (its axle's travel_limit); ``bump_stops``: any corner
        self.corner_stops = tuple(suspension.at_corner(c).travel_limit is not None for c in self.corner_names)
        self.bump_stops = any(self.corner_stops)
        nonideal = not actuator.ideal or sensors.active or self.contact_tire or self.bump_stops
        corners = self.corner_names
        n_ch, n_c = len(self.chassis_names), len(corners)
        self.n_dof = n = n_ch + n_c
        self.state_names = (
            tuple(self.chassis_names)
            + tuple(f"z_u_{c}" for c in corners)
            + tuple(f"d{s}" for s in self.chassis_names)
            + tuple(f"dz_u_{c}" for c in corners)
        )
        self.input_names = tuple(f"u_{c}" for c in corners)
        self.road_names = tuple(name for c in corners for name in (f"z_r_{c}", f"dz_r_{c}"))
        v = vehicle
        half = self.TYPE == "half_car"
        # Corner geometry and per-axle values.
        pos = corner_positions(v, self.TYPE)
        self.corner_x = np.array([pos[c][0] for c in corners])  # m, ahead of the CG
        self.corner_y = np.array([pos[c][1] for c in corners])  # m, left of the CG
        self.m_us = np.array([v.corner_value("m_us", c) for c in corners])
        self.nominal = {k: np.array([v.corner_value(k, c) for c in corners]) for k in COEFFICIENTS}  # (n_c,) each
        #: the chassis' masses: the sprung mass, then the pitch (and roll) inertia; the half car is the left half
        self.m_body = v.m_s / 2 if half else v.m_s
        self.inertia = (v.I_yy / 2,) if half else (v.I_yy, v.I_xx)
        # Static preloads (N): force and moment balance of the chassis, the CG on the centre line.
        self.gravity_mps2 = v.g
        self.static_suspension_loads_N, self.static_tire_loads_N = static_loads_N(v, self.TYPE)

        # Lever arms: row c of J_a over [chassis, wheels] gives L_a_c; J_s its chassis part (the point above c).
        J_a = np.zeros((n_c, n))
        J_a[:, 0] = 1.0
        J_a[:, 1] = -self.corner_x
        if n_ch == 3:
            J_a[:, 2] = self.corner_y
        J_a[:, n_ch:] = -np.eye(n_c)
        self.J_a = J_a
        #: (n_corners, n_chassis): the chassis point above corner c moves by sum_j corner_levers[c, j] q_j
        self.corner_levers = J_a[:, :n_ch].copy()
        self._lever_rows = self.corner_levers.tolist()
        self.J_s = np.where(np.arange(n) < n_ch, J_a, 0.0)
        self.J_u = np.zeros((n_c, n))
        self.J_u[:, n_ch:] = np.eye(n_c)
        self.mass_diag = np.concatenate([[self.m_body], self.inertia, self.m_us])

        self.model_path = path = str(model_path or MODELS[self.TYPE])  #: the MJCF file the model was compiled from
        self._edits = (nonideal, sim, actuator, tire, suspension)  # what spec() edits
        if nonideal:
            self.model = m = self.spec().compile()
        else:
            self.model = m = mujoco.MjModel.from_xml_path(path)  # the ideal plant, exactly as the file says
        self.data = mujoco.MjData(m)
        ids = lambda kind, names: [mujoco.mj_name2id(m, kind, s) for s in names]  # noqa: E731
        jnt = mujoco.mjtObj.mjOBJ_JOINT
        chassis_joints = ("chassis_z", "chassis_pitch", "chassis_roll")[:n_ch]
        j_ch = ids(jnt, chassis_joints)
        j_wheel = ids(jnt, [f"wheel_{c}_z" for c in corners])
        j_road = ids(jnt, [f"road_{c}_z" for c in corners])
        b_wheel = ids(mujoco.mjtObj.mjOBJ_BODY, [f"wheel_{c}" for c in corners])
        b_road = ids(mujoco.mjtObj.mjOBJ_BODY, [f"road_{c}" for c in corners])
        b_ch = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "chassis")
        self.tendon_a = ids(mujoco.mjtObj.mjOBJ_TENDON, [f"suspension_{c}" for c in corners])
        self.tendon_t = ids(mujoco.mjtObj.mjOBJ_TENDON, [f"tire_{c}" for c in corners])
        self.actuator_ids = ids(mujoco.mjtObj.mjOBJ_ACTUATOR, [f"active_force_{c}" for c in corners])
        every = j_ch + j_wheel + j_road + b_wheel + b_road + [b_ch] + self.tendon_a + self.tendon_t + self.actuator_ids
        if min(every) < 0:
            raise ValueError(
                f"{model_path}: a named element of the {self.TYPE} is missing (see models/{self.TYPE}.xml)"
            )
        qadr = [int(m.jnt_qposadr[j]) for j in j_ch + j_wheel]
        dadr = [int(m.jnt_dofadr[j]) for j in j_ch + j_wheel]
        if qadr != list(range(n)) or dadr != list(range(n)) or self.actuator_ids != list(range(n_c)):
            raise ValueError(
                f"{model_path}: the chassis, then the wheels must be the first joints, the motors in order"
            )

        # ---- the vehicle's values written in
        m.opt.timestep = sim.dt
        m.opt.integrator = _INTEGRATORS[sim.integrator]
        m.opt.gravity[:] = (0.0, 0.0, -v.g)
        m.body_mass[b_ch] = self.m_body
        i_pitch = self.inertia[0]
        i_roll = self.inertia[1] if n_ch == 3 else i_pitch
        m.body_inertia[b_ch] = (i_roll, i_pitch, i_pitch)  # I_zz = I_yy: no nested-hinge coupling (docstring)
        for c, (bw, br) in enumerate(zip(b_wheel, b_road)):
            m.body_mass[bw] = self.m_us[c]
            m.body_pos[bw, :2] = m.body_pos[br, :2] = (self.corner_x[c], self.corner_y[c])
        for c, t in enumerate(self.tendon_a):
            adr, num = int(m.tendon_adr[t]), int(m.tendon_num[t])
            for w in range(adr, adr + num):
                dof = int(m.jnt_dofadr[int(m.wrap_objid[w])])
                m.wrap_prm[w] = J_a[c, dof]
        for i in self.actuator_ids:
            m.actuator_ctrlrange[i] = (-v.u_max, v.u_max)
            m.actuator_ctrllimited[i] = 1
        mujoco.mj_setConst(m, self.data)

        #: public addresses for the loop (tsfnn.sim): road joints, the state in qpos ++ qvel, the acceleration sensors
        self.road_qpos_adr = tuple(int(m.jnt_qposadr[j]) for j in j_road)
        self.road_dof_adr = tuple(int(m.jnt_dofadr[j]) for j in j_road)
        self.state_adr = tuple(range(n)) + tuple(m.nq + i for i in range(n))
        r0, r1 = self.road_qpos_adr[0], self.road_dof_adr[0]
        if self.road_qpos_adr != tuple(range(r0, r0 + n_c)) or self.road_dof_adr != tuple(range(r1, r1 + n_c)):
            raise ValueError(f"{model_path}: the road joints must follow one another in corner order")
        self.road_adr = (slice(r0, r0 + n_c), slice(r1, r1 + n_c))
        sensor = lambda s: int(m.sensor_adr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SENSOR, s)])  # noqa: E731
        lin, ang = sensor("chassis_linacc"), sensor("chassis_angacc")
        #: sensordata of [ddz + g, ddtheta(, ddphi)]: the CG's world z, the angular acceleration's world y (and x)
        self.acceleration_adr = (lin + 2, ang + 1) + ((ang,) if n_ch == 3 else ())
        self.acceleration_names = ("ddz",) + tuple(f"dd{s}" for s in self.chassis_names[1:])
        self.acceleration_sel = list(self.acceleration_adr)  # the loop reads sensordata[acceleration_sel], a copy
        #: the wheel radius (m), the first tire cylinder's in the model file
        self.wheel_radius_m = tire_radius_m(m, self.TYPE)
        #: sensordata addresses of the non-ideal plant's force sensors, one per corner (-1 where there are none):
        #: the applied actuator forces, the contact tires' normal forces, the bump stops' forces and the
        #: suspension lengths L_a_c (which side of the stop a corner is on); a corner without stops (its axle's
        #: travel unlimited) has -1 in the bump stops' lists
        every_corner = lambda kind, on: [sensor(f"{kind}_{c}") for c in corners] if on else -1  # noqa: E731
        self.force_sensor_adr = every_corner("active_force_applied", nonideal)
        self.tire_sensor_adr = every_corner("tire_load", self.contact_tire)
        stops = lambda kind: [sensor(f"{kind}_{c}") if on else -1 for c, on in zip(corners, self.corner_stops)]  # noqa: E731
        self.bump_sensor_adr = stops("bump_stop_force") if self.bump_stops else -1
        self.travel_sensor_adr = stops("suspension_length") if self.bump_stops else -1
        if self.contact_tire:
            self._wheel_geoms = ids(mujoco.mjtObj.mjOBJ_GEOM, [f"wheel_contact_{c}" for c in corners])
            # Effective mass of each tire contact, 1 / (J M^-1 J^T): the wheel against its (very heavy) road.
            self._contact_mass = 1.0 / (1.0 / self.m_us + 1.0 / _ROAD_MASS)
        if self.contact_tire or self.bump_stops:
            # as the quarter car's (tsfnn.plant): PGS until it stops improving, the Jacobian sparse (a case in a
            # pack is then its run alone bit for bit)
            m.opt.solver = mujoco.mjtSolver.mjSOL_PGS
            m.opt.tolerance = 0.0
            m.opt.jacobian = mujoco.mjtJacobian.mjJAC_SPARSE

        self.coefficients = {c: {} for c in corners}
        for c in corners:
            i = corners.index(c)
            self.set_coefficients(c, **{k: float(self.nominal[k][i]) for k in COEFFICIENTS})
        self.reset()

    def spec(self) -> mujoco.MjSpec:
        """The model file as this plant's model is compiled from it, uncompiled: the file itself for the ideal
        plant, else edited for the non-ideal plant at every corner (the quarter car's edits of :mod:`tsfnn.plant`,
        per corner, with its axle's values): each motor's lag and dead time and an ``actuatorfrc`` sensor
        ``active_force_applied_c``; with the contact tire a frictionless sphere ``wheel_contact_c`` on each wheel
        against a box ``road_surface_c`` on its road (each pair its own contact bit, so that no wheel meets another
        road) and a ``touch`` sensor ``tire_load_c``; with bump stops (at each corner whose axle has a travel
        limit) a range on its suspension tendon with the direct solref of its effective mass
        1 / (J_a_c M^-1 J_a_c^T), a ``tendonlimitfrc`` sensor ``bump_stop_force_c`` and a ``tendonpos`` sensor
        ``suspension_length_c``. The configured numbers are written into the compiled model afterwards (as a pack
        copies them, :mod:`tsfnn.pack`)."""
        nonideal, sim, actuator, tire, suspension = self._edits
        spec = mujoco.MjSpec.from_file(self.model_path)
        if not nonideal:
            return spec
        corners = self.corner_names

        def add_sensor(name, kind, objtype, objname):
            sen = spec.add_sensor()
            sen.name, sen.type, sen.objtype, sen.objname = name, kind, objtype, objname

        for c in corners:
            edit_actuator(spec.actuator(f"active_force_{c}"), actuator.at_corner(c), sim)
            add_sensor(
                f"active_force_applied_{c}",
                mujoco.mjtSensor.mjSENS_ACTUATORFRC,
                mujoco.mjtObj.mjOBJ_ACTUATOR,
                f"active_force_{c}",
            )
        radius = float(spec.geom(f"tire_{corners[0]}").size[0])  # the wheels' cylinders (m)
        for i, c in enumerate(corners):
            if self.contact_tire:
                wheel = spec.body(f"wheel_{c}")
                g = wheel.add_geom()
                g.name, g.type, g.size = f"wheel_contact_{c}", mujoco.mjtGeom.mjGEOM_SPHERE, [radius, 0, 0]
                g.contype, g.conaffinity, g.condim, g.priority, g.group = 1 << i, 0, 1, 1, 3
                g.friction = [0, 0, 0]
                g.solimp = [IMPEDANCE, IMPEDANCE, 0.001, 0.5, 2.0]
                site = wheel.add_site()
                site.name, site.type, site.size, site.pos = (
                    f"tire_patch_{c}",
                    mujoco.mjtGeom.mjGEOM_SPHERE,
                    [0.12, 0, 0],
                    [0, 0, -radius],
                )
                road = spec.body(f"road_{c}")
                r = road.add_geom()
                r.name, r.type, r.size, r.pos = (
                    f"road_surface_{c}",
                    mujoco.mjtGeom.mjGEOM_BOX,
                    [0.40, 0.15, 0.02],
                    [0, 0, -0.02],
                )
                r.contype, r.conaffinity, r.condim, r.priority, r.group = 0, 1 << i, 1, 0, 3
                r.friction = [0, 0, 0]
                add_sensor(f"tire_load_{c}", mujoco.mjtSensor.mjSENS_TOUCH, mujoco.mjtObj.mjOBJ_SITE, f"tire_patch_{c}")
            stop = suspension.at_corner(c)  # its axle's
            if stop.travel_limit is not None:
                ten = spec.tendon(f"suspension_{c}")
                ten.limited = mujoco.mjtLimited.mjLIMITED_TRUE
                ten.range = [-stop.travel_limit, stop.travel_limit]  # L_a_c, 0 at equilibrium
                m_eff = 1.0 / float(np.sum(self.J_a[i] ** 2 / self.mass_diag))
                ten.solref_limit = [-stop.bump_stiffness / m_eff, -stop.bump_damping / m_eff]
                ten.solimp_limit = [IMPEDANCE, IMPEDANCE, 0.001, 0.5, 2.0]
                add_sensor(
                    f"bump_stop_force_{c}",
                    mujoco.mjtSensor.mjSENS_TENDONLIMITFRC,
                    mujoco.mjtObj.mjOBJ_TENDON,
                    f"suspension_{c}",
                )
                add_sensor(
                    f"suspension_length_{c}",
                    mujoco.mjtSensor.mjSENS_TENDONPOS,
                    mujoco.mjtObj.mjOBJ_TENDON,
                    f"suspension_{c}",
                )
        return spec

    # ----------------------------------------------------------------------------------------- state

    def reset(self, x0=None) -> None:
        """Static equilibrium plus the deviation ``x0`` (``state_names``; default zero); the roads at rest at 0."""
        mujoco.mj_resetData(self.model, self.data)
        self.set_state(np.zeros(2 * self.n_dof) if x0 is None else np.asarray(x0, dtype=float))
        self.set_road(np.zeros(len(self.corner_names)), np.zeros(len(self.corner_names)))
        mujoco.mj_forward(self.model, self.data)

    def set_state(self, x: np.ndarray) -> None:
        n = self.n_dof
        x = np.asarray(x, dtype=float)
        if x.shape != (2 * n,):
            raise ValueError(f"the {self.TYPE}'s state has {2 * n} numbers ({', '.join(self.state_names)})")
        self.data.qpos[:n] = x[:n]
        self.data.qvel[:n] = x[n:]

    def state(self) -> np.ndarray:
        """x in ``state_names`` order, a new array."""
        n = self.n_dof
        return np.concatenate([self.data.qpos[:n], self.data.qvel[:n]])

    def set_road(self, z_r, dz_r) -> None:
        """Place the road under each wheel (``corner_names`` order): heights (m) and rates (m/s)."""
        self.data.qpos[self.road_adr[0]] = z_r
        self.data.qvel[self.road_adr[1]] = dz_r

    # ----------------------------------------------------------------------------------------- coefficients

    def set_coefficients(self, corner: str, **values: float) -> None:
        """Set any of K_a, C_a, K_t, C_t (SI) of one corner; rest lengths re-anchored so the static preload stays."""
        m = self.model
        i = self.corner_names.index(corner)
        for key, value in values.items():
            if key not in COEFFICIENTS:
                raise KeyError(key)
            self.coefficients[corner][key] = float(value)
            susp = key.endswith("_a")
            t = (self.tendon_a if susp else self.tendon_t)[i]
            if not susp and self.contact_tire:  # the contact carries the tire, as the quarter car's (tsfnn.plant)
                g = self._wheel_geoms[i]
                m.tendon_stiffness[t] = 0.0
                m.tendon_damping[t] = 0.0
                m.tendon_lengthspring[t, :] = 0.0
                if key == "K_t":
                    m.geom_solref[g, 0] = -value / self._contact_mass[i]
                    m.geom_margin[g] = (1.0 - IMPEDANCE) * self.static_tire_loads_N[i] / value
                else:
                    m.geom_solref[g, 1] = -value / self._contact_mass[i]
                continue
            if key.startswith("K"):
                m.tendon_stiffness[t] = value
                preload = (self.static_suspension_loads_N if susp else self.static_tire_loads_N)[i]
                m.tendon_lengthspring[t, :] = preload / value
            else:
                m.tendon_damping[t] = value

    def coefficient_vector(self) -> np.ndarray:
        """[K_a, C_a, K_t, C_t] of each corner in ``corner_names`` order (4 n_corners), as a new array."""
        return np.array([self.coefficients[c][k] for c in self.corner_names for k in COEFFICIENTS])

    def apply_fault(self, factors: dict[str, float], corners=None) -> None:
        """Multiply the coefficients of ``corners`` (default every corner) by ``factors`` (e.g. ``{"K_a": 50}``)."""
        for c in self.corner_names if corners is None else corners:
            self.set_coefficients(c, **{k: self.coefficients[c][k] * f for k, f in factors.items() if f != 1.0})

    # ----------------------------------------------------------------------------------------- vehicle interface

    def _current(self, key: str) -> np.ndarray:
        return np.array([self.coefficients[c][key] for c in self.corner_names])

    def linear_model(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(A, B, E) of dx/dt = A x + B u + E w with the coefficients in force (a fault included), for the channels
        of ``state_names``, ``input_names`` and ``road_names`` (:func:`vehicle_matrices`)."""
        return vehicle_matrices(self.mass_diag, self.J_a, self.J_u, *(self._current(k) for k in COEFFICIENTS))

    def corner_states(self, x: np.ndarray) -> np.ndarray:
        """Each corner's [z_s_c, dz_s_c, z_u_c, dz_u_c] from x, (n_corners, 4): z_s_c = z - x_c theta + y_c phi,
        summed term by term in this order (the compiled loop's ``tsfnn._numba.corner_states`` sums the same; in
        Python floats, which round as float64 does: a few numpy calls would cost more than the sums)."""
        x = np.asarray(x, dtype=float).tolist()
        n, n_ch = self.n_dof, len(self.chassis_names)
        q, dq = x[:n_ch], x[n : n + n_ch]
        rows = []
        for c, lever in enumerate(self._lever_rows):
            zs, dzs = lever[0] * q[0], lever[0] * dq[0]
            for j in range(1, n_ch):
                zs, dzs = zs + lever[j] * q[j], dzs + lever[j] * dq[j]
            rows.append((zs, dzs, x[n_ch + c], x[n + n_ch + c]))
        return np.array(rows)

    def corner_state_columns(self, x: np.ndarray) -> list[tuple[np.ndarray, ...]]:
        """Each corner's (z_s_c, dz_s_c, z_u_c, dz_u_c) columns of logged states x (n, 2 n_dof): the chassis point
        above the corner (J_s) and the wheel."""
        n, n_c = self.n_dof, len(self.corner_names)
        q, v = x[:, :n], x[:, n:]
        return [(q @ self.J_s[i], v @ self.J_s[i], x[:, n - n_c + i], x[:, 2 * n - n_c + i]) for i in range(n_c)]

    def corner_plants(self) -> tuple[PlantConfig, ...]:
        """Each corner's nominal quarter car: the sprung mass its static load carries (F_a_c / g), its wheel and
        axle's springs and dampers, u_max and g (what a per-corner controller is designed on)."""
        v = self.config
        return tuple(
            PlantConfig(
                m_s=float(self.static_suspension_loads_N[i] / v.g),
                m_us=float(self.m_us[i]),
                **{k: float(self.nominal[k][i]) for k in COEFFICIENTS},
                u_max=v.u_max,
                g=v.g,
            )
            for i in range(len(self.corner_names))
        )


class HalfCar(_Vehicle):
    """The half car: heave and pitch, a front and a rear wheel (``models/half_car.xml``; module docstring)."""

    TYPE = "half_car"
    chassis_names = ("z", "theta")
    corner_names = CORNERS["half_car"]


class FullCar(_Vehicle):
    """The full car: heave, pitch and roll, four wheels (``models/full_car.xml``; module docstring)."""

    TYPE = "full_car"
    chassis_names = ("z", "theta", "phi")
    corner_names = CORNERS["full_car"]


def make_plant(config):
    """The plant of an :class:`~tsfnn.config.ExperimentConfig`, chosen by ``[vehicle] type``."""
    kind = config.vehicle.type
    if kind == "quarter_car":  # the truth: [plant] with the [mismatch] masses (the controllers get config.plant)
        return QuarterCar(
            config.truth_plant, config.sim, actuator=config.actuator, tire=config.tire, suspension=config.suspension
        )
    return {"half_car": HalfCar, "full_car": FullCar}[kind](
        config.truth_vehicle,
        config.sim,
        actuator=config.actuator,
        sensors=config.sensors,
        tire=config.tire,
        suspension=config.suspension,
    )


def design_plant(config):
    """The plant the controllers of ``config`` are designed on: the vehicle of :func:`make_plant` without the
    ``[mismatch]`` (the nominal ``[vehicle]``, ideal); None for the quarter car (its controllers take ``[plant]``)."""
    kind = config.vehicle.type
    if kind == "quarter_car":
        return None
    return {"half_car": HalfCar, "full_car": FullCar}[kind](config.vehicle, config.sim)


def vehicle_matrices(mass, J_a, J_u, K_a, C_a, K_t, C_t) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(A, B, E) of M q'' = -J_a^T (K_a J_a q + C_a J_a q') - J_u^T (K_t (J_u q - z_r) + C_t (J_u q' - dz_r))
    + J_a^T u, with x = [q, q'], w = [z_r_c, dz_r_c per corner] and M = diag(mass).

    ``J_a`` (n_corners, n): suspension lengths; ``J_u`` (n_corners, n): the wheels; K_a ... C_t per corner.
    """
    n_c, n = J_a.shape
    Minv = 1.0 / np.asarray(mass, dtype=float)
    K = J_a.T @ (K_a[:, None] * J_a) + J_u.T @ (K_t[:, None] * J_u)
    C = J_a.T @ (C_a[:, None] * J_a) + J_u.T @ (C_t[:, None] * J_u)
    A = np.zeros((2 * n, 2 * n))
    A[:n, n:] = np.eye(n)
    A[n:, :n] = -Minv[:, None] * K
    A[n:, n:] = -Minv[:, None] * C
    B = np.zeros((2 * n, n_c))
    B[n:] = Minv[:, None] * J_a.T
    E = np.zeros((2 * n, 2 * n_c))
    E[n:, 0::2] = Minv[:, None] * (J_u.T * K_t)
    E[n:, 1::2] = Minv[:, None] * (J_u.T * C_t)
    return A, B, E


# ------------------------------------------------------------------------------------- validation (reference)


def trajectory_state(traj, car) -> np.ndarray:
    """(n, 2 n_dof) the vehicle state from a trajectory's columns (its ``state_names`` are column names)."""
    return np.column_stack([traj[s] for s in car.state_names])


def exact_per_step(traj, car) -> np.ndarray:
    """The linear ODE stepped exactly from the first row with the logged inputs: over each step the road moves at
    its logged rate from its logged height (what the heavy road body does inside an RK4 step) and u is held.
    (n, 2 n_dof) in ``state_names`` order: the reference a vehicle's MuJoCo trajectory is validated against."""
    from scipy.linalg import expm  # only here: scipy stays out of a run's imports

    corners = car.corner_names
    n_x, n_c = 2 * car.n_dof, len(corners)
    zr = np.column_stack([traj[f"z_r_{c}"] for c in corners])
    dzr = np.column_stack([traj[f"dz_r_{c}"] for c in corners])
    u = np.column_stack([traj[f"u_{c}"] for c in corners])
    coef = np.column_stack([traj[f"{k}_{c}"] for k in ("K_a", "C_a", "K_t", "C_t") for c in corners])
    dt = float(traj["t"][1] - traj["t"][0])
    x = np.empty((len(traj), n_x))
    x[0] = trajectory_state(traj, car)[0]
    cache: dict[bytes, tuple[np.ndarray, np.ndarray]] = {}
    for k in range(len(traj) - 1):
        key = coef[k].tobytes()
        if key not in cache:
            K = coef[k].reshape(4, n_c)
            A, B, E = vehicle_matrices(car.mass_diag, car.J_a, car.J_u, *K)
            M = np.zeros((n_x + 3 * n_c,) * 2)
            M[:n_x, :n_x] = A
            M[:n_x, n_x : n_x + n_c] = E[:, 0::2]
            M[:n_x, n_x + n_c : n_x + 2 * n_c] = E[:, 1::2]
            M[:n_x, n_x + 2 * n_c :] = B
            M[n_x : n_x + n_c, n_x + n_c : n_x + 2 * n_c] = np.eye(n_c)  # d z_r / dt = dz_r
            Phi = expm(M * dt)
            cache[key] = (Phi[:n_x, :n_x], Phi[:n_x, n_x:])
        F, G = cache[key]
        x[k + 1] = F @ x[k] + G @ np.concatenate([zr[k], dzr[k], u[k]])
    return x


def linearise_fd(car, eps: float = 1e-6) -> np.ndarray:
    """The linearisation of MuJoCo's forward dynamics about the current state by central differences of qacc over
    the vehicle's coordinates (the roads held at rest): (2 n, 2 n) in ``state_names`` order."""
    m, d, n = car.model, car.data, car.n_dof
    x0 = car.state()
    A = np.zeros((2 * n, 2 * n))
    A[:n, n:] = np.eye(n)
    for j in range(2 * n):
        acc = []
        for sign in (1.0, -1.0):
            x = x0.copy()
            x[j] += sign * eps
            car.set_state(x)
            car.set_road(np.zeros(len(car.corner_names)), np.zeros(len(car.corner_names)))
            mujoco.mj_forward(m, d)
            acc.append(d.qacc[:n].copy())
        A[n:, j] = (acc[0] - acc[1]) / (2 * eps)
    car.set_state(x0)
    return A
