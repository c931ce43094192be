"""Packs (tsfnn.pack): K cars in one MuJoCo model, each case its own run bit for bit."""

import dataclasses

import mujoco
import numpy as np
import pytest

from tsfnn.config import PlantConfig, SimConfig, SuspensionConfig, TireConfig
from tsfnn.pack import pack_models
from tsfnn.plant import MODEL_PATH, QuarterCar
from tsfnn.road import make_road, road_config_from_mapping

ROAD = road_config_from_mapping(
    {
        "type": "sequence",
        "speed": 20.0,
        "segments": [
            {"type": "bump", "height": 0.03, "length": 0.3, "start": 0.5},
            {"type": "iso8608", "road_class": "C", "start": 1.0, "seed": 4},
        ],
    }
)


def test_each_case_of_a_pack_is_its_run_alone_bit_for_bit():
    # Four cars of other masses and springs, each under its own skyhook gain, faults at other steps (written into
    # the pack at run time as the single run writes them): every state of every step equal.
    base, sim = PlantConfig(), SimConfig()
    cars = [
        QuarterCar(dataclasses.replace(base, m_s=base.m_s * (1 + 0.1 * k), K_a=base.K_a * (1 + 0.2 * k)), sim)
        for k in range(4)
    ]
    gains = [0.0, 1500.0, 3000.0, 6000.0]  # N s/m
    faults = {1: 2000, 3: 3100}  # case -> the step at which K_a and K_t go x50
    pack = pack_models(MODEL_PATH, [c.model for c in cars])
    data = mujoco.MjData(pack.model)
    n = 4000
    t = np.arange(n) * sim.dt
    z_r, dz_r = make_road(ROAD).sample(t)
    x0 = (0.02, 0.02, 0.02, 0.02)
    for k in range(4):
        q, v = pack.qpos[k], pack.dof[k]
        data.qpos[q["chassis_z"]], data.qvel[v["chassis_z"]], data.qpos[q["wheel_z"]], data.qvel[v["wheel_z"]] = x0
    mujoco.mj_forward(pack.model, data)
    alone = []
    for k, car in enumerate(cars):
        car.reset(x0)
        states = np.empty((n, 4))
        for i in range(n):
            if faults.get(k) == i:
                car.set_coefficients(K_a=50 * car.coefficients["K_a"], K_t=50 * car.coefficients["K_t"])
            car.set_road(z_r[i], dz_r[i])
            car.data.ctrl[0] = -gains[k] * car.data.qvel[car._ia_v]
            car.step()
            states[i] = car.state()
        alone.append(states)
    for car in cars:  # the pack starts from the nominal springs, as the runs did
        car.set_coefficients(K_a=car.config.K_a, K_t=car.config.K_t)
    for k, car in enumerate(cars):
        pack.write(k, car.model)
    packed = np.empty((4, n, 4))
    for i in range(n):
        for k, car in enumerate(cars):
            if faults.get(k) == i:
                car.set_coefficients(K_a=50 * car.config.K_a, K_t=50 * car.config.K_t)
                pack.write(k, car.model)
            q, v = pack.qpos[k], pack.dof[k]
            data.qpos[q["road_z"]], data.qvel[v["road_z"]] = z_r[i], dz_r[i]
            data.ctrl[pack.ctrl[k]["active_force"]] = -gains[k] * data.qvel[v["chassis_z"]]
        mujoco.mj_step(pack.model, data)
        for k in range(4):
            q, v = pack.qpos[k], pack.dof[k]
            packed[k, i] = (data.qpos[q["chassis_z"]], data.qvel[v["chassis_z"]], data.qpos[q["wheel_z"]],
                            data.qvel[v["wheel_z"]])  # fmt: skip
    for k in range(4):
        np.testing.assert_array_equal(packed[k], alone[k], err_msg=f"case {k}")
    assert np.abs(alone[3][-1] - alone[0][-1]).max() > 1e-4  # the cases did differ


def test_a_pack_holds_one_structure_and_one_time_step():
    ideal = QuarterCar(PlantConfig()).model
    stops = QuarterCar(PlantConfig(), suspension=SuspensionConfig(travel_limit=0.05)).model  # one sensor more
    with pytest.raises(ValueError, match="case 1: its model's named elements differ"):
        pack_models(MODEL_PATH, [ideal, stops])
    contact = QuarterCar(PlantConfig(), tire=TireConfig(model="contact")).model  # the same names, contype 1
    with pytest.raises(ValueError, match=r"case 1: its model's \w+ differs"):
        pack_models(MODEL_PATH, [ideal, contact])
    with pytest.raises(ValueError, match=r"case 1: opt.timestep differs"):
        pack_models(MODEL_PATH, [QuarterCar(PlantConfig()).model, QuarterCar(PlantConfig(), SimConfig(dt=0.001)).model])


# --------------------------------------------------------------------------------------------- stepping packs

from tsfnn.api import load_experiment  # noqa: E402
from tsfnn.metrics import compute_metrics  # noqa: E402
from tsfnn.pack import SimulationPack, pack_key, simulate_pack  # noqa: E402
from tsfnn.sim import PackReset, Simulation, simulate  # noqa: E402

needs_numba = pytest.mark.skipif(not __import__("tsfnn.numba_switch").numba_switch.NUMBA.enabled, reason="numba off")


def _same_run(a, b, what: str) -> None:
    assert list(a.columns) == list(b.columns), what
    for c in a.columns:
        np.testing.assert_array_equal(np.asarray(a.columns[c]), np.asarray(b.columns[c]), err_msg=f"{what}: {c}")
    assert list(a.signals) == list(b.signals), what
    for c in a.signals:
        np.testing.assert_array_equal(a.signals[c], b.signals[c], err_msg=f"{what}: signal {c}")
    assert (a.divergence is None) == (b.divergence is None), what
    if a.divergence is not None:
        assert a.divergence.message() == b.divergence.message(), what
    else:
        assert compute_metrics(a, a.config) == compute_metrics(b, b.config), what


def _cases(path: str, variants: list[list[str]], common: list[str]):
    return [load_experiment(path, common + v) for v in variants]


PAPER_VARIANTS = [  # faults at other times, another seed and road, another plant: each case its own
    ["faults.0.time=0.8"],
    ["faults.0.time=1.35", "plant.m_s=320"],
    ["road.type=iso8608", "road.road_class=C", "road.seed=7", "road.speed=20", "faults.0.time=1.0"],
    ["faults.0.K_a_factor=20", "faults.0.time=0.3", "plant.K_a=15000"],
]


@needs_numba
@pytest.mark.parametrize("controller", ["passive", "skyhook", "lqr", "constant", "tsfnn", "hinf"])
def test_every_case_of_a_pack_is_its_run_alone_bit_for_bit(controller):
    configs = _cases("experiments/paper.toml", PAPER_VARIANTS, ["sim.duration=1.5", f"controller.type={controller}"])
    assert len({pack_key(c) for c in configs}) == 1
    sims = [Simulation(c) for c in configs]
    pack = SimulationPack(sims)  # they do share one model (else ValueError)
    pack.run()
    packed = [s.trajectory() for s in sims]
    for i, (config, traj) in enumerate(zip(configs, packed)):
        _same_run(simulate(config), traj, f"{controller} case {i}")


@needs_numba
@pytest.mark.parametrize("vehicle", ["half_car", "full_car"])
def test_the_half_and_full_cars_pack_bit_for_bit(vehicle):
    variants = [["faults.0.time=0.5"], ["faults.0.time=0.9", "faults.0.corner=rl"], ["vehicle.m_s=1500"]]
    if vehicle == "half_car":
        variants[1] = ["faults.0.time=0.9", "faults.0.corner=r"]
    for controller in ("skyhook", "hinf"):  # kernels per corner (the T-S FNN's on the quarter car above)
        configs = _cases(f"experiments/{vehicle}.toml", variants, ["sim.duration=1.2", f"controller.type={controller}"])
        sims = [Simulation(c) for c in configs]
        SimulationPack(sims).run()
        for i, (config, s) in enumerate(zip(configs, sims)):
            _same_run(simulate(config), s.trajectory(), f"{vehicle} {controller} case {i}")


class _NaNAt:
    """A controller whose compiled kernel (the Gymnasium environment's held force) turns NaN at a chosen row."""

    def __init__(self, force: float):
        from tsfnn.envs.held_kernel import held_kernel

        self.force = np.array([force])
        self.kern = held_kernel(self.force)

    def compute(self, t, x, u_prev):
        return float(self.force[0])

    def compiled_kernel(self):
        return self.kern


@needs_numba
def test_a_diverging_case_and_a_nan_command_stop_alone_and_change_no_other_row():
    common = ["sim.duration=1.5", "controller.type=tsfnn"]
    configs = _cases("experiments/paper.toml", [[], ["sim.divergence_limit=0.02"], ["faults.0.time=0.7"]], common)
    sims = [Simulation(c) for c in configs]
    nan_config = load_experiment("experiments/paper.toml", ["sim.duration=1.5", "controller.type=passive"])
    # the NaN case: a held force (its own kernel kind) cannot share the T-S FNN's loop ...
    with pytest.raises(ValueError, match="kernels differ"):
        SimulationPack(sims + [Simulation(nan_config, controller=_NaNAt(float("nan")))])
    pack = SimulationPack(sims)
    pack.run()
    alone = [simulate(c) for c in configs]
    assert alone[1].divergence is not None and alone[0].divergence is None
    for i, (a, s) in enumerate(zip(alone, sims)):
        _same_run(a, s.trajectory(), f"case {i}")
    # ... so NaN commands are held forces too: one NaN from row 1200 on, among finite ones
    held = [_NaNAt(0.0) for _ in range(3)]
    sims = [Simulation(nan_config, controller=h) for h in held]
    pack = SimulationPack(sims)
    pack.run_chunk(1200)
    held[1].force[0] = float("nan")
    held[2].force[0] = 100.0
    pack.run()
    assert sims[1].divergence is not None and "NaN" in sims[1].divergence.message() and sims[1].k == 1200
    assert sims[0].divergence is None and sims[0].k == sims[0].n_rows
    one = Simulation(nan_config, controller=(h := _NaNAt(0.0)))
    one.run_chunk(0, 1200)
    h.force[0] = 100.0
    one.run()
    _same_run(one.trajectory(), sims[2].trajectory(), "the case beside the NaN")


@needs_numba
def test_simulate_pack_runs_each_case_alone_after_mujoco_reset_the_pack(monkeypatch):
    configs = _cases("experiments/paper.toml", [["faults.0.time=0.5"], []], ["sim.duration=1.0"])
    calls = []

    def reset(self, k1):
        calls.append(k1)
        raise PackReset("MuJoCo's instability warning at t = 0.1 s")

    monkeypatch.setattr(SimulationPack, "run_chunk", reset)
    trajs = simulate_pack(configs)
    assert calls, "the pack was tried"
    for c, traj in zip(configs, trajs):
        _same_run(simulate(c), traj, "alone after the reset")


@needs_numba
@needs_numba
def test_a_packs_lists_are_numbas_typed_lists_of_its_items():
    from collections import namedtuple

    import numba
    from numba.typed import List

    from tsfnn import _numba

    configs = _cases("experiments/paper.toml", PAPER_VARIANTS[:3], ["sim.duration=0.1", "controller.type=lqr"])
    pack = SimulationPack([Simulation(c) for c in configs])
    outside = namedtuple("Outside", "a sig")  # a kind of no module of tsfnn's: its list is built per process
    same = lambda a, b: type(a) is type(b) and all(np.array_equal(x, y, equal_nan=True) for x, y in zip(a, b))  # noqa: E731
    for name in ("mjs", "kerns", "logs"):
        items = list(getattr(pack._loop, name))
        for built in (_numba.typed_list(items), _numba.typed_list([outside(np.ones(2), np.zeros(1))] * 2)):
            reference = List(list(built))
            assert numba.typeof(built) == numba.typeof(reference)
            assert len(built) == len(reference)
            for a, b in zip(built, reference):
                assert same(a, b)
    assert not _numba._own_item(outside(np.ones(2), np.zeros(1))) and _numba._own_item(pack._loop.kerns[0])
    kern = pack._loop.kerns[2]
    _numba.set_item(pack._loop.kerns, 0, kern)
    assert same(pack._loop.kerns[0], kern)


def test_what_cannot_share_a_pack_is_refused_by_name():
    a = load_experiment("experiments/paper.toml", ["sim.duration=1.0"])
    longer = load_experiment("experiments/paper.toml", ["sim.duration=1.5"])
    with pytest.raises(ValueError, match="case 1: its n_rows differs"):
        SimulationPack([Simulation(a), Simulation(longer)])
    sensed = load_experiment("experiments/paper.toml", ["sim.duration=1.0", "sensors.delay=0.002"])
    assert pack_key(sensed) is not None and pack_key(sensed) != pack_key(a)  # measured in the loop: packs apart
    slewed = load_experiment("experiments/paper.toml", ["sim.duration=1.0", "actuator.rate_limit=1e5"])
    assert pack_key(slewed) is not None and pack_key(slewed) != pack_key(a)  # slewed in the loop: packs apart
    lag = load_experiment("experiments/paper.toml", ["sim.duration=1.0", "actuator.time_constant=0.01"])
    assert pack_key(lag) is not None and pack_key(lag) != pack_key(a)  # a pack holds one structure
    with pytest.raises(ValueError, match="case 1: its model's \\w+ differs"):
        SimulationPack([Simulation(a), Simulation(lag)])
    half = load_experiment("experiments/half_car.toml", ["sim.duration=1.0", "controller.type=tsfnn"])
    assert pack_key(half) != pack_key(a)


# --------------------------------------------------------------------------------------------- packs in batches

import pyarrow.parquet as pq  # noqa: E402

from tsfnn.batch import load_sweep, run_batch  # noqa: E402
from tsfnn.batch.engine_local import packed_tasks  # noqa: E402

#: An import-path controller with a compiled kernel of tsfnn's own kind (so its cases share packs): skyhook's law,
#: each run logged at reset (tag pid); ``how`` misbehaves when the run is closed, after its pack was stepped.
PACKED = """
import ctypes, os, time
from dataclasses import dataclass
from tsfnn.controllers import law_kernels

class Packed:
    @dataclass(frozen=True)
    class Config:
        how: str = "none"
        tag: str = "a"
        c_sky: float = 2000.0
        folder: str = "."

    def __init__(self, params, plant, control_period):
        self.p = params
        self.kern = law_kernels.skyhook(params.c_sky)

    def reset(self):
        with open(os.path.join(self.p.folder, "runs.log"), "a") as f:
            f.write(f"{self.p.tag} {os.getpid()}\\n")

    def compute(self, t, x, u_prev):
        return -self.p.c_sky * float(x[1])

    def compiled_kernel(self):
        return self.kern

    def close(self):
        if self.p.how == "exit":
            os._exit(7)
        if self.p.how == "segv":
            ctypes.string_at(0)
        if self.p.how == "hang":
            while True:
                time.sleep(0.05)
"""


def _packed_sweep(tmp_path, cases, extra: str = ""):
    (tmp_path / "packed.py").write_text(PACKED)
    (tmp_path / "base.toml").write_text(
        f"[sim]\nduration = 0.4\ninitial_state = [0.02, 0.02, 0.02, 0.02]\n[[faults]]\ntime = 0.2\nK_a_factor = 50.0\n"
        f'[controller]\ntype = "packed:Packed"\nfolder = "{tmp_path}"\n'
    )
    body = 'base = "base.toml"\n' + extra + "\n"
    for tag, how, more in cases:
        body += f'[[cases]]\nname = "{tag}"\n"controller.tag" = "{tag}"\n"controller.how" = "{how}"\n{more}'
    (tmp_path / "sweep.toml").write_text(body)
    return load_sweep(tmp_path / "sweep.toml")


def _runs_of(tmp_path):
    counts = {}
    for line in (tmp_path / "runs.log").read_text().splitlines():
        counts[line.split()[0]] = counts.get(line.split()[0], 0) + 1
    return counts


def _packed_rows_as_alone(tmp_path, sweep) -> dict:
    """Run ``sweep`` in packs of 4 and each case alone; every row is the same but ``wall_s``. The packed rows."""
    packed, alone = tmp_path / "packed", tmp_path / "alone"
    run_batch(sweep, packed, workers=1, pack=4, progress=False)
    run_batch(sweep, alone, workers=1, pack=1, progress=False)
    a, b = _rows_of(packed), _rows_of(alone)
    for name in a:
        ra = {k: v for k, v in a[name].items() if k != "wall_s"}
        rb = {k: v for k, v in b[name].items() if k != "wall_s"}
        assert ra == rb, name
    return a


def _rows_of(out):
    return {r["name"]: r for r in pq.read_table(out / "results.parquet").to_pylist()}


@needs_numba
def test_a_batch_in_packs_gives_every_case_the_row_it_has_alone(tmp_path):
    cases = [(f"c{i}", "none", f'"controller.c_sky" = {1000.0 * i}\n"faults.0.time" = {0.1 + 0.05 * i}\n')
             for i in range(5)]  # fmt: skip
    cases.append(("diverges", "none", '"sim.divergence_limit" = 0.021\n'))
    sweep = _packed_sweep(tmp_path, cases)
    assert [len(t) for t in packed_tasks(sweep.cases, 4)] == [3, 3]  # as few packs as 4 allows, even
    # by default only packs long enough to pay their set-up: these 0.4 s cases (800 rows) would run alone
    from tsfnn.pack import PACK_MIN_ROWS

    assert [len(t) for t in packed_tasks(sweep.cases, 4, PACK_MIN_ROWS)] == [1] * 6
    assert [len(t) for t in packed_tasks(sweep.cases, 4, 3 * 800)] == [3, 3]
    assert [len(t) for t in packed_tasks(sweep.cases, 4, 3 * 800 + 1)] == [1] * 6
    a = _packed_rows_as_alone(tmp_path, sweep)
    assert a["diverges"]["status"] == "diverged" and a["c4"]["status"] == "ok"
    assert _runs_of(tmp_path) == {t: 2 for t, _, _ in cases}  # once packed, once alone


@needs_numba
@pytest.mark.parametrize("how", ["exit", "segv"])
def test_a_pack_whose_process_dies_runs_its_cases_alone_and_charges_only_the_culprit(tmp_path, how):
    cases = [("good1", "none", ""), ("bad", how, ""), ("good2", "none", ""), ("good3", "none", "")]
    sweep = _packed_sweep(tmp_path, cases)
    out = tmp_path / "out"
    result = run_batch(sweep, out, workers=1, pack=4, progress=False)
    rows = _rows_of(out)
    for tag in ("good1", "good2", "good3"):
        assert rows[tag]["status"] == "ok", rows[tag]["error"]
    assert rows["bad"]["status"] == "error" and "died 3 times" in rows["bad"]["error"]
    # the pack once (every case), then each alone: the innocents once more, the culprit its three attempts
    assert _runs_of(tmp_path) == {"good1": 2, "good2": 2, "good3": 2, "bad": 4}
    assert (result.total, result.done, result.failed) == (4, 4, 1)


@needs_numba
def test_a_pack_past_its_time_runs_its_cases_alone_and_only_the_culprit_times_out(tmp_path):
    cases = [("good1", "none", ""), ("stuck", "hang", ""), ("good2", "none", "")]
    sweep = _packed_sweep(tmp_path, cases, extra="case_timeout_s = 1.0")
    out = tmp_path / "out"
    run_batch(sweep, out, workers=1, pack=4, progress=False)
    rows = _rows_of(out)
    assert rows["good1"]["status"] == rows["good2"]["status"] == "ok"
    assert rows["stuck"]["status"] == "error" and rows["stuck"]["error"].startswith("timed out")
    assert _runs_of(tmp_path) == {"good1": 2, "good2": 2, "stuck": 2}


@needs_numba
@pytest.mark.ray
@pytest.mark.slow
def test_on_ray_a_pack_whose_process_dies_runs_its_cases_alone_and_charges_only_the_culprit(tmp_path):
    pytest.importorskip("ray")
    cases = [("good1", "none", ""), ("bad", "segv", ""), ("good2", "none", "")]
    sweep = _packed_sweep(tmp_path, cases)
    out = tmp_path / "out"
    result = run_batch(sweep, out, engine="ray", workers=1, pack=4, progress=False)
    rows = _rows_of(out)
    assert rows["good1"]["status"] == rows["good2"]["status"] == "ok"
    assert rows["bad"]["status"] == "error" and rows["bad"]["error"].endswith("killed by SIGSEGV (signal 11))")
    assert _runs_of(tmp_path) == {"good1": 2, "good2": 2, "bad": 4}
    assert (result.total, result.done, result.failed) == (3, 3, 1)


# --------------------------------------------------------------------------------------------- the non-ideal plant

#: The non-ideal plant in the compiled loop: an actuator lag, rate limit and dead
#: time, the contact tire, bump stops close enough to be hit (their force columns nonzero).
NONIDEAL = [
    "actuator.time_constant=0.01",
    "actuator.rate_limit=2e4",
    "actuator.delay=0.003",
    "tire.model=contact",
    "suspension.travel_limit=0.004",
]
NONIDEAL_VARIANTS = {  # a fault at a different time per case, the rolling tire, one case diverging mid-run
    "quarter_car": [
        ["faults.0.time=0.3", "road.segments.0.start=0.2"],
        ["faults.0.time=0.5", "plant.m_s=320", "tire.model=rolling", "road.segments.0.start=0.1"],
        ["sim.initial_state=[0.0, 0.0, 0.0, 0.0]", "road.segments.0.start=0.3", "sim.divergence_limit=0.05"],
        ["faults.0.time=0.45", "actuator.time_constant=0.02", "actuator.delay=0.0028", "actuator.rate_limit=1e4"],
    ],
    "full_car": [
        ["faults.0.time=0.3", "road.segments.0.start=0.2"],
        ["faults.0.time=0.5", "faults.0.corner=rl", "road.segments.0.start=0.1", "tire.model=rolling"],
        [f"sim.initial_state=[{', '.join(['0.0'] * 14)}]", "road.segments.0.start=0.3", "sim.divergence_limit=0.05"],
        ["faults.0.time=0.45", "vehicle.m_s=1500", "actuator.rate_limit_rear=1e4"],  # its own rate at the rear
    ],
}


def _per_state(vehicle: str, pos: float, vel: float) -> str:
    n = 2 if vehicle == "quarter_car" else 7  # the quarter car's [z_s, dz_s, z_u, dz_u]; a vehicle's [q, dq]
    return "[" + ", ".join([str(pos), str(vel)] * 2 if n == 2 else [str(pos)] * n + [str(vel)] * n) + "]"


#: [sensors] on top (the measured path, tsfnn.sim's 3'): noise on every state, quantization, a delay, each case its
#: own seed, sample period, delay or resolution (NONIDEAL_VARIANTS' order).
SENSED = {
    v: [f"sensors.noise_std={_per_state(v, 1e-4, 1e-3)}", f"sensors.quantization={_per_state(v, 1e-4, 0.0)}",
        "sensors.delay=0.002"]
    for v in ("quarter_car", "full_car")
}  # fmt: skip
SENSED_VARIANTS = {
    v: [
        [],
        ["sim.seed=3", "sensors.sample_period=0.0015"],
        ["sensors.delay=0.0035"],
        [f"sensors.quantization={_per_state(v, 0.0, 1e-3)}", "sensors.delay=0.0"],
    ]
    for v in ("quarter_car", "full_car")
}


def _nonideal(vehicle: str, variants, nonideal=NONIDEAL, sensed: bool = False):
    path = "experiments/paper.toml" if vehicle == "quarter_car" else f"experiments/{vehicle}.toml"
    if sensed:
        nonideal = nonideal + SENSED[vehicle]
        variants = [v + s for v, s in zip(variants, SENSED_VARIANTS[vehicle])]
    return _cases(path, variants, ["sim.duration=0.7", "controller.type=skyhook"] + nonideal)


@needs_numba
@pytest.mark.parametrize("sensed", [False, True], ids=["", "sensors"])
@pytest.mark.parametrize("vehicle", ["quarter_car", "full_car"])
def test_the_compiled_loop_runs_the_non_ideal_plant_as_the_python_loop_does(vehicle, sensed, monkeypatch):
    from tsfnn import sim as sim_module

    config = _nonideal(vehicle, NONIDEAL_VARIANTS[vehicle][:1], sensed=sensed)[0]
    compiled = Simulation(config)
    assert compiled.compiled
    compiled.run()
    monkeypatch.setattr(sim_module._CompiledChunks, "for_simulation", classmethod(lambda cls, sim: None))
    python = simulate(config)  # the plain reference
    traj = compiled.trajectory()
    _same_run(python, traj, f"{vehicle}: compiled against Python")
    bumps = [c for c in traj.columns if c.startswith("F_bump")]
    assert bumps and max(np.abs(traj.columns[c]).max() for c in bumps) > 100.0  # the stops were hit (N)
    u = [c for c in traj.columns if c.startswith("u") and not c.startswith("u_cmd")]
    cmd = [c.replace("u", "u_cmd", 1) for c in u]
    assert all(not np.array_equal(traj.columns[a], traj.columns[b]) for a, b in zip(u, cmd))  # the lagged force
    meas = [c for c in traj.columns if c.endswith("_meas")]
    assert len(meas) == (len(compiled.plant.state_names) if sensed else 0)
    for c in meas:  # measured: noisy, quantized, delayed
        assert not np.array_equal(traj.columns[c], traj.columns[c[: -len("_meas")]]), c


#: Rate limits alone (N/s): the force applied is then the slewed ctrl itself, each row's step at most rate dt.
RATES = {"quarter_car": (["actuator.rate_limit=2e4"], {"": 2e4}), "full_car": (
    ["actuator.rate_limit=4e3", "actuator.rate_limit_rear=2e3"],
    {"_fl": 4e3, "_fr": 4e3, "_rl": 2e3, "_rr": 2e3},
)}  # fmt: skip


@needs_numba
@pytest.mark.parametrize("vehicle", ["quarter_car", "full_car"])
def test_the_compiled_loop_slews_each_actuator_at_its_rate_as_the_python_loop_does(vehicle, monkeypatch):
    from tsfnn import sim as sim_module

    overrides, rates = RATES[vehicle]
    path = "experiments/paper.toml" if vehicle == "quarter_car" else f"experiments/{vehicle}.toml"
    config = load_experiment(path, ["sim.duration=0.7", "controller.type=skyhook", "controller.c_sky=8000"] + overrides)
    compiled = Simulation(config)
    assert compiled.compiled
    compiled.run()
    traj = compiled.trajectory()
    dt = config.sim.dt
    for corner, rate in rates.items():
        du = np.abs(np.diff(np.concatenate([[0.0], traj.columns["u" + corner]])))  # from rest: ctrl_{-1} = 0 (N)
        assert du.max() <= rate * dt * (1 + 1e-9), corner  # never faster than its rate
        assert np.count_nonzero(du >= rate * dt * (1 - 1e-9)) > 10, corner  # and at it where the command runs away
        assert not np.array_equal(traj.columns["u" + corner], traj.columns["u_cmd" + corner]), corner
    monkeypatch.setattr(sim_module._CompiledChunks, "for_simulation", classmethod(lambda cls, sim: None))
    python = simulate(config)  # the plain reference
    _same_run(python, traj, f"{vehicle}: compiled against Python")


@needs_numba
@pytest.mark.parametrize("sensed", [False, True], ids=["", "sensors"])
@pytest.mark.parametrize("vehicle", ["quarter_car", "full_car"])
def test_every_case_of_a_non_ideal_pack_is_its_run_alone_bit_for_bit(vehicle, sensed):
    configs = _nonideal(vehicle, NONIDEAL_VARIANTS[vehicle], sensed=sensed)
    assert len({pack_key(c) for c in configs}) == 1  # the contact and the rolling tire: one structure
    sims = [Simulation(c) for c in configs]
    pack = SimulationPack(sims)
    pack.run()
    alone = [simulate(c) for c in configs]
    assert [a.divergence is not None for a in alone] == [False, False, True, False]
    assert 0.2 < alone[2].divergence.time_s < 0.7  # mid-run: the others went on beside a held case
    for i, (a, s) in enumerate(zip(alone, sims)):
        traj = s.trajectory()
        bumps = [traj.columns[c] for c in traj.columns if c.startswith("F_bump")]
        assert i == 2 or max(np.abs(b).max() for b in bumps) > 100.0  # the stops were hit (N)
        _same_run(a, traj, f"{vehicle} case {i}")


def test_a_pack_gives_each_case_its_own_contact_bits_up_to_31():
    from tsfnn.config import ActuatorConfig
    from tsfnn.pack import contact_bits

    contact = [QuarterCar(PlantConfig(), tire=TireConfig(model="contact")) for _ in range(3)]
    assert contact_bits(contact[0].model) == 1 and contact_bits(QuarterCar(PlantConfig()).model) == 0
    pack = pack_models([c.spec() for c in contact], [c.model for c in contact])
    for k in range(3):
        for g in ("wheel_contact", "road_surface"):
            geom = pack.model.geom(f"c{k}/{g}")
            assert int(geom.contype[0]) == int(geom.conaffinity[0]) == 1 << k
    with pytest.raises(ValueError, match="at most 31 such cases share a pack"):
        pack_models(MODEL_PATH, [contact[0].model] * 32)
    full = pack_models([contact[0].spec() for _ in range(31)], [contact[0].model] * 31)  # the last: 1 << 30
    assert int(full.model.geom("c30/wheel_contact").contype[0]) == 1 << 30
    lag = QuarterCar(PlantConfig(), actuator=ActuatorConfig(time_constant=0.01))
    pack_models(MODEL_PATH, [lag.model] * 40)  # no contacts: no limit (the file's actuator: only names are checked)


def test_the_batch_splits_a_models_cases_into_even_packs_a_whole_number_a_worker():
    from types import SimpleNamespace

    case = SimpleNamespace(config=load_experiment("experiments/paper.toml", ["sim.duration=0.2"]))
    other = SimpleNamespace(config=load_experiment("experiments/paper.toml", ["sim.duration=0.3"]))

    def sizes(n, pack, workers, more=()):
        return [len(t) for t in packed_tasks([case] * n + list(more), pack, 0, workers)]

    assert sizes(24, 16, 1) == [12, 12]  # not 16 + 8
    assert sizes(24, 16, 2) == [12, 12]
    assert sizes(40, 16, 2) == [10] * 4  # not 16, 16, 8: four packs, two a worker
    assert sizes(100, 16, 2) == [12, 13] * 4  # seven packs of 16 would do: eight, four a worker
    assert sizes(3, 16, 2) == [1, 2]  # no worker idle
    assert sizes(5, 1, 2) == [1] * 5
    # each model's cases are split on their own, in the order of their first case
    tasks = packed_tasks([case, other] * 10, 16, 0, 2)
    assert [(len(t), t[0] is other) for t in tasks] == [(10, False), (10, True)]


def test_the_batch_splits_the_contact_tire_at_the_contact_bits():
    from types import SimpleNamespace

    from tsfnn.pack import pack_capacity

    full = load_experiment("experiments/full_car.toml", ["sim.duration=0.2", "tire.model=contact"])
    quarter = load_experiment("experiments/paper.toml", ["sim.duration=0.2", "tire.model=rolling"])
    assert (pack_capacity(full), pack_capacity(quarter)) == (7, 31)
    assert pack_capacity(load_experiment("experiments/paper.toml", ["sim.duration=0.2"])) is None
    cases = [SimpleNamespace(config=quarter) for _ in range(40)]
    assert [len(t) for t in packed_tasks(cases, 64)] == [20, 20]  # two packs at 31 at most, even
    assert pack_key(full) is not None  # a vehicle's contact tire packs, 8 full cars at most


@needs_numba
def test_a_non_ideal_batch_in_packs_gives_every_case_the_row_it_has_alone(tmp_path):
    nonideal = (
        '"actuator.time_constant" = 0.01\n"actuator.delay" = 0.003\n"tire.model" = "contact"\n'
        '"suspension.travel_limit" = 0.004\n'
    )
    cases = [(f"c{i}", "none", nonideal + f'"controller.c_sky" = {1000.0 * i}\n"faults.0.time" = {0.1 + 0.05 * i}\n')
             for i in range(3)]  # fmt: skip
    cases.append(("rolling", "none", nonideal.replace('"contact"', '"rolling"')))
    cases.append(("diverges", "none", nonideal + '"sim.divergence_limit" = 0.021\n'))
    cases.append(("sensed", "none", nonideal + '"sensors.delay" = 0.002\n'))  # a structure of its own
    cases += [(f"slewed{i}", "none", nonideal + f'"actuator.rate_limit" = {r}\n') for i, r in enumerate((1e5, 4e4))]
    sweep = _packed_sweep(tmp_path, cases)
    assert [len(t) for t in packed_tasks(sweep.cases, 4)] == [2, 3, 1, 2]  # the slewed: a structure of their own
    a = _packed_rows_as_alone(tmp_path, sweep)
    assert a["diverges"]["status"] == "diverged" and a["rolling"]["status"] == "ok"
