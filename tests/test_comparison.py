"""tsfnn.comparison: several runs in one recording, read back with rerun.chunk.RrdReader; tsfnn compare and view."""

from __future__ import annotations

import json
import os
import stat
import sys
import textwrap

import numpy as np
import pytest
from test_recording import TIRES, tire_case  # the rolling-tire drawing tests' case

from tsfnn.batch import case_id, load_sweep, run_batch
from tsfnn.case_labels import case_labels, run_label
from tsfnn.cli import main as cli_main
from tsfnn.comparison import COMPARISON_FILE, batch_cases, run_folder_cases, write_comparison
from tsfnn.config import experiment_from_mapping, to_mapping
from tsfnn.recording import write_recording
from tsfnn.runfolder import write_run
from tsfnn.sim import simulate

X0 = [0.02, 0.02, 0.02, 0.02]  # the paper's initial state (m, m/s, m, m/s)

rerun_chunk = pytest.importorskip("rerun.chunk")

BASE = {
    "sim": {"duration": 1.0, "initial_state": X0},
    "road": {"type": "bump", "start": 0.3},
    "faults": [{"time": 0.6, "K_a_factor": 50.0, "K_t_factor": 50.0}],
}
CONTROLLERS = ({"type": "passive"}, {"type": "skyhook"}, {"type": "tsfnn"})


def _read(path):
    """{entity: [(is_static, record batch), ...]} of the recording store, the blueprint stores, the blueprint's
    chunks and the recording stores."""
    reader = rerun_chunk.RrdReader(path)
    out: dict[str, list] = {}
    for chunk in reader.stream().to_chunks():
        out.setdefault(chunk.entity_path, []).append((chunk.is_static, chunk.to_record_batch()))
    blueprints = reader.blueprints()
    bp_chunks = reader.stream(store=blueprints[0]).to_chunks() if blueprints else []
    return out, blueprints, bp_chunks, reader.recordings()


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


def _static(entities, entity: str, component: str):
    """The value of a static ``component`` (its first row) in each static chunk of ``entity``."""
    return [rb.column(component).to_pylist()[0] for s, rb in entities[entity] if s and component in rb.schema.names]


def _views(bp_chunks) -> dict[str, list[str]]:
    """The blueprint's views: display name -> content queries."""
    names, queries = {}, {}
    for c in bp_chunks:
        rb = c.to_record_batch()
        if "ViewBlueprint:display_name" in rb.schema.names:
            names[c.entity_path] = rb.column("ViewBlueprint:display_name").to_pylist()[0][0]
        if "ViewContents:query" in rb.schema.names:
            queries[c.entity_path.rsplit("/", 1)[0]] = rb.column("ViewContents:query").to_pylist()[0]
    return {name: queries.get(path, []) for path, name in names.items()}


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """Three run folders of one scenario, one per controller, with their trajectories."""
    root = tmp_path_factory.mktemp("runs")
    out = []
    for controller in CONTROLLERS:
        config = experiment_from_mapping({**BASE, "controller": controller})
        traj = simulate(config)
        folder = root / controller["type"]
        write_run(traj, config, folder, record=False, figures=False)
        out.append((folder, config, traj))
    return out


@pytest.fixture(scope="module")
def compared(runs, tmp_path_factory):
    path = tmp_path_factory.mktemp("cmp") / "three.rrd"
    code = cli_main(["compare", *(str(f) for f, _, _ in runs), "--out", str(path)])
    assert code == 0 and path.is_file()
    return path, _read(path)


# --------------------------------------------------------------------------------------------- labels


def test_labels_say_what_differs_in_words():
    base = to_mapping(experiment_from_mapping(BASE))
    with_type = [dict(base, controller=c) for c in CONTROLLERS]
    # Each controller's own keys (skyhook's c_sky, tsfnn's k) differ from the others' but say nothing: the type does.
    assert case_labels([to_mapping(experiment_from_mapping(m)) for m in with_type]) == ["passive", "skyhook", "tsfnn"]
    iso = [
        to_mapping(
            experiment_from_mapping(
                {"controller": {"type": c}, "road": {"type": "iso8608", "road_class": rc, "seed": s}}
            )
        )
        for c, rc, s in (("skyhook", "C", 3), ("skyhook", "D", 3), ("lqr", "C", 4))
    ]
    assert case_labels(iso) == ["skyhook, ISO C, seed 3", "skyhook, ISO D, seed 3", "lqr, ISO C, seed 4"]
    gains = [to_mapping(experiment_from_mapping({"controller": {"type": "tsfnn", "k": k}})) for k in (0.0, 10.0)]
    assert case_labels(gains) == ["k = 0", "k = 10"]
    faults = [to_mapping(experiment_from_mapping(dict(BASE, faults=f))) for f in ([], BASE["faults"])]
    assert case_labels(faults) == ["no fault", "fault K_a x50, K_t x50 at 0.6 s"]
    assert case_labels([base, base]) is None and case_labels([base]) is None  # nothing differs: the caller's fallback
    assert run_label(experiment_from_mapping(BASE)) == "tsfnn, bump, fault K_a x50, K_t x50 at 0.6 s"


def test_the_config_hash_is_the_batch_case_id():
    from tsfnn.case_labels import config_hash

    for m in (BASE, {"controller": {"type": "skyhook", "c_sky": 1234.5}}, {"road": {"type": "iso8608", "seed": 7}}):
        config = experiment_from_mapping(m)
        assert config_hash(config) == case_id(config)
    assert config_hash(experiment_from_mapping(BASE)) != config_hash(experiment_from_mapping({}))


# --------------------------------------------------------------------------------------------- the recording


def test_every_case_has_its_subtree_and_its_own_z_s(runs, compared):
    path, (entities, blueprints, _, recordings) = compared
    assert len(recordings) == 1 and len(blueprints) == 1  # one recording, one blueprint
    assert recordings[0].application_id == blueprints[0].application_id == "tsfnn"
    for folder, config, traj in runs:
        cid = case_id(config)
        prefix = f"/cases/{cid}"
        for body in ("road", "wheel", "chassis"):
            assert f"{prefix}/world/{body}" in entities
        for col in traj.columns:
            if col != "t":
                assert f"{prefix}/signals/{col}" in entities, col
        t, z = _column(entities, f"{prefix}/signals/z_s", "Scalars:scalars")
        np.testing.assert_allclose(t, traj.columns["t"], rtol=0, atol=1e-9)  # every row (ns timeline)
        np.testing.assert_array_equal([v[0] for v in z], traj.columns["z_s"])  # float64: exactly its own z_s
        has_internals = any(e.startswith(f"{prefix}/internals/") for e in entities)
        assert has_internals == bool(traj.signals), folder.name  # the T-S FNN's internals, from signals.parquet
        label = folder.name  # the controllers are what differs
        assert label in _static(entities, f"{prefix}/label", "TextDocument:text")[0][0]
        names = _static(entities, f"{prefix}/signals/z_s", "SeriesLines:names")[0]
        assert names == [f"{label}: z_s (m)"]
    colours = {e: _static(entities, e, "SeriesLines:colors")[0][0] for e in entities if e.endswith("/signals/z_s")}
    assert len(set(colours.values())) == len(runs)  # a colour per case


def test_a_case_subtree_is_what_its_run_recording_writes(runs, compared, tmp_path):
    _, (entities, _, _, _) = compared
    folder, config, traj = runs[2]  # the T-S FNN: internals, A_hat, identification error
    own, _, _, _ = _read(write_recording(traj, config, tmp_path / "own.rrd"))
    prefix = f"/cases/{case_id(config)}"
    sub = {e[len(prefix) :] for e in entities if e.startswith(prefix + "/")}
    mine = {e for e in own if not e.startswith("/__properties")}
    assert sub - mine == {"/label", "/world/chassis/label"}  # the label entities are the only additions
    assert mine - sub == set()
    for entity in ("/world/chassis", "/internals/A_hat", "/signals/u", "/world/road_profile"):
        for component in ("Transform3D:translation", "Scalars:scalars", "LineStrips3D:strips"):
            if any(component in rb.schema.names for s, rb in own[entity] if not s):
                (t1, v1), (t2, v2) = _column(entities, prefix + entity, component), _column(own, entity, component)
                np.testing.assert_array_equal(t1, t2)
                assert v1 == v2, entity


def test_the_blueprint_overlays_every_case_and_marks_events_once(runs, compared):
    _, (entities, _, bp_chunks, _) = compared
    views = _views(bp_chunks)
    ids = [case_id(config) for _, config, _ in runs]
    for key, fig in (("z_s", "Fig. 4"), ("z_u", "Fig. 5"), ("F_z", "Fig. 6"), ("u", "Fig. 7")):
        (contents,) = [q for name, q in views.items() if name.startswith(fig)]
        assert [f"/cases/{i}/signals/{key}" for i in ids] == contents[: len(ids)]
        assert f"/markers/{key}/**" in contents
        assert not any(c.startswith(f"/cases/{i}/markers") for i in ids for c in contents)  # not once per case
    (scene,) = [name for name, q in views.items() if name == "the cars side by side"]
    t, texts = _column(entities, "/events", "TextLog:text")
    assert [x[0] for x in texts] == ["bump 3 cm x 0.3 m", "fault: K_a x50, K_t x50"]  # shared by all: once
    # Each car in its lane: the world of case i moved across the road by i m.
    for i, cid in enumerate(ids):
        (xyz,) = _static(entities, f"/cases/{cid}/world", "Transform3D:translation")
        np.testing.assert_allclose(xyz[0], [0.0, float(i), 0.0])


def test_recordings_have_a_name_and_properties(runs, compared, tmp_path):
    _, (entities, _, _, _) = compared
    name = _static(entities, "/__properties", "RecordingInfo:name")
    assert name == [["comparison: passive; skyhook; tsfnn"]]
    cases = json.loads(_static(entities, "/__properties/tsfnn", "cases")[0][0])
    assert [c["label"] for c in cases] == ["passive", "skyhook", "tsfnn"]
    _, config, traj = runs[1]
    own, _, _, _ = _read(write_recording(traj, config, tmp_path / "one.rrd"))
    assert _static(own, "/__properties", "RecordingInfo:name") == [[run_label(config)]]
    assert _static(own, "/__properties/tsfnn", "config_hash") == [[case_id(config)]]
    assert _static(own, "/__properties/tsfnn", "label") == [["skyhook, bump, fault K_a x50, K_t x50 at 0.6 s"]]


def test_max_rate_downsamples_the_comparison_only(runs, tmp_path):
    cases = run_folder_cases([f for f, _, _ in runs[:2]])
    path = write_comparison(cases, tmp_path / "slow.rrd", max_rate_hz=100.0)
    entities, _, _, _ = _read(path)
    folder, config, traj = runs[0]
    t, z = _column(entities, f"/cases/{case_id(config)}/signals/z_s", "Scalars:scalars")
    rows = np.append(np.arange(0, len(traj), 20), len(traj) - 1)  # 0.5 ms steps: every 20th row, and the last
    np.testing.assert_allclose(t, traj.columns["t"][rows], rtol=0, atol=1e-9)
    np.testing.assert_array_equal([v[0] for v in z], traj.columns["z_s"][rows])
    full = write_comparison(cases, tmp_path / "full.rrd")
    assert path.stat().st_size < 0.6 * full.stat().st_size  # the 3D frames (100 Hz) are in both


def test_compare_needs_run_folders_and_says_so(runs, tmp_path, capsys):
    folder = str(runs[0][0])
    for argv, expected in (
        (["compare", folder, "--out", str(tmp_path / "x.rrd")], "two or more run folders"),
        (["compare", folder, str(tmp_path), "--out", str(tmp_path / "x.rrd")], "is not a run folder"),
        (["compare", folder, str(runs[1][0]), "--out", str(tmp_path / "x.txt")], "must name an .rrd file"),
        (["compare", folder, str(runs[1][0]), "--out", str(tmp_path / "x.rrd"), "--max-rate", "0"], "--max-rate"),
        (["compare", folder, str(runs[1][0]), "--out", str(runs[1][0] / "recording.rrd")], "inside the run or batch"),
    ):
        try:
            code = cli_main(argv)
        except SystemExit as stop:  # argparse's own checks (--max-rate) exit through the parser
            code = stop.code
        err = capsys.readouterr().err
        assert code == 2 and expected in err and len(err.strip().splitlines()) == 1, err
    assert not (tmp_path / "x.rrd").exists() and not (tmp_path / "x.txt").exists()


# --------------------------------------------------------------------------------------------- batches and view


@pytest.fixture()
def fake_viewer(tmp_path, monkeypatch):
    """A stand-in for the rerun viewer that writes down the file it was given (and its size) and exits."""
    log = tmp_path / "viewer.log"
    exe = tmp_path / "viewer"
    script = f"import os, sys\nopen({str(log)!r}, 'a').write(sys.argv[1] + ' ' + str(os.path.getsize(sys.argv[1])))\n"
    exe.write_text(f"#!{sys.executable}\n{script}")
    exe.chmod(exe.stat().st_mode | stat.S_IXUSR)
    monkeypatch.setenv("RERUN_CLI_PATH", str(exe))
    monkeypatch.setenv("DISPLAY", ":0")
    monkeypatch.setattr(sys, "platform", "linux")
    return log


def test_report_writes_the_comparison_of_the_kept_cases_and_view_opens_it(tmp_path, fake_viewer, capsys):
    base = tmp_path / "base.toml"
    base.write_text('[sim]\nduration = 0.5\n[road]\ntype = "bump"\nstart = 0.1\n')
    sweep = tmp_path / "sweep.toml"
    sweep.write_text(
        'base = "base.toml"\nkeep = "trajectories"\n'
        + textwrap.dedent(
            """
            [[cases]]
            "controller.type" = "passive"
            [[cases]]
            "controller.type" = "skyhook"
            [[cases]]
            "controller.type" = "lqr"
            keep = "recordings"
            [[cases]]
            name = "lost"
            "controller.type" = "backstepping"
            """
        )
    )
    out = tmp_path / "batch"
    run_batch(load_sweep(sweep), out, workers=1, progress=False)
    lost = next(
        p
        for p in (out / "cases").iterdir()
        if p.is_dir() and "backstepping" in (p.parent / f"{p.name}.json").read_text()
    )
    for f in lost.iterdir():  # a case whose trajectory is not there: left out with a note
        f.unlink()
    lost.rmdir()
    assert cli_main(["report", str(out)]) == 0
    rrd = out / COMPARISON_FILE
    entities, blueprints, _, _ = _read(rrd)
    cases, notes = batch_cases(out)
    assert [c.label for c in cases] == ["passive", "skyhook", "lqr"]
    assert len(notes) == 1 and lost.name in notes[0] and "left out" in notes[0]
    for c in cases:
        t, z = _column(entities, f"/cases/{c.case_id}/signals/z_s", "Scalars:scalars")
        np.testing.assert_array_equal([v[0] for v in z], c.traj.columns["z_s"])
    report = (out / "report.md").read_text()
    assert f"[`{COMPARISON_FILE}`]({COMPARISON_FILE})" in report and f"tsfnn view {out}" in report
    lqr = next(c for c in cases if c.label == "lqr")
    assert "| lqr | `#" in report and f"(cases/{lqr.case_id}/recording.rrd)" in report
    assert lost.name in report.split("Left out of the comparison")[1]
    capsys.readouterr()

    assert cli_main(["view", str(out)]) == 0  # a batch folder: its comparison
    assert fake_viewer.read_text().split()[0] == str(rrd)


def _kept_batch(tmp_path, controllers=("passive", "skyhook"), keep=True):
    base = tmp_path / "base.toml"
    base.write_text('[sim]\nduration = 0.2\n[road]\ntype = "bump"\nstart = 0.1\n')
    sweep = tmp_path / "sweep.toml"
    sweep.write_text(
        'base = "base.toml"\n'
        + ('keep = "trajectories"\n' if keep else "")
        + "".join(f'[[cases]]\n"controller.type" = "{c}"\n' for c in controllers)
    )
    return load_sweep(sweep)


def test_a_report_with_a_broken_kept_file_is_one_line_and_writes_nothing(tmp_path, capsys):
    out = tmp_path / "batch"
    run_batch(_kept_batch(tmp_path), out, workers=1, progress=False)
    assert cli_main(["report", str(out)]) == 0
    before = {p: p.read_bytes() for p in out.rglob("*") if p.is_file()}
    broken = next((out / "cases").glob("*/trajectory.parquet"))
    broken.write_bytes(broken.read_bytes()[:100])  # truncated
    before[broken] = broken.read_bytes()
    capsys.readouterr()
    assert cli_main(["report", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(broken) in err[0] and "not a readable Parquet file" in err[0], err
    assert {p: p.read_bytes() for p in out.rglob("*") if p.is_file()} == before  # nothing rewritten


def test_a_report_leaves_no_comparison_or_plot_of_an_earlier_report(tmp_path):
    out = tmp_path / "batch"
    run_batch(_kept_batch(tmp_path), out, workers=1, progress=False)
    assert cli_main(["report", str(out)]) == 0 and (out / COMPARISON_FILE).is_file()
    (out / "report" / "vs_an_old_key.png").write_bytes(b"an earlier report's plot")
    for kept in (out / "cases").glob("*/trajectory.parquet"):  # the kept trajectories removed since
        kept.unlink()
    assert cli_main(["report", str(out)]) == 0
    assert not (out / COMPARISON_FILE).exists() and not (out / "report" / "vs_an_old_key.png").exists()


def test_compare_of_a_run_folder_with_a_broken_file_is_one_line(runs, tmp_path, capsys):
    import shutil

    bad = tmp_path / "bad"
    shutil.copytree(runs[1][0], bad)
    (bad / "run.json").write_text("{bad")
    capsys.readouterr()
    assert cli_main(["compare", str(runs[0][0]), str(bad), "--out", str(tmp_path / "x.rrd")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "run.json" in err[0], err
    (bad / "run.json").write_bytes((runs[1][0] / "run.json").read_bytes())
    (bad / "trajectory.parquet").write_bytes(b"PAR1 not really")
    assert cli_main(["compare", str(runs[0][0]), str(bad), "--out", str(tmp_path / "x.rrd")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "trajectory.parquet" in err[0], err
    assert not (tmp_path / "x.rrd").exists()


def test_view_of_several_run_folders_opens_their_comparison(runs, fake_viewer):
    assert cli_main(["view", *(str(f) for f, _, _ in runs[:2])]) == 0
    opened, size = fake_viewer.read_text().split()
    assert opened.endswith("comparison.rrd") and int(size) > 10_000  # written before the viewer opened
    assert not os.path.exists(opened)  # a temporary file, gone when the viewer closed


def test_view_of_a_batch_folder_without_comparison_says_how(tmp_path, capsys):
    (tmp_path / "cases").mkdir()
    assert cli_main(["view", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "tsfnn report" in err and len(err.strip().splitlines()) == 1


def test_a_diverged_case_and_events_of_some_cases_only(runs, tmp_path):
    from tsfnn.comparison import CaseRun
    from tsfnn.sim import Divergence, Trajectory

    (_, c1, t1), (_, c2, t2) = runs[0], runs[1]
    m = 1000  # the skyhook run cut at 0.5 s, before the fault at 0.6 s
    cut = Trajectory(
        columns={k: v[:m] for k, v in t2.columns.items()},
        events=list(t2.events),
        divergence=Divergence(m * c2.sim.dt, (0.0,) * 4, "test"),
    )
    cases = [CaseRun("a", "passive", c1, t1, (1, 2, 3)), CaseRun("b", "skyhook", c2, cut, (4, 5, 6), status="diverged")]
    entities, _, _, _ = _read(write_comparison(cases, tmp_path / "d.rrd"))
    _, texts = _column(entities, "/events", "TextLog:text")
    _, levels = _column(entities, "/events", "TextLog:level")
    texts, levels = [x[0] for x in texts], [x[0] for x in levels]
    assert texts[0] == "bump 3 cm x 0.3 m"  # both cases
    assert texts[1].startswith("skyhook: simulation diverged at t = 0.5 s: test") and levels[1] == "ERROR"
    assert texts[2] == "fault: K_a x50, K_t x50 (passive)" and levels[2] == "WARN"  # only the passive run got there
    assert "diverged" in _static(entities, "/cases/b/label", "TextDocument:text")[0][0]
    t, z = _column(entities, "/cases/b/signals/z_s", "Scalars:scalars")
    assert len(t) == m  # recorded up to where it stopped


def test_kept_batch_cases_bring_their_controllers_internals(tmp_path):
    (tmp_path / "base.toml").write_text('[sim]\nduration = 0.2\n[road]\ntype = "bump"\nstart = 0.05\n')
    sweep = tmp_path / "sweep.toml"
    sweep.write_text(
        'base = "base.toml"\nkeep = "trajectories"\n'
        '[[cases]]\n"controller.type" = "passive"\n[[cases]]\n"controller.type" = "tsfnn"\n'
    )
    out = tmp_path / "batch"
    run_batch(load_sweep(sweep), out, workers=1, progress=False)
    assert cli_main(["report", str(out)]) == 0
    entities, _, _, _ = _read(out / COMPARISON_FILE)
    cases, _ = batch_cases(out)
    for c in cases:
        kept = (out / "cases" / c.case_id / "signals.parquet").is_file()
        internals = any(e.startswith(f"/cases/{c.case_id}/internals/") for e in entities)
        assert kept == internals == (c.label == "tsfnn"), c.label


def test_a_comparison_of_vehicles(tmp_path):
    """Two full cars: each case's subtree is the vehicle's run recording, the cars one lane apart, the per-corner
    plots overlay every case, and the events are marked once on each (F_z at the corner's static share)."""
    from vehicle_stub import linear_vehicle_run

    from tsfnn.comparison import VEHICLE_LANE_SPACING_M, CaseRun
    from tsfnn.vehicle_interface import static_tire_loads_N

    c1, t1 = linear_vehicle_run("full_car", duration=1.0, fault_corner="fl", fault_time=0.7)
    c2, t2 = linear_vehicle_run("full_car", duration=1.0, fault_corner="fl", fault_time=0.7, c_sky=0.0)
    cases = [CaseRun("a", "skyhook-like", c1, t1, (1, 2, 3)), CaseRun("b", "passive", c2, t2, (4, 5, 6))]
    entities, _, bp_chunks, _ = _read(write_comparison(cases, tmp_path / "v.rrd"))
    for i, case in enumerate(("a", "b")):
        assert f"/cases/{case}/world/fl/suspension_spring" in entities
        assert f"/cases/{case}/derived/travel_rr" in entities
        lane = _static(entities, f"/cases/{case}/world", "Transform3D:translation")
        assert lane[0][0] == pytest.approx([0.0, i * VEHICLE_LANE_SPACING_M, 0.0])
        _, z = _column(entities, f"/cases/{case}/signals/z_s_fr", "Scalars:scalars")
        np.testing.assert_array_equal([v[0] for v in z], (t1, t2)[i]["z_s_fr"])
    views = _views(bp_chunks)
    fl_load = next(q for name, q in views.items() if name.startswith("fl: tire load"))
    assert {"/cases/a/signals/F_z_fl", "/cases/b/signals/F_z_fl"} <= set(fl_load)
    t, level = _column(entities, "/markers/F_z_fl/fault", "Scalars:scalars")
    np.testing.assert_allclose(t, [0.7])
    assert level[0][0] == pytest.approx(static_tire_loads_N(c1)["fl"])


def test_the_kept_case_table_labels_rows_as_the_reports_lines(tmp_path):
    # Named cases over two seeds: a row is labelled by its line's name ("soft"), its name in the recording beside it.
    (tmp_path / "base.toml").write_text('[sim]\nduration = 0.2\n[road]\ntype = "iso8608"\nroad_class = "C"\n')
    sweep = tmp_path / "sweep.toml"
    sweep.write_text(
        'base = "base.toml"\nkeep = "trajectories"\nseeds = [0, 1]\nseed_keys = ["road.seed"]\n'
        '[[cases]]\nname = "soft"\n"controller.type" = "passive"\n'
        '[[cases]]\nname = "firm"\n"controller.type" = "skyhook"\n'
    )
    out = tmp_path / "batch"
    run_batch(load_sweep(sweep), out, workers=1, progress=False)
    assert cli_main(["report", str(out)]) == 0
    kept = (out / "report.md").read_text().split("## Kept cases")[1].split("\n\n")[2].splitlines()
    assert kept[0].startswith("| label | colour | case_id | in the recording |"), kept[0]
    rows = [line.split(" | ")[0].lstrip("| ") for line in kept[2:]]
    assert sorted(rows) == ["firm", "firm", "soft", "soft"], kept


# --------------------------------------------------------------------------------------------- the rolling tire

ROCK = {"type": "bump", "start": 0.3, "height": 0.03, "length": 0.3}  # 3 cm, 0.3 m: 15 ms under the wheel


@pytest.fixture(scope="module")
def rolling_compared(tmp_path_factory):
    """Run folders of the passive quarter car over a rock with the rolling tire (R = 0.25 m) and the contact
    tire, 0.6 s, and their comparison (``tsfnn compare``) at full rate and at --max-rate 100."""
    root = tmp_path_factory.mktemp("rolling")
    runs = []
    for tire in TIRES:
        config = tire_case(tire, ROCK)
        traj = simulate(config)
        write_run(traj, config, root / tire["model"], record=False, figures=False)
        runs.append((root / tire["model"], config, traj))
    out = {}
    for rate in (None, 100.0):
        path = root / f"compared_{rate}.rrd"
        extra = [] if rate is None else ["--max-rate", f"{rate:g}"]
        assert cli_main(["compare", *(str(f) for f, _, _ in runs), "--out", str(path), *extra]) == 0
        out[rate] = _read(path)[0]
    return runs, out


@pytest.mark.parametrize("rate", [None, 100.0])
def test_a_rolling_tire_case_draws_the_road_and_where_the_wheel_touches_it(rolling_compared, rate):
    """In the comparison (also downsampled to 100 Hz, the 3D frames' own rate) the rolling case's road strip and
    profile are the road itself, not the locus z_r, its wheel R in radius, and the touching point is on the road
    with the circle of radius R through it centred on z_r, at every 3D frame (100 Hz); the contact case keeps z_r,
    the model's wheel and no touching point (its profile, z_r, has only the rows kept: a 15 ms rock falls between
    10 ms rows)."""
    from tsfnn.road import make_road

    runs, compared = rolling_compared
    entities = compared[rate]
    for folder, config, traj in runs:
        last = float(traj.columns["t"][-1])  # s, 0.5995: the 100 Hz frames, and the last row
        frame_times = np.append(np.arange(0.0, last, 0.01), last)
        world = f"/cases/{case_id(config)}/world"
        rolling = config.tire.model == "rolling"
        R = config.tire.radius if rolling else 0.30
        assert _static(entities, f"{world}/wheel/wheel_tire", "Cylinders3D:radii")[0][0] == pytest.approx(R)
        t, road_at = _column(entities, f"{world}/road", "Transform3D:translation")
        np.testing.assert_allclose(t, frame_times, atol=1e-9)  # every frame, whatever the rows kept
        rows = np.rint(t / config.sim.dt).astype(int)
        road = make_road(config.road).sample(t)[0]  # m, the road under the contact centre
        strip = np.array([v[0] for v in road_at])[:, 2]
        np.testing.assert_allclose(strip, road if rolling else traj.columns["z_r"][rows], atol=1e-6)
        assert strip.max() == pytest.approx(0.0225, abs=1e-6)  # the rock at 0.31 s: 2/3 of its length in
        _, profile = _column(entities, f"{world}/road_profile", "LineStrips3D:strips")
        k = int(np.argmin(np.abs(t - 0.29)))  # the rock 0.2 m ahead
        pts = np.array(profile[k][0], dtype=float)
        if rolling or rate is None:  # the contact tire's profile is z_r, linear between the rows kept (10 ms)
            ahead = make_road(config.road).sample(t[k] + pts[:, 0] / config.road.speed)[0]
            np.testing.assert_allclose(pts[:, 2], ahead + 0.002, atol=2e-6)
            assert pts[:, 2].max() == pytest.approx(0.03 + 0.002, abs=5e-4)  # the crest in the profile
        if not rolling:
            assert f"{world}/tire_touch" not in entities
            continue
        assert np.abs(traj.columns["z_r"][rows] - road).max() > 2e-3  # the locus is not the road: drawn apart
        tt, touch = _column(entities, f"{world}/tire_touch", "Points3D:positions")
        np.testing.assert_allclose(tt, t, atol=1e-9)
        p = np.array([v[0] for v in touch], dtype=float)
        on_road = make_road(config.road).sample(t + p[:, 0] / config.road.speed)[0]
        np.testing.assert_allclose(p[:, 2] - 0.002, on_road, atol=1e-6)  # the point is on the road
        centre = p[:, 2] - 0.002 + np.sqrt(R * R - p[:, 0] ** 2) - R
        np.testing.assert_allclose(centre, traj.columns["z_r"][rows], atol=1e-5)  # the wheel rests on it
        assert p[int(np.argmin(np.abs(t - 0.3))), 0] > 0.05  # the rock's foot at the centre: touching it ahead


def test_a_rolling_tire_cases_subtree_is_its_run_recording(rolling_compared, tmp_path):
    runs, compared = rolling_compared
    entities = compared[None]
    _, config, traj = runs[0]
    own = _read(write_recording(traj, config, tmp_path / "own.rrd"))[0]
    prefix = f"/cases/{case_id(config)}"
    for entity, component in (
        ("/world/road", "Transform3D:translation"),
        ("/world/wheel", "Transform3D:translation"),
        ("/world/chassis", "Transform3D:translation"),
        ("/world/road_profile", "LineStrips3D:strips"),
        ("/world/tire_touch", "Points3D:positions"),
    ):
        (t1, v1), (t2, v2) = _column(entities, prefix + entity, component), _column(own, entity, component)
        np.testing.assert_array_equal(t1, t2)
        assert v1 == v2, entity
