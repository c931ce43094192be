"""[controller] type = "fmu": FMUs built here from C (tsfnn.controllers.fmu_build) against the built-in laws."""

import hashlib
import json
import os
import re
import tomllib
import zipfile
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

pytest.importorskip("fmpy")

from tsfnn.cli import main as cli
from tsfnn.config import ConfigError, experiment_from_mapping, to_mapping
from tsfnn.controllers import build_controller
from tsfnn.controllers.fmu import files_package, shipped_path
from tsfnn.controllers.fmu_build import NoCompiler, Variable, build_fmu
from tsfnn.controllers.lqr import Config as LQRConfig
from tsfnn.controllers.lqr import design as lqr_design
from tsfnn.sim import simulate

ROOT = Path(__file__).resolve().parents[1]
LAWS = ROOT / "tests" / "data" / "fmu"
PAPER = ROOT / "experiments" / "paper.toml"
Y = ("z_s", "dz_s", "z_u", "dz_u")  # the state-space law's inputs y1..y4


def _skyhook_variables():
    return [
        Variable("dz_s", "input", 0.0, "m/s"),
        Variable("c_sky", "parameter", 10000.0, "N.s/m"),
        Variable("force", "output", 0.0, "N"),
        Variable("body_speed", "output", 0.0, "m/s"),
    ]


def _state_space_variables(n: int):
    """y1..y4, then A, B, C, D (row-major, contiguous: the law indexes them), then force."""
    out = [Variable(f"y{j}", "input") for j in range(1, 5)]
    out += [Variable(f"A_{i}_{j}", "parameter") for i in range(1, n + 1) for j in range(1, n + 1)]
    out += [Variable(f"B_{i}_{j}", "parameter") for i in range(1, n + 1) for j in range(1, 5)]
    out += [Variable(f"C_{j}", "parameter") for j in range(1, n + 1)]
    out += [Variable(f"D_{j}", "parameter") for j in range(1, 5)]
    return out + [Variable("force", "output", 0.0, "N")]


def _vehicle_variables():
    return [
        Variable("v_front", "input", 0.0, "m/s"),
        Variable("v_rear", "input", 0.0, "m/s"),
        Variable("pitch_rate", "input", 0.0, "rad/s"),
        Variable("c_sky", "parameter", 10000.0, "N.s/m"),
        Variable("force_front", "output", 0.0, "N"),
        Variable("force_rear", "output", 0.0, "N"),
        Variable("pitch_rate_seen", "output", 0.0, "rad/s"),
    ]


def _faulty_variables(mode: float = 0.0):
    return [Variable("dz_s", "input"), Variable("mode", "parameter", mode), Variable("force", "output", unit="N")]


@pytest.fixture(scope="session")
def fmus(tmp_path_factory):
    """Every FMU of these tests, built once: name -> path. Without a C compiler (a machine with only Python) the
    tests that need them skip, saying why."""
    d = tmp_path_factory.mktemp("fmus")
    out = {}
    try:
        out["skyhook2"] = build_fmu(d / "skyhook2.fmu", LAWS / "skyhook.c", _skyhook_variables(), fmi_version=2)
    except NoCompiler as err:
        pytest.skip(str(err))
    out["skyhook3"] = build_fmu(d / "skyhook3.fmu", LAWS / "skyhook.c", _skyhook_variables(), fmi_version=3)
    for v in (2, 3):
        out[f"lqr{v}"] = build_fmu(d / f"lqr{v}.fmu", LAWS / "state_space.c", _state_space_variables(0), fmi_version=v)
        out[f"ss{v}"] = build_fmu(
            d / f"ss{v}.fmu", LAWS / "state_space.c", _state_space_variables(2), fmi_version=v, states=2
        )
    out["vehicle"] = build_fmu(d / "vehicle.fmu", LAWS / "vehicle_skyhook.c", _vehicle_variables())
    out["faulty"] = build_fmu(d / "faulty.fmu", LAWS / "faulty.c", _faulty_variables())
    out["refuses"] = build_fmu(d / "refuses.fmu", LAWS / "faulty.c", _faulty_variables(4.0), model_name="faulty")
    out["not_a_zip"] = d / "not_a_zip.fmu"
    out["not_a_zip"].write_text("modelDescription.xml is not here\n")
    out["no_binary"] = d / "no_binary.fmu"
    with zipfile.ZipFile(out["skyhook2"]) as src, zipfile.ZipFile(out["no_binary"], "w") as dst:
        dst.writestr("modelDescription.xml", src.read("modelDescription.xml"))
        dst.writestr("binaries/win64/skyhook.dll", b"MZ")
    out["model_exchange"] = d / "model_exchange.fmu"
    with zipfile.ZipFile(out["skyhook2"]) as src, zipfile.ZipFile(out["model_exchange"], "w") as dst:
        for name in src.namelist():
            data = src.read(name)
            if name == "modelDescription.xml":
                data = re.sub(rb"<CoSimulation [^>]*/>", b'<ModelExchange modelIdentifier="skyhook"/>', data)
            dst.writestr(name, data)
    return out


def _paper(duration: float | None = None, **controller) -> dict:
    data = tomllib.loads(PAPER.read_text())
    if duration is not None:
        data["sim"]["duration"] = duration
    data["controller"] = controller
    return data


def _run(mapping: dict):
    config = experiment_from_mapping(mapping, base_dirs=(PAPER.parent,))
    return simulate(config), config


def _skyhook_fmu(path, c_sky=10000.0):
    return dict(type="fmu", path=str(path), inputs={"dz_s": "dz_s"}, output="force", parameters={"c_sky": c_sky})


def _lqr_fmu(path, K):
    params = {f"D_{j}": -float(k) for j, k in enumerate(K, start=1)}
    return dict(type="fmu", path=str(path), inputs={f"y{j}": y for j, y in enumerate(Y, 1)}, output="force",
                parameters=params)  # fmt: skip


# --------------------------------------------------------------------------------------------- against the built-ins


@pytest.mark.parametrize("version", [2, 3])
def test_the_skyhook_fmu_gives_the_built_in_forces_on_the_paper_scenario(fmus, version):
    """The whole 20 s paper run, through the rock, the pothole and the x50 spring fault at 10.05 s."""
    ref, _ = _run(_paper(type="skyhook", c_sky=8000.0))
    traj, _ = _run(_paper(**_skyhook_fmu(fmus[f"skyhook{version}"], 8000.0)))
    assert ref.divergence is None and traj.divergence is None
    assert len(traj) == len(ref) == 40000
    np.testing.assert_allclose(traj["u_cmd"], ref["u_cmd"], rtol=0, atol=1e-9)
    assert np.max(np.abs(ref["u_cmd"])) > 100.0  # a law that acts, not zeros equal to zeros
    # its other output is a signal: dz_s at each control row, held over the period
    np.testing.assert_array_equal(traj.signals["body_speed"][::2], ref["dz_s"][::2])


@pytest.mark.parametrize("version", [2, 3])
def test_the_state_space_fmu_with_the_lqr_gain_gives_the_built_in_lqr_forces(fmus, version):
    data = _paper(10.5, type="lqr")
    config = experiment_from_mapping(data)
    K = lqr_design(LQRConfig(), config.plant).K
    ref, _ = _run(data)
    traj, _ = _run(_paper(10.5, **_lqr_fmu(fmus[f"lqr{version}"], K)))
    assert ref.divergence is None and traj.divergence is None and traj["t"][-1] > 10.05  # past the fault
    np.testing.assert_allclose(traj["u_cmd"], ref["u_cmd"], rtol=0, atol=1e-9)
    assert np.max(np.abs(ref["u_cmd"])) > 100.0


class StateSpace:
    """The discrete law of state_space.c in numpy: u(k) = C xc(k) + D y(k), xc(k+1) = A xc(k) + B y(k)."""

    def __init__(self, A, B, C, D):
        self.A, self.B, self.C, self.D = A, B, C, D
        self.reset()

    def reset(self):
        self.xc = np.zeros(len(self.A))

    def compute(self, t, x, u_prev):
        y = np.asarray(x, dtype=float)
        u = float(self.C @ self.xc + self.D @ y)
        self.xc = self.A @ self.xc + self.B @ y
        return u


def _dynamic_law():
    A = np.array([[0.9, 0.05], [-0.05, 0.95]])  # (2, 2), eigenvalues inside the unit circle
    B = np.array([[100.0, 10.0, -50.0, 0.0], [0.0, 20.0, 0.0, -10.0]])  # (2, 4)
    C = np.array([-20.0, 15.0])  # (2,)
    D = np.array([-5000.0, -800.0, 2000.0, 100.0])  # (4,)
    params = {f"A_{i}_{j}": A[i - 1, j - 1] for i in (1, 2) for j in (1, 2)}
    params |= {f"B_{i}_{j}": B[i - 1, j - 1] for i in (1, 2) for j in range(1, 5)}
    params |= {f"C_{j}": C[j - 1] for j in (1, 2)} | {f"D_{j}": D[j - 1] for j in range(1, 5)}
    return (A, B, C, D), {k: float(v) for k, v in params.items()}


@pytest.mark.parametrize("version", [2, 3])
def test_a_dynamic_state_space_fmu_is_the_numpy_law_and_starts_afresh_every_run(fmus, version):
    matrices, params = _dynamic_law()
    ref = simulate(experiment_from_mapping(_paper(0.5, type="passive")), controller=StateSpace(*matrices))
    mapping = _paper(0.5, type="fmu", path=str(fmus[f"ss{version}"]), inputs={f"y{j}": y for j, y in enumerate(Y, 1)},
                     output="force", parameters=params)  # fmt: skip
    first, config = _run(mapping)
    np.testing.assert_allclose(first["u_cmd"], ref["u_cmd"], rtol=1e-12, atol=1e-9)
    second, _ = _run(mapping)  # a new instance, its states from zero again
    np.testing.assert_array_equal(second["u_cmd"], first["u_cmd"])
    # reset() of one controller that has stepped: the same forces again from its first step
    c = build_controller(config.controller, config.plant, config.sim.control_period)
    x = np.array([0.02, 0.01, 0.005, -0.01])
    before = [c.compute(k * 1e-3, x, 0.0) for k in range(5)]
    c.reset()
    assert [c.compute(k * 1e-3, x, 0.0) for k in range(5)] == before
    assert len(set(before)) == 5  # the states move the force
    c.close()


def test_the_per_corner_skyhook_fmu_on_a_half_car_is_the_built_in_one(fmus):
    base = {"sim": {"duration": 0.5, "initial_state": [0.01] + [0.0] * 7}, "vehicle": {"type": "half_car"}}
    ref = simulate(experiment_from_mapping({**base, "controller": {"type": "skyhook"}}))
    traj = simulate(experiment_from_mapping({**base, "controller": _skyhook_fmu(fmus["skyhook3"])}))
    for c in ("f", "r"):
        np.testing.assert_allclose(traj[f"u_cmd_{c}"], ref[f"u_cmd_{c}"], rtol=0, atol=1e-9)
    assert set(traj.signals) == {"body_speed_f", "body_speed_r"}


HALF_CAR = {"sim": {"duration": 0.5, "initial_state": [0.01, 0.02] + [0.0] * 6}, "vehicle": {"type": "half_car"}}


def _vehicle_fmu(path, **extra):
    return dict(type="fmu", design="vehicle", path=str(path), output={"f": "force_front", "r": "force_rear"},
                inputs={"v_front": "dz_s_f", "v_rear": "dz_s_r", "pitch_rate": "dtheta"}, **extra)  # fmt: skip


def test_one_fmu_on_the_whole_half_car_is_the_built_in_skyhook_of_each_corner(fmus):
    """design = "vehicle": one instance, the corners' body speeds and the chassis pitch rate in, one force per
    corner out; the built-in skyhook on each corner gives the same forces."""
    ref = simulate(experiment_from_mapping({**HALF_CAR, "controller": {"type": "skyhook", "c_sky": 10000.0}}))
    config = experiment_from_mapping({**HALF_CAR, "controller": _vehicle_fmu(fmus["vehicle"])})
    assert to_mapping(config)["controller"]["design"] == "vehicle"
    assert experiment_from_mapping(to_mapping(config)) == config
    traj = simulate(config)
    assert ref.divergence is None and traj.divergence is None
    for c in ("f", "r"):
        np.testing.assert_allclose(traj[f"u_cmd_{c}"], ref[f"u_cmd_{c}"], rtol=0, atol=1e-9)
        assert np.max(np.abs(ref[f"u_cmd_{c}"])) > 50.0
    assert set(traj.signals) == {"pitch_rate_seen"}  # one instance: no corner suffix
    np.testing.assert_array_equal(traj.signals["pitch_rate_seen"][::2], traj["dtheta"][::2])
    assert np.max(np.abs(traj["dtheta"])) > 1e-3  # a pitch rate that moves


@pytest.mark.parametrize(
    "change, key, words",
    [
        ({"inputs": {"v_front": "dz_s_fl"}}, "controller.inputs.v_front", "must be one of t, z, theta, z_u_f"),
        ({"output": {"f": "force_front"}}, "controller.output", "one FMU output for each corner of the half_car"),
        ({"output": "force_front"}, "controller.output", "a table {corner = FMU output}"),
        ({"output": {"f": "force_front", "r": "pitch"}}, "controller.output.r", "no variable 'pitch'"),
    ],
)
def test_a_whole_vehicle_fmu_with_a_bad_table_is_one_config_error(fmus, change, key, words):
    mapping = {**HALF_CAR, "controller": {**_vehicle_fmu(fmus["vehicle"]), **change}}
    with pytest.raises(ConfigError, match=re.escape(words)) as err:
        simulate(experiment_from_mapping(mapping))
    assert str(err.value).startswith(f"{key}: "), err.value


def test_a_batch_checks_a_whole_vehicle_fmu_on_its_vehicle_before_it_starts(fmus):
    from tsfnn.controllers import check_buildable
    from tsfnn.vehicles import make_plant

    check_buildable([experiment_from_mapping({**HALF_CAR, "controller": _vehicle_fmu(fmus["vehicle"])})], make_plant)
    bad = {**HALF_CAR, "controller": {**_vehicle_fmu(fmus["vehicle"]), "output": {"f": "force_front"}}}
    with pytest.raises(ConfigError, match="controller.output: must name one FMU output for each corner"):
        check_buildable([experiment_from_mapping(bad)], make_plant)


def test_design_vehicle_on_the_quarter_car_is_refused(fmus):
    with pytest.raises(ConfigError, match="controller.design: 'vehicle' needs a \\[vehicle\\] half_car"):
        simulate(experiment_from_mapping(_paper(0.1, **_vehicle_fmu(fmus["vehicle"]))))


# a folder of the Modelica Association's Reference FMUs, built by tests/data/fmu/build_reference_fmus.py
REFERENCE_FMUS = os.environ.get("TSFNN_REFERENCE_FMUS")


@pytest.mark.skipif(
    not REFERENCE_FMUS, reason="TSFNN_REFERENCE_FMUS not set (tests/data/fmu/build_reference_fmus.py builds them)"
)
@pytest.mark.parametrize("version", [2, 3])
def test_the_reference_feedthrough_fmu_passes_its_input_through(version):
    """An FMU this project did not write: the Reference FMUs' Feedthrough, its output its input (here dz_s)."""
    path = Path(REFERENCE_FMUS) / f"{version}" / "Feedthrough.fmu"
    mapping = _paper(0.3, type="fmu", path=str(path), inputs={"Float64_continuous_input": "dz_s"},
                     output="Float64_continuous_output", parameters={"Float64_tunable_parameter": 2.5})  # fmt: skip
    traj, _ = _run(mapping)
    assert traj.divergence is None
    np.testing.assert_array_equal(traj["u_cmd"][::2], traj["dz_s"][::2])
    assert "Float64_discrete_output" in traj.signals


# --------------------------------------------------------------------------------------------- the run folder


def _experiment_file(folder: Path, controller: str, duration: float = 0.2) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / "exp.toml"
    path.write_text(f"[sim]\nduration = {duration}\n\n[controller]\n{controller}\n")
    return path


SKY = 'type = "fmu"\npath = "sky.fmu"\ninputs = {{ dz_s = "dz_s" }}\noutput = "force"\n{extra}'


def test_a_run_folder_names_the_fmu_file_its_sha256_and_the_signal_units(fmus, tmp_path, capsys):
    exp = tmp_path / "exp"
    exp.mkdir()
    (exp / "sky.fmu").write_bytes(fmus["skyhook2"].read_bytes())
    path = _experiment_file(exp, SKY.format(extra="parameters = { c_sky = 5000.0 }"))
    out = tmp_path / "out"
    assert cli(["run", str(path), "--out", str(out), "--no-figures", "--quiet"]) == 0
    resolved = tomllib.loads((out / "config.resolved.toml").read_text())
    fmu = exp / "sky.fmu"
    assert resolved["controller"]["path"] == str(fmu.resolve())
    assert resolved["provenance"]["controller_module"] == str(fmu.resolve())
    assert resolved["provenance"]["controller_sha256"] == hashlib.sha256(fmu.read_bytes()).hexdigest()
    field = pq.read_schema(out / "signals.parquet").field("body_speed")
    assert field.metadata[b"unit"] == b"m/s"
    # the resolved config re-runs from another folder to the same trajectory
    again = tmp_path / "again"
    assert cli(["run", str(out / "config.resolved.toml"), "--out", str(again), "--no-figures", "--quiet"]) == 0
    a, b = (pq.read_table(d / "trajectory.parquet") for d in (out, again))
    assert a.column("u_cmd").to_pylist() == b.column("u_cmd").to_pylist()
    assert (out / "recording.rrd").is_file()


BAD = {  # name: (FMU, [controller] lines, key, words of the reason)
    "missing file": (None, SKY.format(extra=""), "controller.path", "no FMU file 'sky.fmu'"),
    "not a zip": ("not_a_zip", SKY.format(extra=""), "controller.path", "not an FMU: not a zip archive"),
    "no binary": ("no_binary", SKY.format(extra=""), "controller.path", "no binary for this platform"),
    "model exchange": ("model_exchange", SKY.format(extra=""), "controller.path", "model-exchange-only FMU"),
    "unknown input": (
        "skyhook2",
        SKY.format(extra="").replace("dz_s = ", "speed = "),
        "controller.inputs.speed",
        "has no variable 'speed'; its inputs: dz_s",
    ),
    "input that is an output": (
        "skyhook2",
        SKY.format(extra="").replace("dz_s = ", "force = "),
        "controller.inputs.force",
        "of causality 'output'",
    ),
    "unknown tsfnn name": (
        "skyhook2",
        SKY.format(extra="").replace('= "dz_s"', '= "speed"'),
        "controller.inputs.dz_s",
        "must be one of t, z_s, dz_s, z_u, dz_u, u_prev",
    ),
    "unknown output": (
        "skyhook2",
        SKY.format(extra="").replace('output = "force"', 'output = "u"'),
        "controller.output",
        "no variable 'u'; its outputs: force, body_speed",
    ),
    "unknown parameter": (
        "skyhook2",
        SKY.format(extra="parameters = { c_ground = 1.0 }"),
        "controller.parameters.c_ground",
        "its parameters: c_sky",
    ),
    "parameter of another type": (
        "skyhook2",
        SKY.format(extra='parameters = { c_sky = "high" }'),
        "controller.parameters.c_sky",
        "must be a finite number, got 'high'",
    ),
    "an output as a parameter": (
        "skyhook2",
        SKY.format(extra="parameters = { body_speed = 1.0 }"),
        "controller.parameters.body_speed",
        "only a parameter takes a value",
    ),
    "instantiation fails": ("refuses", SKY.format(extra=""), "controller.path", "could not be instantiated"),
}


@pytest.mark.parametrize("case", list(BAD))
def test_a_bad_fmu_or_table_is_one_line_exit_2_and_nothing_written(fmus, tmp_path, capsys, case):
    name, controller, key, reason = BAD[case]
    exp = tmp_path / "exp"
    exp.mkdir()
    if name is not None:
        (exp / "sky.fmu").write_bytes(Path(fmus[name]).read_bytes())
    path = _experiment_file(exp, controller)
    out = tmp_path / "out"
    assert cli(["run", str(path), "--out", str(out), "--no-record", "--no-figures", "--quiet"]) == 2
    line = capsys.readouterr().err.strip()
    assert len(line.splitlines()) == 1 and "Traceback" not in line, line
    assert line.startswith(f"tsfnn: error: {key}: ") and reason in line, line
    assert not out.exists()


@pytest.mark.parametrize(
    "mode, reason",
    [(2, "fmi2DoStep failed with status 3 (error)"), (3, "its output 'force' is nan at t = 0.05 s")],
)
def test_a_failing_dostep_or_a_nan_output_stops_the_run_exit_3_rows_kept(fmus, tmp_path, capsys, mode, reason):
    exp = tmp_path / "exp"
    exp.mkdir()
    (exp / "sky.fmu").write_bytes(fmus["faulty"].read_bytes())
    path = _experiment_file(exp, SKY.format(extra=f"parameters = {{ mode = {mode}.0 }}"))
    out = tmp_path / "out"
    assert cli(["run", str(path), "--out", str(out), "--no-record", "--no-figures", "--quiet"]) == 3
    line = capsys.readouterr().err.strip()
    assert len(line.splitlines()) == 1 and "Traceback" not in line, line
    assert "t = 0.05 s" in line and reason in line and "FMUError" in line, line
    assert pq.read_table(out / "trajectory.parquet").num_rows == 100  # 0.05 s at 0.5 ms
    assert json.loads((out / "run.json").read_text())["status"] == "diverged"


def test_the_config_round_trips_and_pickles_by_its_mapping(fmus):
    import pickle

    config = experiment_from_mapping(_paper(0.1, **_skyhook_fmu(fmus["skyhook2"])))
    again = pickle.loads(pickle.dumps(config))
    assert to_mapping(again) == to_mapping(config)
    assert experiment_from_mapping(to_mapping(config)) == config
    with pytest.raises(ConfigError, match="controller.parameters.c_sky"):
        experiment_from_mapping(_paper(0.1, **_skyhook_fmu(fmus["skyhook2"], c_sky=True)))


# --------------------------------------------------------------------------------------------- batches


def test_the_shipped_copy_is_found_where_the_driver_s_file_is_not(fmus, tmp_path, monkeypatch):
    """What a worker on another machine does: the driver's absolute path is not there, the job's package is."""
    driver = tmp_path / "driver" / "sky.fmu"
    driver.parent.mkdir()
    driver.write_bytes(fmus["skyhook2"].read_bytes())
    pkg = Path(files_package([str(driver)]))
    monkeypatch.syspath_prepend(str(pkg.parent))
    driver.unlink()
    copy = shipped_path(str(driver))
    assert copy is not None and Path(copy).read_bytes() == fmus["skyhook2"].read_bytes()
    config = experiment_from_mapping(_paper(0.05, **_skyhook_fmu(driver)))
    assert config.controller.path == copy


def _sweep(folder: Path, fmus, segfault: bool = False) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "sky.fmu").write_bytes(fmus["skyhook3"].read_bytes())
    (folder / "faulty.fmu").write_bytes(fmus["faulty"].read_bytes())
    (folder / "base.toml").write_text(
        '[sim]\nduration = 0.3\n\n[road]\ntype = "bump"\nstart = 0.1\n\n[controller]\ntype = "skyhook"\n'
        "c_sky = 6000.0\n"
    )
    fmu = '"controller.type" = "fmu"\n"controller.inputs" = { dz_s = "dz_s" }\n"controller.output" = "force"\n'
    cases = ['[[cases]]\nname = "skyhook"\n']
    for c in (6000.0, 9000.0):
        cases.append(
            f'[[cases]]\nname = "fmu_{c:g}"\n{fmu}"controller.path" = "sky.fmu"\n'
            f'"controller.parameters" = {{ c_sky = {c} }}\n'
        )
    if segfault:
        cases.append(
            f'[[cases]]\nname = "segfault"\n{fmu}"controller.path" = "faulty.fmu"\n'
            '"controller.parameters" = { mode = 1.0 }\n'
        )
    path = folder / "sweep.toml"
    path.write_text('base = "base.toml"\n\n' + "\n".join(cases))
    return path


def _rows(out: Path) -> list[dict]:
    return pq.read_table(out / "results.parquet").to_pylist()


def _check_fmu_batch(out: Path):
    rows = {r["name"]: r for r in _rows(out)}
    sky, fmu, stiff = rows["skyhook"], rows["fmu_6000"], rows["fmu_9000"]
    assert sky["status"] == fmu["status"] == stiff["status"] == "ok"
    for m in ("ddzs_wk_rms_mps2", "u_peak_N", "travel_rms_m"):
        assert fmu[m] == pytest.approx(sky[m], rel=1e-9, abs=1e-12)
    assert stiff["u_peak_N"] > fmu["u_peak_N"]  # the parameter reached the FMU


def test_a_batch_of_fmu_cases_on_the_local_pool_and_its_report(fmus, tmp_path):
    from tsfnn.batch import load_sweep, run_batch

    sweep = load_sweep(_sweep(tmp_path / "sweep", fmus))
    out = tmp_path / "out"
    result = run_batch(sweep, out, workers=2, keep="trajectories", progress=False)
    assert result.failed == 0
    _check_fmu_batch(out)
    assert cli(["report", str(out)]) == 0
    assert "fmu" in (out / "report.md").read_text()


def test_an_fmu_whose_binary_segfaults_is_its_case_s_error_row_and_the_batch_goes_on(fmus, tmp_path):
    from tsfnn.batch import load_sweep, run_batch

    sweep = load_sweep(_sweep(tmp_path / "sweep", fmus, segfault=True))
    out = tmp_path / "out"
    result = run_batch(sweep, out, workers=2, progress=False)
    rows = {r["name"]: r for r in _rows(out)}
    assert rows["segfault"]["status"] == "error" and result.lost == 0
    _check_fmu_batch(out)


@pytest.mark.ray
def test_a_batch_of_fmu_cases_on_ray_gives_the_pool_s_metrics(fmus, tmp_path):
    pytest.importorskip("ray")
    from tsfnn.batch import load_sweep, run_batch

    sweep = load_sweep(_sweep(tmp_path / "sweep", fmus))
    out = tmp_path / "out"
    assert run_batch(sweep, out, engine="ray", workers=2, progress=False).failed == 0
    _check_fmu_batch(out)
    cases = [json.loads(p.read_text()) for p in (out / "cases").glob("*.json")]
    fmu_cases = [c for c in cases if c["config"]["controller"]["type"] == "fmu"]
    sha = hashlib.sha256((tmp_path / "sweep" / "sky.fmu").read_bytes()).hexdigest()
    assert fmu_cases and all(c["provenance"]["controller_sha256"] == sha for c in fmu_cases)
