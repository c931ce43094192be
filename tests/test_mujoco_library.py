"""MuJoCo's stage timers are off while a run steps, restored after, and switching them off changes no bit."""

import contextlib
import ctypes

import mujoco
import numpy as np
import pytest

import tsfnn.mujoco_library as ml
from tsfnn.config import load_experiment
from tsfnn.sim import Simulation, simulate, stepping


def _callback():
    return ctypes.c_void_p.in_dll(ml.library(), "mjcb_time")


def test_the_bindings_time_every_stage_and_stage_timers_off_stops_it_and_restores_it():
    model = mujoco.MjModel.from_xml_path("models/quarter_car.xml")
    data = mujoco.MjData(model)
    before = _callback().value
    assert before is not None  # the bindings install a clock: the timers count by default
    timer = data.timer[mujoco.mjtTimer.mjTIMER_STEP]
    mujoco.mj_step(model, data)
    timed = timer.duration
    assert timed > 0.0
    with stage_timers_off_nested():
        for _ in range(3):
            mujoco.mj_step(model, data)
        assert timer.duration == timed  # not timed (the steps are still counted)
    assert _callback().value == before
    mujoco.mj_step(model, data)
    assert timer.duration > timed


@contextlib.contextmanager
def stage_timers_off_nested():
    with ml.stage_timers_off():
        with ml.stage_timers_off():  # nested: the inner one restores the outer one's "off"
            pass
        assert _callback().value is None
        yield


def test_the_callback_is_restored_when_the_run_raises():
    before = _callback().value
    with pytest.raises(RuntimeError), stepping():
        assert _callback().value is None
        raise RuntimeError("a controller raised")
    assert _callback().value == before


def test_a_run_steps_without_timers_and_its_trajectory_is_the_same_to_the_bit(monkeypatch):
    config = load_experiment("experiments/paper.toml", ["sim.duration=0.3", "controller.type=skyhook"])
    sim = Simulation(config)
    seen = []
    step = sim.run_chunk

    def run_chunk(*args):
        seen.append(_callback().value)
        return step(*args)

    monkeypatch.setattr(sim, "run_chunk", run_chunk)
    sim.run()
    assert seen and all(v is None for v in seen)
    off = simulate(config)
    monkeypatch.setattr(ml, "stage_timers_off", contextlib.nullcontext)
    on = simulate(config)
    for name, column in off.columns.items():
        assert np.array_equal(np.asarray(column), np.asarray(on.columns[name]), equal_nan=True), name
