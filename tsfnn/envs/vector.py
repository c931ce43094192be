"""``tsfnn/Suspension-v0`` as a Gymnasium vector environment: N episodes of the experiment stepped together.

``gymnasium.make_vec("tsfnn/Suspension-v0", num_envs=N, vectorization_mode="vector_entry_point", experiment=PATH,
...)`` makes a :class:`SuspensionVectorEnv` (the registration's ``vector_entry_point``; ``make_vec`` chooses it too
when no mode is given); ``vectorization_mode="sync"`` or ``"async"`` makes Gymnasium's ``SyncVectorEnv`` or
``AsyncVectorEnv`` over N :class:`tsfnn.envs.suspension.SuspensionEnv`. All three step the same episodes: sub-
environment i's observations, rewards, terminations, truncations and ``info`` are those of one
``SuspensionEnv`` reset with the same seed and given the same actions, bit for bit (tests/test_vector_env.py).

The sub-episodes are N :class:`tsfnn.sim.Simulation` runs built, observed and rewarded by the single environment's
own code (``tsfnn.envs.suspension``: ``_Episode``, ``step_episodes``); their rows run in one MuJoCo model
(:class:`tsfnn.pack.SimulationPack`: the N quarter cars stepped by one ``mj_step``, each episode in its
sub-environment's place, an autoreset's new episode put in where the last one was; a rate limit and ``[sensors]``
too, each episode its own noise), or, with numba off or a dead time, each alone (``_Pack.advance`` is the one
function that runs them).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Mapping

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode
from gymnasium.vector.utils import batch_space

from ..config import ConfigError, ExperimentConfig
from ..controllers.contract import action as action_of
from ..sim import Simulation
from .suspension import (
    Agent,
    SuspensionEnv,
    _Episode,
    _Rules,
    _Scene,
    action_space,
    observations,
    run_each,
    step_episodes,
)

__all__ = ["SuspensionVectorEnv"]


class _Pack:
    """The sub-environments' runs in one MuJoCo model (:class:`tsfnn.pack.SimulationPack`), each episode in its
    sub-environment's place (a new one put in by :meth:`place`), or, where they cannot share one (numba off, a
    dead time), each run alone (:func:`tsfnn.envs.suspension.run_each`)."""

    def __init__(self):
        self.pack = None
        self.case: dict[int, int] = {}  # id(simulation) -> its case in the pack

    def place(self, episodes: list) -> None:
        """The sub-environments' episodes, ``episodes[i]`` new where it is not the pack's case i's run."""
        from ..pack import SimulationPack

        sims = [e.sim for e in episodes]
        if self.pack is None and any(s.plant.model.nhistory for s in sims):
            # a dead time's history is kept at the pack's time, which a new episode's case (at its row 0) does not
            # share: each alone
            self.pack = False
        if self.pack is None:
            try:
                self.pack = SimulationPack(sims)
            except ValueError:  # each alone
                self.pack = False
        elif self.pack:
            for i, sim in enumerate(sims):
                if self.pack.sims[i] is not sim:
                    self.pack.replace(i, sim)
        self.case = {id(sim): i for i, sim in enumerate(sims)}

    def advance(self, sims: list[Simulation], k1s: list[int]) -> None:
        """Advance each run ``sims[i]`` from its row ``sims[i].k`` to row ``k1s[i]`` or to its stop at a divergence.

        Contract: no run is done (``not sims[i].done``), ``sims[i].k < k1s[i] <= sims[i].n_rows``, and every run
        advances by the same number of rows ``k1s[i] - sims[i].k`` (a control period, or one row to record a
        divergence whose state is already beyond the limit); the rows reached may differ (an episode reset by the
        autoreset starts at row 0 while the others go on). After it each run is at row ``k1s[i]`` (``sims[i].k``)
        or stopped at its divergence (``sims[i].divergence``), its logs filled, bit for bit what its own
        ``run_chunk(k, k1s[i])`` gives (:func:`tsfnn.envs.suspension.run_each`, the reference; the runs of the
        other sub-environments do not move).
        """
        if not self.pack:
            run_each(sims, k1s)
            return
        rows = {self.case[id(sim)]: k1 - sim.k for sim, k1 in zip(sims, k1s)}
        while rows:  # a fault's row cuts the step (the pack steps to the first one)
            self.pack.step(rows)
            rows = {self.case[id(s)]: k1 - s.k for s, k1 in zip(sims, k1s) if not s.done and s.k < k1}

    def close(self) -> None:
        if self.pack:
            self.pack.close()


class SuspensionVectorEnv(gym.vector.VectorEnv):
    """N episodes of the quarter car's closed loop, one control period a step for all (``num_envs`` = N).

    Each sub-environment is a :class:`tsfnn.envs.suspension.SuspensionEnv` episode (its observation, action, reward
    and ``info`` as that module's docstring says), batched as Gymnasium's vector environments batch them:
    observations (N, 4) float64 in ``observation_space`` (``single_observation_space`` batched), actions (N, 1)
    float32 in [-1, 1], rewards (N,) float64, terminations and truncations (N,) bool, and ``info`` a dict of arrays
    of N with a ``_key`` bool mask per key saying which sub-environments have it (``divergence``, a str in an object
    array, and ``divergence_penalty`` only where the episode terminated), as ``SyncVectorEnv`` gives.

    ``reset(seed=s)`` seeds sub-environment i with ``s + i`` (a list gives one seed each; None keeps the
    experiment's seeds) as ``SyncVectorEnv`` does, so sub-environment i is the single environment reset with
    that seed; ``options={"reset_mask": mask}`` (a (N,) bool array) resets only those sub-environments.

    Autoreset: Gymnasium's next-step mode (``metadata["autoreset_mode"]`` is ``AutoresetMode.NEXT_STEP``, its
    default). A step that terminates or truncates a sub-environment returns that episode's last observation,
    reward and ``info``; the next ``step`` resets it (without a seed: the experiment's seeds, as the single
    environment's ``reset()``) and returns the new episode's first observation, reward 0, terminated and truncated
    False and the reset's ``info`` (``t`` 0), ignoring its action; the other sub-environments step on.
    :meth:`trajectory` gives a sub-environment's episode until then.

    Parameters
    ----------
    num_envs : int
        N, the number of sub-environments (>= 1).
    experiment, overrides, reward, render_mode, width, height
        As :class:`tsfnn.envs.suspension.SuspensionEnv`'s, shared by every sub-environment;
        ``render_mode="rgb_array"``: :meth:`render` returns a tuple of N frames.
    """

    metadata = {**SuspensionEnv.metadata, "autoreset_mode": AutoresetMode.NEXT_STEP}

    def __init__(
        self,
        num_envs: int = 1,
        experiment: str | Path | ExperimentConfig = None,
        overrides: Mapping[str, Any] | list[str] | None = None,
        reward: Mapping[str, float] | None = None,
        render_mode: str | None = None,
        width: int = 480,
        height: int = 480,
    ):
        if isinstance(num_envs, bool) or not isinstance(num_envs, (int, np.integer)) or num_envs < 1:
            raise ConfigError("num_envs", f"must be a whole number of sub-environments >= 1, got {num_envs!r}")
        self._rules = rules = _Rules.build(experiment, overrides, reward, render_mode, width, height)
        self.num_envs = n = int(num_envs)
        self.config, self.reward_weights = rules.config, rules.weights
        self.render_mode = render_mode
        self.single_action_space = action_space()
        self.action_space = batch_space(self.single_action_space, n)
        self.single_observation_space = rules.observation_space()
        self.observation_space = batch_space(self.single_observation_space, n)
        self.metadata = {**self.metadata, "render_fps": rules.render_fps}
        self._agents = [Agent() for _ in range(n)]  # one held force per sub-environment, kept across its episodes
        self._episodes: list[_Episode | None] = [None] * n
        self._scenes = [_Scene((height, width)) for _ in range(n)]
        self._obs = np.zeros((n, 4))
        self._autoreset = np.zeros(n, dtype=bool)
        self._pack = _Pack()

    def reset(self, *, seed: int | list[int | None] | None = None, options: dict[str, Any] | None = None):
        """Start every sub-environment's episode (or those of ``options["reset_mask"]``), sub-environment i seeded
        ``seed + i`` (or ``seed[i]``). Returns ``(observations (N, 4), {"t": zeros, "_t": the reset mask})``."""
        n = self.num_envs
        if seed is None:
            seeds = [None] * n
        elif isinstance(seed, (int, np.integer)) and not isinstance(seed, bool):
            seeds = [int(seed) + i for i in range(n)]
            super().reset(seed=int(seed))
        else:
            seeds = list(seed)
            if len(seeds) != n:
                raise ValueError(f"reset: a list of seeds must have num_envs = {n} of them, got {len(seeds)}")
        mask = np.ones(n, dtype=bool)
        if options is not None and "reset_mask" in options:
            mask = options["reset_mask"]
            if not (isinstance(mask, np.ndarray) and mask.dtype == np.bool_ and mask.shape == (n,) and mask.any()):
                raise ValueError(f"reset: options['reset_mask'] must be a ({n},) bool array with a True, got {mask!r}")
        which = np.flatnonzero(mask).tolist()
        for i in which:
            self._episodes[i] = _Episode(self._rules, self._agents[i], seeds[i])
        if None not in self._episodes:
            self._pack.place(self._episodes)
        advance = self._pack.advance if None not in self._episodes else run_each
        for i, obs in zip(which, observations([self._episodes[i] for i in which], advance)):
            self._obs[i] = obs
        self._autoreset[mask] = False
        return self._obs.copy(), {"t": np.zeros(n), "_t": mask.copy()}

    def step(self, actions):
        """One control period of every sub-environment, sub-environment i with the force ``actions[i, 0] x
        plant.u_max`` (N); one that ended at the last step is reset instead (the class docstring's autoreset).
        Returns ``(observations, rewards, terminations, truncations, infos)`` as the class docstring says."""
        episodes, n = self._episodes, self.num_envs
        if None in episodes:
            raise RuntimeError("call reset() before step() (every sub-environment: a reset_mask left some out)")
        fractions = action_of(actions, (n, 1))[:, 0]  # finite real numbers only (the contract)
        restart = self._autoreset
        rewards = np.zeros(n)
        terminations = np.zeros(n, dtype=bool)
        truncations = np.zeros(n, dtype=bool)
        t = np.zeros(n)  # s
        if restart.any():
            again = np.flatnonzero(restart).tolist()
            for i in again:
                episodes[i] = _Episode(self._rules, self._agents[i], None)
            self._pack.place(episodes)
            for i, obs in zip(again, observations([episodes[i] for i in again], self._pack.advance)):
                self._obs[i] = obs
            going = np.flatnonzero(~restart).tolist()
        else:
            going = range(n)
        stepped = [episodes[i] for i in going]
        for episode, fraction in zip(stepped, fractions[going].tolist()):
            episode.act(fraction)
        infos = {}
        if stepped:
            results = step_episodes(stepped, self._pack.advance)
            obs, reward, terminated, truncated, info = zip(*results)
            self._obs[going] = obs
            rewards[going] = reward
            terminations[going] = terminated
            truncations[going] = truncated
            t[going] = [d["t"] for d in info]
            steps = np.zeros(n, dtype=bool)
            steps[going] = True
            for key in ("u_N", "comfort", "travel", "tire_load"):
                column = np.zeros(n)
                column[going] = [d[key] for d in info]
                infos[key], infos[f"_{key}"] = column, steps.copy()
            if terminations.any():
                ended = [(i, d) for i, d in zip(going, info) if "divergence" in d]
                where = [i for i, _ in ended]
                message, penalty = np.full(n, None, dtype=object), np.zeros(n)
                message[where] = [d["divergence"] for _, d in ended]
                penalty[where] = [d["divergence_penalty"] for _, d in ended]
                has = np.zeros(n, dtype=bool)
                has[where] = True
                infos["divergence"], infos["_divergence"] = message, has
                infos["divergence_penalty"], infos["_divergence_penalty"] = penalty, has.copy()
        infos["t"], infos["_t"] = t, np.ones(n, dtype=bool)
        self._autoreset = terminations | truncations
        return self._obs.copy(), rewards, terminations, truncations, infos

    def render(self):
        """The scene of every sub-environment at the end of the last step, a tuple of N (height, width, 3) uint8
        RGB arrays (``render_mode="rgb_array"``); None, with Gymnasium's warning, without a render mode."""
        if self.render_mode is None:
            gym.logger.warn("render() called without a render mode: make the environment with render_mode='rgb_array'")
            return None
        if None in self._episodes:
            raise RuntimeError("call reset() before render()")
        for e in self._episodes:
            e.sim.show_state()  # a case of the pack: its state into its plant's own data, which the scene shows
        return tuple(scene.frame(e.sim.plant) for scene, e in zip(self._scenes, self._episodes))

    def close_extras(self, **kwargs) -> None:
        """Free the renderers and the pack."""
        for scene in self._scenes:
            scene.close()
        self._pack.close()

    def trajectory(self, i: int):
        """Sub-environment i's episode so far as the :class:`tsfnn.Trajectory` ``simulate`` returns (an episode that
        ended is replaced by the next ``step``'s autoreset: read it before)."""
        if self._episodes[i] is None:
            raise RuntimeError("call reset() before trajectory()")
        return self._episodes[i].sim.trajectory()
