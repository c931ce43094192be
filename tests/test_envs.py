"""The Gymnasium environment tsfnn/Suspension-v0: the same loop, one control period per step."""

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

gymnasium = pytest.importorskip("gymnasium")

import tsfnn  # noqa: E402
import tsfnn.envs  # noqa: E402, F401
from tsfnn.config import ConfigError  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / "experiments" / "paper.toml"
SHORT = {"sim.duration": 0.5}


def _episode(env, action, seed=None):
    obs, _ = env.reset(seed=seed)
    steps, infos, observations = 0, [], [obs]
    while True:
        obs, reward, terminated, truncated, info = env.step(np.array([action], np.float32))
        steps += 1
        infos.append((reward, info))
        observations.append(obs)
        if terminated or truncated:
            return steps, infos, observations, terminated, truncated


def test_the_environment_passes_gymnasiums_checker_without_a_warning():
    import warnings

    from gymnasium.utils.env_checker import check_env

    env = gymnasium.make("tsfnn/Suspension-v0", experiment=PAPER, overrides=SHORT)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env.unwrapped, skip_render_check=True)
    assert [str(w.message) for w in caught] == []  # an unbounded Box, for one, is a warning


def test_the_observation_space_is_bounded_by_the_divergence_limit():
    env = gymnasium.make("tsfnn/Suspension-v0", experiment=PAPER, overrides={**SHORT, "sim.divergence_limit": 2.5})
    assert np.array_equal(env.observation_space.high, [2.5] * 4) and np.array_equal(
        env.observation_space.low, [-2.5] * 4
    )
    sensed = {**SHORT, "sensors.noise_std": [1e-4, 1e-3, 1e-4, 1e-3], "sensors.quantization": [0.0, 0.0, 2e-5, 0.0]}
    env = gymnasium.make("tsfnn/Suspension-v0", experiment=PAPER, overrides=sensed)
    np.testing.assert_allclose(env.observation_space.high, [10 + 8e-4, 10 + 8e-3, 10 + 8e-4 + 1e-5, 10 + 8e-3])


def test_the_step_that_takes_the_state_past_the_limit_terminates_inside_the_box():
    # From rest, full force: |dz_u| passes 0.05 m/s at row 2, the first row of the second step. The first step
    # ends there: it terminates (its two rows simulated, their reward), its observation clipped to the box.
    overrides = {**SHORT, "sim.divergence_limit": 0.05, "sim.initial_state": [0.0, 0.0, 0.0, 0.0]}
    env = gymnasium.make("tsfnn/Suspension-v0", experiment=PAPER, overrides=overrides)
    steps, infos, observations, terminated, _ = _episode(env, 1.0)
    traj = env.unwrapped.trajectory()
    assert terminated and steps == 1 and len(traj) == 2
    assert traj.divergence.time_s == pytest.approx(2 * 0.0005) and infos[-1][1]["u_N"] == 3000.0
    assert infos[-1][0] < 0 and "divergence_limit" in infos[-1][1]["divergence"]
    assert all(env.observation_space.contains(o) for o in observations)
    assert observations[-1][3] == -0.05  # dz_u, clipped


MAKE = "env = gymnasium.make(%r, experiment=%r, overrides={'sim.duration': 0.01}); print(env.reset(seed=1)[0].shape)"


@pytest.mark.parametrize(
    "code, out",
    [
        ("import gymnasium, tsfnn.envs; " + MAKE % ("tsfnn/Suspension-v0", str(PAPER)), "(4,)"),
        ("import gymnasium; " + MAKE % ("tsfnn.envs:tsfnn/Suspension-v0", str(PAPER)), "(4,)"),
        # Gymnasium 1.x loads no plugins from package entry points: without the import the id is unknown
        (
            "import gymnasium; " + MAKE % ("tsfnn/Suspension-v0", str(PAPER)),
            "NamespaceNotFound: Namespace tsfnn not found",
        ),
    ],
    ids=["import tsfnn.envs, then make", "make with the module:id form", "make alone"],
)
def test_the_ways_in_that_docs_api_md_names(code, out):
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    if out == "(4,)":
        assert r.returncode == 0 and r.stdout.strip() == out, r.stderr
    else:
        assert r.returncode != 0 and out in r.stderr, r.stderr


def test_a_zero_force_episode_is_the_passive_run_bit_for_bit():
    env = gymnasium.make("tsfnn/Suspension-v0", experiment=PAPER, overrides=SHORT)
    steps, _, _, terminated, truncated = _episode(env, 0.0)
    assert steps == 500 and truncated and not terminated  # 0.5 s at a 1 ms control period
    episode = env.unwrapped.trajectory()
    passive = tsfnn.simulate(tsfnn.load_experiment(PAPER, {**SHORT, "controller.type": "passive"}))
    assert episode.column_names == passive.column_names
    for c in passive.columns:
        assert episode[c].tobytes() == passive[c].tobytes(), c


def _compiled_loop_here():
    from tsfnn.numba_switch import NUMBA

    if not NUMBA.enabled:
        return False
    from tsfnn import _numba

    return not _numba.loop_unavailable()


@pytest.mark.skipif(not _compiled_loop_here(), reason="no numba or no compiled loop here")
@pytest.mark.parametrize(
    "more",
    [
        {},
        {"actuator.time_constant": 0.002, "actuator.delay": 0.001, "tire.model": "contact"},
        {"actuator.rate_limit": 1e5, "actuator.time_constant": 0.002},
        {
            "sensors.noise_std": [1e-4, 1e-3, 1e-4, 1e-3],
            "sensors.quantization": [1e-4, 0.0, 1e-4, 0.0],
            "sensors.delay": 0.002,
            "sensors.sample_period": 0.0015,
        },
    ],
    ids=["ideal", "lag, dead time and contact tire", "rate limit and lag", "sensors"],
)
def test_an_episode_runs_compiled_and_is_the_python_loops_bit_for_bit(monkeypatch, more):
    """A varying action with a tire fault inside a period (row 401): the compiled loop around the held action, and
    its compiled reward terms (the ideal plant's: F_z of eq. (2)), give the rows, observations, rewards and infos of
    the Python loop exactly; the plant with MuJoCo's lag, dead time and contact tire too, a rate limit, and
    ``[sensors]`` (the observations the measured samples, taken between chunks as in the loop)."""
    from tsfnn.numba_switch import NUMBA

    overrides = {**SHORT, **more, "faults": [{"time": 0.2005, "K_t_factor": 3.0, "C_t_factor": 2.0}]}
    actions = np.sin(np.arange(500) * 0.05).astype(np.float32)
    out = []
    for enabled in (True, False):
        monkeypatch.setattr(NUMBA, "enabled", enabled)
        env = gymnasium.make("tsfnn/Suspension-v0", experiment=PAPER, overrides=overrides)
        steps = [env.reset()[0]]
        for a in actions:
            steps.append(env.step(np.array([a])))
        assert env.unwrapped._sim.compiled == enabled
        out.append((steps, env.unwrapped.trajectory()))
    (fast, a), (slow, b) = out
    assert fast[0].tobytes() == slow[0].tobytes()
    for f, s in zip(fast[1:], slow[1:]):
        assert f[0].tobytes() == s[0].tobytes() and f[1:4] == s[1:4] and f[4] == s[4]
    for c in b.columns:
        assert a[c].tobytes() == b[c].tobytes(), c
    assert fast[-1][3] and np.abs(a["u"]).max() > 2000.0 and a["K_t"][-1] == 3.0 * a["K_t"][0]


def test_a_constant_action_is_the_constant_controller_and_the_observation_is_the_state():
    env = gymnasium.make("tsfnn/Suspension-v0", experiment=PAPER, overrides=SHORT)
    _, infos, observations, _, _ = _episode(env, 0.25)  # 0.25 x 3000 N = 750 N, exact in float32
    episode = env.unwrapped.trajectory()
    const = tsfnn.simulate(tsfnn.load_experiment(PAPER, {**SHORT, "controller": {"type": "constant", "force": 750.0}}))
    for c in const.columns:
        assert episode[c].tobytes() == const[c].tobytes(), c
    x = const.state[::2]  # the state at every control row (1 ms = 2 physics steps)
    assert np.array_equal(np.array(observations[:-1]), x)
    assert all(info["u_N"] == 750.0 for _, info in infos)


@pytest.mark.parametrize(
    "more",
    [
        {},
        {"faults": [{"time": 0.2005, "K_t_factor": 3.0, "C_t_factor": 2.0}]},  # 0.2005 s: row 401, inside a period
        {"tire.model": "contact", "actuator.time_constant": 0.002},  # F_z and u measured by MuJoCo
        {"mismatch.m_s_factor": 1.3},  # the static load is the driven car's: (520 + 40) kg g
    ],
    ids=["no fault", "tire fault inside a period", "contact tire and lagging actuator", "mass mismatch"],
)
def test_the_reward_is_the_documented_sum_of_its_terms(more):
    weights = {"w_comfort": 2.0, "w_travel": 0.5, "w_tire_load": 3.0, "travel_scale_m": 0.02}
    overrides = {**SHORT, **more}
    env = gymnasium.make("tsfnn/Suspension-v0", experiment=PAPER, overrides=overrides, reward=weights)
    _, infos, _, _, _ = _episode(env, -0.1)
    traj = env.unwrapped.trajectory()
    static = (400.0 * more.get("mismatch.m_s_factor", 1.0) + 40.0) * 9.81
    rows = np.arange(len(traj)).reshape(-1, 2)  # the two physics steps of each control period
    comfort = np.mean(traj["ddz_s"][rows] ** 2, axis=1)
    travel = np.mean((traj["z_s"] - traj["z_u"])[rows] ** 2, axis=1) / 0.02**2
    tire = np.mean(((traj["F_z"] - static) / static)[rows] ** 2, axis=1)
    got = np.array([[info["comfort"], info["travel"], info["tire_load"], r] for r, info in infos])
    np.testing.assert_allclose(got[:, 0], comfort, rtol=1e-12)
    np.testing.assert_allclose(got[:, 1], travel, rtol=1e-12)
    np.testing.assert_allclose(got[:, 2], tire, rtol=1e-12)
    np.testing.assert_allclose(got[:, 3], -(2.0 * comfort + 0.5 * travel + 3.0 * tire), rtol=1e-12)
    assert np.all(got[:, 3] < 0)
    u = np.array([info["u_N"] for _, info in infos])
    np.testing.assert_allclose(u, np.mean(traj["u"][rows], axis=1), rtol=1e-12)


def test_ending_an_episode_by_a_divergence_never_pays():
    """On a rough road with a tight travel scale the zero-force car survives 0.5 s at a high cost per step, and full
    force diverges at once (|dz_u| > 0.05 m/s): with the divergence penalty off, diverging would pay; with the
    default it costs divergence_per_period for each of the 499 periods left, far below surviving."""
    overrides = {**SHORT, "sim.divergence_limit": 0.05, "sim.initial_state": [0.0] * 4}
    overrides["road"] = {"type": "iso8608", "road_class": "C", "speed": 2.0}
    returns = {}
    for off in (True, False):
        reward = {"travel_scale_m": 1e-4, **({"divergence_per_period": 0.0} if off else {})}
        env = gymnasium.make("tsfnn/Suspension-v0", experiment=PAPER, overrides=overrides, reward=reward)
        for action in (0.0, 1.0):
            steps, infos, _, terminated, _ = _episode(env, action)
            assert (steps, terminated) == ((500, False) if action == 0.0 else (1, True))
            returns[off, action] = sum(r for r, _ in infos)
        reward_1, info_1 = infos[-1]
        assert info_1["divergence_penalty"] == (0.0 if off else 499 * 1e4)
        assert reward_1 == -(info_1["comfort"] + info_1["travel"] + info_1["tire_load"]) - info_1["divergence_penalty"]
    assert returns[True, 1.0] > returns[True, 0.0]  # the loophole the penalty closes
    assert returns[False, 1.0] < returns[False, 0.0] < -100.0
    assert returns[False, 0.0] == returns[True, 0.0]  # a surviving episode is not charged


def test_reset_seed_reseeds_the_road_and_the_sensor_noise():
    overrides = {**SHORT, "road": {"type": "iso8608", "road_class": "C"}, "sensors.noise_std": [1e-4, 1e-3, 1e-4, 1e-3]}
    env = gymnasium.make("tsfnn/Suspension-v0", experiment=PAPER, overrides=overrides)
    a = _episode(env, 0.0, seed=3)[2]
    road_a = env.unwrapped.trajectory()["z_r"].copy()
    b = _episode(env, 0.0, seed=3)[2]
    c = _episode(env, 0.0, seed=4)[2]
    road_c = env.unwrapped.trajectory()["z_r"]
    assert np.array_equal(np.array(a), np.array(b)) and not np.array_equal(np.array(a), np.array(c))
    assert not np.array_equal(road_a, road_c)
    ran = env.unwrapped.trajectory().config
    assert ran.sim.seed == 4 and ran.road.seed == 4
    # the observation is the measured sample the controller sees, not the true state
    traj = env.unwrapped.trajectory()
    meas = np.column_stack([traj[k] for k in ("z_s_meas", "dz_s_meas", "z_u_meas", "dz_u_meas")])[::2]
    assert np.array_equal(np.array(c[:-1]), meas) and not np.array_equal(meas, traj.state[::2])


def test_reset_seed_reseeds_each_iso_stretch_of_a_sequence_road():
    """The i-th ISO 8608 stretch of a sequence gets seed + i (a sequence has no seed of its own)."""
    iso = {"type": "iso8608", "road_class": "C", "start": 0.05, "end": 0.2, "taper": 0.5}
    road = {"type": "sequence", "segments": [{"type": "bump", "start": 0.01}, iso, {**iso, "start": 0.2, "end": 0.3}]}
    env = gymnasium.make("tsfnn/Suspension-v0", experiment=PAPER, overrides={**SHORT, "road": road})
    roads = {}
    for seed in (1, 2):
        _episode(env, 0.0, seed=seed)
        ran = env.unwrapped.trajectory().config.road
        assert [seg.seed for seg in ran.segments if seg.type == "iso8608"] == [seed, seed + 1]
        roads[seed] = env.unwrapped.trajectory()["z_r"].copy()
    assert not np.array_equal(roads[1], roads[2])
    with pytest.raises(ConfigError, match=r"^seed: must be an integer from 0 to 2\*\*63 - 1 - 1"):
        env.reset(seed=2**63 - 1)


def test_a_divergence_terminates_the_episode_and_keeps_its_rows():
    env = gymnasium.make("tsfnn/Suspension-v0", experiment=PAPER, overrides={**SHORT, "sim.divergence_limit": 0.021})
    steps, infos, _, terminated, truncated = _episode(env, 1.0)
    assert terminated and not truncated and steps < 500
    assert "divergence_limit" in infos[-1][1]["divergence"]
    assert env.unwrapped.trajectory().divergence is not None


def test_an_episode_writes_the_run_folder_of_tsfnn_run(tmp_path):
    env = gymnasium.make("tsfnn/Suspension-v0", experiment=PAPER, overrides=SHORT)
    _episode(env, 0.1)
    metrics = tsfnn.write_run(env.unwrapped.trajectory(), tmp_path / "run", record=False, figures=False)
    assert metrics["u_peak_N"] == pytest.approx(300.0)
    assert 'type = "tsfnn.envs.suspension:Agent"' in (tmp_path / "run" / "config.resolved.toml").read_text()


@pytest.mark.parametrize(
    "kwargs, key",
    [
        ({}, "experiment"),
        ({"experiment": PAPER, "reward": {"w_comfrt": 1.0}}, "reward.w_comfrt"),
        ({"experiment": PAPER, "reward": {"travel_scale_m": 0.0}}, "reward.travel_scale_m"),
        ({"experiment": PAPER, "overrides": {"sim.dt": -1.0}}, "sim.dt"),
    ],
)
def test_bad_arguments_are_config_errors_naming_the_key(kwargs, key):
    with pytest.raises(ConfigError) as err:
        gymnasium.make("tsfnn/Suspension-v0", **kwargs)
    assert err.value.key == key


def test_a_half_or_full_car_is_a_config_error_naming_the_vehicle():
    pytest.importorskip("tsfnn.vehicles")  # the half and full car
    with pytest.raises(ConfigError) as err:
        gymnasium.make("tsfnn/Suspension-v0", experiment=ROOT / "experiments" / "half_car.toml")
    assert err.value.key == "vehicle.type" and "'half_car'" in err.value.reason


def test_the_gym_policy_example_runs(tmp_path):
    r = subprocess.run(
        [sys.executable, str(ROOT / "examples" / "gym_policy.py"), str(tmp_path / "run")],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 0, r.stderr
    assert "2000 steps" in r.stdout and (tmp_path / "run" / "metrics.json").is_file()
    again = subprocess.run(  # the episode's folder names its agent, which does not re-run: one line, exit 2
        [sys.executable, "-m", "tsfnn.cli", "run", str(tmp_path / "run" / "config.resolved.toml")]
        + ["--out", str(tmp_path / "again"), "--quiet"],
        capture_output=True,
        text=True,
        timeout=300,
    )
    errors = [line for line in again.stderr.splitlines() if "error" in line]  # after the 2 s run's cut-off warning
    assert again.returncode == 2 and len(errors) == 1 and "does not re-run" in errors[0], again.stderr
    assert not (tmp_path / "again").exists()


def test_the_environment_declares_rgb_array_and_rl_libraries_make_it_without_a_warning():
    import warnings

    assert tsfnn.envs.SuspensionEnv.metadata["render_modes"] == ["rgb_array"]
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        env = gymnasium.make("tsfnn/Suspension-v0", experiment=PAPER, overrides=SHORT, render_mode="rgb_array")
    assert [str(w.message) for w in caught] == [] and env.render_mode == "rgb_array"
    assert env.unwrapped.metadata["render_fps"] == 1000  # a frame a step: a 1 ms control period
    with pytest.raises(ConfigError, match="render_mode: must be one of"):
        tsfnn.envs.SuspensionEnv(PAPER, SHORT, render_mode="ansi")


def test_rgb_array_renders_the_mujoco_scene_off_screen():
    # In a fresh process: MuJoCo chooses its OpenGL platform (EGL here, no display) when it is imported.
    code = (
        "import gymnasium, numpy as np, tsfnn.envs\n"
        f"env = gymnasium.make('tsfnn/Suspension-v0', experiment={str(PAPER)!r}, overrides={{'sim.duration': 0.05}},"
        " render_mode='rgb_array', width=320, height=240)\n"
        "env.reset()\n"
        "env.step(np.array([0.5], np.float32))\n"
        "a = env.render()\n"
        "print(a.shape, a.dtype, len(np.unique(a.reshape(-1, 3), axis=0)))\n"
        "env.close()\n"
    )
    env = {**__import__("os").environ, "MUJOCO_GL": "egl"}
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=300)
    if r.returncode != 0 and ("EGL" in r.stderr or "OpenGL" in r.stderr):
        pytest.skip(f"no off-screen OpenGL here: {r.stderr.strip().splitlines()[-1]}")
    assert r.returncode == 0, r.stderr
    shape, dtype, colours = r.stdout.rsplit(" ", 2)
    assert (shape, dtype) == ("(240, 320, 3)", "uint8") and int(colours) > 10  # a scene, not a blank frame
