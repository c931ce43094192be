"""``tsfnn/Suspension-v0``: the bench's closed loop as a Gymnasium environment, one step per control period.

The environment runs the very loop of :func:`tsfnn.simulate` (``tsfnn.sim``: faults, road, the non-ideal actuator,
sensors, tire and bump stops of the experiment) with a controller whose force is the agent's action, one control
period (``sim.control_period``: :class:`tsfnn.sim.Simulation` stepped ``every`` rows) per ``step``. With numba and
an ideal plant the rows run in the compiled loop around the held action (:class:`Agent`), as ``simulate`` runs
the T-S FNN: a 20 s episode costs about 1.7x the bare ``mj_step`` loop (benchmarks/gym_env.py), else the Python
loop, about 2.8x. A zero action gives the passive run of the same experiment bit for bit, and
``env.unwrapped.trajectory()`` the same :class:`tsfnn.Trajectory` that ``simulate`` returns, so metrics, figures,
run folders and recordings work on an episode (``tsfnn.write_run(env.unwrapped.trajectory(), DIR)``). It is the
quarter car's: a half or full car (``[vehicle] type``) is a ConfigError on ``vehicle.type``.

Observation (float64, shape (4,)): what a controller would see at the start of the next control period.

    index  name    unit   with [sensors]: the measured sample the controller sees (noise, quantization, delay)
    0      z_s     m      chassis displacement from static equilibrium
    1      dz_s    m/s    chassis velocity
    2      z_u     m      wheel displacement
    3      dz_u    m/s    wheel velocity

Bounds: +-``sim.divergence_limit`` in every component (the run stops as diverged beyond it); with ``[sensors]`` plus
8 noise_std + quantization / 2 of that component, the margin of a measured sample (:func:`observation_high`). The
step whose last physics step takes the state past the limit is the one that terminates (the divergence is recorded
at the next row, which is not simulated), its observation clipped to the bounds.

Action (float32, shape (1,), in [-1, 1]): the force command u = action x ``plant.u_max`` (N), held for the period
(then, like every controller's, saturated and passed through the experiment's actuator). u > 0 pushes the chassis
up and the wheel down.

Reward (per step, <= 0): minus a weighted sum of three named terms, each the mean over the period's physics steps,
each made dimensionless by its scale (``reward=`` of the constructor; defaults in :data:`DEFAULT_REWARD`):

    comfort     = (ddz_s / comfort_scale_mps2)^2             body acceleration (the accelerometer, m/s^2)
    travel      = ((z_s - z_u) / travel_scale_m)^2           suspension travel (m)
    tire_load   = ((F_z - (m_s + m_us) g) / ((m_s + m_us) g))^2   dynamic tire load over the static load (of the
                                                                   plant simulated)

    reward = -(w_comfort comfort + w_travel travel + w_tire_load tire_load)

The step that terminates (a divergence) pays besides ``divergence_per_period`` for every control period of the
episode left unrun (``info["divergence_penalty"]``): without it an episode of penalties only would gain by ending
early. The default, 1e4, is about 20 times the mean and as much as the largest per-step penalty of a zero-force
episode on ISO 8608 class C at 20 m/s with the paper's x50 fault (540 and 1.07e4; on the paper scenario 21 and
7.1e3), so a diverging episode's return stays below one that survives; 0 turns it off.

``info`` holds each term (``comfort``, ``travel``, ``tire_load``, before weighting), ``t`` (s, the time at the end
of the step) and ``u_N`` (the force applied over the step, N). ``terminated`` is true when the run diverged (a state
beyond ``sim.divergence_limit``, MuJoCo's instability warning; ``info["divergence"]`` says when and why);
``truncated`` when the experiment's ``sim.duration`` is reached. ``reset(seed=s)`` re-seeds the run: ``sim.seed``
(the sensor noise) becomes ``s`` and an ISO 8608 road's ``seed`` (its phases) ``s``, the i-th ISO 8608 stretch of a
``sequence`` road ``s + i`` (so that two stretches differ); ``s`` from 0 to 2**63 - 1 - the number of stretches.
``reset()`` without a seed keeps the experiment's seeds, so every episode is the same road.

``gymnasium.make_vec("tsfnn/Suspension-v0", num_envs=N, ...)`` steps N such episodes at once
(:mod:`tsfnn.envs.vector`), each sub-environment this environment's episode bit for bit.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any, Mapping

import gymnasium as gym
import numpy as np

from ..api import load_experiment
from ..config import ConfigError, ExperimentConfig
from ..controllers.contract import action as action_of
from ..numba_switch import NUMBA
from ..sim import Simulation

__all__ = ["SuspensionEnv", "DEFAULT_REWARD", "observation_high"]

DEFAULT_REWARD = {
    "w_comfort": 1.0,
    "w_travel": 1.0,
    "w_tire_load": 1.0,
    "comfort_scale_mps2": 1.0,  # m/s^2
    "travel_scale_m": 0.05,  # m
    "divergence_per_period": 1e4,  # 1, charged on the terminating step per control period left
}
"""The reward's weights and scales (``reward=`` overrides any of them): weights 1, ``comfort_scale_mps2``
1 m/s^2, ``travel_scale_m`` 0.05 m, ``divergence_per_period`` 1e4."""


class Agent:
    """The controller of an episode: the action of the current step as a force (N), ``held[0]``, which the
    environment writes before each step. With numba its kernel (``compiled_kernel()``, a
    :class:`tsfnn.envs.held_kernel.Held`
    of the same array) lets the ideal loop run compiled whole around it (tsfnn.sim), bit for bit the Python loop's
    rows. A run folder of an episode names it as its controller (``tsfnn.envs.suspension:Agent``); such a folder does
    not re-run (the actions came from outside the run), which ``tsfnn run`` says in one line."""

    def __init__(self, *built_as_a_controller):
        if built_as_a_controller:  # (params, plant, control_period): tsfnn run of an episode's config.resolved.toml
            raise ConfigError(
                "controller.type", "an agent's episode (tsfnn.envs) does not re-run: its actions came from outside"
            )
        self.held = np.zeros(1)  # N
        self._kernel = None
        if NUMBA.enabled:
            from .held_kernel import held_kernel

            self._kernel = held_kernel(self.held)

    def compute(self, t, x, u_prev):
        return self.held.item(0)

    def compiled_kernel(self):
        return self._kernel


class SuspensionEnv(gym.Env):
    """The quarter car's closed loop, one control period a step, the agent's action the force (the module's
    docstring says what the observation, action, reward and ``info`` are).

    Parameters
    ----------
    experiment : str, Path or ExperimentConfig
        The experiment file (or a loaded config): plant, road, faults, non-idealities, ``sim.duration``.
    overrides : mapping or list of str, optional
        ``--set`` overrides applied when loading the file (``{"sim.duration": 2.0}`` or ``["sim.duration=2"]``).
    reward : mapping, optional
        Weights and scales of the reward's terms overriding :data:`DEFAULT_REWARD`.
    render_mode : {None, "rgb_array"}, optional
        ``"rgb_array"``: :meth:`render` returns the MuJoCo scene as an (height, width, 3) uint8 array, drawn
        off screen by ``mujoco.Renderer`` as Gymnasium's MuJoCo environments draw theirs (on a machine without a
        display set ``MUJOCO_GL=egl``, or ``osmesa``, before importing mujoco).
    width, height : int, optional
        The image's size in pixels (480 x 480).
    """

    metadata = {"render_modes": ["rgb_array"]}

    def __init__(
        self,
        experiment: str | Path | ExperimentConfig = None,
        overrides: Mapping[str, Any] | list[str] | None = None,
        reward: Mapping[str, float] | None = None,
        render_mode: str | None = None,
        width: int = 480,
        height: int = 480,
    ):
        self._rules = rules = _Rules.build(experiment, overrides, reward, render_mode, width, height)
        self.render_mode = render_mode
        self._scene = _Scene((height, width))
        self.config = rules.config
        self.reward_weights = rules.weights
        self.action_space = action_space()
        self.observation_space = rules.observation_space()
        self._episode: _Episode | None = None
        self._agent = Agent()
        # one frame a step: a control period (Gymnasium's MuJoCo environments set render_fps so too)
        self.metadata = {**self.metadata, "render_fps": rules.render_fps}

    # ------------------------------------------------------------------------------------------ gymnasium

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """Start an episode: the experiment's run from t = 0. ``seed`` re-seeds the sensor noise and the road (module
        docstring); without it every episode is the same road. Returns ``(observation, {"t": 0.0})``."""
        super().reset(seed=seed)
        self._episode = episode = _Episode(self._rules, self._agent, seed)
        return observations([episode], run_each)[0], {"t": 0.0}

    def step(self, action):
        """One control period with the force ``action[0] x plant.u_max`` (N). Returns ``(observation, reward,
        terminated, truncated, info)`` as the module docstring says."""
        episode = self._episode
        if episode is None:
            raise RuntimeError("call reset() before step()")
        episode.act(action_of(action, (1,))[0])  # finite real numbers only (the contract)
        return step_episodes([episode], run_each)[0]

    @property
    def _sim(self) -> Simulation | None:
        """The episode's run (None before the first reset)."""
        return None if self._episode is None else self._episode.sim

    def render(self):
        """The scene at the end of the last step as an (height, width, 3) uint8 RGB array, seen from the side
        (``render_mode="rgb_array"``); None, with Gymnasium's warning, without a render mode."""
        if self.render_mode is None:
            gym.logger.warn("render() called without a render mode: make the environment with render_mode='rgb_array'")
            return None
        if self._sim is None:
            raise RuntimeError("call reset() before render()")
        return self._scene.frame(self._sim.plant)

    def close(self):
        """Free the renderer (the environment can render again after it)."""
        self._scene.close()

    # ------------------------------------------------------------------------------------------ tsfnn

    def trajectory(self):
        """The episode so far as the :class:`tsfnn.Trajectory` ``simulate`` returns (its ``config`` the one that ran,
        with the agent as its controller)."""
        if self._sim is None:
            raise RuntimeError("call reset() before trajectory()")
        return self._sim.trajectory()


# ---------------------------------------------------------------------------------------------- shared with vector.py
#
# One implementation of an episode for the single environment and the vector one (tsfnn.envs.vector): the rules every
# episode of an environment shares (_Rules), the episode's set-up and the reading of its steps (_Episode), and the
# step itself (step_episodes, observations) over a list of episodes, their rows run by a function given to it:
# run_each here (each run's own run_chunk), the vector environment's pack (tsfnn.envs.vector._Pack.advance) there.


def action_space() -> gym.spaces.Box:
    """The action space of one environment: Box(-1, 1, (1,), float32)."""
    return gym.spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)


def run_each(sims: list[Simulation], k1s: list[int]) -> None:
    """Advance each run ``sims[i]`` from its row ``sims[i].k`` to row ``k1s[i]`` (at most its ``n_rows``) or to its
    stop at a divergence, by its own ``run_chunk``: the reference a pack's stepping is equal to, row for row."""
    for sim, k1 in zip(sims, k1s):
        sim.run_chunk(sim.k, k1)


class _Rules:
    """What every episode of an environment shares, read per step and so bound once: the experiment, the reward's
    weights and scales, the control period (rows), the bounds of the observation."""

    def __init__(self, config: ExperimentConfig, weights: dict[str, float]):
        self.config, self.weights = config, weights
        self.w_comfort, self.w_travel = weights["w_comfort"], weights["w_travel"]
        self.w_tire, self.w_divergence = weights["w_tire_load"], weights["divergence_per_period"]
        self.comfort2, self.travel2 = weights["comfort_scale_mps2"] ** 2, weights["travel_scale_m"] ** 2
        self.u_max = config.plant.u_max  # N
        self.dt = config.sim.dt  # s
        self.every = config.sim.control_every  # rows per step
        self.n_rows = config.sim.n_steps
        self.n_periods = -(-self.n_rows // self.every)  # steps of a whole episode
        self.high_array = observation_high(config)
        self.high = tuple(self.high_array.tolist())
        self.lim = config.sim.divergence_limit
        self.render_fps = round(1.0 / config.sim.control_period)  # one frame a step

    def observation_space(self) -> gym.spaces.Box:
        """The observation space of one environment (float64, shape (4,), :func:`observation_high`)."""
        return gym.spaces.Box(-self.high_array, self.high_array, dtype=np.float64)

    @classmethod
    def build(cls, experiment, overrides, reward, render_mode, width, height) -> _Rules:
        """The rules of the constructor's arguments (:class:`SuspensionEnv`'s), a ConfigError naming the key."""
        if experiment is None:
            raise ConfigError("experiment", "give the experiment file (or an ExperimentConfig)")
        modes = SuspensionEnv.metadata["render_modes"]
        if render_mode is not None and render_mode not in modes:
            raise ConfigError("render_mode", f"must be one of {modes} or None, got {render_mode!r}")
        for key, value in (("width", width), ("height", height)):
            if not (isinstance(value, int) and value > 0):
                raise ConfigError(key, f"must be a whole number of pixels > 0, got {value!r}")
        if isinstance(experiment, ExperimentConfig):
            if overrides:
                raise ConfigError("overrides", "apply overrides when loading the experiment, not to a config")
            config = experiment
        else:
            config = load_experiment(experiment, overrides)
        vehicle = getattr(getattr(config, "vehicle", None), "type", "quarter_car")
        if vehicle != "quarter_car":
            raise ConfigError(
                "vehicle.type",
                f"the environment drives the quarter car (observation [z_s, dz_s, z_u, dz_u], one force), got "
                f"{vehicle!r}",
            )
        weights = dict(DEFAULT_REWARD)
        for key, value in (reward or {}).items():
            if key not in DEFAULT_REWARD:
                raise ConfigError(f"reward.{key}", f"unknown key; allowed: {', '.join(DEFAULT_REWARD)}")
            if not (isinstance(value, (int, float)) and np.isfinite(value) and value >= 0):
                raise ConfigError(f"reward.{key}", f"must be a finite number >= 0, got {value!r}")
            weights[key] = float(value)
        for key in ("comfort_scale_mps2", "travel_scale_m"):
            if weights[key] <= 0:
                raise ConfigError(f"reward.{key}", f"must be > 0, got {weights[key]!r}")
        return cls(config, weights)


class _Episode:
    """One episode: its :class:`tsfnn.sim.Simulation` built as ``reset(seed=seed)`` builds it (the agent's held
    force its controller), and the reading of its steps from the run's logs."""

    def __init__(self, rules: _Rules, agent: Agent, seed: int | None):
        config = rules.config
        if seed is not None:
            road, used = _reseeded(config.road, int(seed))
            if not 0 <= int(seed) + max(used - 1, 0) < 2**63:  # sim.seed and the road's seeds are int64
                raise ConfigError("seed", f"must be an integer from 0 to 2**63 - 1 - {max(used - 1, 0)}, got {seed!r}")
            config = dataclasses.replace(config, sim=dataclasses.replace(config.sim, seed=int(seed)), road=road)
        self.rules, self.run_config = rules, config
        self._held = agent.held
        self._held[0] = 0.0
        self.sim = sim = Simulation(config, controller=agent)
        logs = sim.logs
        F_z = logs.F_z.item if logs.F_z is not None else None
        self._items = logs.x.item, logs.acc.item, logs.u.item, F_z, sim.z_r.item, sim.dz_r.item
        self._changes = sim.coefficient_changes  # the live list: a fault appends to it
        self._static, self._g = float(sim.plant.static_tire_loads_N[0]), sim.plant.gravity_mps2  # the car driven
        self._observe = sim.observation
        self._fast_terms = None
        if sim.compiled and F_z is None:  # compiled, F_z of eq. (2): the terms in one call (tsfnn._numba.reward_terms)
            from .. import _numba

            self._gs, self._out = np.array([self._g, self._static]), np.zeros(4)
            arrays = (logs.x, logs.acc, logs.u, sim.z_r, sim.dz_r)
            args = (*arrays, 0, 1, self._changes[-1][1], self._gs, self._out)
            with _numba.compiling(_numba.reward_terms, *args):
                _numba.reward_terms(*args)  # row 0, not simulated yet: compiled (or loaded), the result unused
            self._fast_terms, self._arrays = _numba.entry_point(_numba.reward_terms, *args), arrays

    def act(self, fraction) -> None:
        """Hold the force ``fraction x plant.u_max`` (N) over the next step (``fraction`` a checked real number)."""
        self._held[0] = fraction * self.rules.u_max

    def raw_observation(self) -> tuple[np.ndarray, bool, bool]:
        """(what the controller would see at row ``k``, whether it lies inside the observation space, whether the
        run must be advanced one row to record its divergence: the state itself is beyond the limit; see
        :func:`observations`)."""
        obs = self._observe()
        o0, o1, o2, o3 = obs.tolist()
        h0, h1, h2, h3 = self.rules.high
        if -h0 <= o0 <= h0 and -h1 <= o1 <= h1 and -h2 <= o2 <= h2 and -h3 <= o3 <= h3:  # False for NaN
            return obs, True, False
        sim = self.sim
        check = False
        if sim.divergence is None and sim.k < self.rules.n_rows:
            # (not the sensors' noise alone: that is inside the margin)
            check = not np.all(np.abs(sim.state()) <= self.rules.lim)
        return obs, False, check

    def outcome(self, k0: int, k1: int, terms, obs: np.ndarray):
        """``(observation, reward, terminated, truncated, info)`` of the step from row k0 to row k1 with the reward's
        terms ``terms`` (:meth:`terms`) and the observation at k1 (:func:`observations`)."""
        r = self.rules
        comfort, travel, tire, u = terms
        comfort /= r.comfort2
        travel /= r.travel2
        reward = -(r.w_comfort * comfort + r.w_travel * travel + r.w_tire * tire)
        info = {"t": k1 * r.dt, "u_N": u, "comfort": comfort, "travel": travel, "tire_load": tire}
        sim = self.sim
        terminated = sim.divergence is not None
        if terminated:
            info["divergence"] = sim.divergence.message()
            left = r.n_periods - (k0 // r.every + 1)  # control periods of the episode not run
            info["divergence_penalty"] = penalty = r.w_divergence * left
            reward -= penalty
        truncated = not terminated and k1 >= r.n_rows
        return obs, reward, terminated, truncated, info

    def terms(self, k0: int, k1: int) -> tuple[float, float, float, float]:
        """The reward's terms over rows k0 .. k1 - 1 before scaling: mean ddz_s^2 ((m/s^2)^2), mean (z_s - z_u)^2
        (m^2), mean ((F_z - static) / static)^2, and the mean applied force u (N), read from the run's logs as the
        loop fills them (``Simulation.logs``: the trajectory's columns without building it), row by row in Python
        floats (a period is a few rows: numpy's cost per call would be several times the arithmetic), or, when the
        loop runs compiled and no fault falls inside the period, by :func:`tsfnn._numba.reward_terms`, the same sums
        in the same order in one call. No rows (a divergence at the period's first row): all 0."""
        if k1 <= k0:
            return 0.0, 0.0, 0.0, 0.0
        g, static, changes = self._g, self._static, self._changes
        since, coef = changes[-1]  # the tire coefficients in force from row `since` on
        if self._fast_terms is not None and since <= k0:  # the same sums, compiled
            x_log, acc, u_log, z_r, dz_r = self._arrays
            self._fast_terms(x_log, acc, u_log, z_r, dz_r, k0, k1, coef, self._gs, self._out)
            return tuple(self._out.tolist())
        x, acc, u_log, F_z_log, z_r, dz_r = self._items  # the columns' item(): one Python float each
        K_t, C_t = coef.item(2), coef.item(3)
        comfort = travel = tire = u = 0.0
        for k in range(k0, k1):
            z_s, z_u = x(k, 0), x(k, 2)
            ddz_s = acc(k) - g  # the accelerometer reads proper acceleration (+ g at rest)
            if F_z_log is not None:  # measured by the contact tire
                F_z = F_z_log(k)
            else:  # eq. (2), as Simulation.trajectory, with the coefficients in force at row k
                kt, ct = (K_t, C_t) if k >= since else _tire_coefficients(changes, k)
                F_z = static - kt * (z_u - z_r(k)) - ct * (x(k, 3) - dz_r(k))
            dl = (F_z - static) / static
            comfort += ddz_s * ddz_s
            travel += (z_s - z_u) * (z_s - z_u)
            tire += dl * dl
            u += u_log(k)
        m = k1 - k0
        return comfort / m, travel / m, tire / m, u / m


def observations(episodes: list[_Episode], advance) -> list[np.ndarray]:
    """What each episode's controller would see at its row ``k``, inside the observation space.

    An observation beyond it means that the state has passed ``sim.divergence_limit``, so the run diverges at row
    k: the divergence is recorded now, by advancing those runs one row through ``advance`` (a row's state check
    comes before its physics: no row is simulated), so the step that reached that state is the one that terminates,
    and its observation is clipped to the box (NaN as 0; the state itself is in ``info["divergence"]`` and the
    trajectory)."""
    raw = [episode.raw_observation() for episode in episodes]
    check = [episode.sim for episode, (_, _, c) in zip(episodes, raw) if c]
    if check:
        advance(check, [sim.k + 1 for sim in check])
    out = []
    for episode, (obs, inside, _) in zip(episodes, raw):
        if not inside:
            high = episode.rules.high_array
            obs = np.clip(np.nan_to_num(obs, nan=0.0), -high, high)
        out.append(obs)
    return out


def step_episodes(episodes: list[_Episode], advance) -> list[tuple]:
    """One control period of every episode (each given its action by :meth:`_Episode.act`): ``advance(sims, k1s)``
    runs the rows of those not done (each from its row ``k`` to ``k + every``, at most its last row), then each
    episode's ``(observation, reward, terminated, truncated, info)`` in order, as the module docstring says."""
    sims = [episode.sim for episode in episodes]
    k0s = [sim.k for sim in sims]
    live = [sim for sim in sims if not sim.done]
    if live:
        every, n_rows = episodes[0].rules.every, episodes[0].rules.n_rows
        advance(live, [min(sim.k + every, n_rows) for sim in live])
    k1s = [sim.k for sim in sims]
    terms = [episode.terms(k0, k1) for episode, k0, k1 in zip(episodes, k0s, k1s)]
    obs = observations(episodes, advance)  # (may record the divergence the state has reached)
    return [e.outcome(k0, k1, t, o) for e, k0, k1, t, o in zip(episodes, k0s, k1s, terms, obs)]


class _Scene:
    """An environment's off-screen renderer of the MuJoCo scene (``mujoco.Renderer``), seen from the side."""

    def __init__(self, size: tuple[int, int]):
        self._size = size  # (height, width) pixels
        self._renderer = self._model = self._camera = None

    def frame(self, plant):
        """The scene of ``plant`` now as an (height, width, 3) uint8 RGB array."""
        import mujoco

        if self._renderer is None or self._model is not plant.model:  # a new episode's plant
            self.close()
            try:
                self._renderer = mujoco.Renderer(plant.model, *self._size)
            except (mujoco.FatalError, RuntimeError) as err:  # no OpenGL context: a machine without a display
                raise RuntimeError(
                    f"cannot render off screen ({err}); on a machine without a display set MUJOCO_GL=egl (or osmesa) "
                    "before mujoco is imported"
                ) from None
            self._model = plant.model
            self._camera = camera = mujoco.MjvCamera()
            mujoco.mjv_defaultFreeCamera(plant.model, camera)
            camera.azimuth, camera.elevation, camera.distance = 90.0, -10.0, 3.0  # deg, deg, m: the side view
        self._renderer.update_scene(plant.data, camera=self._camera)
        return self._renderer.render()

    def close(self) -> None:
        """Free the renderer (it is made again by the next frame)."""
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None


def _tire_coefficients(changes, k: int) -> tuple[float, float]:
    """K_t, C_t (N/m, N s/m) in force at row k: the last coefficient set that began at or before it."""
    coef = next(c for first, c in reversed(changes) if first <= k)
    return coef.item(2), coef.item(3)


def observation_high(config: ExperimentConfig) -> np.ndarray:
    """The observation space's bound per component (m, m/s, m, m/s): ``sim.divergence_limit``, where the run stops
    as diverged; with ``[sensors]`` plus the measurement's margin, 8 noise_std + quantization / 2 (a sample is
    quantize(x + noise); noise beyond 8 standard deviations has probability about 1e-15)."""
    high = np.full(4, float(config.sim.divergence_limit))
    if config.sensors.active:
        high += 8.0 * np.asarray(config.sensors.noise_std) + 0.5 * np.asarray(config.sensors.quantization)
    return high


def _reseeded(road, seed: int):
    """(``road`` with its ISO 8608 stretches seeded ``seed``, ``seed + 1``, ... in order, how many there were)."""
    if road.type == "iso8608":
        return dataclasses.replace(road, seed=seed), 1
    if road.type != "sequence":
        return road, 0
    segments, used = [], 0
    for seg in road.segments:
        seg, n = _reseeded(seg, seed + used)
        segments.append(seg)
        used += n
    return dataclasses.replace(road, segments=tuple(segments)), used
