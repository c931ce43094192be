"""Speed of the Gymnasium environment: a 20 s episode of constant action against the bare mj_step loop.

    python benchmarks/gym_env.py [--repeats 5] [--duration 20]

Each episode (``reset`` included: the run's set-up, the road sampled) is alternated with its own bare loop (the same
model, road and duration, benchmarks/closed_loop.bare_loop_s: write the road joint and ``mj_step``, nothing else),
so that both see the same load; a row's ratio is the median over --repeats pairs of episode / bare, in CPU time of
the thread (``time.thread_time``: what the other engineers' processes on a shared machine do not inflate) and in
wall time (what a user waits; noisy under load), with the range of the CPU ratios. The target: at most
2.5x. The load average is printed beside.

Rows, from the environment itself outward:

* ``env.unwrapped``: the environment alone;
* ``gymnasium.make``: what a user gets, the environment inside Gymnasium's ``OrderEnforcing`` (one flag checked per
  step) and ``PassiveEnvChecker`` (checks the first step's data, then one call through); ``tsfnn/Suspension-v0`` is
  registered without ``max_episode_steps`` (the experiment's ``sim.duration`` truncates), so there is no
  ``TimeLimit``;
* ``gymnasium.make(..., max_episode_steps=N)``: with ``TimeLimit`` as well (a step counter).

The last line gives what the wrappers cost per step, in microseconds of CPU time, measured on their own: the same
stacks (``make``'s and ``make``'s with ``TimeLimit``) around an environment whose ``step`` does nothing, against one
``mj_step`` of the model.

Measured with the held action in the compiled loop (main at ec41b10; 2 cores shared with other work, load average
1.35; 20 s, 5 repeats), CPU time: ``env.unwrapped`` 1.56x (1.56-1.57), ``gymnasium.make`` 1.58x (1.49-1.69), with
``TimeLimit`` 1.78x (1.45-2.54); wall time 1.57-1.80x (at load 4.3 on the branch: 1.70x, 1.65x, 1.67x). The
target, 2.5x, is met. The wrappers cost 0.3-0.7 us per
step (``TimeLimit`` 0.4 us more). Where the time goes, adding one part at a time (a step is one control period, two
physics steps in the paper's experiment; load 3.3-4.3, medians of 3): the rows in the compiled loop run whole
0.82-0.85x (the physics alone: ``mj_step`` from C without the Python bare loop's own overhead), cut into one chunk
per step 1.18-1.23x (``run_chunk``'s Python and the call into the loop, through its entry point: numba's typing of
its dozen arrays, skipped there, cost 0.5x), the reward terms +0.12x (compiled, ``tsfnn._numba.reward_terms``; in
Python 0.25x), the observation +0.2x (left by the loop in its state, copied and checked against the box), the
step's own Python (the action, the reward, ``info``) +0.1x. Without numba the episode runs the Python loop (2.8x
on a quieter machine); the non-ideal plant (``[actuator]``, ``[sensors]``, the contact tire, bump stops) runs
compiled too (not measured here).
"""

import argparse
import os
import statistics
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

import gymnasium  # noqa: E402
from closed_loop import bare_loop_s  # noqa: E402

import tsfnn.envs  # noqa: E402, F401
from tsfnn import markdown  # noqa: E402


def episode_s(env, action) -> tuple[float, float, int]:
    """(CPU s, wall s, steps) of one episode from ``reset``."""
    c0, t0 = time.thread_time(), time.perf_counter()
    env.reset(seed=0)
    steps, done = 0, False
    while not done:
        _, _, terminated, truncated, _ = env.step(action)
        done = terminated or truncated
        steps += 1
    return time.thread_time() - c0, time.perf_counter() - t0, steps


def bare_s(config) -> tuple[float, float]:
    """(CPU s, wall s) of the bare loop."""
    c0 = time.thread_time()
    wall = bare_loop_s(config)
    return time.thread_time() - c0, wall


class _Idle(gymnasium.Env):
    """An environment whose step does nothing (the spaces and the data of ``like``): the wrappers' cost alone."""

    def __init__(self, like):
        self.observation_space, self.action_space = like.observation_space, like.action_space
        self._obs = like.reset(seed=0)[0]

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        return self._obs.copy(), {}

    def step(self, action):
        return self._obs.copy(), 0.0, False, False, {}


def wrapper_us(env, action, n: int = 200_000) -> tuple[float, float]:
    """CPU us per step of ``gymnasium.make``'s wrappers, without and with ``TimeLimit``, over an idle environment."""
    from gymnasium.wrappers import OrderEnforcing, PassiveEnvChecker, TimeLimit

    idle = _Idle(env)
    out = []
    for wrapped in (OrderEnforcing(PassiveEnvChecker(idle)), TimeLimit(OrderEnforcing(PassiveEnvChecker(idle)), 10**9)):
        times = []
        for target in (wrapped, idle):
            target.reset(seed=0)
            target.step(action)
            c0 = time.thread_time()
            for _ in range(n):
                target.step(action)
            times.append(time.thread_time() - c0)
        out.append((times[0] - times[1]) / n * 1e6)
    return out[0], out[1]


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--duration", type=float, default=20.0)
    args = p.parse_args()
    kwargs = {"experiment": ROOT / "experiments" / "paper.toml", "overrides": {"sim.duration": args.duration}}
    made = gymnasium.make("tsfnn/Suspension-v0", **kwargs)
    config = made.unwrapped.config
    limited = gymnasium.make("tsfnn/Suspension-v0", max_episode_steps=10**9, **kwargs)
    action = np.array([0.1], np.float32)  # 300 N
    n_steps = config.sim.n_steps
    print(f"load average {os.getloadavg()[0]:.2f} (2-core machine); {n_steps} physics steps")
    table = []
    cases = (
        ("env.unwrapped", made.unwrapped),
        ("gymnasium.make", made),
        ("gymnasium.make, max_episode_steps", limited),
    )
    bare_step_us = []
    for label, env in cases:
        episode_s(env, action)  # warm-up
        rows = []
        for _ in range(args.repeats):
            cpu, wall, steps = episode_s(env, action)
            b_cpu, b_wall = bare_s(config)
            rows.append((cpu, wall, b_cpu, b_wall))
        cpu_r = sorted(r[0] / r[2] for r in rows)
        wall_r = statistics.median(r[1] / r[3] for r in rows)
        cpu, b_cpu = statistics.median(r[0] for r in rows), statistics.median(r[2] for r in rows)
        bare_step_us.append(b_cpu / n_steps * 1e6)
        table.append(
            [
                f"{label}, {args.duration:g} s, constant action",
                f"{cpu:.3f}",
                f"{b_cpu:.3f}",
                f"{statistics.median(cpu_r):.2f} ({cpu_r[0]:.2f}-{cpu_r[-1]:.2f})",
                f"{wall_r:.2f}",
            ]
        )
    head = ["case", "CPU time (s)", "bare CPU (s)", "CPU ratio (range)", "wall ratio"]
    print("\n".join(markdown.table(head, table, align="lrrrr")))
    made_us, limited_us = wrapper_us(made.unwrapped, action)
    print(
        f"wrappers per step (CPU): OrderEnforcing + PassiveEnvChecker {made_us:.2f} us, with TimeLimit "
        f"{limited_us:.2f} us; one bare mj_step {statistics.median(bare_step_us):.1f} us"
    )
    print(f"load average {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
