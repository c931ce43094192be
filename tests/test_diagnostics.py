"""The divergence hint judges the integrator against the stiffest mode with the bump stops engaged
(tsfnn/diagnostics.py): a stop much stiffer than the suspension makes a run diverge whose free plant is well inside
the integrator's limit, and the hint names the stop and a time step inside the limit."""

import math

import numpy as np
import pytest

from tsfnn.config import experiment_from_mapping
from tsfnn.diagnostics import STABILITY_LIMITS, stability_hint, stiffest_mode, vehicle_hint, vehicle_stiffest_mode
from tsfnn.sim import simulate
from tsfnn.vehicles import make_plant

DT_S = 0.005  # a coarse step: the free plant's omega*dt is 0.35, a 5e7 N/m stop's 5.9 (RK4's limit 2.83)
BUMP_N_PER_M = 5e7
Z0_M = 0.011  # the chassis 1 mm into a 1 cm stop at t = 0 (25 J in a 5e7 N/m stop: a real motion stays small)


def _config(vehicle="quarter_car", dt=DT_S, suspension=None, plant=None):
    n = {"quarter_car": 4, "half_car": 8, "full_car": 14}[vehicle]
    mapping = {
        "controller": {"type": "passive"},
        "sim": {"dt": dt, "control_period": dt, "duration": 0.5, "initial_state": [Z0_M] + [0.0] * (n - 1)},
    }
    if vehicle != "quarter_car":
        mapping["vehicle"] = {"type": vehicle}
    if suspension is not None:
        mapping["suspension"] = suspension
    if plant is not None:
        mapping["plant"] = plant
    return experiment_from_mapping(mapping)


def _quarter_car_omega(m_s, m_us, K, K_t):
    """The higher natural frequency (rad/s) of the undamped 2-mass quarter car with suspension spring K: the larger
    root of w^4 - w^2 (K / m_s + (K + K_t) / m_us) + K K_t / (m_s m_us) = 0."""
    b, c = K / m_s + (K + K_t) / m_us, K * K_t / (m_s * m_us)
    return math.sqrt((b + math.sqrt(b * b - 4 * c)) / 2)


def test_the_quarter_cars_stiffest_mode_with_the_stop_engaged_is_the_2_mass_closed_form():
    p = _config().plant
    undamped = _config(
        plant={"C_a": 0.0, "C_t": 0.0},
        suspension={"travel_limit": 0.01, "bump_stiffness": BUMP_N_PER_M, "bump_damping": 0.0},
    )
    expected = _quarter_car_omega(p.m_s, p.m_us, p.K_a + BUMP_N_PER_M, p.K_t)
    assert stiffest_mode(undamped, 0.0)[0] == pytest.approx(expected, rel=1e-12)
    # the dampers (and the stop's own 1000 N s/m) move a lightly damped mode's |eig| in its fifth digit only
    damped = _config(suspension={"travel_limit": 0.01, "bump_stiffness": BUMP_N_PER_M})
    assert stiffest_mode(damped, 0.0)[0] == pytest.approx(expected, rel=1e-4)
    free = _config(plant={"C_a": 0.0, "C_t": 0.0})  # the stop left out: K_a alone
    assert stiffest_mode(free, 0.0)[0] == pytest.approx(_quarter_car_omega(p.m_s, p.m_us, p.K_a, p.K_t), rel=1e-12)


def test_a_quarter_car_diverging_on_a_stiff_stop_gets_a_hint_naming_the_stop_and_a_stable_dt():
    limit = STABILITY_LIMITS["RK4"]
    free = _config()
    assert "is inside RK4's limit" in stability_hint(free, 0.0) and "bump stops" not in stability_hint(free, 0.0)
    assert simulate(free).divergence is None
    stops = {"travel_limit": 0.01, "bump_stiffness": BUMP_N_PER_M}
    traj = simulate(_config(suspension=stops))
    assert traj.divergence is not None
    hint = traj.divergence.hint
    omega = stiffest_mode(_config(suspension=stops), 0.0)[0]
    assert omega * DT_S > limit
    assert f"stiffest mode omega = {omega:.4g} rad/s with the bump stops engaged" in hint, hint
    assert "suspension.bump_stiffness = 5e+07 N/m" in hint and "the stability limit of RK4" in hint, hint
    dt_max = float(hint.split("make sim.dt smaller than ")[1].split(" s")[0])
    assert dt_max == pytest.approx(limit / omega, rel=1e-2)
    stable = _config(dt=0.9 * dt_max, suspension=stops)  # the step the hint asks for runs through the same stop
    assert "with the bump stops engaged" in stability_hint(stable, 0.0)
    assert "is inside RK4's limit" in stability_hint(stable, 0.0)
    assert simulate(stable).divergence is None


def _stop_gram(car, corners):
    """J_a M^-1 J_a^T of the suspension tendons of ``corners``: k_bump times its largest eigenvalue is the
    stiffest mode's omega^2 to O(K / k_bump) as the stops stiffen (the stops' springs dominate M^-1 K)."""
    rows = car.J_a[[car.corner_names.index(c) for c in corners]]
    return rows @ np.diag(1.0 / car.mass_diag) @ rows.T


@pytest.mark.parametrize("vehicle", ["half_car", "full_car"])
def test_a_vehicles_stiffest_mode_counts_the_stops_at_the_corners_that_have_them(vehicle):
    bump = 1e9  # N/m: the asymptote's O(K / k_bump) is 1e-4
    config = _config(vehicle, suspension={"travel_limit_front": 0.01, "bump_stiffness_front": bump})
    car = make_plant(config)
    omega, corners = vehicle_stiffest_mode(car, config)
    front = tuple(c for c in car.corner_names if c.startswith("f"))
    assert corners == front
    assert omega == pytest.approx(math.sqrt(bump * np.linalg.eigvalsh(_stop_gram(car, front)).max()), rel=2e-4)
    assert omega > 3.0 * float(np.max(np.abs(np.linalg.eigvals(car.linear_model()[0]))))
    free = _config(vehicle)
    assert vehicle_stiffest_mode(make_plant(free), free) == (
        float(np.max(np.abs(np.linalg.eigvals(make_plant(free).linear_model()[0])))),
        (),
    )


def test_a_full_car_diverging_on_a_stiff_front_stop_gets_a_hint_naming_the_stop_and_a_stable_dt():
    limit = STABILITY_LIMITS["RK4"]
    free = _config("full_car")
    assert "is inside RK4's limit" in vehicle_hint(make_plant(free), free, passive_at=lambda: None)
    assert simulate(free).divergence is None
    stops = {"travel_limit_front": 0.01, "bump_stiffness_front": BUMP_N_PER_M, "travel_limit_rear": 0.5}
    config = _config("full_car", suspension=stops)
    traj = simulate(config)
    assert traj.divergence is not None
    hint = traj.divergence.hint
    omega, corners = vehicle_stiffest_mode(make_plant(config), config)
    assert corners == ("fl", "fr", "rl", "rr") and omega * DT_S > limit
    assert (
        f"stiffest mode of the full_car omega = {omega:.4g} rad/s with the bump stops engaged at fl, fr, rl, rr "
        "(suspension.bump_stiffness_front = 5e+07 N/m, suspension.bump_stiffness = 2e+05 N/m): omega*dt = "
    ) in hint, hint
    dt_max = float(hint.split("make sim.dt smaller than ")[1].split(" s")[0])
    assert dt_max == pytest.approx(limit / omega, rel=1e-2)
    stable = _config("full_car", dt=0.9 * dt_max, suspension=stops)
    assert "is inside RK4's limit" in vehicle_hint(make_plant(stable), stable, passive_at=lambda: None)
    assert simulate(stable).divergence is None
