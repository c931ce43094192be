"""Configuration: defaults are the paper's, overrides, one-line errors naming the key, round trip."""

import tomllib
from pathlib import Path

import pytest

from tsfnn.config import (
    ConfigError,
    ExperimentConfig,
    PlantConfig,
    apply_overrides,
    dumps_toml,
    experiment_from_mapping,
    load_experiment,
    parse_overrides,
    to_mapping,
)

PAPER = Path(__file__).resolve().parents[1] / "experiments" / "paper.toml"


def test_defaults_are_table_1():
    p = PlantConfig()
    assert (p.m_s, p.m_us, p.K_a, p.C_a, p.K_t, p.C_t, p.u_max) == (
        400.0,
        40.0,
        19960.0,
        1050.0,
        175500.0,
        1500.0,
        3000.0,
    )
    assert p.static_tire_load_N == pytest.approx(440 * 9.81)


def test_overrides_are_read_as_toml_and_reach_list_items():
    cfg = load_experiment(PAPER, ["sim.duration=2.5", 'controller.type="passive"', "faults.0.K_t_factor=10"])
    assert cfg.sim.duration == 2.5
    assert cfg.controller.TYPE == "passive"
    assert cfg.faults[0].K_t_factor == 10.0 and cfg.faults[0].K_a_factor == 50.0
    # a bare word is a string
    assert load_experiment(PAPER, ["controller.type=passive"]).controller.TYPE == "passive"
    # and an import path; a value that is neither TOML nor a word is an error naming the key
    assert parse_overrides(["controller.type=mine:Groundhook", "a.b=pkg.mod:C"]) == [
        ("controller.type", "mine:Groundhook"),
        ("a.b", "pkg.mod:C"),
    ]
    assert parse_overrides(["sim.duration=1.5"]) == [("sim.duration", 1.5)]  # TOML first
    with pytest.raises(ConfigError, match=r"^sim.integrator: value 'RK 4' is not a TOML value"):
        parse_overrides(["sim.integrator=RK 4"])


def test_setting_a_type_starts_its_table_afresh():
    data = {"controller": {"type": "constant", "force": 5.0}}
    out = apply_overrides(data, parse_overrides(["controller.start=1.0", "controller.type=passive"]))
    assert out["controller"] == {"type": "passive", "start": 1.0}
    assert data["controller"]["force"] == 5.0  # the input is not modified
    same = apply_overrides(data, parse_overrides(["controller.type=constant"]))
    assert same["controller"]["force"] == 5.0


def test_a_table_that_leaves_its_type_to_the_default_starts_afresh_too(tmp_path):
    """A [controller] without a type is the T-S FNN: --set controller.type drops its parameters as well."""
    path = tmp_path / "exp.toml"
    path.write_text("[controller]\neta = 0.002\n")
    assert load_experiment(path).controller.eta == 0.002
    assert load_experiment(path, ['controller.type="lqr"']).controller.TYPE == "lqr"
    assert load_experiment(path, ['controller.type="tsfnn"']).controller.eta == 0.002  # the same type: kept
    from tsfnn import api

    assert api.load_experiment(path, {"controller.type": "passive"}).controller.TYPE == "passive"


def test_a_table_value_is_copied_not_shared():
    # A sweep's grid value is one object for all its cases; a later key (a seed) must not write into it.
    road = {"type": "iso8608", "road_class": "C"}
    out = apply_overrides({}, [("road", road), ("road.seed", 3)])
    assert out["road"]["seed"] == 3 and "seed" not in road


@pytest.mark.parametrize(
    "overrides, key, words",
    [
        (["plant.m_s=-1"], "plant.m_s", "must be > 0"),
        (["plant.ms=400"], "plant.ms", "did you mean 'm_s'"),
        (["sim.control_period=0.0007"], "sim.control_period", "integer multiple"),
        (["sim.dt=5e-324"], "sim.control_period", "integer multiple"),  # control_period / dt = inf (hypothesis)
        (['sim.integrator="RK5"'], "sim.integrator", "must be one of"),
        (["sim.initial_state=[1, 2]"], "sim.initial_state", "4 items"),
        (['sim.duration="long"'], "sim.duration", "must be a number"),
        (["faults.0.time=-1"], "faults.0.time", ">= 0"),
        (["faults.3.time=1"], "faults.3", "no list item"),
        (["controller.type=lqrr"], "controller.type", "did you mean 'lqr'"),
        (["road.segments.1.length=0"], "road.segments.1.length", "must be >= 1e-6 m"),
        (["roads.type=flat"], "roads", "did you mean 'road'"),
        (["sim.duration"], "sim.duration", "section.key=value"),
    ],
)
def test_bad_values_get_one_line_errors_naming_the_key(overrides, key, words):
    with pytest.raises(ConfigError) as info:
        load_experiment(PAPER, overrides)
    message = str(info.value)
    assert "\n" not in message
    assert message.startswith(key) or info.value.key == key, message
    assert words in message


def test_an_index_into_a_list_the_experiment_does_not_have_is_named(tmp_path):
    # An experiment without faults: faults.0 is an item of an empty list, said as road.segments.5 is.
    plain = tmp_path / "plain.toml"
    plain.write_text("[sim]\nduration = 1.0\n")
    with pytest.raises(ConfigError) as info:
        load_experiment(plain, ["faults.0.K_t_factor=10"])
    assert str(info.value) == "faults.0: no list item '0' (the list has 0 items)"


def test_experiments_start_from_rest_unless_they_say_so(tmp_path):
    plain = tmp_path / "plain.toml"
    plain.write_text("[sim]\nduration = 1.0\n")
    assert load_experiment(plain).sim.initial_state == (0.0, 0.0, 0.0, 0.0)
    full = tmp_path / "full.toml"
    full.write_text('[vehicle]\ntype = "full_car"\n')
    assert load_experiment(full).sim.initial_state == (0.0,) * 14
    # the paper states its x0 (m, m/s, m, m/s)
    assert load_experiment(PAPER).sim.initial_state == (0.02, 0.02, 0.02, 0.02)


def test_missing_and_broken_files_are_config_errors(tmp_path):
    with pytest.raises(ConfigError, match="file not found"):
        load_experiment(tmp_path / "nope.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[sim\nduration = 1")
    with pytest.raises(ConfigError, match="invalid TOML"):
        load_experiment(bad)


def test_resolved_config_round_trips_through_toml():
    cfg = load_experiment(PAPER, ["controller.type=passive"])
    text = dumps_toml(to_mapping(cfg))
    again = experiment_from_mapping(tomllib.loads(text))
    assert again == cfg


def test_faults_must_be_in_time_order():
    with pytest.raises(ConfigError, match="faults: must be in time order"):
        experiment_from_mapping({"controller": {"type": "passive"}, "faults": [{"time": 2.0}, {"time": 1.0}]})


def test_default_experiment_is_valid():
    assert isinstance(experiment_from_mapping({"controller": {"type": "passive"}}), ExperimentConfig)


@pytest.mark.parametrize(
    "section, values, key",
    [
        ("sensors", {"sample_period": 0.0007}, "sensors.sample_period"),
        ("actuator", {"time_constant": 1e-5}, "actuator.time_constant"),
        ("actuator", {"delay": 100.0}, "actuator.delay"),
        ("sensors", {"delay": 100.0}, "sensors.delay"),
    ],
)
def test_checks_against_the_time_base_are_made_when_the_config_is_validated(section, values, key):
    # Not first in simulate(): a sweep must refuse such a case before any case runs.
    with pytest.raises(ConfigError, match=rf"^{key}:"):
        experiment_from_mapping({section: values})
