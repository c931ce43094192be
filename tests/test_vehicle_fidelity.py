"""The non-ideal plant on the half and full car: each non-ideality at zero strength is the ideal run, and each at
every corner against its closed form (as tests/test_fidelity.py does on the quarter car)."""

from __future__ import annotations

import numpy as np
import pytest

from tsfnn.config import CORNERS, STATE_NAMES, experiment_from_mapping
from tsfnn.sim import Simulation, simulate
from tsfnn.trajectory import measured_columns, vehicle_columns
from tsfnn.vehicle_interface import static_loads_N

TAU = 1.0 / 60.0  # s, a hydraulic actuator
N_STATE = {"half_car": 8, "full_car": 14}
KINDS = tuple(N_STATE)


def experiment(kind: str, **sections):
    """At rest on a flat road, a constant 1000 N at every corner, 0.2 s."""
    data = {
        "vehicle": {"type": kind},
        "controller": {"type": "constant", "force": 1000.0},
        "road": {"type": "flat"},
        "sim": {"duration": 0.2, "initial_state": [0.0] * N_STATE[kind]},
    }
    data.update(sections)
    return experiment_from_mapping(data)


def scenario(kind: str, controller: str = "skyhook", duration: float = 0.6, controller_table=None, **sections):
    """A 2 cm heave at 2 cm/s, a 1 cm 2 Hz sine under the left wheels, the first corner's spring x5 and tire x2 at
    0.3 s, a feedback controller (``controller_table`` for one with keys): every wheel stays on the road."""
    n = N_STATE[kind]
    x0 = [0.0] * n
    x0[0] = x0[n // 2] = 0.02
    data = {
        "vehicle": {"type": kind},
        "controller": controller_table or {"type": controller},
        "road": {"type": "sine", "amplitude": 0.01, "frequency": 2.0, "track": "left"},
        "sim": {"duration": duration, "initial_state": x0},
        "faults": [{"time": 0.3, "K_a_factor": 5.0, "K_t_factor": 2.0, "corner": CORNERS[kind][0]}],
    }
    data.update(sections)
    return experiment_from_mapping(data)


def corners(kind):
    return CORNERS[kind]


class Forces:
    """A whole-vehicle controller object: a constant force of its own at each corner (N)."""

    def __init__(self, forces):
        self.forces = np.asarray(forces, dtype=float)

    def reset(self):
        pass

    def compute(self, t, x, u_prev):
        return self.forces.copy()


FORCES = {"half_car": [1000.0, -600.0], "full_car": [1000.0, -600.0, 2000.0, 250.0]}


# ------------------------------------------------------------------------------------------ zero strength = ideal


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize(
    "sections",
    [
        {"sensors": {"enabled": True}},  # the measured path with no noise, no quantisation, no delay
        {"actuator": {"rate_limit": 1e12}},  # a slew that any command reaches in one step
        {"suspension": {"travel_limit": 5.0}},  # bump stops that are never touched
    ],
    ids=["sensors", "rate_limit", "travel_limit"],
)
def test_each_non_ideality_at_zero_strength_is_the_ideal_run_bit_for_bit(kind, sections):
    ideal = simulate(scenario(kind))
    other = simulate(scenario(kind, **sections))
    names, _ = vehicle_columns(kind)
    assert ideal.column_names == names
    for c in names:
        assert ideal[c].tobytes() == other[c].tobytes(), c


@pytest.mark.parametrize("kind", KINDS)
def test_the_non_ideal_columns_follow_the_vehicles_columns(kind):
    tr = simulate(
        experiment(kind, sensors={"enabled": True}, suspension={"travel_limit": 0.5}, tire={"model": "contact"})
    )
    names, _ = vehicle_columns(kind)
    meas = measured_columns(kind)
    assert meas == tuple(f"{s}_meas" for s in STATE_NAMES[kind])
    assert tr.column_names == names + meas + tuple(f"F_bump_{c}" for c in corners(kind))
    assert meas[0] == "z_meas" and meas[-1] == f"dz_u_{corners(kind)[-1]}_meas"


# ------------------------------------------------------------------------------------------ actuator


@pytest.mark.parametrize("kind", KINDS)
def test_the_lag_step_response_is_the_first_order_solution_at_every_corner(kind):
    # as on the quarter car: RK4 on d(act)/dt = (ctrl - act) / tau, (h / tau)^5 / 120 of the gap per step
    tr = simulate(experiment(kind, actuator={"time_constant": TAU}))
    t = tr["t"]
    for c in corners(kind):
        np.testing.assert_allclose(tr[f"u_{c}"], 1000.0 * (1.0 - np.exp(-t / TAU)), rtol=0, atol=1e-5, err_msg=c)
        assert np.all(tr[f"u_cmd_{c}"] == 1000.0)


@pytest.mark.parametrize("kind", KINDS)
def test_the_dead_time_shifts_each_corners_step_exactly(kind):
    cfg = experiment(kind, actuator={"delay": 0.005})
    tr = simulate(cfg, controller=Forces(FORCES[kind]))
    on = tr["t"] >= 0.005 - 1e-12
    for c, f in zip(corners(kind), FORCES[kind]):
        assert np.all(tr[f"u_{c}"][on] == f) and np.all(tr[f"u_{c}"][~on] == 0.0), c
        assert np.all(tr[f"u_cmd_{c}"] == f)


@pytest.mark.parametrize("kind", KINDS)
def test_the_rate_limit_slews_each_actuator_on_its_own(kind):
    rate = 1e5  # N/s: 50 N per 0.5 ms step
    tr = simulate(experiment(kind, actuator={"rate_limit": rate}), controller=Forces(FORCES[kind]))
    k = np.arange(len(tr))
    for c, f in zip(corners(kind), FORCES[kind]):
        expected = np.sign(f) * np.minimum(abs(f), rate * 0.0005 * (k + 1))
        np.testing.assert_allclose(tr[f"u_{c}"], expected, rtol=0, atol=1e-9, err_msg=c)


def test_lag_dead_time_and_rate_limit_compose_on_the_full_car():
    tr = simulate(experiment("full_car", actuator={"delay": 0.002, "rate_limit": 1e5, "time_constant": TAU}))
    for c in corners("full_car"):
        u = tr[f"u_{c}"]
        assert np.all(u[tr["t"] < 0.002 - 1e-12] == 0.0) and u[4] > 0.0
        assert 0.0 < u[-1] < 1000.0 and np.all(np.diff(u) >= 0)


# ------------------------------------------------------------------------------------------ sensors


def test_sensor_noise_on_every_state_has_its_std_and_zero_mean_and_the_seed_fixes_it():
    kind = "full_car"
    names = STATE_NAMES[kind]
    std = np.array([1e-3 * (1 + i) if not n.startswith("d") else 1e-2 * (1 + i) for i, n in enumerate(names)])
    cfg = experiment(kind, sensors={"noise_std": std.tolist()}, controller={"type": "passive"}, sim={"duration": 4.0})
    a, b = simulate(cfg), simulate(cfg)
    # sampled at every control step (1 ms): 4000 samples, held for two rows each; the car at rest, x = 0
    err = np.column_stack([a[f"{s}_meas"][::2] - a[s][::2] for s in names])
    n = err.shape[0]
    assert n == 4000
    # the sample std of 4000 normals is within 6 % of sigma with probability ~1 - 1e-6 per state
    np.testing.assert_allclose(err.std(axis=0), std, rtol=0.06)
    assert np.all(np.abs(err.mean(axis=0)) < 5 * std / np.sqrt(n))
    for s in names:
        assert a[f"{s}_meas"].tobytes() == b[f"{s}_meas"].tobytes()
    assert np.abs(a["z"]).max() < 1e-9  # passive at rest: the noise is in the measurement only
    other = simulate(
        experiment(
            kind,
            sensors={"noise_std": std.tolist()},
            controller={"type": "passive"},
            sim={"duration": 4.0, "seed": 1},
        )
    )
    assert other["z_meas"].tobytes() != a["z_meas"].tobytes()


@pytest.mark.parametrize("kind", KINDS)
def test_the_controller_sees_the_measured_state_exactly(kind):
    tr = simulate(scenario(kind, sensors={"enabled": True}))
    for s in STATE_NAMES[kind]:  # every control step (even rows) the measurement is the true state then
        assert tr[f"{s}_meas"][::2].tobytes() == tr[s][::2].tobytes(), s


def test_quantisation_delay_and_sample_period_on_the_half_car():
    q = [1e-3, 1e-3, 1e-3, 1e-3, 1e-2, 1e-2, 1e-2, 1e-2]
    cfg = scenario("half_car", sensors={"quantization": q, "delay": 0.003, "sample_period": 0.002})
    tr = simulate(cfg)
    steps = tr["dz_meas"] / 1e-2
    np.testing.assert_allclose(steps, np.round(steps), atol=1e-9)  # on the quantisation grid
    # a sample every 2 ms (4 rows), seen 3 ms later: at t = 10 ms the 6 ms sample, held
    t = tr["t"]
    i, j = int(np.argmin(np.abs(t - 0.010))), int(np.argmin(np.abs(t - 0.006)))
    for s in ("z", "theta", "z_u_r"):
        assert tr[f"{s}_meas"][i] == pytest.approx(np.round(tr[s][j] / 1e-3) * 1e-3, abs=1e-12), s
    assert not np.array_equal(tr["u_f"], simulate(scenario("half_car"))["u_f"])


# ------------------------------------------------------------------------------------------ mismatch


def test_the_mismatched_full_car_is_the_truth_and_its_controllers_the_nominal_design():
    factors = {"m_s_factor": 1.3, "m_us_factor": 1.2, "I_xx_factor": 1.5, "I_yy_factor": 0.8}
    nominal = experiment("full_car", controller={"type": "lqr", "design": "vehicle"})
    truth = experiment("full_car", controller={"type": "lqr", "design": "vehicle"}, mismatch=factors)
    a, b = Simulation(nominal), Simulation(truth)
    v = nominal.vehicle
    expected = [1.3 * v.m_s, 0.8 * v.I_yy, 1.5 * v.I_xx] + [1.2 * v.m_us_front] * 2 + [1.2 * v.m_us_rear] * 2
    np.testing.assert_allclose(b.plant.mass_diag, expected, rtol=1e-15)
    m = b.plant.model
    assert m.body_mass[1] == pytest.approx(1.3 * v.m_s)
    assert tuple(m.body_inertia[1]) == pytest.approx((1.5 * v.I_xx, 0.8 * v.I_yy, 0.8 * v.I_yy))
    assert np.array_equal(a.controller.K, b.controller.K)  # designed on [vehicle] as written
    A_truth, _, _ = b.plant.linear_model()  # the truth's linear model (the analysis' reference), not the design's
    assert not np.array_equal(A_truth, a.plant.linear_model()[0])
    per_corner = [
        Simulation(experiment("full_car", controller={"type": "lqr"}, mismatch=f)).controller for f in ({}, factors)
    ]
    for x, y in zip(*(p.controllers for p in per_corner)):  # each corner's LQR on its nominal quarter car
        assert np.array_equal(x.K, y.K)
    # the truth's static equilibrium: at rest it stays at rest, on the truth's static loads
    tr = simulate(experiment("full_car", controller={"type": "passive"}, mismatch=factors, tire={"model": "contact"}))
    assert max(np.abs(tr[s]).max() for s in STATE_NAMES["full_car"]) < 1e-9
    _, tire = static_loads_N(truth.truth_vehicle, "full_car")
    for i, c in enumerate(corners("full_car")):
        np.testing.assert_allclose(tr[f"F_z_{c}"], tire[i], rtol=0, atol=1e-4)


def test_the_half_car_takes_the_mass_and_pitch_factors():
    truth = experiment("half_car", mismatch={"m_s_factor": 1.3, "I_yy_factor": 1.1})
    plant = Simulation(truth).plant
    v = truth.vehicle
    np.testing.assert_allclose(plant.mass_diag[:2], [1.3 * v.m_s / 2, 1.1 * v.I_yy / 2], rtol=1e-15)


# ------------------------------------------------------------------------------------------ tire


@pytest.mark.parametrize("kind", KINDS)
def test_the_contact_tire_is_the_tendon_tire_while_every_wheel_is_on_the_road(kind):
    tendon = simulate(scenario(kind))
    contact = simulate(scenario(kind, tire={"model": "contact"}))
    for c in corners(kind):
        assert tendon[f"F_z_{c}"].min() > 500.0  # this scenario keeps every wheel on the road
        # -K_t r - C_t v - d m_us a0 with d = 1e-4: 1e-4 of the other forces on the wheel
        np.testing.assert_allclose(contact[f"F_z_{c}"], tendon[f"F_z_{c}"], rtol=0, atol=0.5, err_msg=c)
        assert np.abs(contact[f"z_u_{c}"] - tendon[f"z_u_{c}"]).max() < 1e-6
    assert np.abs(contact["z"] - tendon["z"]).max() < 1e-6
    assert np.all(contact[f"K_t_{corners(kind)[0]}"][contact["t"] >= 0.3] == 2 * 175500.0)


@pytest.mark.parametrize("kind", KINDS)
def test_the_contact_tire_at_rest_carries_each_corners_static_load(kind):
    tr = simulate(experiment(kind, tire={"model": "contact"}, controller={"type": "passive"}, sim={"duration": 1.0}))
    assert max(np.abs(tr[s]).max() for s in STATE_NAMES[kind]) < 1e-9  # m, rad, m/s, rad/s
    _, tire = static_loads_N(tr.config.vehicle, kind)
    for i, c in enumerate(corners(kind)):
        np.testing.assert_allclose(tr[f"F_z_{c}"], tire[i], rtol=0, atol=1e-4, err_msg=c)


def test_a_wheel_lifts_off_only_where_the_tendon_tire_would_pull_it_down():
    # a 3 cm pothole under the left wheels with the front-left tire and spring x50: that wheel leaves the road
    base = {
        "vehicle": {"type": "full_car"},
        "road": {"type": "pothole", "start": 0.2, "height": 0.03, "length": 0.5, "speed": 20.0, "track": "left"},
        "controller": {"type": "passive"},
        "sim": {"duration": 0.5, "initial_state": [0.0] * 14},
        "faults": [{"time": 0.1, "K_a_factor": 50.0, "K_t_factor": 50.0, "corner": "fl"}],
    }
    tendon = simulate(experiment_from_mapping(base))
    contact = simulate(experiment_from_mapping(dict(base, tire={"model": "contact"})))
    assert tendon["F_z_fl"].min() < -1000.0
    # until a tendon tire first pulls, the two are the same car (after, one wheel in the air moves the others)
    before = slice(0, int(np.argmax(np.any([tendon[f"F_z_{c}"] < 0 for c in corners("full_car")], axis=0))))
    assert before.stop > 100
    for c in corners("full_car"):
        fz = contact[f"F_z_{c}"]
        assert fz.min() >= 0.0, c  # never negative
        np.testing.assert_allclose(fz[before], tendon[f"F_z_{c}"][before], rtol=0, atol=0.5, err_msg=c)
        airborne = fz == 0.0
        if tendon[f"F_z_{c}"].min() > 0.0:  # a tire that never pulls never lifts off
            assert not airborne.any(), c
            continue
        assert airborne.sum() > 20, c
        assert (contact[f"z_u_{c}"][airborne] - contact[f"z_r_{c}"][airborne]).min() > 0.0  # above the road
        # in the air only where the tendon tire pulls, or just after (the wheel still coming down)
        first = int(np.argmax(tendon[f"F_z_{c}"] < 0))
        assert int(np.argmax(airborne)) >= first - 2, c
    assert (tendon["F_z_fr"].min() > 0.0) and (contact["F_z_fr"] > 0.0).all()
    # the first wheel leaves the road at the row the tendon tire would first pull (F_z < 0 there)
    lifted = np.any([contact[f"F_z_{c}"] == 0.0 for c in corners("full_car")], axis=0)
    assert abs(int(np.argmax(lifted)) - before.stop) <= 1


# ------------------------------------------------------------------------------------------ bump stops


@pytest.mark.parametrize("kind", KINDS)
def test_bump_stops_limit_every_corners_travel_with_the_configured_stiffness(kind):
    limit = 0.01
    for force in (3000.0, -3000.0):
        stop = simulate(
            experiment(
                kind,
                controller={"type": "constant", "force": force},
                sim={"duration": 1.5},
                suspension={"travel_limit": limit},
            )
        )
        for c in corners(kind):
            travel = stop[f"z_s_{c}"] - stop[f"z_u_{c}"]
            assert np.abs(travel).max() < 0.035, c  # free, 3000 N on K_a ~ 2e4 N/m is over 0.1 m
            fb = stop[f"F_bump_{c}"]
            assert np.all(fb[np.abs(travel) < limit] == 0.0)
            out = np.abs(travel) > limit
            assert out.sum() > 100 and np.all(np.sign(fb[out]) == -np.sign(force)), c
            # on the stop: |F_bump| = bump_stiffness (|L| - limit) + bump_damping d|L|/dt (direct solref, m_eff)
            on = np.abs(travel) > limit + 1e-3
            L = np.abs(travel[on])
            dL = np.sign(travel[on]) * (stop[f"dz_s_{c}"][on] - stop[f"dz_u_{c}"][on])
            np.testing.assert_allclose(np.abs(fb[on]), 200000.0 * (L - limit) + 1000.0 * dL, rtol=1e-3, atol=1.0)


# ------------------------------------------------------------------------------------------ the controllers


EVERYTHING = {
    "actuator": {"time_constant": TAU, "delay": 0.002, "rate_limit": 2e5},
    "sensors": {"noise_std": [1e-4] * 7 + [1e-3] * 7, "delay": 0.001},
    "tire": {"model": "contact"},
    "suspension": {"travel_limit": 0.08},
    "mismatch": {"m_s_factor": 1.2, "I_xx_factor": 1.1, "I_yy_factor": 1.1},
}


@pytest.mark.parametrize(
    "controller",
    [
        {"type": "passive"},
        {"type": "skyhook"},
        {"type": "lqr"},
        {"type": "lqr", "design": "vehicle"},
        {"type": "tsfnn"},
        pytest.param({"type": "hinf", "design": "vehicle"}, marks=pytest.mark.slow),
    ],
    ids=["passive", "skyhook", "lqr", "lqr-vehicle", "tsfnn", "hinf-vehicle"],
)
def test_the_controllers_run_on_the_non_ideal_full_car(controller):
    tr = simulate(scenario("full_car", duration=0.5, controller="passive", **EVERYTHING, controller_table=controller))
    assert tr.divergence is None
    if controller["type"] != "passive":
        for c in corners("full_car"):
            assert np.abs(tr[f"u_{c}"]).max() > 0.0
            assert np.abs(np.diff(tr[f"u_{c}"])).max() <= 2e5 * 0.0005 + 1e-9  # the rate limit, per actuator
            assert not np.array_equal(tr[f"u_{c}"], tr[f"u_cmd_{c}"])  # the lag and dead time between


def test_a_non_ideal_vehicle_run_folder_has_its_columns_with_units_and_runs_again(tmp_path):
    from tsfnn.config import load_experiment
    from tsfnn.runfolder import write_run
    from tsfnn.tablemeta import read_table_metadata

    cfg = scenario("full_car", duration=0.05, **EVERYTHING)
    traj = simulate(cfg)
    write_run(traj, cfg, tmp_path / "run", figures=False)
    units, _ = read_table_metadata(tmp_path / "run" / "trajectory.parquet")
    assert tuple(units) == traj.column_names
    assert units["theta_meas"] == "rad" and units["dz_u_rr_meas"] == "m/s" and units["F_bump_rl"] == "N"
    resolved = (tmp_path / "run" / "config.resolved.toml").read_text()
    assert "I_xx_factor = 1.1" in resolved
    assert load_experiment(tmp_path / "run" / "config.resolved.toml") == cfg  # it runs again as it ran


def test_a_mismatched_vehicle_in_a_pack_is_its_run_alone_bit_for_bit():
    from tsfnn.pack import SimulationPack, simulate_pack

    mismatch = {"m_s_factor": 1.3, "m_us_factor": 0.9, "I_xx_factor": 1.2, "I_yy_factor": 0.8}
    cfgs = [scenario("full_car", duration=0.3, mismatch=m) for m in ({}, mismatch)]
    SimulationPack([Simulation(c) for c in cfgs])  # they share one model (else simulate_pack runs each alone)
    for cfg, packed in zip(cfgs, simulate_pack(cfgs)):
        alone = simulate(cfg)
        for c in alone.column_names:
            assert alone[c].tobytes() == packed[c].tobytes(), c
    assert simulate(cfgs[0])["z"].tobytes() != simulate(cfgs[1])["z"].tobytes()
