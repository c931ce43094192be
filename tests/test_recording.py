"""tsfnn.recording: the .rrd file read back with rerun.chunk.RrdReader (rerun 0.41 has no rerun.dataframe)."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from tsfnn.config import experiment_from_mapping
from tsfnn.linear_model import A_HAT_SIGNALS
from tsfnn.plant import QuarterCar
from tsfnn.recording import NoDisplayError, recording_path, view, write_recording
from tsfnn.sim import simulate

X0 = [0.02, 0.02, 0.02, 0.02]  # the paper's initial state (m, m/s, m, m/s)

rerun_chunk = pytest.importorskip("rerun.chunk")

SHORT = {
    "sim": {"duration": 2.0, "initial_state": X0},
    "controller": {"type": "passive"},
    "road": {"type": "sine"},
    "faults": [{"time": 1.0, "K_a_factor": 50.0, "K_t_factor": 50.0}],
}


def _read(path):
    """{entity: [(is_static, record batch), ...]} of the recording store, and the blueprint store's chunks."""
    reader = rerun_chunk.RrdReader(path)
    out: dict[str, list] = {}
    for chunk in reader.stream().to_chunks():
        out.setdefault(chunk.entity_path, []).append((chunk.is_static, chunk.to_record_batch()))
    blueprints = reader.blueprints()
    bp_chunks = reader.stream(store=blueprints[0]).to_chunks() if blueprints else []
    return out, blueprints, bp_chunks


def _column(entities, entity: str, component: str):
    """(time s, values) of ``component`` on ``entity`` over its temporal chunks, in time order."""
    times, values = [], []
    for is_static, rb in entities[entity]:
        if is_static or component not in rb.schema.names:
            continue
        times.append(rb.column("time").cast("int64").to_numpy() * 1e-9)
        values.extend(rb.column(component).to_pylist())
    t = np.concatenate(times)
    order = np.argsort(t, kind="stable")
    return t[order], [values[i] for i in order]


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    config = experiment_from_mapping(SHORT)
    traj = simulate(config)
    path = tmp_path_factory.mktemp("run") / "recording.rrd"
    assert write_recording(traj, config, path) == path
    entities, blueprints, bp_chunks = _read(path)
    return config, traj, path, entities, blueprints, bp_chunks


def test_blueprint_is_embedded(run):
    _, _, _, _, blueprints, bp_chunks = run
    assert len(blueprints) == 1 and blueprints[0].application_id == "tsfnn"
    kinds = {c.entity_path.split("/")[1] for c in bp_chunks}
    assert {"container", "view", "viewport"} <= kinds


def test_body_transforms_match_the_trajectory(run):
    config, traj, _, entities, _, _ = run
    car = QuarterCar(config.plant, config.sim)
    dt = config.sim.dt
    for body, column in (("road", "z_r"), ("wheel", "z_u"), ("chassis", "z_s")):
        t, values = _column(entities, f"/world/{body}", "Transform3D:translation")
        xyz = np.array([v[0] for v in values])
        rows = np.rint(t / dt).astype(int)
        rest = car.model.body_pos[car.body_id[body]][2]
        assert len(t) >= 0.9 * 100 * config.sim.duration  # the display rate, about 100 Hz
        np.testing.assert_allclose(xyz[:, 2], rest + traj.columns[column][rows], atol=1e-6)  # float32 in rerun
        np.testing.assert_allclose(xyz[:, :2], 0.0)


def test_geometry_is_the_models_visual_geoms(run):
    config, _, _, entities, _, _ = run
    car = QuarterCar(config.plant, config.sim)
    box = [rb for s, rb in entities["/world/chassis/chassis_box"] if s][0]
    half = np.array(box.column("Boxes3D:half_sizes").to_pylist()[0][0])
    np.testing.assert_allclose(half, car.model.geom("chassis_box").size, rtol=1e-6)
    tire = [rb for s, rb in entities["/world/wheel/wheel_tire"] if s][0]
    size = car.model.geom("wheel_tire").size
    assert tire.column("Cylinders3D:radii").to_pylist()[0][0] == pytest.approx(size[0])
    assert tire.column("Cylinders3D:lengths").to_pylist()[0][0] == pytest.approx(2 * size[1])
    assert "/world/road/road_strip" in entities
    assert not any(e.endswith(("road_surface", "wheel_contact")) for e in entities)  # collision geoms stay out


def test_signals_equal_the_trajectory(run):
    _, traj, _, entities, _, _ = run
    t, values = _column(entities, "/signals/z_s", "Scalars:scalars")
    np.testing.assert_array_equal(np.array([v[0] for v in values]), traj.columns["z_s"])
    np.testing.assert_allclose(t, traj.columns["t"], atol=1e-9)
    for name in traj.columns:
        if name != "t":
            assert f"/signals/{name}" in entities, name


def test_held_signals_are_lossless_with_step_interpolation(run):
    _, traj, _, entities, _, _ = run
    for name in ("u", "K_a", "K_t"):
        t, values = _column(entities, f"/signals/{name}", "Scalars:scalars")
        rows = np.searchsorted(t, traj.columns["t"] + 1e-12, side="right") - 1  # StepAfter: hold the last value
        held = np.array([v[0] for v in values])[rows]
        np.testing.assert_array_equal(held, traj.columns[name])
        style = [rb for s, rb in entities[f"/signals/{name}"] if s][0]
        assert style.column("SeriesLines:interpolation_mode").to_pylist()[0] == [2]  # StepAfter


def test_fault_event_is_logged_and_marked(run):
    _, _, _, entities, _, _ = run
    t, texts = _column(entities, "/events", "TextLog:text")
    _, levels = _column(entities, "/events", "TextLog:level")
    fault = [i for i, x in enumerate(texts) if x[0].startswith("fault")]
    assert len(fault) == 1
    assert texts[fault[0]][0] == "fault: K_a x50, K_t x50" and levels[fault[0]][0] == "WARN"
    assert t[fault[0]] == pytest.approx(1.0)
    tm, _ = _column(entities, "/markers/z_s/fault", "Scalars:scalars")
    np.testing.assert_allclose(tm, [1.0])


def test_springs_show_the_fault(run):
    _, _, _, entities, _, _ = run
    for spring in ("suspension_spring", "tire_spring"):
        t, colors = _column(entities, f"/world/{spring}", "LineStrips3D:colors")
        _, radii = _column(entities, f"/world/{spring}", "LineStrips3D:radii")
        np.testing.assert_allclose(t, [0.0, 1.0])
        assert colors[0] != colors[1]
        red = lambda c: (c >> 24) & 0xFF  # noqa: E731  rerun packs colours as 0xRRGGBBAA
        assert red(colors[1][0]) > red(colors[0][0])
        assert abs(radii[1][0]) > abs(radii[0][0])


def test_road_profile_passes_through_the_contact_point(run):
    _, traj, _, entities, _, _ = run
    t, strips = _column(entities, "/world/road_profile", "LineStrips3D:strips")
    for k in (10, 100):
        pts = np.array(strips[k][0])
        at_wheel = pts[np.argmin(np.abs(pts[:, 0]))]
        assert at_wheel[0] == pytest.approx(0.0, abs=1e-6)
        z_r = np.interp(t[k], traj.columns["t"], traj.columns["z_r"])
        assert at_wheel[2] == pytest.approx(z_r + 0.002, abs=1e-6)
        ahead = pts[pts[:, 0] > 0.5][0]
        assert ahead[2] == pytest.approx(
            np.interp(t[k] + ahead[0] / 20.0, traj.columns["t"], traj.columns["z_r"]) + 0.002, abs=1e-5
        )


def test_rrd_verify_passes(run):
    path = run[2]
    proc = subprocess.run(
        [sys.executable, "-m", "rerun", "rrd", "verify", str(path)], capture_output=True, text=True, timeout=120
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr


def test_controller_internals_and_identification_error(tmp_path):
    config = experiment_from_mapping({**SHORT, "sim": {"duration": 0.2, "initial_state": X0}})
    traj = simulate(config)
    n = len(traj)
    rng = np.random.default_rng(0)
    names = [
        "e_norm",
        *(f"e_delta_{j}" for j in range(1, 5)),
        *(f"u_s_{j}" for j in range(1, 5)),
        "u_ls",
        "w_max",
        *A_HAT_SIGNALS,
        "something_new",
    ]
    for name in names:  # held over the control period, like the loop's signals
        traj.signals[name] = np.repeat(rng.normal(size=n // 2 + 1), 2)[:n]
    path = write_recording(traj, config, tmp_path / "r.rrd")
    entities, _, _ = _read(path)
    for name in (
        "e_norm",
        "e_delta_1",
        "u_s_4",
        "u_ls",
        "w_max",
        "identification_error",
        "A_hat_norm",
        "something_new",
    ):
        assert f"/internals/{name}" in entities, name
    t, a_hat = _column(entities, "/internals/A_hat", "Scalars:scalars")
    assert all(len(v) == 16 for v in a_hat)
    rows = np.rint(t / config.sim.dt).astype(int)
    np.testing.assert_array_equal(np.array(a_hat)[:, 5], traj.signals["A_hat_11"][rows])
    t, e = _column(entities, "/internals/e_norm", "Scalars:scalars")
    assert len(t) <= n // 2 + 2  # logged where it changes, not at every physics step


def test_atomic_and_overwrites(tmp_path, run):
    config, traj, _, _, _, _ = run
    path = tmp_path / "out" / "recording.rrd"
    write_recording(traj, config, path)
    size = path.stat().st_size
    write_recording(traj, config, path)
    assert path.stat().st_size == pytest.approx(size, rel=0.05)
    assert [p.name for p in path.parent.iterdir()] == ["recording.rrd"]  # no temporary file left


def test_view_reports_a_missing_file_and_no_display(tmp_path, monkeypatch, run):
    with pytest.raises(FileNotFoundError, match="no such recording"):
        view(tmp_path / "nope.rrd")
    with pytest.raises(FileNotFoundError):
        view(tmp_path)  # a folder without recording.rrd
    run_dir = run[2].parent
    assert recording_path(run_dir) == run[2]
    monkeypatch.setattr(sys, "platform", "linux")
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    with pytest.raises(NoDisplayError, match=r"rerun recording\.rrd"):
        view(run_dir)


def test_an_empty_or_cut_trajectory_is_recorded(tmp_path, run):
    config, traj, _, _, _, _ = run
    from tsfnn.sim import Divergence, Trajectory

    for m in (0, 1, 777):
        cut = Trajectory(
            columns={k: v[:m] for k, v in traj.columns.items()},
            events=list(traj.events),
            divergence=Divergence(m * config.sim.dt, (0.0, 0.0, 0.0, 0.0), "test"),
        )
        path = write_recording(cut, config, tmp_path / f"cut{m}.rrd")
        entities, blueprints, _ = _read(path)
        assert blueprints and "/run/divergence" in entities
        _, texts = _column(entities, "/events", "TextLog:text")
        assert any(x[0].startswith("simulation diverged") for x in texts)
        if m:
            t, values = _column(entities, "/signals/z_s", "Scalars:scalars")
            assert len(t) == m


def test_road_speed_of_the_configuration():
    from tsfnn.recording import _road_speed

    paper = experiment_from_mapping(
        {
            "road": {
                "type": "sequence",
                "speed": 15.0,
                "segments": [{"type": "bump", "start": 1.0}, {"type": "pothole", "start": 1.5}],
            },
            "controller": {"type": "passive"},
        }
    )
    assert _road_speed(paper.road) == 15.0
    assert _road_speed(experiment_from_mapping(SHORT).road) == 20.0  # a sine has no speed of its own: the default
    assert _road_speed(None) == 20.0


# --------------------------------------------------------------------------------------------- the rolling tire

ROCK_AND_POTHOLE = {  # the paper's 3 cm raised-cosine rock (0.3 m) and 3 cm pothole (0.5 m), 9.7 s earlier
    "type": "sequence",
    "segments": [
        {"type": "bump", "start": 0.3, "height": 0.03, "length": 0.3},
        {"type": "pothole", "start": 0.45, "height": 0.03, "length": 0.5},
    ],
}


#: The two tires the rolling-tire drawing tests compare: the rolling one at R = 0.25 m, and the contact one.
TIRES = ({"model": "rolling", "radius": 0.25}, {"model": "contact"})


def tire_case(tire: dict, road: dict):
    """The passive quarter car from rest over ``road`` with ``tire``, 0.6 s (here and in tests/test_comparison.py)."""
    return experiment_from_mapping(
        {
            "sim": {"duration": 0.6, "initial_state": [0.0] * 4},
            "controller": {"type": "passive"},
            "tire": tire,
            "road": road,
        }
    )


@pytest.fixture(scope="module")
def rolling_runs(tmp_path_factory):
    """The passive quarter car over the rock and the pothole with the rolling tire (R = 0.25 m) and the contact
    tire, 0.6 s, recorded and read back."""
    out = {}
    for tire in TIRES:
        config = tire_case(tire, ROCK_AND_POTHOLE)
        traj = simulate(config)
        path = write_recording(traj, config, tmp_path_factory.mktemp(tire["model"]) / "recording.rrd")
        out[tire["model"]] = (config, traj, _read(path)[0])
    return out


def test_the_rolling_tires_profile_is_the_road_not_the_locus(rolling_runs):
    from tsfnn.road import make_road

    config, traj, entities = rolling_runs["rolling"]
    road = make_road(config.road)
    t, strips = _column(entities, "/world/road_profile", "LineStrips3D:strips")
    peaks = []
    for k in range(len(t)):
        pts = np.array(strips[k][0])
        assert len(pts) == 201  # the whole strip, also beyond the run's ends (the road is known there)
        surface = road.sample(t[k] + pts[:, 0].astype(float) / config.road.speed)[0]
        np.testing.assert_allclose(pts[:, 2], surface + 0.002, atol=2e-6)  # float32 in rerun
        peaks.append(pts[:, 2].max() - 0.002)
    assert max(peaks) == pytest.approx(0.03, abs=5e-4)  # the rock's crest (sampled 2 cm apart)
    assert min(np.array(s[0])[:, 2].min() for s in strips) == pytest.approx(-0.03 + 0.002, abs=5e-4)  # the pit
    # The rock's foot reaches the contact centre at 0.3 s and its middle at 0.3075 s: the wheel is on its flank
    # ahead, lifted 3.5 mm, and at 0.31 s 27 mm where the road under the centre is 22.5 mm (the locus is wider).
    z_r = traj.columns["z_r"]
    rows = np.rint(t / config.sim.dt).astype(int)
    at_centre = np.array([np.array(s[0])[100, 2] for s in strips]) - 0.002  # the point at x = 0
    np.testing.assert_allclose(at_centre, road.sample(t)[0], atol=2e-6)
    for time_s, road_m, locus_m in ((0.3, 0.0, 0.0035), (0.31, 0.0225, 0.0269)):
        k = int(np.argmin(np.abs(t - time_s)))
        assert at_centre[k] == pytest.approx(road_m, abs=1e-6) and z_r[rows[k]] == pytest.approx(locus_m, abs=1e-4)
    _, road_at = _column(entities, "/world/road", "Transform3D:translation")  # the strip: the road at the centre
    np.testing.assert_allclose(np.array([v[0] for v in road_at])[:, 2], road.sample(t)[0], atol=1e-6)


def test_the_rolling_wheel_has_its_radius_and_rests_on_the_road(rolling_runs):
    config, traj, entities = rolling_runs["rolling"]
    R = config.tire.radius
    tire = [rb for s, rb in entities["/world/wheel/wheel_tire"] if s][0]
    assert tire.column("Cylinders3D:radii").to_pylist()[0][0] == pytest.approx(R)
    t, wheel = _column(entities, "/world/wheel", "Transform3D:translation")
    rows = np.rint(t / config.sim.dt).astype(int)
    np.testing.assert_allclose(np.array([v[0] for v in wheel])[:, 2], R + traj.columns["z_u"][rows], atol=1e-6)
    # the tire spring runs from the locus z_r (its other end in the model) to the hub
    _, spring = _column(entities, "/world/tire_spring", "Transform3D:translation")
    _, scale = _column(entities, "/world/tire_spring", "Transform3D:scale")
    foot = np.array([v[0] for v in spring])[:, 2]
    np.testing.assert_allclose(foot, traj.columns["z_r"][rows], atol=1e-6)
    np.testing.assert_allclose(foot + np.array([v[0] for v in scale])[:, 2], R + traj.columns["z_u"][rows], atol=1e-6)
    # the touching point: the circle of radius R on it has its centre on the locus z_r
    tt, touch = _column(entities, "/world/tire_touch", "Points3D:positions")
    np.testing.assert_allclose(tt, t)
    p = np.array([v[0] for v in touch], dtype=float)
    centre = p[:, 2] - 0.002 + np.sqrt(R * R - p[:, 0] ** 2) - R
    np.testing.assert_allclose(centre, traj.columns["z_r"][rows], atol=1e-5)
    at_foot, past = (int(np.argmin(np.abs(t - s))) for s in (0.3, 0.31))
    assert p[at_foot, 0] > 0.05  # the rock's foot under the contact centre: the wheel rests on its flank ahead
    assert p[past, 0] < -0.01  # past its middle: on the crest behind
    assert np.abs(p[t < 0.25, 0]).max() == 0.0  # on the flat road: under the contact centre


def test_the_rolling_wheels_chassis_and_suspension_keep_the_models_heights_above_the_hub(rolling_runs):
    """The chassis rises with the wheel's centre (R instead of the model's 0.30 m): the drawn chassis less the
    drawn wheel, and the suspension spring's foot and length, are the model's (the contact tire's drawing) plus
    z_s - z_u, whatever the radius."""
    config = rolling_runs["contact"][0]
    model = QuarterCar(config.plant, config.sim).model
    rest_z = {b: float(model.body_pos[model.body(b).id][2]) for b in ("wheel", "chassis")}  # m
    mount_z = float(model.site_pos[model.site("chassis_mount").id][2])  # m, from the chassis' centre
    assert rest_z["wheel"] == pytest.approx(0.30)
    for tire, R in (("rolling", 0.25), ("contact", 0.30)):
        config, traj, entities = rolling_runs[tire]
        t, chassis = _column(entities, "/world/chassis", "Transform3D:translation")
        _, wheel = _column(entities, "/world/wheel", "Transform3D:translation")
        rows = np.rint(t / config.sim.dt).astype(int)
        travel = traj.columns["z_s"][rows] - traj.columns["z_u"][rows]
        assert np.abs(travel).max() > 1e-3  # the rock moves them: a missing z_s or z_u would show
        hub = np.array([v[0] for v in wheel])[:, 2]
        np.testing.assert_allclose(hub, R + traj.columns["z_u"][rows], atol=1e-6)
        above = np.array([v[0] for v in chassis])[:, 2] - hub
        np.testing.assert_allclose(above, rest_z["chassis"] - rest_z["wheel"] + travel, atol=1e-6)
        _, spring = _column(entities, "/world/suspension_spring", "Transform3D:translation")
        _, scale = _column(entities, "/world/suspension_spring", "Transform3D:scale")
        np.testing.assert_allclose(np.array([v[0] for v in spring])[:, 2], hub, atol=1e-6)  # from the hub
        length = np.array([v[0] for v in scale])[:, 2]
        np.testing.assert_allclose(length, rest_z["chassis"] + mount_z - rest_z["wheel"] + travel, atol=1e-6)


def test_a_cut_rolling_run_is_recorded(rolling_runs, tmp_path):
    from tsfnn.recording import _frame_rows
    from tsfnn.sim import Trajectory

    config, traj, _ = rolling_runs["rolling"]
    for m in (1, 2, 601):
        cut = Trajectory(columns={k: v[:m] for k, v in traj.columns.items()}, events=list(traj.events))
        entities = _read(write_recording(cut, config, tmp_path / f"cut{m}.rrd"))[0]
        t, touch = _column(entities, "/world/tire_touch", "Points3D:positions")
        assert len(t) == len(touch) == len(_frame_rows(m, config.sim.dt, 100.0))


def test_the_contact_tires_recording_keeps_z_r(rolling_runs):
    config, traj, entities = rolling_runs["contact"]
    t, strips = _column(entities, "/world/road_profile", "LineStrips3D:strips")
    for k in (0, 29, len(t) - 1):
        pts = np.array(strips[k][0])
        want = np.interp(t[k] + pts[:, 0].astype(float) / 20.0, traj.columns["t"], traj.columns["z_r"])
        np.testing.assert_allclose(pts[:, 2], want + 0.002, atol=2e-6)
        assert pts[:, 0].max() <= 20.0 * (traj.columns["t"][-1] - t[k]) + 1e-6  # nothing past the run's end
    tire = [rb for s, rb in entities["/world/wheel/wheel_tire"] if s][0]
    assert tire.column("Cylinders3D:radii").to_pylist()[0][0] == pytest.approx(0.30)  # the model file's
    assert "/world/tire_touch" not in entities


# --------------------------------------------------------------------------------------------- half and full car


@pytest.fixture(scope="module")
def vehicle_runs(tmp_path_factory):
    """The full car (fault at fr) and the half car (fault at r) from the linear model, recorded and read back."""
    from vehicle_stub import linear_vehicle_run

    out = {}
    for vehicle, corner in (("full_car", "fr"), ("half_car", "r")):
        config, traj = linear_vehicle_run(vehicle, duration=2.0, fault_corner=corner, fault_time=1.0)
        path = write_recording(traj, config, tmp_path_factory.mktemp(vehicle) / "recording.rrd")
        out[vehicle] = (config, traj, path, *_read(path)[:2], corner)
    return out


@pytest.mark.parametrize("vehicle", ["full_car", "half_car"])
def test_vehicle_entities_and_signals(vehicle_runs, vehicle):
    from tsfnn.config import CORNERS

    config, traj, _, entities, blueprints, _ = vehicle_runs[vehicle]
    assert len(blueprints) == 1
    corners = CORNERS[vehicle]
    for c in corners:
        for part in ("wheel", "wheel/tire", "road", "road/road_pad", "suspension_spring", "tire_spring",
                     "actuator_force"):  # fmt: skip
            assert f"/world/{c}/{part}" in entities, (c, part)
        t, travel = _column(entities, f"/derived/travel_{c}", "Scalars:scalars")
        np.testing.assert_array_equal([v[0] for v in travel], traj[f"z_s_{c}"] - traj[f"z_u_{c}"])
    assert "/world/chassis/chassis_box" in entities and "/world/road_profile/left" in entities
    assert ("/world/road_profile/right" in entities) == (vehicle == "full_car")
    for name in traj.columns:
        if name != "t":
            t, values = _column(entities, f"/signals/{name}", "Scalars:scalars")
            held = name.startswith(("u_", "K_", "C_"))
            if not held:
                np.testing.assert_array_equal([v[0] for v in values], traj[name])
    assert not any(e.startswith("/reference/") for e in entities)  # the quarter car's r_1, r_3 only
    _, texts = _column(entities, "/events", "TextLog:text")
    assert [x[0] for x in texts] == [e[1] for e in traj.events]
    for c in corners:  # every per-corner figure plot has the fault marked on its curve
        tm, zm = _column(entities, f"/markers/F_z_{c}/fault", "Scalars:scalars")
        np.testing.assert_allclose(tm, [1.0])
        assert zm[0][0] == traj[f"F_z_{c}"][np.searchsorted(traj["t"], 1.0)]


@pytest.mark.parametrize("vehicle", ["full_car", "half_car"])
def test_vehicle_springs_turn_red_at_the_faulted_corner_only(vehicle_runs, vehicle):
    from tsfnn.config import CORNERS

    _, _, _, entities, _, faulted = vehicle_runs[vehicle]
    red = lambda c: (c >> 24) & 0xFF  # noqa: E731  rerun packs colours as 0xRRGGBBAA
    for c in CORNERS[vehicle]:
        for spring in ("suspension_spring", "tire_spring"):
            t, colors = _column(entities, f"/world/{c}/{spring}", "LineStrips3D:colors")
            _, radii = _column(entities, f"/world/{c}/{spring}", "LineStrips3D:radii")
            if c == faulted:
                np.testing.assert_allclose(t, [0.0, 1.0])
                assert red(colors[1][0]) > red(colors[0][0]) + 100 and abs(radii[1][0]) > abs(radii[0][0])
            else:
                np.testing.assert_allclose(t, [0.0])  # one look for the whole run: nominal
            assert red(colors[0][0]) < 100  # steel blue at the start


@pytest.mark.parametrize("vehicle", ["full_car", "half_car"])
def test_vehicle_pose_follows_the_contract(vehicle_runs, vehicle):
    """The chassis' logged rotation moves each corner's chassis point by z_s_c - z (pitch about +y, roll about +x,
    small angles) to second order; the wheels stand at their corners at rest radius + z_u_c."""
    from scipy.spatial.transform import Rotation

    from tsfnn.recording import CG_HEIGHT_M
    from tsfnn.vehicle_interface import corner_positions, wheel_radius_m

    config, traj, _, entities, _, _ = vehicle_runs[vehicle]
    t, tr = _column(entities, "/world/chassis", "Transform3D:translation")
    _, quat = _column(entities, "/world/chassis", "Transform3D:quaternion")
    rows = np.rint(t / config.sim.dt).astype(int)
    assert len(rows) >= 0.9 * 100 * config.sim.duration
    np.testing.assert_allclose(np.array([v[0] for v in tr])[:, 2], CG_HEIGHT_M + traj["z"][rows], atol=1e-6)
    rot = Rotation.from_quat(np.array([v[0] for v in quat], dtype=float))
    for c, (x, y) in corner_positions(config).items():
        moved = rot.apply(np.tile([x, y, 0.0], (len(rows), 1)))[:, 2]
        want = traj[f"z_s_{c}"][rows] - traj["z"][rows]
        assert np.abs(want).max() > 1e-3  # the rotation matters here: a sign error would show
        np.testing.assert_allclose(moved, want, atol=2e-5)
        _, wheel = _column(entities, f"/world/{c}/wheel", "Transform3D:translation")
        w = np.array([v[0] for v in wheel])
        np.testing.assert_allclose(w[:, :2], np.tile([x, y], (len(rows), 1)), atol=1e-6)
        np.testing.assert_allclose(w[:, 2], wheel_radius_m(config.vehicle.type) + traj[f"z_u_{c}"][rows], atol=1e-6)


def test_vehicle_road_profile_passes_under_both_axles(vehicle_runs):
    from tsfnn.vehicle_interface import corner_positions

    config, traj, _, entities, _, _ = vehicle_runs["full_car"]
    pos = corner_positions(config)
    t, strips = _column(entities, "/world/road_profile/left", "LineStrips3D:strips")
    for k in (5, 60, 64):  # before the bump, with the bump between the axles, under the rear wheel
        pts = np.array(strips[k][0])
        for c in ("fl", "rl"):
            at = pts[np.argmin(np.abs(pts[:, 0] - pos[c][0]))]
            assert at[0] == pytest.approx(pos[c][0], abs=0.021)
            z_r = np.interp(t[k] + (at[0] - pos[c][0]) / config.vehicle.speed, traj["t"], traj[f"z_r_{c}"])
            assert at[2] == pytest.approx(z_r + 0.002, abs=1e-5)
    assert max(np.array(s[0])[:, 2].max() for s in strips) > 0.025  # the 3 cm bump is drawn


@pytest.mark.parametrize("vehicle", ["full_car", "half_car"])
def test_a_rolling_vehicles_recording_draws_the_road_and_its_wheels(vehicle, tmp_path):
    """A passive half and full car with the rolling tire (R = 0.25 m) over a 3 cm, 0.3 m rock on the left track:
    the profiles, the road pads and the touching points are the road itself, the wheels R in radius at R + z_u_c,
    the tire springs from the locus z_r_c."""
    pytest.importorskip("tsfnn.vehicles")
    from scipy.spatial.transform import Rotation

    from tsfnn.recording import _BOX_HALF_HEIGHT_M, CG_HEIGHT_M
    from tsfnn.road import make_road
    from tsfnn.vehicle_interface import CORNER_TRACK, corner_positions, wheel_radius_m

    R = 0.25
    config = experiment_from_mapping(
        {
            "vehicle": {"type": vehicle},
            "sim": {"duration": 0.6},
            "controller": {"type": "passive"},
            "tire": {"model": "rolling", "radius": R},
            "road": {"type": "bump", "start": 0.2, "height": 0.03, "length": 0.3, "track": "left"},
        }
    )
    traj = simulate(config)
    entities = _read(write_recording(traj, config, tmp_path / "recording.rrd"))[0]
    v = config.vehicle
    road = make_road(config.road, v.track_front)
    t, strips = _column(entities, "/world/road_profile/left", "LineStrips3D:strips")
    rows = np.rint(t / config.sim.dt).astype(int)
    x = np.arange(-v.b - 1.5, v.a + 1.5 + 1e-9, 0.04)
    for k, strip in enumerate(strips):
        pts = np.array(strip[0])
        assert len(pts) == len(x)  # the whole length, also where the front wheel passed before t = 0
        want = road.sample_track(t[k] + (pts[:, 0].astype(float) - v.a) / v.speed, "left")[0]
        np.testing.assert_allclose(pts[:, 2], want + 0.002, atol=5e-5)  # linear between 5 mm samples, float32
    peak = max(np.array(s[0])[:, 2].max() for s in strips) - 0.002
    assert 0.029 < peak < 0.03 + 1e-6  # the 3 cm rock, sampled 4 cm apart each 10 ms
    # the chassis rises with the wheels' centres: above each hub it stays where the model's 0.30 m wheel has it
    r_model = wheel_radius_m(vehicle)
    _, chassis = _column(entities, "/world/chassis", "Transform3D:translation")
    _, quat = _column(entities, "/world/chassis", "Transform3D:quaternion")
    cg = np.array([v[0] for v in chassis])[:, 2]
    rot = Rotation.from_quat(np.array([v[0] for v in quat], dtype=float))
    for c, (xc, yc) in corner_positions(config).items():
        travel = traj[f"z_s_{c}"][rows] - traj[f"z_u_{c}"][rows]
        assert np.abs(travel).max() > 1e-4
        hub = np.array([w[0] for w in _column(entities, f"/world/{c}/wheel", "Transform3D:translation")[1]])[:, 2]
        above = cg + rot.apply(np.tile([xc, yc, 0.0], (len(rows), 1)))[:, 2] - hub  # the chassis point above c
        np.testing.assert_allclose(above, CG_HEIGHT_M - r_model + travel, atol=2e-5)  # 2nd order in the angles
        _, foot = _column(entities, f"/world/{c}/suspension_spring", "Transform3D:translation")
        _, scale = _column(entities, f"/world/{c}/suspension_spring", "Transform3D:scale")
        np.testing.assert_allclose(np.array([f[0] for f in foot])[:, 2], hub, atol=1e-6)
        length = np.array([s[0] for s in scale])[:, 2]
        np.testing.assert_allclose(length, CG_HEIGHT_M - _BOX_HALF_HEIGHT_M - r_model + travel, atol=1e-6)
    for c, (xc, _) in corner_positions(config).items():
        lag = (v.a + v.b) / v.speed if c.startswith("r") else 0.0
        surface = road.sample_track(t - lag, CORNER_TRACK[c])[0]
        tire = [rb for s, rb in entities[f"/world/{c}/wheel/tire"] if s][0]
        assert tire.column("Cylinders3D:radii").to_pylist()[0][0] == pytest.approx(R)
        _, wheel = _column(entities, f"/world/{c}/wheel", "Transform3D:translation")
        np.testing.assert_allclose(np.array([w[0] for w in wheel])[:, 2], R + traj[f"z_u_{c}"][rows], atol=1e-6)
        _, pad = _column(entities, f"/world/{c}/road", "Transform3D:translation")
        np.testing.assert_allclose(np.array([p[0] for p in pad])[:, 2], surface, atol=5e-5)
        _, spring = _column(entities, f"/world/{c}/tire_spring", "Transform3D:translation")
        np.testing.assert_allclose(np.array([s[0] for s in spring])[:, 2], traj[f"z_r_{c}"][rows], atol=1e-6)
        _, touch = _column(entities, f"/world/{c}/tire_touch", "Points3D:positions")
        p = np.array([q[0] for q in touch], dtype=float)
        xi = p[:, 0] - xc
        centre = p[:, 2] - 0.002 + np.sqrt(np.maximum(R * R - xi * xi, 0.0)) - R
        np.testing.assert_allclose(centre, traj[f"z_r_{c}"][rows], atol=5e-5)  # on the locus
        if CORNER_TRACK[c] == "left":
            assert np.abs(traj[f"z_r_{c}"][rows] - surface).max() > 2e-3  # the locus is not the road
            if not lag:  # the rock's foot under the front contact centre at 0.2 s: the wheel on its flank ahead
                assert xi[int(np.argmin(np.abs(t - 0.2)))] > 0.05


def test_vehicle_recording_verifies(vehicle_runs):
    path = vehicle_runs["full_car"][2]
    proc = subprocess.run(
        [sys.executable, "-m", "rerun", "rrd", "verify", str(path)], capture_output=True, text=True, timeout=120
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr


def test_a_cut_vehicle_run_is_recorded(vehicle_runs, tmp_path):
    from tsfnn.sim import Divergence, Trajectory

    config, traj, _, _, _, _ = vehicle_runs["full_car"]
    for m in (0, 1, 777):
        cut = Trajectory(
            columns={k: v[:m] for k, v in traj.columns.items()},
            events=list(traj.events),
            divergence=Divergence(m * config.sim.dt, (0.0, 0.0, 0.0, 0.0), "test"),
        )
        entities, blueprints = _read(write_recording(cut, config, tmp_path / f"cut{m}.rrd"))[:2]
        assert blueprints and "/run/divergence" in entities
        if m:
            assert len(_column(entities, "/signals/z_s_fl", "Scalars:scalars")[0]) == m


def test_a_real_full_car_run_is_recorded(tmp_path):
    """A short MuJoCo full-car run (skyhook on each corner, a bump, the rear-right springs x50): the pose, the
    wheels and the springs of the recording follow its columns; only rr's coils change, at the fault."""
    pytest.importorskip("tsfnn.vehicles")  # the half and full car
    from scipy.spatial.transform import Rotation

    from tsfnn.vehicle_interface import corner_positions, wheel_radius_m

    config = experiment_from_mapping(
        {
            "vehicle": {"type": "full_car"},
            "sim": {"duration": 0.6, "initial_state": [0.02] + [0.0] * 13},  # a 2 cm heave
            "controller": {"type": "skyhook"},
            "road": {"type": "bump", "start": 0.1, "height": 0.03},
            "faults": [{"time": 0.3, "K_a_factor": 50.0, "K_t_factor": 50.0, "corner": "rr"}],
        }
    )
    traj = simulate(config)
    assert traj.divergence is None
    entities = _read(write_recording(traj, config, tmp_path / "recording.rrd"))[0]
    t, quat = _column(entities, "/world/chassis", "Transform3D:quaternion")
    rows = np.rint(t / config.sim.dt).astype(int)
    rot = Rotation.from_quat(np.array([v[0] for v in quat], dtype=float))
    for c, (x, y) in corner_positions(config).items():
        moved = rot.apply(np.tile([x, y, 0.0], (len(rows), 1)))[:, 2]
        want = traj[f"z_s_{c}"][rows] - traj["z"][rows]
        assert np.abs(want).max() > 2e-4  # pitch and roll matter here: a sign error would show
        np.testing.assert_allclose(moved, want, atol=2e-5)
        _, wheel = _column(entities, f"/world/{c}/wheel", "Transform3D:translation")
        radius = wheel_radius_m(config.vehicle.type)  # m, the model file's tire
        np.testing.assert_allclose(np.array([v[0] for v in wheel])[:, 2], radius + traj[f"z_u_{c}"][rows],
                                   atol=1e-6)  # fmt: skip
        for spring in ("suspension_spring", "tire_spring"):
            ts, _ = _column(entities, f"/world/{c}/{spring}", "LineStrips3D:colors")
            np.testing.assert_allclose(ts, [0.0, 0.3] if c == "rr" else [0.0], atol=config.sim.dt)
    for name in traj.columns:
        if name != "t":
            assert f"/signals/{name}" in entities, name


def test_per_corner_internals_of_a_vehicle(vehicle_runs, tmp_path):
    """A per-corner T-S FNN's internals (``e_norm_fl``, ``A_hat_ij_fl``, ...): each corner's 16 A_hat entries as
    one entity with its norm, the others as they are, each corner's in its own plot."""
    from tsfnn.sim import Trajectory

    config, traj, _, _, _, _ = vehicle_runs["half_car"]
    n = len(traj)
    rng = np.random.default_rng(1)
    signals = {}
    for c in ("f", "r"):
        for name in ("e_norm", "w_max", *A_HAT_SIGNALS):
            signals[f"{name}_{c}"] = np.repeat(rng.normal(size=n // 2 + 1), 2)[:n]
    entities, _, bp_chunks = _read(
        write_recording(
            Trajectory(columns=traj.columns, signals=signals, events=traj.events), config, tmp_path / "i.rrd"
        )
    )
    for c in ("f", "r"):
        t, a_hat = _column(entities, f"/internals/A_hat_{c}", "Scalars:scalars")
        rows = np.rint(t / config.sim.dt).astype(int)
        np.testing.assert_array_equal(np.array(a_hat)[:, 7], signals[f"A_hat_13_{c}"][rows])
        _, norm = _column(entities, f"/internals/A_hat_norm_{c}", "Scalars:scalars")
        A = np.column_stack([signals[f"{s}_{c}"] for s in A_HAT_SIGNALS])
        np.testing.assert_allclose([v[0] for v in norm][-1], np.linalg.norm(A[-1]))
        assert f"/internals/e_norm_{c}" in entities and f"/internals/A_hat_00_{c}" not in entities
    names = set()
    for chunk in bp_chunks:
        rb = chunk.to_record_batch()
        if "ViewBlueprint:display_name" in rb.schema.names:
            names.add(rb.column("ViewBlueprint:display_name").to_pylist()[0][0])
    assert {"f: A_hat entries and ||A_hat||_F", "f: controller internals", "r: controller internals"} <= names
