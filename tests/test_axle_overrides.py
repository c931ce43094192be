"""The per-axle overrides ``<key>_front`` / ``<key>_rear`` of ``[actuator]`` and ``[suspension]`` on the half and
full car: each corner's actuator and bump stops follow its own axle's values, against the closed forms of
tests/test_vehicle_fidelity.py; the overrides are refused by name where they mean nothing or are out of range, and
survive the resolved config."""

from __future__ import annotations

import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest
from test_vehicle_fidelity import FORCES, KINDS, Forces, experiment  # the vehicles' closed-form set-up

from tsfnn.config import (
    CORNERS,
    ActuatorConfig,
    SuspensionConfig,
    axle_of,
    dumps_toml,
    load_experiment,
    to_mapping,
)
from tsfnn.sim import ideal_plant, simulate

ROOT = Path(__file__).resolve().parents[1]
DT = 0.0005  # s, the default sim.dt


def front(c: str) -> bool:
    return c.startswith("f")


# ------------------------------------------------------------------------------------------ the sections


def test_each_corner_reads_its_axles_plain_values():
    act = ActuatorConfig(time_constant=0.01, delay=0.002, rate_limit_front=1e5, delay_rear=0.004)
    for c in ("f", "fl", "fr"):
        assert axle_of(c) == "front"
        assert act.at_corner(c) == ActuatorConfig(time_constant=0.01, delay=0.002, rate_limit=1e5)
    for c in ("r", "rl", "rr"):
        assert axle_of(c) == "rear"
        assert act.at_corner(c) == ActuatorConfig(time_constant=0.01, delay=0.004)
    assert act.at_corner("") is act  # the quarter car's one corner: the section as written
    sus = SuspensionConfig(travel_limit=0.05, bump_stiffness_rear=4e5)
    assert sus.at_corner("fl") == SuspensionConfig(travel_limit=0.05)
    assert sus.at_corner("rr") == SuspensionConfig(travel_limit=0.05, bump_stiffness=4e5)
    assert sus.overrides() == ("bump_stiffness_rear",) and act.overrides() == ("rate_limit_front", "delay_rear")


def test_without_overrides_the_resolved_sections_are_what_they_were():
    # the case ids (config_hash) and config.resolved.toml of every existing experiment hang on these mappings
    assert to_mapping(ActuatorConfig()) == {"time_constant": 0.0, "rate_limit": None, "delay": 0.0}
    assert to_mapping(SuspensionConfig()) == {"travel_limit": None, "bump_stiffness": 200000.0, "bump_damping": 1000.0}
    assert to_mapping(ActuatorConfig(delay_rear=0.01)) == {
        "time_constant": 0.0,
        "rate_limit": None,
        "delay": 0.0,
        "delay_rear": 0.01,
    }


def test_an_axle_is_unlimited_only_where_neither_the_section_nor_its_override_limits_it():
    assert SuspensionConfig(travel_limit_front=0.01).at_corner("r").travel_limit is None
    assert SuspensionConfig(travel_limit=0.02, travel_limit_front=0.01).at_corner("r").travel_limit == 0.02
    assert ActuatorConfig(rate_limit_rear=1e5).at_corner("f").rate_limit is None
    assert not ActuatorConfig(rate_limit_rear=1e5).ideal and SuspensionConfig(travel_limit_rear=0.1).limited
    # overrides at both axles decide alone: the section's own value is then at no corner
    assert ActuatorConfig(delay=0.01, delay_front=0.0, delay_rear=0.0).ideal


@pytest.mark.parametrize(
    "section, key, value",
    [
        ("actuator", "time_constant_front", 0.01),
        ("actuator", "time_constant_rear", 0.01),
        ("actuator", "rate_limit_front", 1e5),
        ("actuator", "rate_limit_rear", 1e5),
        ("actuator", "delay_front", 0.002),
        ("actuator", "delay_rear", 0.002),
        ("suspension", "travel_limit_front", 0.05),
        ("suspension", "travel_limit_rear", 0.05),
    ],
)
def test_an_override_alone_makes_the_plant_non_ideal(section, key, value):
    from tsfnn.pack import pack_key

    cfg, ideal = experiment("full_car", **{section: {key: value}}), experiment("full_car")
    assert not ideal_plant(cfg) and ideal_plant(ideal) and pack_key(ideal) is not None
    assert pack_key(cfg) is not None and pack_key(cfg) != pack_key(ideal)  # packs of that structure


# ------------------------------------------------------------------------------------------ against theory


@pytest.mark.parametrize("kind", KINDS)
def test_each_axles_lag_is_the_first_order_solution_of_its_own_tau(kind):
    tau_f, tau_r = 1.0 / 60.0, 1.0 / 25.0  # s; the section's 0.1 s is at no corner
    tr = simulate(
        experiment(kind, actuator={"time_constant": 0.1, "time_constant_front": tau_f, "time_constant_rear": tau_r})
    )
    t = tr["t"]
    for c in CORNERS[kind]:
        tau = tau_f if front(c) else tau_r
        np.testing.assert_allclose(tr[f"u_{c}"], 1000.0 * (1.0 - np.exp(-t / tau)), rtol=0, atol=1e-5, err_msg=c)
    # one override: the other axle keeps the section's
    tr = simulate(experiment(kind, actuator={"time_constant": tau_f, "time_constant_rear": tau_r}))
    for c in CORNERS[kind]:
        tau = tau_f if front(c) else tau_r
        np.testing.assert_allclose(tr[f"u_{c}"], 1000.0 * (1.0 - np.exp(-t / tau)), rtol=0, atol=1e-5, err_msg=c)


@pytest.mark.parametrize("kind", KINDS)
def test_overrides_equal_to_the_section_are_the_sections_run_bit_for_bit(kind):
    plain = {
        "actuator": {"time_constant": 0.01, "delay": 0.002, "rate_limit": 2e5},
        "suspension": {"travel_limit": 0.01},
    }
    both = {
        "actuator": {f"{k}_{a}": v for k, v in plain["actuator"].items() for a in ("front", "rear")},
        "suspension": {"travel_limit_front": 0.01, "travel_limit_rear": 0.01},
    }
    a = simulate(experiment(kind, sim={"duration": 0.5}, controller={"type": "constant", "force": 3000.0}, **plain))
    b = simulate(experiment(kind, sim={"duration": 0.5}, controller={"type": "constant", "force": 3000.0}, **both))
    assert a.column_names == b.column_names
    for c in a.column_names:
        assert a[c].tobytes() == b[c].tobytes(), c


@pytest.mark.parametrize("kind", KINDS)
def test_a_rear_dead_time_shifts_only_the_rear(kind):
    delay = 0.005  # s, 10 steps
    tr = simulate(experiment(kind, actuator={"delay_rear": delay}), controller=Forces(FORCES[kind]))
    on = tr["t"] >= delay - 1e-12
    for c, f in zip(CORNERS[kind], FORCES[kind]):
        if front(c):
            assert np.all(tr[f"u_{c}"] == f), c  # no dead time: the force from the first row
        else:
            assert np.all(tr[f"u_{c}"][on] == f) and np.all(tr[f"u_{c}"][~on] == 0.0), c
        assert np.all(tr[f"u_cmd_{c}"] == f)


@pytest.mark.parametrize("kind", KINDS)
def test_a_front_rate_limit_slews_only_the_front_at_its_slope(kind):
    rate = 1e5  # N/s: 50 N per 0.5 ms step
    tr = simulate(experiment(kind, actuator={"rate_limit_front": rate}), controller=Forces(FORCES[kind]))
    k = np.arange(len(tr))
    for c, f in zip(CORNERS[kind], FORCES[kind]):
        if front(c):
            expected = np.sign(f) * np.minimum(abs(f), rate * DT * (k + 1))
            np.testing.assert_allclose(tr[f"u_{c}"], expected, rtol=0, atol=1e-9, err_msg=c)
            assert np.diff(tr[f"u_{c}"])[:5] == pytest.approx([np.sign(f) * rate * DT] * 5, abs=1e-9)
        else:
            assert np.all(tr[f"u_{c}"] == f), c  # unlimited: the section has no rate_limit


@pytest.mark.parametrize("kind", KINDS)
def test_a_front_rate_limit_runs_compiled_as_the_python_loop_runs_it(kind, monkeypatch):
    """The compiled loop slews the front at its rate and leaves the rear unslewed (inf), bit for bit the Python
    loop's rows (the constant law's kernel: the same force at every corner)."""
    from tsfnn import sim as sim_module
    from tsfnn.numba_switch import NUMBA

    if not NUMBA.enabled:
        pytest.skip("numba off")
    constant = {"type": "constant", "force": 3000.0}  # N
    cfg = experiment(kind, sim={"duration": 0.1}, controller=constant, actuator={"rate_limit_front": 1e5})
    run = sim_module.Simulation(cfg)
    assert run.compiled
    run.run()
    a = run.trajectory()
    monkeypatch.setattr(sim_module._CompiledChunks, "for_simulation", classmethod(lambda cls, sim: None))
    b = simulate(cfg)  # the plain reference
    assert a.column_names == b.column_names
    for c in a.column_names:
        assert a[c].tobytes() == b[c].tobytes(), c
    k = np.arange(len(a))
    for c in CORNERS[kind]:
        expected = np.minimum(3000.0, 1e5 * DT * (k + 1)) if front(c) else np.full(len(a), 3000.0)  # N
        np.testing.assert_allclose(a[f"u_{c}"], expected, rtol=0, atol=1e-9, err_msg=c)


def test_each_axle_slews_at_its_own_rate_on_the_full_car():
    rate, rate_r = 1e5, 4e5  # N/s
    tr = simulate(
        experiment("full_car", actuator={"rate_limit": rate, "rate_limit_rear": rate_r}),
        controller=Forces(FORCES["full_car"]),
    )
    k = np.arange(len(tr))
    for c, f in zip(CORNERS["full_car"], FORCES["full_car"]):
        r = rate if front(c) else rate_r
        np.testing.assert_allclose(
            tr[f"u_{c}"], np.sign(f) * np.minimum(abs(f), r * DT * (k + 1)), atol=1e-9, err_msg=c
        )


def stop_run(kind: str, force: float, suspension: dict):
    return simulate(
        experiment(kind, controller={"type": "constant", "force": force}, sim={"duration": 1.5}, suspension=suspension)
    )


def assert_on_the_stop(tr, c: str, limit: float, force: float, stiffness: float, damping: float):
    """|F_bump| = stiffness (|L| - limit) + damping d|L|/dt on the stop, 0 inside, against the travel outside."""
    travel = tr[f"z_s_{c}"] - tr[f"z_u_{c}"]
    assert np.abs(travel).max() < 0.035, c  # free, 3000 N on K_a ~ 2e4 N/m is over 0.1 m
    fb = tr[f"F_bump_{c}"]
    assert np.all(fb[np.abs(travel) < limit] == 0.0), c
    out = np.abs(travel) > limit
    assert out.sum() > 100 and np.all(np.sign(fb[out]) == -np.sign(force)), c
    on = np.abs(travel) > limit + 1e-3
    L = np.abs(travel[on])
    dL = np.sign(travel[on]) * (tr[f"dz_s_{c}"][on] - tr[f"dz_u_{c}"][on])
    np.testing.assert_allclose(np.abs(fb[on]), stiffness * (L - limit) + damping * dL, rtol=1e-3, atol=1.0, err_msg=c)


@pytest.mark.parametrize("kind", KINDS)
def test_bump_stops_at_the_front_axle_alone_leave_the_rear_travel_free(kind):
    limit = 0.01  # m
    for force in (3000.0, -3000.0):
        tr = stop_run(kind, force, {"travel_limit_front": limit})
        for c in CORNERS[kind]:
            if front(c):
                assert_on_the_stop(tr, c, limit, force, 200000.0, 1000.0)
            else:
                travel = tr[f"z_s_{c}"] - tr[f"z_u_{c}"]
                assert np.abs(travel).max() > 0.1, c  # far past the front's limit, freely
                assert np.all(tr[f"F_bump_{c}"] == 0.0), c


def test_each_axles_bump_stop_has_its_own_stiffness_damping_and_limit():
    kind = "full_car"
    suspension = {
        "travel_limit": 0.012,
        "travel_limit_front": 0.01,
        "bump_stiffness_rear": 400000.0,
        "bump_damping_front": 2000.0,
        "bump_damping_rear": 500.0,
    }
    for force in (3000.0, -3000.0):
        tr = stop_run(kind, force, suspension)
        for c in CORNERS[kind]:
            if front(c):
                assert_on_the_stop(tr, c, 0.01, force, 200000.0, 2000.0)
            else:
                assert_on_the_stop(tr, c, 0.012, force, 400000.0, 500.0)


# ------------------------------------------------------------------------------------------ refusals, resolved config


def tsfnn(*args):
    return subprocess.run(
        [sys.executable, "-m", "tsfnn.cli", *args], capture_output=True, text=True, cwd=ROOT, timeout=600
    )


@pytest.mark.parametrize(
    "experiment_file, setting, message",
    [
        (
            "paper.toml",
            "actuator.delay_rear=0.01",
            "actuator.delay_rear: means nothing for the quarter car (one corner); use delay",
        ),
        (
            "paper.toml",
            "suspension.bump_stiffness_front=1e5",
            "suspension.bump_stiffness_front: means nothing for the quarter car (one corner); use bump_stiffness",
        ),
        ("half_car.toml", "actuator.delay_rear=-1", "actuator.delay_rear: must be >= 0, got -1.0"),
        ("full_car.toml", "actuator.time_constant_front=-0.1", "actuator.time_constant_front: must be >= 0, got -0.1"),
        (
            "full_car.toml",
            "actuator.rate_limit_rear=0",
            "actuator.rate_limit_rear: must be > 0 (or left out for none), got 0.0",
        ),
        (
            "half_car.toml",
            "suspension.travel_limit_front=-0.01",
            "suspension.travel_limit_front: must be > 0 (or left out for none), got -0.01",
        ),
        ("full_car.toml", "suspension.bump_stiffness_rear=0", "suspension.bump_stiffness_rear: must be > 0, got 0.0"),
        ("half_car.toml", "suspension.bump_damping_front=-1", "suspension.bump_damping_front: must be >= 0, got -1.0"),
        (
            "full_car.toml",
            "actuator.time_constant_rear=1e-9",
            "actuator.time_constant_rear: must be 0 or >= sim.dt = 0.0005 (RK4 on the lag), got 1e-09",
        ),
        (
            "half_car.toml",
            "actuator.delay_front=21",
            "actuator.delay_front: must be at most sim.duration = 20.0, got 21.0",
        ),
    ],
)
def test_a_bad_override_is_one_line_naming_it_exit_2_nothing_written(
    tmp_path, capsys, experiment_file, setting, message
):
    from tsfnn.cli import main as cli

    out = tmp_path / "never"
    assert cli(["run", str(ROOT / "experiments" / experiment_file), "--out", str(out), "--set", setting]) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert lines == [f"tsfnn: error: {message}"]
    assert not out.exists()


def test_the_command_line_refuses_an_override_on_the_quarter_car_without_a_traceback(tmp_path):
    out = tmp_path / "never"
    r = tsfnn(
        "run", str(ROOT / "experiments" / "paper.toml"), "--out", str(out), "--set", "suspension.travel_limit_rear=0.05"
    )
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert r.stderr.strip().splitlines() == [
        "tsfnn: error: suspension.travel_limit_rear: means nothing for the quarter car (one corner); use travel_limit"
    ]
    assert not out.exists()


def test_the_overrides_survive_the_resolved_config_and_run_again(tmp_path, capsys):
    from tsfnn.cli import main as cli

    exp = tmp_path / "axles.toml"
    data = to_mapping(experiment("half_car", controller={"type": "passive"}, sim={"duration": 0.05}))
    data["actuator"] = {"time_constant": 0.01, "delay_rear": 0.002, "rate_limit_front": 2e5}
    data["suspension"] = {"travel_limit_rear": 0.05, "bump_damping_front": 1500.0}
    exp.write_text(dumps_toml(data))
    cfg = load_experiment(exp)
    out = tmp_path / "run"
    assert cli(["run", str(exp), "--out", str(out), "--no-record", "--no-figures", "--quiet"]) == 0
    resolved = tomllib.loads((out / "config.resolved.toml").read_text())
    assert resolved["actuator"] == {"time_constant": 0.01, "delay": 0.0, "delay_rear": 0.002, "rate_limit_front": 2e5}
    assert resolved["suspension"] == {
        "bump_stiffness": 200000.0,
        "bump_damping": 1000.0,
        "travel_limit_rear": 0.05,
        "bump_damping_front": 1500.0,
    }
    again = load_experiment(out / "config.resolved.toml")
    assert again == cfg and again.actuator.at_corner("r").delay == 0.002  # it runs again as it ran
