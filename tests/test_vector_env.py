"""The vector environment of tsfnn/Suspension-v0: N episodes in one step, each the single environment's bit for bit.

Gymnasium 1.x ships a checker for single environments (``gymnasium.utils.env_checker.check_env``, run on
``SuspensionEnv`` in tests/test_envs.py) and none for vector environments, so the vector checks are the asserts
here: the spaces batched from the single ones, the dtypes and shapes of what reset and step return, the info
arrays with their ``_key`` masks, the next-step autoreset, and every sub-environment equal to Gymnasium's own
``SyncVectorEnv`` over single environments and to one single environment with the same seed and actions.
"""

import os
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest

gymnasium = pytest.importorskip("gymnasium")

from gymnasium.vector import AsyncVectorEnv, AutoresetMode, SyncVectorEnv  # noqa: E402
from gymnasium.vector.utils import batch_space  # noqa: E402

import tsfnn.envs  # noqa: E402, F401
from tsfnn.config import ConfigError  # noqa: E402
from tsfnn.controllers.contract import ContractError  # noqa: E402
from tsfnn.envs.suspension import SuspensionEnv  # noqa: E402
from tsfnn.envs.vector import SuspensionVectorEnv  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / "experiments" / "paper.toml"
# 50 steps of 1 ms; from rest with |state| <= 0.05 (m, m/s): full force diverges in the first step, zero force on
# this rough slow road survives the whole episode (tests/test_envs.py's test_ending_an_episode_by_a_divergence)
ROUGH = {
    "sim.duration": 0.05,
    "sim.divergence_limit": 0.05,
    "sim.initial_state": [0.0] * 4,
    "road": {"type": "iso8608", "road_class": "C", "speed": 2.0},
}
SENSED = {**ROUGH, "sensors.noise_std": [1e-4, 1e-3, 1e-4, 1e-3]}  # measured in the pack, the noise seeded by reset
N_STEPS = 130  # past two truncations (steps 50 and 101) of the zero-force sub-environment


def _actions(n: int, steps: int) -> np.ndarray:
    """(steps, n, 1) float32: sub-environment 0 full force (diverges, is reset, diverges again ...), 1 zero force
    (truncates at step 50), the others a sine of growing amplitude (some diverge later, after several steps)."""
    a = np.zeros((steps, n, 1), np.float32)
    a[:, 0] = 1.0
    k = np.arange(steps)
    for i in range(2, n):
        a[:, i, 0] = np.clip(0.02 * i * k * np.sin(0.3 * k + i) / 10, -1, 1)
    return a


def _run(envs, actions, seed):
    out = [envs.reset(seed=seed)]
    for a in actions:
        out.append(envs.step(a))
    return out


def _same(a, b):
    """Two returns of reset or step equal bit for bit: arrays by their bytes and dtype, infos key by key."""
    assert len(a) == len(b)
    for x, y in zip(a[:-1], b[:-1]):
        assert x.dtype == y.dtype and x.shape == y.shape and x.tobytes() == y.tobytes()
    ia, ib = a[-1], b[-1]
    assert sorted(ia) == sorted(ib)
    for key in ia:
        assert ia[key].dtype == ib[key].dtype and ia[key].shape == ib[key].shape, key
        if ia[key].dtype == object:
            assert list(ia[key]) == list(ib[key]), key
        else:
            assert ia[key].tobytes() == ib[key].tobytes(), key


@pytest.mark.parametrize("overrides", [ROUGH, SENSED], ids=["compiled loop", "sensors"])
def test_every_sub_environment_is_syncvectorenvs_over_single_environments_bit_for_bit(overrides):
    n = 4
    vec = gymnasium.make_vec("tsfnn/Suspension-v0", n, vectorization_mode="vector_entry_point", experiment=PAPER,
                             overrides=overrides)  # fmt: skip
    sync = gymnasium.make_vec(
        "tsfnn/Suspension-v0", n, vectorization_mode="sync", experiment=PAPER, overrides=overrides
    )
    assert isinstance(vec.unwrapped, SuspensionVectorEnv) and isinstance(sync, SyncVectorEnv)
    actions = _actions(n, N_STEPS)
    got, want = _run(vec, actions, seed=7), _run(sync, actions, seed=7)
    for g, w in zip(got, want):
        _same(g, w)
    ends = np.array([s[2] | s[3] for s in got[1:]])  # (steps, n)
    terminated = np.array([s[2] for s in got[1:]])
    # what the test is meant to cover happened: divergences and truncations, and autoresets while others go on
    assert terminated[:, 0].sum() > 10 and not terminated[:, 1].any() and ends[:, 1].sum() == 2
    assert terminated[:, 2:].any() and not ends.all(axis=1).any()
    assert vec.metadata["autoreset_mode"] == sync.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP
    # the sub-environments' rows ran in one MuJoCo model, with [sensors] too (the compiled loop measures)
    from tsfnn.pack import SimulationPack

    assert isinstance(vec.unwrapped._pack.pack, SimulationPack)


def test_a_start_beyond_the_limit_terminates_every_first_step_as_in_syncvectorenv():
    """The state at t = 0 is past the limit: reset records the divergence (one row advanced, none simulated), the
    first step terminates with no rows (terms 0, the penalty of the 49 periods after it), the next one resets, and
    so on."""
    n, overrides = 2, {**ROUGH, "sim.initial_state": [0.0, 0.0, 0.0, 0.08]}
    vec = gymnasium.make_vec("tsfnn/Suspension-v0", n, experiment=PAPER, overrides=overrides)
    sync = gymnasium.make_vec(
        "tsfnn/Suspension-v0", n, vectorization_mode="sync", experiment=PAPER, overrides=overrides
    )
    actions = _actions(n, 6)
    got = _run(vec, actions, seed=0)
    for g, w in zip(got, _run(sync, actions, seed=0)):
        _same(g, w)
    assert got[0][0][:, 3].tolist() == [0.05, 0.05]  # dz_u clipped to the box
    assert [s[2].tolist() for s in got[1:]] == [[True, True], [False, False]] * 3
    assert got[1][1].tolist() == [-49 * 1e4] * 2 and got[1][4]["comfort"].tolist() == [0.0, 0.0]


def test_a_sub_environments_episode_is_the_single_environments_with_its_seed_and_actions():
    """Sub-environment i, reset with seed 11 + i, against SuspensionEnv reset with 11 + i: every step's return and
    the trajectory, bit for bit, up to the end of its first episode; then the autoreset's episode against the
    single environment's reset() (no seed)."""
    n, steps = 3, 60
    vec = SuspensionVectorEnv(n, PAPER, SENSED)
    actions = _actions(n, steps)
    got = _run(vec, actions[:50], seed=11)
    first = vec.trajectory(1)  # zero force: its first episode ran to the end at step 50, still the vector's to read
    got += [vec.step(a) for a in actions[50:]]
    for i in range(n):
        env = SuspensionEnv(PAPER, SENSED)
        obs, info = env.reset(seed=11 + i)
        assert obs.tobytes() == got[0][0][i].tobytes() and info == {"t": 0.0}
        for j in range(steps):
            obs, reward, terminated, truncated, info = env.step(actions[j, i])
            g = got[j + 1]
            assert (obs.tobytes(), reward, terminated, truncated) == (g[0][i].tobytes(), g[1][i], g[2][i], g[3][i])
            assert all(g[4][key][i] == value and g[4][f"_{key}"][i] for key, value in info.items())
            assert all(not g[4][f"_{key}"][i] for key in g[4] if not key.startswith("_") and key not in info)
            if terminated or truncated:
                break
        if i == 1:
            assert truncated and j == 49
            a = env.trajectory()
            assert a.column_names == first.column_names and len(a) == 100
            assert all(a[c].tobytes() == first[c].tobytes() for c in a.columns)
        # the next step is the autoreset: the first observation of reset() without a seed, reward 0, t 0
        again, _ = env.reset()
        g = got[j + 2]
        assert g[0][i].tobytes() == again.tobytes() and g[1][i] == 0.0 and not g[2][i] and not g[3][i]
        assert g[4]["t"][i] == 0.0 and g[4]["_t"][i] and not g[4]["_u_N"][i]
    vec.close()


def test_async_mode_steps_the_same_episodes():
    n = 2
    actions = _actions(n, 55)
    vec = gymnasium.make_vec("tsfnn/Suspension-v0", n, experiment=PAPER, overrides=ROUGH)  # vector_entry_point
    asy = gymnasium.make_vec("tsfnn/Suspension-v0", n, vectorization_mode="async", experiment=PAPER, overrides=ROUGH)
    try:
        assert isinstance(vec, SuspensionVectorEnv) and isinstance(asy, AsyncVectorEnv)
        for g, w in zip(_run(vec, actions, seed=3), _run(asy, actions, seed=3)):
            _same(g, w)
    finally:
        asy.close()


def test_the_spaces_are_the_single_environments_batched_and_the_data_is_theirs():
    n = 5
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        vec = gymnasium.make_vec("tsfnn/Suspension-v0", n, experiment=PAPER, overrides=ROUGH)
    assert [str(w.message) for w in caught] == []  # make_vec warns of a missing or wrong autoreset_mode
    single = SuspensionEnv(PAPER, ROUGH)
    assert vec.num_envs == n and vec.single_observation_space == single.observation_space
    assert vec.single_action_space == single.action_space
    assert vec.observation_space == batch_space(single.observation_space, n)
    assert vec.action_space == batch_space(single.action_space, n)
    assert vec.observation_space.shape == (n, 4) and vec.observation_space.dtype == np.float64
    assert vec.action_space.shape == (n, 1) and vec.action_space.dtype == np.float32
    assert vec.metadata["render_fps"] == single.metadata["render_fps"] == 1000
    obs, info = vec.reset(seed=0)
    assert obs in vec.observation_space and obs.dtype == np.float64
    assert set(info) == {"t", "_t"} and info["_t"].dtype == np.bool_ and info["_t"].all()
    vec.action_space.seed(0)
    for _ in range(60):
        obs, reward, terminated, truncated, info = vec.step(vec.action_space.sample())
        assert obs in vec.observation_space
        assert reward.shape == terminated.shape == truncated.shape == (n,) and reward.dtype == np.float64
        assert terminated.dtype == truncated.dtype == np.bool_ and not (terminated & truncated).any()
        for key, value in info.items():
            if not key.startswith("_"):
                mask = info[f"_{key}"]
                assert value.shape == mask.shape == (n,) and mask.dtype == np.bool_, key
    before = obs.copy()
    vec.step(np.zeros((n, 1), np.float32))
    assert np.array_equal(obs, before)  # the returned arrays are not reused


def test_reset_takes_an_int_a_list_or_a_mask_and_bad_input_is_an_error_naming_it():
    n = 3
    vec = SuspensionVectorEnv(n, PAPER, SENSED)
    by_int, _ = vec.reset(seed=5)
    by_list, _ = vec.reset(seed=[5, 6, 7])
    assert by_int.tobytes() == by_list.tobytes() and not np.array_equal(by_int[0], by_int[1])
    for _ in range(3):
        stepped = vec.step(np.zeros((n, 1), np.float32))[0]  # zero force: no divergence
    mask = np.array([False, True, False])
    obs, info = vec.reset(seed=[None, 5, None], options={"reset_mask": mask})
    assert obs[1].tobytes() == by_int[0].tobytes()  # seed 5
    assert obs[[0, 2]].tobytes() == stepped[[0, 2]].tobytes() and np.array_equal(info["_t"], mask)
    assert len(vec.trajectory(1)) == 0 and len(vec.trajectory(0)) == 6
    with pytest.raises(ValueError, match="num_envs = 3"):
        vec.reset(seed=[1, 2])
    with pytest.raises(ValueError, match="reset_mask"):
        vec.reset(options={"reset_mask": [True] * 3})
    for bad in (np.zeros((n + 1, 1)), np.array([[0.0], [np.nan], [0.0]]), "0"):
        with pytest.raises(ContractError, match="action must be 3 finite real number"):
            vec.step(bad)
    for bad in (0, 2.0, True):
        with pytest.raises(ConfigError, match="^num_envs: must be a whole number"):
            SuspensionVectorEnv(bad, PAPER, ROUGH)
    with pytest.raises(ConfigError) as err:
        gymnasium.make_vec("tsfnn/Suspension-v0", 2, experiment=PAPER, reward={"w_comfrt": 1.0})
    assert err.value.key == "reward.w_comfrt"
    with pytest.raises(RuntimeError, match="reset"):
        SuspensionVectorEnv(2, PAPER, ROUGH).step(np.zeros((2, 1)))
    half = SuspensionVectorEnv(2, PAPER, ROUGH)
    half.reset(options={"reset_mask": np.array([True, False])})
    with pytest.raises(RuntimeError, match="reset_mask left some out"):
        half.step(np.zeros((2, 1)))


def test_rgb_array_renders_one_frame_per_sub_environment():
    # In a fresh process: MuJoCo chooses its OpenGL platform (EGL here, no display) when it is imported.
    code = (
        "import gymnasium, numpy as np, tsfnn.envs\n"
        f"envs = gymnasium.make_vec('tsfnn/Suspension-v0', 2, experiment={str(PAPER)!r},"
        " overrides={'sim.duration': 0.05}, render_mode='rgb_array', width=320, height=240)\n"
        "envs.reset()\n"
        "envs.step(np.array([[0.5], [-0.5]], np.float32))\n"
        "frames = envs.render()\n"
        "print(len(frames), {(f.shape, f.dtype.name) for f in frames}, min(len(np.unique(f.reshape(-1, 3), axis=0))"
        " for f in frames), sep=';')\n"
        "envs.close()\n"
    )
    env = {**os.environ, "MUJOCO_GL": "egl"}
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=300)
    if r.returncode != 0 and ("EGL" in r.stderr or "OpenGL" in r.stderr):
        pytest.skip(f"no off-screen OpenGL here: {r.stderr.strip().splitlines()[-1]}")
    assert r.returncode == 0, r.stderr
    count, kinds, colours = r.stdout.strip().split(";")
    assert count == "2" and kinds == "{((240, 320, 3), 'uint8')}" and int(colours) > 10  # scenes, not blank frames
