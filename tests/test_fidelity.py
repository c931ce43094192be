"""The non-ideal plant: each non-ideality at zero strength is the ideal run, and each against theory."""

import numpy as np
import pytest

from tsfnn.config import ConfigError, experiment_from_mapping
from tsfnn.sim import BUMP_COLUMN, COLUMNS, MEASURED_COLUMNS, simulate

X0 = [0.02, 0.02, 0.02, 0.02]  # the paper's initial state (m, m/s, m, m/s)

TAU = 1.0 / 60.0  # s, a hydraulic actuator


def experiment(**sections):
    data = {
        "controller": {"type": "constant", "force": 1000.0},
        "road": {"type": "flat"},
        "sim": {"duration": 0.2, "initial_state": [0.0, 0.0, 0.0, 0.0]},
    }
    data.update(sections)
    return experiment_from_mapping(data)


def scenario(**sections):
    """A short scenario that exercises everything: a sine road, a stiffening fault, a feedback controller."""
    data = {
        "controller": {"type": "skyhook"},
        "road": {"type": "sine", "amplitude": 0.01, "frequency": 2.0},
        "sim": {"duration": 0.6, "initial_state": X0},
        "faults": [{"time": 0.3, "K_a_factor": 50.0, "K_t_factor": 50.0}],
    }
    data.update(sections)
    return experiment_from_mapping(data)


def assert_same_run(a, b, tol=0.0):
    for c in COLUMNS:
        if tol == 0.0:
            assert a[c].tobytes() == b[c].tobytes(), c
        else:
            np.testing.assert_allclose(a[c], b[c], rtol=0, atol=tol, err_msg=c)


# ------------------------------------------------------------------------------------------ zero strength = ideal


@pytest.mark.parametrize(
    "sections",
    [
        {
            "sensors": {"enabled": True}
        },  # the measured path with no noise, no quantisation, no delay, every control step
        {"actuator": {"rate_limit": 1e12}},  # a slew that any command reaches in one step
        {"suspension": {"travel_limit": 5.0}},  # bump stops that are never touched
    ],
    ids=["sensors", "rate_limit", "travel_limit"],
)
def test_each_non_ideality_at_zero_strength_is_the_ideal_run_bit_for_bit(sections):
    ideal = simulate(scenario())
    other = simulate(scenario(**sections))
    assert_same_run(ideal, other)


def test_zero_lag_and_zero_delay_are_the_ideal_plant():
    cfg = scenario(actuator={"time_constant": 0.0, "delay": 0.0})
    assert cfg.actuator.ideal
    assert_same_run(simulate(scenario()), simulate(cfg))


def test_ideal_trajectory_has_exactly_the_contract_columns():
    assert simulate(scenario()).column_names == COLUMNS
    tr = simulate(scenario(sensors={"enabled": True}, suspension={"travel_limit": 5.0}))
    assert tr.column_names == COLUMNS + MEASURED_COLUMNS + (BUMP_COLUMN,)


# ------------------------------------------------------------------------------------------ actuator


def test_lag_step_response_is_the_first_order_solution():
    # MuJoCo's filter d(act)/dt = (ctrl - act) / tau is integrated by RK4 with the mechanics (ctrl held over a
    # step): act_{k+1} = act_k + (F - act_k) (1 - P(h / tau)), P the degree-4 Taylor polynomial of exp(-h / tau).
    # Per step the error against exp is (h / tau)^5 / 120 = 2e-10 of the remaining gap; measured 2.5e-6 N of 1000 N.
    tr = simulate(experiment(actuator={"time_constant": TAU}))
    t = tr["t"]
    np.testing.assert_allclose(tr["u"], 1000.0 * (1.0 - np.exp(-t / TAU)), rtol=0, atol=1e-5)
    assert np.all(tr["u_cmd"] == 1000.0)


def test_delay_is_exact_on_a_step():
    tr = simulate(
        experiment(actuator={"delay": 0.005}, controller={"type": "constant", "force": 1000.0, "start": 0.01})
    )
    t = tr["t"]
    on = t >= 0.015 - 1e-12
    assert np.all(tr["u"][on] == 1000.0) and np.all(tr["u"][~on] == 0.0)
    assert np.all(tr["u_cmd"][t >= 0.01 - 1e-12] == 1000.0)


def test_rate_limit_is_exact_on_a_step():
    rate = 1e5  # N/s: 50 N per 0.5 ms step, 1000 N in 10 ms
    tr = simulate(experiment(actuator={"rate_limit": rate}))
    k = np.arange(len(tr))
    np.testing.assert_allclose(tr["u"], np.minimum(1000.0, rate * 0.0005 * (k + 1)), rtol=0, atol=1e-9)
    assert np.abs(np.diff(tr["u"])).max() <= rate * 0.0005 + 1e-9


def test_delay_rate_limit_and_lag_compose():
    tr = simulate(experiment(actuator={"delay": 0.002, "rate_limit": 1e5, "time_constant": TAU}))
    assert np.all(tr["u"][tr["t"] < 0.002 - 1e-12] == 0.0) and tr["u"][4] > 0.0
    assert 0.0 < tr["u"][-1] < 1000.0 and np.all(np.diff(tr["u"]) >= 0)


# ------------------------------------------------------------------------------------------ sensors


def test_sensor_noise_has_the_configured_std_and_the_seed_fixes_it():
    std = np.array([1e-3, 1e-2, 2e-3, 2e-2])
    cfg = experiment(
        sensors={"noise_std": std.tolist()}, controller={"type": "passive"}, sim={"duration": 5.0, "initial_state": X0}
    )
    a, b = simulate(cfg), simulate(cfg)
    # sampled at every control step (1 ms): 5000 samples, held for two physics rows each
    err = np.column_stack([a[m][::2] - a[c][::2] for m, c in zip(MEASURED_COLUMNS, ("z_s", "dz_s", "z_u", "dz_u"))])
    measured = err.std(axis=0)
    # the sample std of 5000 normals is within 5 % of sigma with probability ~1 - 1e-6
    np.testing.assert_allclose(measured, std, rtol=0.05)
    assert np.abs(err.mean(axis=0)).max() < 4 * std.max() / np.sqrt(5000)
    for c in MEASURED_COLUMNS:
        assert a[c].tobytes() == b[c].tobytes()
    other = simulate(
        experiment(
            sensors={"noise_std": std.tolist()},
            controller={"type": "passive"},
            sim={"duration": 5.0, "seed": 1, "initial_state": X0},
        )
    )
    assert other["z_s_meas"].tobytes() != a["z_s_meas"].tobytes()


def test_measured_state_is_what_the_controller_sees():
    # skyhook uses dz_s: with a quantised, delayed, slowly sampled dz_s its force follows the measured state
    cfg = scenario(sensors={"quantization": [1e-3, 1e-2, 1e-3, 1e-2], "delay": 0.003, "sample_period": 0.002})
    tr = simulate(cfg)
    q = tr["dz_s_meas"] / 1e-2
    np.testing.assert_allclose(q, np.round(q), atol=1e-9)  # on the quantisation grid
    # a sample is taken every 2 ms (4 rows) and seen 3 ms later: at t = 10 ms the 6 ms sample, held
    t = tr["t"]
    i = int(np.argmin(np.abs(t - 0.010)))
    j = int(np.argmin(np.abs(t - 0.006)))
    assert tr["z_s_meas"][i] == pytest.approx(np.round(tr["z_s"][j] / 1e-3) * 1e-3, abs=1e-12)
    assert not np.array_equal(tr["u"], simulate(scenario())["u"])


def test_sensors_read_the_current_state_not_the_last_step():
    tr = simulate(scenario(sensors={"enabled": True}))
    for m, c in zip(MEASURED_COLUMNS, ("z_s", "dz_s", "z_u", "dz_u")):
        # every control step (even rows) the measurement is the true state at that instant, exactly
        assert tr[m][::2].tobytes() == tr[c][::2].tobytes(), m


# ------------------------------------------------------------------------------------------ tire


def test_contact_tire_matches_the_tendon_tire_while_in_contact():
    faults = [{"time": 0.3, "K_a_factor": 5.0, "K_t_factor": 2.0}]  # the fault re-anchors the contact too
    tendon = simulate(scenario(faults=faults))
    contact = simulate(scenario(faults=faults, tire={"model": "contact"}))
    assert tendon["F_z"].min() > 900.0  # this scenario keeps the wheel on the road
    # The contact force is -K_t r - C_t v - d m_us a0 with d = 1e-4: 1e-4 of the other forces on the wheel.
    np.testing.assert_allclose(contact["F_z"], tendon["F_z"], rtol=0, atol=0.5)  # N (measured 0.15)
    err = np.abs(contact.state - tendon.state).max(axis=0)
    assert err[0] < 1e-6 and err[2] < 1e-6  # m (measured 1.2e-7, 3.7e-7)
    assert err[1] < 1e-5 and err[3] < 1e-4  # m/s (measured 1.5e-6, 1.7e-5)
    assert np.all(contact["K_t"][contact["t"] >= 0.3] == 2 * 175500.0)


def test_contact_tire_is_static_at_qpos_zero():
    tr = simulate(
        experiment(
            tire={"model": "contact"},
            controller={"type": "passive"},
            sim={"duration": 1.0, "initial_state": [0, 0, 0, 0]},
        )
    )
    assert np.abs(tr.state).max() < 1e-9  # m, m/s (measured 3e-10)
    np.testing.assert_allclose(tr["F_z"], 440 * 9.81, rtol=0, atol=1e-5)  # N (measured 2e-6)


def test_a_wheel_that_lifts_off_shows_zero_normal_force_not_a_negative_one():
    # A 3 cm pothole at 20 m/s with a x50 tire: the tendon tire pulls the wheel down into it (F_z < 0).
    road = {"type": "pothole", "start": 0.2, "height": 0.03, "length": 0.5, "speed": 20.0}
    base = dict(
        road=road,
        controller={"type": "passive"},
        sim={"duration": 0.5, "initial_state": X0},
        faults=[{"time": 0.1, "K_a_factor": 50.0, "K_t_factor": 50.0}],
    )
    tendon = simulate(experiment_from_mapping(base))
    contact = simulate(experiment_from_mapping(dict(base, tire={"model": "contact"})))
    assert tendon["F_z"].min() < -1000.0
    assert contact["F_z"].min() == 0.0  # never negative
    airborne = contact["F_z"] == 0.0
    assert airborne.sum() > 20
    # in the air the wheel is above the road by more than the spring's unloaded anchor
    gap = contact["z_u"][airborne] - contact["z_r"][airborne]
    assert gap.min() > 0.0
    # until the tendon tire first pulls, the two are the same tire
    before = slice(0, int(np.argmax(tendon["F_z"] < 0)))
    np.testing.assert_allclose(contact["F_z"][before], tendon["F_z"][before], rtol=0, atol=0.5)


# ------------------------------------------------------------------------------------------ bump stops


def test_bump_stops_limit_the_travel_and_report_their_force():
    limit = 0.01
    for force in (3000.0, -3000.0):
        free = simulate(
            experiment(
                controller={"type": "constant", "force": force}, sim={"duration": 0.5, "initial_state": [0, 0, 0, 0]}
            )
        )
        stop = simulate(
            experiment(
                controller={"type": "constant", "force": force},
                sim={"duration": 3.0, "initial_state": [0, 0, 0, 0]},
                suspension={"travel_limit": limit},
            )
        )
        travel_free = np.abs(free["z_s"] - free["z_u"]).max()
        travel = stop["z_s"] - stop["z_u"]
        assert travel_free > 0.1 and np.abs(travel).max() < 0.035
        # the stop acts only beyond the limit, against the travel
        fb = stop[BUMP_COLUMN]
        assert np.all(fb[np.abs(travel) < limit] == 0.0)
        assert np.sign(fb[np.abs(travel) > limit]).tolist() == [-np.sign(force)] * int((np.abs(travel) > limit).sum())
        # on the stop: |F_bump| = bump_stiffness (|L| - limit) + bump_damping d|L|/dt (the direct solref mapping)
        on = np.abs(travel) > limit + 1e-3
        L = np.abs(travel[on])
        dL = np.sign(travel[on]) * (stop["dz_s"][on] - stop["dz_u"][on])
        np.testing.assert_allclose(np.abs(fb[on]), 200000.0 * (L - limit) + 1000.0 * dL, rtol=1e-3, atol=1.0)


# ------------------------------------------------------------------------------------------ config


@pytest.mark.parametrize(
    "section, key, value",
    [
        ("actuator", "time_constant", -0.01),
        ("actuator", "delay", -1.0),
        ("actuator", "rate_limit", 0.0),
        ("sensors", "delay", -0.001),
        ("sensors", "sample_period", -1.0),
        ("suspension", "travel_limit", -0.1),
        ("suspension", "bump_stiffness", 0.0),
        ("tire", "model", "rigid"),
    ],
)
def test_config_errors_name_the_key(section, key, value):
    with pytest.raises(ConfigError) as err:
        experiment(**{section: {key: value}})
    assert str(err.value).startswith(f"{section}.{key}:")


def test_config_errors_against_the_time_base_name_the_key():
    with pytest.raises(ConfigError, match=r"^sensors\.sample_period:"):
        simulate(experiment(sensors={"sample_period": 0.0007}))
    with pytest.raises(ConfigError, match=r"^actuator\.time_constant:"):
        simulate(experiment(actuator={"time_constant": 1e-5}))
    with pytest.raises(ConfigError, match=r"^sensors\.noise_std\.1:"):
        experiment(sensors={"noise_std": [0.0, -1.0, 0.0, 0.0]})
