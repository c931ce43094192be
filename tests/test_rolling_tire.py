"""The rolling tire (tsfnn.rolling_tire): the envelope against its plain reference and against closed forms, the
MuJoCo height-field model against the envelope, and the tire in the loop."""

import dataclasses
import math

import numpy as np
import pytest
from scipy.integrate import cumulative_trapezoid

from tsfnn.config import ConfigError, PlantConfig, SimConfig, load_experiment
from tsfnn.road import make_road, road_config_from_mapping
from tsfnn.rolling_tire import envelope, envelope_reference, surface_hub_heights, surface_model
from tsfnn.sim import simulate

R = 0.30  # m


def _road(speed, *segments):
    return make_road(road_config_from_mapping({"type": "sequence", "speed": speed, "segments": list(segments)}))


ROCK_AND_POTHOLE = (  # the paper's two features, 0.7 m apart at 1 m/s
    {"type": "bump", "height": 0.03, "length": 0.3, "position": 0.5},
    {"type": "pothole", "height": 0.03, "length": 0.5, "position": 1.2},
)


def _rough(t):
    """A profile evaluated element by element (bit for bit whatever the array): 1 cm and 2 mm ripples, m and m/s."""
    w1, w2 = 2 * math.pi * 3.0, 2 * math.pi * 41.0
    return 0.01 * np.sin(w1 * t) + 0.002 * np.sin(w2 * t), 0.01 * w1 * np.cos(w1 * t) + 0.002 * w2 * np.cos(w2 * t)


@pytest.mark.parametrize("speed", [1.0, 20.0])
def test_envelope_equals_its_plain_reference(speed):
    t = np.arange(0.0, 2.0, 0.0005)[::37]  # uniform; every 37th step so that the reference stays quick
    fast = envelope(_rough, t, R, speed)
    slow = envelope_reference(_rough, t, R, speed)
    assert np.array_equal(fast[0], slow[0]) and np.array_equal(fast[1], slow[1])
    # on an ISO road too, whose harmonic sum differs in its last bits with the length of the array it is given
    road = make_road(road_config_from_mapping({"type": "iso8608", "road_class": "D", "speed": speed, "seed": 3}))
    fast, slow = envelope(road.sample, t, R, speed), envelope_reference(road.sample, t, R, speed)
    np.testing.assert_allclose(fast[0], slow[0], rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(fast[1], slow[1], rtol=1e-9, atol=1e-9)


def test_a_radius_below_the_spacing_is_the_profile_bit_for_bit():
    road = _road(20.0, *ROCK_AND_POTHOLE)
    t = np.arange(0.0, 0.2, 0.0005)
    z, dz = envelope(road.sample, t, 1e-3, 20.0)  # v dt / 2 = 5 mm > 1 mm
    z0, dz0 = road.sample(t)
    assert np.array_equal(z, z0) and np.array_equal(dz, dz0)


def test_a_step_is_met_before_the_contact_centre_reaches_it():
    # A step up of h < R at s0: the circle touches the edge when its centre is xi before it, at the height
    # h - R + sqrt(R^2 - xi^2) (and never below the flat road).
    h, s0, v = 0.05, 1.0, 1.0
    road = _road(v, {"type": "step", "height": h, "position": s0})
    t = np.arange(0.0, 2.0, 0.0005)
    z, _ = envelope(road.sample, t, R, v, spacing_m=1e-5)
    xi = np.clip(s0 - v * t, 0.0, None)  # m before the edge
    closed = np.where(xi < R, np.maximum(h - R + np.sqrt(np.maximum(R * R - xi * xi, 0.0)), 0.0), 0.0)
    np.testing.assert_allclose(z, closed, rtol=0, atol=1e-5)  # the edge's first-order error: slope x spacing
    assert z[np.searchsorted(t, (s0 - 0.1) / v)] > 0.03  # 0.1 m before the edge the wheel has climbed 3.3 cm


def test_a_pit_narrower_than_the_wheel_is_bridged():
    # A pit of width w and depth 0.05 m > R - sqrt(R^2 - (w/2)^2): the wheel rests on both edges.
    w, v = 0.2, 1.0
    road = _road(v, {"type": "step", "height": -0.05, "position": 1.0, "length": w})
    t = np.arange(0.0, 2.0, 0.0005)
    z, _ = envelope(road.sample, t, R, v, spacing_m=1e-5)
    assert z.min() == pytest.approx(-(R - math.sqrt(R * R - (w / 2) ** 2)), abs=1e-5)  # -17.2 mm, not -50
    z_point, _ = road.sample(t)
    assert z_point.min() == pytest.approx(-0.05)


def test_the_rate_is_the_roads_rate_at_the_touching_point():
    # Envelope theorem: dz_env/dt = dz_r at the maximising point. The envelope is continuous (kinks where the
    # contact point jumps, no steps), so the rate integrates to the envelope itself.
    v = 20.0
    road = _road(v, *ROCK_AND_POTHOLE)
    t = np.arange(0.0, 0.12, 0.00005)
    z, dz = envelope(road.sample, t, R, v, spacing_m=1e-4)
    assert np.abs(dz).max() > 1.0  # m/s: the rock at 20 m/s
    # within the trapezoid's error at the kinks, about (rate jump) dt / 8 each: 4e-5 m at the rock's foot; the rate
    # under the contact centre instead would miss by centimetres (it is 0 while the wheel already climbs)
    np.testing.assert_allclose(z - z[0], cumulative_trapezoid(dz, t, initial=0.0), rtol=0, atol=2e-4)


def _quasi_static(K_t_factor=100.0):
    plant = dataclasses.replace(PlantConfig(), K_t=PlantConfig().K_t * K_t_factor)
    return plant, SimConfig()


def test_the_height_field_model_follows_the_envelope_within_a_millimetre():
    # The physics check: a MuJoCo sphere on a height field of the profile, driven at 1 m/s with the tire x100,
    # carries the hub along the envelope (the quasi-static validation; measured 0.52 mm at the rock's foot,
    # where the rigid circle meets the flank at once).
    v, cell = 1.0, 0.005
    plant, sim = _quasi_static()
    road = _road(v, *ROCK_AND_POTHOLE)
    s = np.arange(-0.5, 2.5 + cell / 2, cell)
    model = surface_model(plant, sim, s, road.sample(s / v)[0], R, ring_mass_kg=4.0)
    t = np.arange(0.0, 1.9 / v, sim.dt)
    z_u = surface_hub_heights(model, v, t)
    z_env, _ = envelope_reference(road.sample, t[::10], R, v, spacing_m=0.0005)
    assert np.abs(z_u[::10] - z_env).max() < 1e-3
    # The crests are reached (the rock's crest is convex; the pothole's bottom has a radius of curvature of
    # 0.42 m > R), but the wheel climbs the rock 19 mm before its foot, where the contact centre still reads 0.
    assert z_env.max() == pytest.approx(0.03, abs=1e-6) and z_env.min() == pytest.approx(-0.03, abs=1e-6)
    early = (t[::10] > 0.47) & (t[::10] < 0.5)
    assert z_env[early].max() > 1e-3 and road.sample(t[::10][early])[0].max() == 0.0


def _experiment(tmp_path, tire, duration=1.9, speed=1.0, K_t=PlantConfig().K_t * 100):
    segments = "".join(
        f'\n[[road.segments]]\ntype = "{s["type"]}"\nheight = {s["height"]}\nlength = {s["length"]}\n'
        f"position = {s['position']}\n"
        for s in ROCK_AND_POTHOLE
    )
    path = tmp_path / f"{tire.replace('=', '_').replace(' ', '')}.toml"
    path.write_text(
        f'[controller]\ntype = "passive"\n[plant]\nK_t = {K_t}\n[sim]\nduration = {duration}\n'
        f"initial_state = [0.0, 0.0, 0.0, 0.0]\n[tire]\n{tire}\n"
        f'[road]\ntype = "sequence"\nspeed = {speed}\n{segments}'
    )
    return load_experiment(path)


def test_the_rolling_tire_in_the_loop_follows_the_locus(tmp_path):
    traj = simulate(_experiment(tmp_path, 'model = "rolling"'))
    c = traj.columns
    road = _road(1.0, *ROCK_AND_POTHOLE)
    z_env, _ = envelope_reference(road.sample, c["t"][::10], R, 1.0, spacing_m=0.0005)
    assert np.abs(c["z_u"][::10] - z_env).max() < 1e-3
    point = simulate(_experiment(tmp_path, 'model = "contact"'))
    early = (c["t"] > 0.47) & (c["t"] < 0.5)  # before the rock's foot: the wheel climbs, the point does not
    assert c["z_u"][early].max() > 1e-3 and np.abs(point.columns["z_u"][early]).max() < 1e-4


def test_a_tiny_radius_is_the_contact_tire_bit_for_bit(tmp_path):
    rolling = simulate(_experiment(tmp_path, 'model = "rolling"\nradius = 0.0001', speed=20.0, K_t=175500.0))
    contact = simulate(_experiment(tmp_path, 'model = "contact"', speed=20.0, K_t=175500.0))
    for name in ("z_s", "z_u", "F_z", "z_r", "dz_r"):
        assert np.array_equal(rolling.columns[name], contact.columns[name]), name


@pytest.mark.parametrize("radius", [0.0, -0.3, 1.5, float("nan")])
def test_a_bad_radius_is_refused_naming_the_key(tmp_path, radius):
    with pytest.raises(ConfigError, match=r"tire\.radius"):
        _experiment(tmp_path, f'model = "rolling"\nradius = {radius}')


def test_a_radius_is_the_rolling_tires_alone(tmp_path):
    with pytest.raises(ConfigError, match=r'tire\.radius: only model = "rolling" has a radius'):
        _experiment(tmp_path, 'model = "contact"\nradius = 0.25')
    from tsfnn.configtools import to_mapping

    assert to_mapping(_experiment(tmp_path, 'model = "contact"').tire) == {"model": "contact"}
    assert to_mapping(_experiment(tmp_path, 'model = "rolling"').tire) == {"model": "rolling", "radius": 0.3}


def test_a_segment_at_another_speed_than_the_quarter_cars_road_is_refused_with_the_rolling_tire():
    # The locus is taken at road.speed: a rock passing at 20 m/s read at 10 m/s is met 6 ms early (twice the wheel).
    from tsfnn.config import experiment_from_mapping

    rock = {**ROCK_AND_POTHOLE[0], "speed": 20.0}
    road = {"type": "sequence", "speed": 10.0, "segments": [rock]}
    with pytest.raises(
        ConfigError, match=r"road\.segments\.0\.speed: must be road\.speed = 10\.0 m/s with the rolling"
    ):
        experiment_from_mapping({"road": road, "tire": {"model": "rolling"}})
    assert experiment_from_mapping({"road": road, "tire": {"model": "contact"}}).road.segments[0].speed == 20.0
    same = {"type": "sequence", "speed": 20.0, "segments": [rock, ROCK_AND_POTHOLE[1]]}  # the pothole inherits 20
    assert experiment_from_mapping({"road": same, "tire": {"model": "rolling"}}).tire.model == "rolling"


# --------------------------------------------------------------------------------------------- the half and full car


def _vehicle_experiment(kind, tire, *, speed=1.0, K_t=PlantConfig().K_t * 100, duration=None):
    """The rock under the left track and the pothole under both, at ``speed``; the passive car with every tire's
    K_t = ``K_t`` (N/m), long enough for the rear wheels to pass both."""
    from tsfnn.config import experiment_from_mapping

    n = {"half_car": 8, "full_car": 14}[kind]
    rock, pothole = ({**ROCK_AND_POTHOLE[0], "track": "left"}, {**ROCK_AND_POTHOLE[1], "track": "both"})
    lag = (1.011 + 1.803) / speed  # s, the default sedan's rear wheels behind the front ones
    return experiment_from_mapping(
        {
            "vehicle": {"type": kind, "speed": speed, "K_t_front": K_t, "K_t_rear": K_t},
            "controller": {"type": "passive"},
            "road": {"type": "sequence", "speed": speed, "segments": [rock, pothole]},
            "sim": {"duration": duration or 1.9 / speed + lag, "initial_state": [0.0] * n},
            "tire": tire,
        }
    )


@pytest.mark.parametrize("kind", ["half_car", "full_car"])
def test_every_wheel_of_a_vehicle_follows_the_locus_over_its_own_track(kind):
    # Quasi-static (1 m/s, the tires x100): each hub rides the envelope of the profile under its own wheel, the
    # front wheels at t and the rear ones (a + b) / v later; the right wheels see the pothole and not the rock.
    config = _vehicle_experiment(kind, {"model": "rolling"})
    c = simulate(config).columns
    t = c["t"][::10]
    road = make_road(config.road, config.vehicle.track_front)
    lag = config.vehicle.rear_lag_s
    from tsfnn.vehicle_interface import CORNER_TRACK, CORNERS

    for corner in CORNERS[kind]:
        tc = t - (lag if corner.startswith("r") else 0.0)
        z_env, _ = envelope_reference(
            lambda tt, tr=CORNER_TRACK[corner]: road.sample_track(tt, tr), tc, R, 1.0, spacing_m=0.0005
        )
        assert np.abs(c[f"z_u_{corner}"][::10] - z_env).max() < 1e-3, corner
        crest = 0.03 if CORNER_TRACK[corner] == "left" else 0.0  # m: the rock is under the left track alone
        # (sampled 5 mm apart: a rear wheel's crest falls between samples, 1.2 um below it)
        assert z_env.max() == pytest.approx(crest, abs=1e-5) and z_env.min() == pytest.approx(-0.03, abs=1e-5)
    # the front-left wheel climbs the rock before its foot, where the contact centre still reads 0 (0.5 m at 1 m/s)
    point = simulate(_vehicle_experiment(kind, {"model": "contact"})).columns
    first = CORNERS[kind][0]
    early = (c["t"] > 0.47) & (c["t"] < 0.5)
    assert c[f"z_u_{first}"][early].max() > 1e-3 and np.abs(point[f"z_u_{first}"][early]).max() < 1e-4


def test_a_tiny_radius_is_the_vehicles_contact_tire_bit_for_bit():
    kw = {"speed": 20.0, "K_t": PlantConfig().K_t, "duration": 0.4}
    rolling = simulate(_vehicle_experiment("full_car", {"model": "rolling", "radius": 0.0001}, **kw)).columns
    contact = simulate(_vehicle_experiment("full_car", {"model": "contact"}, **kw)).columns
    assert np.abs(contact["F_z_rl"]).max() > 0  # the rear wheels pass the rock and the pothole too
    for name in contact:
        assert np.array_equal(rolling[name], contact[name]), name
