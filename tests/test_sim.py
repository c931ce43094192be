"""tsfnn.sim.Simulation: a run cut into chunks is the whole run, bit for bit; observation() is what the controller
is given next; a controller that returns a given force (an agent's action) steps it one control period at a time."""

from __future__ import annotations

import numpy as np
import pytest

from tsfnn.config import experiment_from_mapping
from tsfnn.controllers.base import Controller
from tsfnn.sim import Simulation, simulate

X0 = [0.02, 0.02, 0.02, 0.02]  # the paper's initial state (m, m/s, m, m/s)

SENSORS = {"noise_std": [1e-4, 1e-3, 1e-4, 1e-3], "quantization": [1e-5, 1e-4, 1e-5, 1e-4], "delay": 0.002}


def _cfg(controller, **sections):
    base = {
        "controller": controller,
        "sim": {"duration": 0.4, "initial_state": [0.01, 0.0, 0.0, 0.0]},
        "road": {"type": "bump", "start": 0.05, "height": 0.03},
        "faults": [{"time": 0.1, "K_a_factor": 50.0}, {"time": 0.2003, "C_t_factor": 2.0}],
    }
    base.update(sections)
    return experiment_from_mapping(base)


def _identical(a, b):
    assert a.column_names == b.column_names and list(a.signals) == list(b.signals)
    for c in a.column_names:
        assert a[c].tobytes() == b[c].tobytes(), c
    for s in a.signals:
        assert a.signals[s].tobytes() == b.signals[s].tobytes(), s


@pytest.mark.parametrize(
    "controller, sections",
    [
        ({"type": "tsfnn"}, {}),  # the compiled loop where numba is installed
        ({"type": "lqr"}, {}),
        ({"type": "skyhook"}, {"sensors": SENSORS, "actuator": {"rate_limit": 1e5, "time_constant": 0.005}}),
        ({"type": "tsfnn", "rules": "diagonal"}, {"tire": {"model": "contact"}, "suspension": {"travel_limit": 0.05}}),
    ],
    ids=["tsfnn", "lqr", "skyhook-sensors-actuator", "tsfnn-contact-bumps"],
)
def test_any_cut_into_chunks_is_the_whole_run(controller, sections):
    cfg = _cfg(controller, **sections)
    whole = simulate(cfg)
    sim = Simulation(cfg)
    rng = np.random.default_rng(0)
    while not sim.done:  # uneven chunks, some ending on a fault row (200, 401), some mid control period
        k1 = sim.k + int(rng.integers(1, 120))
        assert sim.run_chunk(sim.k, k1) == min(k1, sim.n_rows)
    _identical(sim.trajectory(), whole)
    assert len(whole) == cfg.sim.n_steps and whole["K_a"][-1] == 50.0 * cfg.plant.K_a


def test_run_chunk_refuses_a_row_other_than_the_one_reached():
    sim = Simulation(_cfg({"type": "passive"}))
    sim.run_chunk(0, 10)
    with pytest.raises(ValueError, match="row 5"):
        sim.run_chunk(5, 20)


class _Recorder(Controller):
    """Zero force; keeps every x it is given."""

    def __init__(self):
        self.seen = []

    def compute(self, t, x, u_prev):
        self.seen.append(np.array(x))
        return 0.0


@pytest.mark.parametrize("sections", [{}, {"sensors": SENSORS}], ids=["state", "sensors"])
def test_observation_is_what_the_controller_is_given_at_the_next_control_row(sections):
    cfg = _cfg({"type": "passive"}, **sections)
    rec = _Recorder()
    sim = Simulation(cfg, controller=rec)
    every = sim.every
    observed = []
    while not sim.done:
        observed.append(sim.observation())
        sim.run_chunk(sim.k, sim.k + every)
    assert len(observed) == len(rec.seen) == cfg.sim.n_steps // every
    for o, s in zip(observed, rec.seen):
        assert o.tobytes() == s.tobytes()
    _identical(sim.trajectory(), simulate(cfg))  # asking changed nothing


class _Agent(Controller):
    """Returns whatever force was set last: what an environment's controller does with the agent's action."""

    action = 0.0

    def compute(self, t, x, u_prev):
        return self.action


def test_stepping_with_an_agents_zero_action_is_the_passive_run_bit_for_bit():
    cfg = _cfg({"type": "passive"})
    agent = _Agent()
    sim = Simulation(cfg, controller=agent)
    while not sim.done:
        sim.run_chunk(sim.k, sim.k + sim.every)
    _identical(sim.trajectory(), simulate(cfg))


def test_an_agents_actions_are_held_for_one_period_and_saturated():
    cfg = _cfg({"type": "passive"})
    agent = _Agent()
    sim = Simulation(cfg, controller=agent)
    actions = [500.0, -1e5, 0.0, 2500.0]
    for a in actions:
        agent.action = a
        sim.run_chunk(sim.k, sim.k + sim.every)
    traj = sim.trajectory()
    every = sim.every
    assert len(traj) == 4 * every
    np.testing.assert_array_equal(traj["u_cmd"], np.repeat(actions, every))
    np.testing.assert_array_equal(traj["u"], np.repeat([500.0, -cfg.plant.u_max, 0.0, 2500.0], every))


def test_a_run_steps_on_one_blas_thread_and_restores_the_pool():
    """Simulation.run limits BLAS to one thread while it steps (sim.one_blas_thread) and gives the pool back."""
    from threadpoolctl import threadpool_info

    from tsfnn.config import experiment_from_mapping
    from tsfnn.sim import simulate

    def blas_threads():
        return [lib["num_threads"] for lib in threadpool_info() if lib["user_api"] == "blas"]

    before = blas_threads()
    seen = []

    class Probe:
        def compute(self, t, x, u_prev):
            if not seen:
                seen.append(blas_threads())
            return 0.0

    simulate(experiment_from_mapping({"sim": {"duration": 0.01, "initial_state": X0}}), controller=Probe())
    assert before and seen[0] == [1] * len(seen[0])
    assert blas_threads() == before
