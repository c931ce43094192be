"""Metrics: the Wk and We weightings against ISO 2631-1's tables, and every metric against a hand-computable case."""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from scipy.signal import sosfilt, sosfreqz

from tsfnn.config import CORNERS, experiment_from_mapping
from tsfnn.linear_model import A_HAT_SIGNALS, state_matrix
from tsfnn.metrics import (
    ROTATION_FACTORS,
    compute_metrics,
    runs,
    settling_time,
    sos_filter,
    total_variation_rate,
    weighted,
    weighting_response,
    weighting_sos,
    wk_filter,
    wk_sos,
    wk_weighting,
)
from tsfnn.sim import COLUMNS, Trajectory
from tsfnn.trajectory import vehicle_columns
from tsfnn.vehicle_interface import static_tire_loads_N

X0 = [0.02, 0.02, 0.02, 0.02]  # the paper's initial state (m, m/s, m, m/s)

DT = 0.0005  # s


def config(duration: float = 20.0, faults=(), **plant):
    return experiment_from_mapping(
        {
            "sim": {"duration": duration, "dt": DT, "initial_state": X0},
            "plant": plant,
            "controller": {"type": "passive"},
            "faults": [dict(f) for f in faults],
        }
    )


def trajectory(cfg, **cols) -> Trajectory:
    """A trajectory of cfg's duration: given columns, zeros elsewhere, nominal coefficients, static F_z."""
    n = cfg.sim.n_steps
    t = np.arange(n) * cfg.sim.dt
    p = cfg.plant
    base = {c: np.zeros(n) for c in COLUMNS}
    base.update(t=t, K_a=np.full(n, p.K_a), C_a=np.full(n, p.C_a), K_t=np.full(n, p.K_t), C_t=np.full(n, p.C_t))
    base["F_z"] = np.full(n, p.static_tire_load_N)
    for k, v in cols.items():
        base[k] = np.asarray(v(t) if callable(v) else v, dtype=float) * np.ones(n)
    return Trajectory(columns=base)


# --------------------------------------------------------------------------------------------- Wk


ISO_TABLE = {
    0.5: 0.418,
    1.0: 0.482,
    2.0: 0.531,
    4.0: 0.967,
    5.0: 1.039,
    8.0: 1.036,
    10.0: 0.988,
    16.0: 0.768,
    31.5: 0.405,
}


@pytest.mark.parametrize("f,w", ISO_TABLE.items())
def test_wk_magnitude_matches_iso_2631_table(f, w):
    assert abs(wk_weighting(f)) == pytest.approx(w, rel=0.01)


def test_digital_wk_matches_the_analog_one():
    f = np.geomspace(0.1, 40.0, 300)
    _, h = sosfreqz(wk_sos(1 / DT), worN=f, fs=1 / DT)
    assert np.max(np.abs(np.abs(h) / np.abs(wk_weighting(f)) - 1)) < 1e-3


@pytest.mark.parametrize("fs", [20.0, 50.0, 100.0, 150.0, 200.0, 400.0, 2000.0])
def test_digital_wk_matches_the_iso_table_at_any_rate(fs):
    # sim.dt = 0.01 s (100 Hz) used to fail: the bilinear Wk needed fs > 200 Hz.
    table = {f: w for f, w in ISO_TABLE.items() if f <= fs / 8}
    _, h = sosfreqz(wk_sos(fs), worN=list(table), fs=fs)
    assert np.abs(h) == pytest.approx(list(table.values()), rel=0.02)
    assert all(np.all(np.abs(np.roots(row[3:])) < 1) for row in wk_sos(fs))  # every section stable


@pytest.mark.parametrize("fs", [20.0, 100.0, 2000.0])
@pytest.mark.parametrize("n", [1, 2, 4095, 4096, 4097, 30000])
def test_sos_filter_equals_scipy_sosfilt(fs, n):
    x = np.random.default_rng(n).standard_normal(n)
    expected = sosfilt(wk_sos(fs), x)
    assert np.max(np.abs(sos_filter(wk_sos(fs), x) - expected)) <= 1e-10 * np.max(np.abs(expected))


@pytest.mark.parametrize("method", ["bilinear", "fft"])
@pytest.mark.parametrize("f", [0.5, 2.0, 5.0, 16.0, 31.5])
def test_wk_filter_on_a_sine_scales_it_by_wk(method, f):
    fs = 1 / DT
    t = np.arange(int(40.0 * fs)) / fs  # 40 s: a whole number of periods at every f above
    y = wk_filter(np.sin(2 * np.pi * f * t), fs, method=method)
    tail = y[t >= 20.0]  # past the filter's start-up transient
    assert math.sqrt(2) * np.sqrt(np.mean(tail**2)) == pytest.approx(abs(wk_weighting(f)), rel=0.01)


# --------------------------------------------------------------------------------------------- helpers


def test_helpers_on_hand_cases():
    assert runs(np.array([1, -1, -1, 2, -3, 4, -1]) <= 0) == (3, 4)
    assert runs(np.array([-1.0, -1.0]) <= 0) == (1, 2)
    assert runs(np.array([0.0, 0.0, 1.0, 0.0]) <= 0) == (2, 3)  # the contact tire in the air reads 0 exactly
    assert total_variation_rate(np.array([0.0, 1.0, -1.0, -1.0]), 2.0) == 1.5
    t = np.arange(0, 10, 0.001)
    x = np.where(t < 2, 0.0, np.exp(-(t - 2)))
    assert settling_time(t, x, 2.0, 0.1) == pytest.approx(math.log(10), abs=0.0011)
    assert math.isnan(settling_time(t, x, 2.0, 1e-6))  # still outside at the end
    assert settling_time(t, x, 2.0, 2.0) == 0.0
    assert math.isnan(settling_time(t, x, 11.0, 0.1))


# --------------------------------------------------------------------------------------------- metrics


def test_rms_peak_and_weighted_rms_of_a_sine():
    cfg = config(duration=40.0)
    A, f = 2.0, 4.0  # m/s^2, Hz
    traj = trajectory(
        cfg, ddz_s=lambda t: A * np.sin(2 * np.pi * f * t), z_s=lambda t: 0.01 * np.sin(2 * np.pi * f * t)
    )
    m = compute_metrics(traj, cfg)
    assert m["ddzs_rms_mps2"] == pytest.approx(A / math.sqrt(2), rel=1e-6)
    assert m["ddzs_peak_mps2"] == pytest.approx(A, rel=1e-4)
    # From rest over the whole run: the high-pass start-up costs a little; 1% here.
    assert m["ddzs_wk_rms_mps2"] == pytest.approx(abs(wk_weighting(f)) * A / math.sqrt(2), rel=0.01)
    assert m["ddzs_wk_crest_ratio"] == pytest.approx(math.sqrt(2), rel=0.05)
    # VDV of a stationary sine: (int a^4 dt)^(1/4) = a_w (3/8)^(1/4) 2^(1/2)... via the mean of sin^4 = 3/8.
    aw = abs(wk_weighting(f)) * A
    assert m["ddzs_wk_vdv_mps1p75"] == pytest.approx((aw**4 * 3 / 8 * 40.0) ** 0.25, rel=0.01)
    assert m["zs_rms_m"] == pytest.approx(0.01 / math.sqrt(2), rel=1e-6)
    assert m["travel_rms_m"] == pytest.approx(0.01 / math.sqrt(2), rel=1e-6)  # z_u = 0
    assert m["travel_peak_m"] == pytest.approx(0.01, rel=1e-4)
    assert m["ise_zs_m2s"] == pytest.approx(0.01**2 / 2 * 40.0, rel=1e-6)
    assert m["duration_s"] == 40.0


def test_tire_load_ratio_and_lift_off():
    cfg = config(duration=4.0)
    static = cfg.plant.static_tire_load_N
    # F_z = static + 1.5 static sin(2 pi t): negative where sin < -1/1.5, once per second, 4 times.
    traj = trajectory(cfg, F_z=lambda t: static * (1 + 1.5 * np.sin(2 * np.pi * t)))
    m = compute_metrics(traj, cfg)
    assert m["tire_load_dyn_ratio"] == pytest.approx(1.5 / math.sqrt(2), rel=1e-4)
    assert m["fz_neg_count"] == 4
    frac = 1 - 2 * math.asin(1 / 1.5) / (2 * math.pi) - 0.5  # fraction of a period with sin < -2/3
    assert m["fz_neg_time_s"] == pytest.approx(4 * frac, abs=4 * 2 * DT)
    assert m["fz_dev_peak_N"] == pytest.approx(1.5 * static, rel=1e-4)


def test_actuator_metrics():
    cfg = config(duration=2.0)
    u_max = cfg.plant.u_max
    # Command 4000 N for the first half second (saturated at u_max), then 1000 N; travel rate +-0.1 m/s.
    traj = trajectory(
        cfg,
        u_cmd=lambda t: np.where(t < 0.5, 4000.0, 1000.0),
        u=lambda t: np.where(t < 0.5, u_max, 1000.0),
        dz_s=lambda t: np.where(t < 1.0, 0.1, -0.1),
    )
    m = compute_metrics(traj, cfg)
    assert m["u_saturated_ratio"] == pytest.approx(0.25)
    assert m["u_peak_N"] == u_max and m["u_cmd_peak_N"] == 4000.0
    energy = u_max * 0.1 * 0.5 + 1000 * 0.1 * 0.5 + 1000 * 0.1 * 1.0  # J
    assert m["actuator_energy_abs_J"] == pytest.approx(energy)
    assert m["actuator_work_net_J"] == pytest.approx(u_max * 0.1 * 0.5 + 1000 * 0.1 * 0.5 - 1000 * 0.1 * 1.0)
    assert m["u_rms_N"] == pytest.approx(math.sqrt((u_max**2 * 0.5 + 1000**2 * 1.5) / 2))


def test_chattering_of_a_square_wave_and_the_fz_window():
    cfg = config(duration=20.0)
    static = cfg.plant.static_tire_load_N
    # u: +-1000 N square wave at 5 Hz from 10 s: 10 flips of 2000 N per second = 20000 N/s.
    square = lambda t: np.where(t < 10.0, 0.0, np.where(np.floor((t - 10.0) * 10 + 1e-9) % 2 == 0, 1000.0, -1000.0))
    traj = trajectory(cfg, u=square, u_cmd=square, F_z=lambda t: static + np.where((t >= 17) & (t < 19), 50.0, 500.0))
    m = compute_metrics(traj, cfg)
    # Rows in 10 <= t < 20 s: flips at 10.1, 10.2, ..., 19.9 s (99 of 2000 N); the jump onto the first row at
    # 10 s comes from outside the window and is not counted.
    assert m["u_tv_10_20s_Nps"] == pytest.approx(99 * 2000 / 10.0, rel=1e-9)
    assert m["fz_dev_17_19s_peak_N"] == pytest.approx(50.0)
    assert m["fz_dev_17_19s_rms_N"] == pytest.approx(50.0)
    # Other windows are parameters; their names follow.
    m = compute_metrics(traj, cfg, fz_window=(17.5, 18.0), chatter_window=(12.0, 13.0))
    assert m["fz_dev_17p5_18s_peak_N"] == pytest.approx(50.0)
    assert m["u_tv_12_13s_Nps"] == pytest.approx(9 * 2000 / 1.0)  # flips at 12.1 .. 12.9 s


def test_the_experiments_metrics_windows_add_metrics_under_their_names():
    from tsfnn.batch import case_id
    from tsfnn.config import ConfigError

    plain = config(duration=20.0)
    static = plain.plant.static_tire_load_N
    square = lambda t: np.where(t < 10.0, 0.0, np.where(np.floor((t - 10.0) * 10 + 1e-9) % 2 == 0, 1000.0, -1000.0))
    fz = lambda t: static + np.where((t >= 18) & (t < 20), 5.0, 500.0)
    mapping = {
        "sim": {"duration": 20.0, "dt": DT},
        "controller": {"type": "passive"},
        "metrics": {"fz_windows": [[18.0, 20.0]], "chatter_windows": [[12.0, 20.0], [12.0, 13.0]]},
    }
    cfg = experiment_from_mapping(mapping)
    m = compute_metrics(trajectory(cfg, u=square, u_cmd=square, F_z=fz), cfg)
    assert m["fz_dev_18_20s_peak_N"] == pytest.approx(5.0) and m["fz_dev_18_20s_rms_N"] == pytest.approx(5.0)
    assert m["fz_dev_17_19s_peak_N"] == pytest.approx(500.0)  # the paper's window stays
    assert m["u_tv_12_20s_Nps"] == pytest.approx(79 * 2000 / 8.0, rel=1e-9)  # flips at 12.1 .. 19.9 s
    assert m["u_tv_12_13s_Nps"] == pytest.approx(9 * 2000 / 1.0)
    assert m["u_tv_10_20s_Nps"] == pytest.approx(99 * 2000 / 10.0, rel=1e-9)
    # a config without [metrics] keeps its case id: the default section is not part of the resolved config
    from tsfnn.configtools import to_mapping

    assert "metrics" not in to_mapping(plain) and "metrics" in to_mapping(cfg)
    empty = experiment_from_mapping(
        {"sim": {"duration": 20.0, "dt": DT, "initial_state": X0}, "controller": {"type": "passive"}, "metrics": {}}
    )
    assert case_id(empty) == case_id(plain)
    assert case_id(cfg) != case_id(plain)
    bad = {**mapping, "metrics": {"fz_windows": [[19.0, 18.0]]}}
    with pytest.raises(ConfigError, match=r"metrics\.fz_windows\.0: must be \[start, end\] s with 0 <= start < end"):
        experiment_from_mapping(bad)


def test_settling_after_the_last_fault():
    tau, t_f = 0.5, 10.05
    cfg = config(duration=20.0, faults=[{"time": 2.0, "K_a_factor": 2.0}, {"time": t_f, "K_a_factor": 50.0}])
    zs = lambda t: np.where(t < t_f, 0.0, 0.01 * np.exp(-(t - t_f) / tau))
    m = compute_metrics(trajectory(cfg, z_s=zs), cfg)
    assert m["zs_settle_1mm_s"] == pytest.approx(tau * math.log(10), abs=2 * DT)
    assert m["zs_settle_2pct_s"] == pytest.approx(tau * math.log(50), abs=2 * DT)
    m = compute_metrics(trajectory(cfg, z_s=zs), cfg, settle_band_m=0.0005, settle_band_frac=0.05)
    assert m["zs_settle_0p5mm_s"] == pytest.approx(tau * math.log(20), abs=2 * DT)
    assert m["zs_settle_5pct_s"] == pytest.approx(tau * math.log(20), abs=2 * DT)
    # Not settled by the end: left out. No fault: left out.
    m = compute_metrics(trajectory(cfg, z_s=lambda t: np.where(t < t_f, 0.0, 0.01)), cfg)
    assert "zs_settle_1mm_s" not in m
    assert "zs_settle_1mm_s" not in compute_metrics(trajectory(config()), config())


def test_ise_of_the_state():
    cfg = config(duration=2.0)
    m = compute_metrics(trajectory(cfg, z_s=0.02, dz_s=0.1, z_u=-0.01, dz_u=0.3), cfg)
    assert m["ise_zs_m2s"] == pytest.approx(0.02**2 * 2)
    assert m["ise_dzs_m2ps"] == pytest.approx(0.1**2 * 2)
    assert m["ise_e_si"] == pytest.approx((0.02**2 + 0.1**2 + 0.01**2 + 0.3**2) * 2)


def test_identification_error_at_the_end():
    cfg = config(duration=1.0)
    traj = trajectory(cfg)
    assert "ident_err_end_si" not in compute_metrics(traj, cfg)  # no A_hat signals: left out
    p = cfg.plant
    A = state_matrix(p.m_s, p.m_us, p.K_a, p.C_a, p.K_t, p.C_t)
    n = len(traj)
    traj.signals = {name: np.full(n, A.ravel()[i]) for i, name in enumerate(A_HAT_SIGNALS)}
    traj.signals["A_hat_10"] = traj.signals["A_hat_10"] + 3.0  # one entry off by 3 1/s^2
    m = compute_metrics(traj, cfg)
    assert m["ident_err_end_si"] == pytest.approx(3.0)
    assert m["ident_err_end_ratio"] == pytest.approx(3.0 / np.linalg.norm(A))


def test_identification_error_is_the_frobenius_norm_of_the_stacked_matrices():
    """Against the plain (n, 4, 4) computation, on a real T-S FNN run whose springs break halfway."""
    from tsfnn.config import load_experiment
    from tsfnn.linear_model import identification_error
    from tsfnn.sim import simulate

    paper = Path(__file__).resolve().parents[1] / "experiments" / "paper.toml"
    cfg = load_experiment(
        paper, ["sim.duration=0.2", "faults.0.time=0.1", "faults.0.C_a_factor=3.0", "faults.0.C_t_factor=2.0"]
    )
    traj = simulate(cfg)
    n, p, c = len(traj), cfg.plant, traj.columns
    assert len(set(c["K_t"])) == 2 and all(name in traj.signals for name in A_HAT_SIGNALS)

    def plain(signals):
        A_hat = np.column_stack([signals[s] for s in A_HAT_SIGNALS]).reshape(n, 4, 4)
        A = np.stack(
            [state_matrix(p.m_s, p.m_us, c["K_a"][k], c["C_a"][k], c["K_t"][k], c["C_t"][k]) for k in range(n)]
        )
        return np.linalg.norm(A_hat - A, axis=(1, 2)), A

    want, A = plain(traj.signals)
    np.testing.assert_allclose(identification_error(traj, p), want, rtol=1e-12, atol=0)
    # Every entry counts, with its own reference value: A_hat = A except one entry off by 3 gives exactly 3.
    for k, name in enumerate(A_HAT_SIGNALS):
        traj.signals = {s: A[:, j // 4, j % 4] + (3.0 if j == k else 0.0) for j, s in enumerate(A_HAT_SIGNALS)}
        np.testing.assert_allclose(identification_error(traj, p), 3.0, rtol=1e-9, err_msg=name)


def test_short_run_leaves_out_windows_and_stays_json():
    cfg = config(duration=2.0, faults=[{"time": 5.0, "K_t_factor": 50.0}])
    m = compute_metrics(trajectory(cfg, z_s=lambda t: 0.01 * np.sin(t)), cfg)
    assert not any(k.startswith(("fz_dev_17", "u_tv_", "zs_settle")) for k in m)
    json.dumps(m, allow_nan=False)
    # An empty trajectory (diverged at once) keeps only what is defined.
    empty = Trajectory(columns={c: np.zeros(0) for c in COLUMNS})
    m = compute_metrics(empty, cfg)
    json.dumps(m, allow_nan=False)
    assert m == {"duration_s": 0.0}


def test_metrics_of_a_real_run():
    """A 2 s passive run over a 3 cm bump: every metric finite, the JSON valid, and the numbers consistent."""
    from tsfnn.sim import simulate

    cfg = experiment_from_mapping(
        {
            "sim": {"duration": 2.0, "initial_state": X0},
            "controller": {"type": "passive"},
            "road": {"type": "bump", "height": 0.03, "length": 0.3, "start": 0.5, "speed": 20.0},
            "faults": [{"time": 1.0, "K_t_factor": 2.0}],
        }
    )
    traj = simulate(cfg)
    m = compute_metrics(traj, cfg)
    text = json.dumps(m, allow_nan=False)
    assert json.loads(text) == m
    c = traj.columns
    assert m["ddzs_rms_mps2"] == pytest.approx(float(np.sqrt(np.mean(c["ddz_s"] ** 2))))
    assert 0 < m["ddzs_wk_rms_mps2"] < 2 * m["ddzs_rms_mps2"]
    assert m["u_peak_N"] == 0.0 and m["actuator_energy_abs_J"] == 0.0 and m["u_saturated_ratio"] == 0.0
    assert m["tire_load_dyn_ratio"] > 0 and m["fz_neg_time_s"] >= 0
    assert m["travel_peak_m"] > 0 and m["ise_e_si"] > 0
    for k in ("fz_dev_17_19s_peak_N", "u_tv_10_20s_Nps"):
        assert k not in m  # the paper's windows lie beyond a 2 s run


# ------------------------------------------------------------------------------------ the quarter car, as on main


def main_cases():
    """Quarter-car trajectories by hand, (name, config, trajectory): tests/data/metrics_main.json holds their
    metrics as the main branch computed them at 8d85122 (before the vehicle metrics)."""
    cfg = experiment_from_mapping(
        {
            "sim": {"duration": 20.0, "dt": 0.0005, "initial_state": X0},
            "controller": {"type": "passive"},
            "faults": [{"time": 10.05, "K_a_factor": 50.0, "K_t_factor": 50.0}],
        }
    )
    n = cfg.sim.n_steps
    t = np.arange(n) * cfg.sim.dt
    p = cfg.plant
    rng = np.random.default_rng(11)
    cols = {c: np.zeros(n) for c in COLUMNS}
    cols.update(t=t, K_a=np.full(n, p.K_a), C_a=np.full(n, p.C_a), K_t=np.full(n, p.K_t), C_t=np.full(n, p.C_t))
    decay = np.where(t < 10.05, 0.0, np.exp(-(t - 10.05) / 0.4))
    cols["z_s"] = 0.01 * np.sin(2 * np.pi * 1.3 * t) * np.exp(-t / 5) + 0.02 * decay
    cols["dz_s"] = np.gradient(cols["z_s"], t)
    cols["z_u"] = 0.003 * np.sin(2 * np.pi * 9.0 * t) + 1e-4 * rng.standard_normal(n)
    cols["dz_u"] = np.gradient(cols["z_u"], t)
    cols["ddz_s"] = np.gradient(cols["dz_s"], t) + 0.5 * rng.standard_normal(n)
    cols["u_cmd"] = 4000 * np.sin(2 * np.pi * 0.7 * t)
    cols["u"] = np.clip(cols["u_cmd"], -p.u_max, p.u_max)
    cols["F_z"] = p.static_tire_load_N * (1 + 1.2 * np.sin(2 * np.pi * 2.1 * t) * np.exp(-t / 8))
    cols["K_a"][t >= 10.05] *= 50
    cols["K_t"][t >= 10.05] *= 50
    return [("quarter_car", cfg, Trajectory(columns=cols))]


def test_quarter_car_metrics_are_the_main_branch_to_rounding():
    """Every name, every value to a few ulp. Not to the last bit: numpy and scipy pick their SIMD kernels by the CPU,
    whose sums round differently (seen: the Wk metrics 1 ulp apart on an AMD EPYC with AVX-512 against the machine
    that wrote the file); a change of any metric's definition moves it by orders of magnitude more."""
    main = json.loads((Path(__file__).parent / "data" / "metrics_main.json").read_text())
    for name, cfg, traj in main_cases():
        metrics = compute_metrics(traj, cfg)
        assert sorted(metrics) == sorted(main[name])
        assert metrics == pytest.approx(main[name], rel=4 * np.finfo(float).eps, abs=0.0)


# --------------------------------------------------------------------------------------------- We

#: ISO 2631-1:1997 Table 4, We (the rotational weighting), factors at the nominal one-third-octave frequencies.
WE_TABLE = {
    0.1: 0.0625, 0.125: 0.0975, 0.16: 0.159, 0.2: 0.245, 0.25: 0.368, 0.315: 0.536, 0.4: 0.723, 0.5: 0.862,
    0.63: 0.939, 0.8: 0.941, 1.0: 0.880, 1.25: 0.772, 1.6: 0.632, 2.0: 0.512, 2.5: 0.409, 3.15: 0.323, 4.0: 0.253,
    5.0: 0.202, 6.3: 0.160, 8.0: 0.125, 10.0: 0.100, 12.5: 0.0801, 16.0: 0.0625, 20.0: 0.0500, 25.0: 0.0399,
    31.5: 0.0316, 40.0: 0.0247, 50.0: 0.0194, 63.0: 0.0148, 80.0: 0.0105,
}  # fmt: skip


@pytest.mark.parametrize("f,w", WE_TABLE.items())
def test_we_magnitude_matches_iso_2631_table(f, w):
    assert abs(weighting_response(f, "We")) == pytest.approx(w, rel=0.01)


def test_the_named_weighting_is_wk_by_default():
    f = np.geomspace(0.1, 80.0, 50)
    assert np.array_equal(weighting_response(f), wk_weighting(f))
    assert np.array_equal(weighting_sos(2000.0), wk_sos(2000.0)) and wk_sos(2000.0).shape == (4, 6)
    assert weighting_sos(2000.0, "We").shape == (3, 6)  # no upward step


def test_digital_we_matches_the_analog_one():
    f = np.geomspace(0.1, 40.0, 300)
    _, h = sosfreqz(weighting_sos(1 / DT, "We"), worN=f, fs=1 / DT)
    assert np.max(np.abs(np.abs(h) / np.abs(weighting_response(f, "We")) - 1)) < 1e-3


@pytest.mark.parametrize("fs", [20.0, 50.0, 100.0, 200.0, 400.0, 2000.0])
def test_digital_we_matches_the_iso_table_at_any_rate(fs):
    """Within 2% up to fs/16 and 6% up to fs/8: above its 1 Hz corner We falls as 1/f, where the bilinear map's
    frequency warping (5.5% at fs/8) shows in full; at the simulation's 2 kHz that is 0.5% up to 80 Hz."""
    sos = weighting_sos(fs, "We")
    for top, tolerance in ((fs / 16, 0.02), (fs / 8, 0.06)):
        table = {f: w for f, w in WE_TABLE.items() if f <= top}
        _, h = sosfreqz(sos, worN=list(table), fs=fs)
        assert np.abs(h) == pytest.approx(list(table.values()), rel=tolerance)
    assert all(np.all(np.abs(np.roots(row[3:])) < 1) for row in sos)


@pytest.mark.parametrize("method", ["bilinear", "fft"])
@pytest.mark.parametrize("f", [0.5, 1.0, 4.0, 16.0])
def test_we_filter_on_a_sine_scales_it_by_we(method, f):
    fs = 1 / DT
    t = np.arange(int(40.0 * fs)) / fs
    y = weighted(np.sin(2 * np.pi * f * t), fs, "We", method=method)
    tail = y[t >= 20.0]
    assert math.sqrt(2) * np.sqrt(np.mean(tail**2)) == pytest.approx(abs(weighting_response(f, "We")), rel=0.01)


# --------------------------------------------------------------------------------------------- vehicles


def vehicle_config(kind: str, duration: float = 40.0):
    """The ExperimentConfig of a passive half or full car (the default sedan) of ``duration`` s at DT."""
    n_state = 14 if kind == "full_car" else 8
    return experiment_from_mapping(
        {
            "vehicle": {"type": kind},
            "sim": {"duration": duration, "dt": DT, "initial_state": [0.0] * n_state},
            "controller": {"type": "passive"},
        }
    )


def vehicle_trajectory(cfg, **cols) -> Trajectory:
    """The columns of cfg's vehicle (tsfnn.trajectory.vehicle_columns): given ones, zeros elsewhere, static tire
    loads."""
    kind = cfg.vehicle.type
    n = cfg.sim.n_steps
    t = np.arange(n) * DT
    base = {c: np.zeros(n) for c in vehicle_columns(kind)[0]}
    base["t"] = t
    for k, load in static_tire_loads_N(cfg.vehicle, kind).items():
        base[f"F_z_{k}"] = np.full(n, load)
    for k, v in cols.items():
        assert k in base, k
        base[k] = np.asarray(v(t) if callable(v) else v, dtype=float) * np.ones(n)
    return Trajectory(columns=base)


def test_static_tire_loads_carry_the_car():
    s = vehicle_config("full_car", 1.0).vehicle
    full = static_tire_loads_N(s, "full_car")
    assert sum(full.values()) == pytest.approx((s.m_s + 2 * s.m_us_front + 2 * s.m_us_rear) * s.g)
    assert full["fl"] == full["fr"] and full["rl"] == full["rr"]
    # No moment about the CG: front sprung share x a = rear sprung share x b.
    front_sprung, rear_sprung = full["fl"] - s.m_us_front * s.g, full["rl"] - s.m_us_rear * s.g
    assert front_sprung * s.a == pytest.approx(rear_sprung * s.b)
    half = static_tire_loads_N(s, "half_car")
    assert half == {"f": full["fl"], "r": full["rl"]}  # the left half of the car


def test_full_car_comfort_metrics_of_sines():
    """Heave, pitch and roll accelerations at 4, 1 and 2 Hz: the weighted RMS at the CG and the seat, the We-weighted
    pitch and roll, and the seat's vibration total value in closed form (orthogonal sines over whole periods)."""
    cfg = vehicle_config("full_car")
    A, B, C = 1.5, 2.0, 3.0  # m/s^2, rad/s^2, rad/s^2
    fz, fp, fr = 4.0, 1.0, 2.0  # Hz
    traj = vehicle_trajectory(
        cfg,
        ddz=lambda t: A * np.sin(2 * np.pi * fz * t),
        ddtheta=lambda t: B * np.sin(2 * np.pi * fp * t),
        ddphi=lambda t: C * np.sin(2 * np.pi * fr * t),
    )
    m = compute_metrics(traj, cfg)
    json.dumps(m, allow_nan=False)
    x, y = cfg.vehicle.seat_x, cfg.vehicle.seat_y
    wk, we = (lambda f: abs(wk_weighting(f))), (lambda f: abs(weighting_response(f, "We")))
    assert m["ddz_rms_mps2"] == pytest.approx(A / math.sqrt(2), rel=1e-6)
    assert m["ddz_wk_rms_mps2"] == pytest.approx(wk(fz) * A / math.sqrt(2), rel=0.01)
    seat = math.sqrt((wk(fz) * A) ** 2 + (wk(fp) * x * B) ** 2 + (wk(fr) * y * C) ** 2) / math.sqrt(2)
    assert m["seat_ddz_wk_rms_mps2"] == pytest.approx(seat, rel=0.01)
    assert m["seat_ddz_rms_mps2"] == pytest.approx(math.sqrt(A**2 + (x * B) ** 2 + (y * C) ** 2) / math.sqrt(2))
    assert m["ddtheta_rms_radps2"] == pytest.approx(B / math.sqrt(2), rel=1e-6)
    assert m["ddtheta_peak_radps2"] == pytest.approx(B, rel=1e-4)
    assert m["ddtheta_we_rms_radps2"] == pytest.approx(we(fp) * B / math.sqrt(2), rel=0.01)
    assert m["ddphi_we_rms_radps2"] == pytest.approx(we(fr) * C / math.sqrt(2), rel=0.01)
    assert m["ddtheta_we_vdv_radps1p75"] == pytest.approx(((we(fp) * B) ** 4 * 3 / 8 * 40.0) ** 0.25, rel=0.01)
    total = math.sqrt(seat**2 + (0.40 * we(fp) * B / math.sqrt(2)) ** 2 + (0.63 * we(fr) * C / math.sqrt(2)) ** 2)
    assert ROTATION_FACTORS == {"roll": 0.63, "pitch": 0.40}
    assert m["seat_av_mps2"] == pytest.approx(total, rel=0.01)
    assert m["duration_s"] == 40.0


def test_per_corner_travel_tire_load_and_lift_off():
    cfg = vehicle_config("full_car", duration=4.0)
    static = static_tire_loads_N(cfg.vehicle, "full_car")
    D, E = 0.02, 800.0  # m, N
    traj = vehicle_trajectory(
        cfg,
        z_s_fl=lambda t: D * np.sin(2 * np.pi * 3 * t),
        z_u_fr=lambda t: D * np.sin(2 * np.pi * 3 * t),  # the wheel moves: travel -D sin
        F_z_rl=lambda t: static["rl"] + E * np.sin(2 * np.pi * 2 * t),
        F_z_rr=lambda t: static["rr"] * (1 + 1.5 * np.sin(2 * np.pi * t)),
        u_fl=1000.0,
    )
    m = compute_metrics(traj, cfg)
    for k in ("fl", "fr"):
        assert m[f"travel_rms_m_{k}"] == pytest.approx(D / math.sqrt(2), rel=1e-6)
        assert m[f"travel_peak_m_{k}"] == pytest.approx(D, rel=1e-4)
    assert m["travel_peak_m_rl"] == 0.0 and m["fz_dev_peak_N_fl"] == 0.0
    assert m["fz_dev_rms_N_rl"] == pytest.approx(E / math.sqrt(2), rel=1e-6)
    assert m["fz_dev_peak_N_rl"] == pytest.approx(E, rel=1e-4)
    assert m["liftoff_count_rr"] == 4 and m["liftoff_count_rl"] == 0 and m["liftoff_time_s_fl"] == 0.0
    frac = 1 - 2 * math.asin(1 / 1.5) / (2 * math.pi) - 0.5  # of a period with F_z <= 0
    assert m["liftoff_time_s_rr"] == pytest.approx(4 * frac, abs=4 * 2 * DT)
    assert m["u_peak_N_fl"] == 1000.0 and m["u_rms_N_fl"] == 1000.0 and m["u_rms_N_rr"] == 0.0
    # F_z = 0 exactly is lift-off too (the contract: F_z_c > 0 in contact).
    assert runs(np.array([1.0, 0.0, 0.0, 2.0, -1.0]) <= 0) == (2, 3)


def test_half_car_has_no_roll_and_the_seat_sees_pitch_only():
    cfg = vehicle_config("half_car")
    B = 2.0
    traj = vehicle_trajectory(cfg, ddtheta=lambda t: B * np.sin(2 * np.pi * 1.0 * t))
    m = compute_metrics(traj, cfg)
    assert not any("ddphi" in k for k in m) and not any(k.endswith(("_fl", "_rr")) for k in m)
    assert {f"travel_rms_m_{k}" for k in ("f", "r")} <= set(m)
    seat = abs(wk_weighting(1.0)) * cfg.vehicle.seat_x * B / math.sqrt(2)
    assert m["seat_ddz_wk_rms_mps2"] == pytest.approx(seat, rel=0.01)
    pitch = abs(weighting_response(1.0, "We")) * B / math.sqrt(2)
    assert m["seat_av_mps2"] == pytest.approx(math.hypot(seat, 0.40 * pitch), rel=0.01)
    assert m["ddz_wk_rms_mps2"] == 0.0 and "ddz_wk_crest_ratio" not in m  # undefined for a zero signal: left out


def test_the_vehicle_is_read_from_the_columns_when_the_config_has_none():
    cfg = vehicle_config("full_car", duration=1.0)
    traj = vehicle_trajectory(cfg, z_s_rr=0.01)
    from_columns = SimpleNamespace(sim=cfg.sim, vehicle=dataclasses.replace(cfg.vehicle, type=""))
    assert compute_metrics(traj, from_columns) == compute_metrics(traj, cfg)
    empty = Trajectory(columns={name: np.zeros(0) for name in traj.columns})
    assert compute_metrics(empty, cfg) == {"duration_s": 0.0}


def test_the_seat_point_moves_z_minus_x_theta_plus_y_phi():
    """In phase at one frequency: pitch and roll that cancel the heave at the seat leave it still; reversed, they
    double it (the signs of the contract's frames)."""
    cfg = vehicle_config("full_car", duration=10.0)
    x, y, A = cfg.vehicle.seat_x, cfg.vehicle.seat_y, 1.0
    wave = lambda t: np.sin(2 * np.pi * 4.0 * t)  # noqa: E731
    for sign, seat in ((1.0, 0.0), (-1.0, 2 * A / math.sqrt(2))):
        traj = vehicle_trajectory(
            cfg,
            ddz=lambda t: A * wave(t),
            ddtheta=lambda t: sign * A / (2 * x) * wave(t),
            ddphi=lambda t: -sign * A / (2 * y) * wave(t),
        )
        m = compute_metrics(traj, cfg)
        assert m["seat_ddz_rms_mps2"] == pytest.approx(seat, abs=1e-12)


# --------------------------------------------------------------------------------------------- vehicles, simulated


def _car_run(kind: str, road: dict, duration: float = 1.5):
    from tsfnn.sim import simulate

    n_state = 14 if kind == "full_car" else 8
    cfg = experiment_from_mapping(
        {
            "vehicle": {"type": kind},
            "sim": {"duration": duration, "initial_state": [0.0] * n_state},
            "controller": {"type": "passive"},
            "road": road,
        }
    )
    return cfg, simulate(cfg)


def test_metrics_of_a_simulated_full_car_read_its_columns():
    """A passive full car over a 3 cm bump under the left track at 0.3 s: the metrics are those of its columns, the
    tires start at their static loads, the rear corners follow (a + b) / speed later, and the car rolls."""
    bump = {"type": "bump", "height": 0.03, "length": 0.3, "start": 0.3, "speed": 20.0, "track": "left"}
    cfg, traj = _car_run("full_car", bump)
    m = compute_metrics(traj, cfg)
    json.dumps(m, allow_nan=False)
    c, v = traj.columns, cfg.vehicle
    seat = c["ddz"] - v.seat_x * c["ddtheta"] + v.seat_y * c["ddphi"]
    assert m["seat_ddz_rms_mps2"] == pytest.approx(float(np.sqrt(np.mean(seat**2))), rel=1e-12)
    assert m["travel_peak_m_rl"] == pytest.approx(float(np.max(np.abs(c["z_s_rl"] - c["z_u_rl"]))), rel=1e-12)
    static = static_tire_loads_N(v, "full_car")
    for k in ("fl", "fr", "rl", "rr"):
        assert c[f"F_z_{k}"][0] == pytest.approx(static[k], rel=1e-9)  # at rest on a flat road: the static share
    lag = (v.a + v.b) / v.speed  # s
    first = {k: c["t"][np.flatnonzero(c[f"z_r_{k}"] != 0)[0]] for k in ("fl", "rl")}
    assert first["rl"] - first["fl"] == pytest.approx(lag, abs=cfg.sim.dt)
    assert np.all(c["z_r_fr"] == 0) and np.all(c["z_r_rr"] == 0)  # the bump is under the left track only
    assert m["ddphi_we_rms_radps2"] > 0.01 and m["travel_peak_m_fl"] > 2 * m["travel_peak_m_fr"]


def test_a_symmetric_road_does_not_roll_the_full_car():
    """The same ISO road under both tracks (right_track identical): no roll, left and right corners alike; the half
    car on that road has the full car's pitch-plane metrics (the left half of the same car)."""
    road = {"type": "iso8608", "road_class": "C", "seed": 5, "right_track": "identical", "taper": 2.0}
    cfg, traj = _car_run("full_car", road)
    m = compute_metrics(traj, cfg)
    assert m["ddphi_rms_radps2"] < 1e-6 * m["ddtheta_rms_radps2"]
    for left, right in (("fl", "fr"), ("rl", "rr")):
        assert m[f"travel_rms_m_{right}"] == pytest.approx(m[f"travel_rms_m_{left}"], rel=1e-6)
    half_cfg, half = _car_run("half_car", road)
    h = compute_metrics(half, half_cfg)
    for name in ("ddz_wk_rms_mps2", "ddtheta_we_rms_radps2"):
        assert h[name] == pytest.approx(m[name], rel=1e-4), name
    assert h["travel_rms_m_f"] == pytest.approx(m["travel_rms_m_fl"], rel=1e-4)


# --------------------------------------------------------------------------------------------- after a fault


def _faulted_car_run(kind: str, faults: list[dict], duration: float = 2.0):
    """A passive car from a 2 cm heave, a 3 cm bump under the left track at 0.5 s, the given faults."""
    from tsfnn.sim import simulate

    n_state = 14 if kind == "full_car" else 8
    cfg = experiment_from_mapping(
        {
            "vehicle": {"type": kind},
            "sim": {"duration": duration, "initial_state": [0.02] + [0.0] * (n_state - 1)},
            "controller": {"type": "passive"},
            "road": {"type": "bump", "height": 0.03, "length": 0.3, "start": 0.5, "speed": 20.0, "track": "left"},
            "faults": faults,
        }
    )
    return cfg, simulate(cfg)


@pytest.mark.parametrize(("kind", "corner"), [("full_car", "fl"), ("half_car", "f")])
def test_per_corner_metrics_after_the_first_fault(kind, corner):
    """The 2 cm heave at rest sets every corner's whole-run travel peak, before the bump (0.5 s) and the faulted
    corner's springs x50 at 1 s: that corner's travel after the fault is a fraction of its whole-run peak, and its
    tire load swings more after the fault than over the whole run (a healthy corner's settles). The windowed
    metrics are those of the rows from the first fault's time on (a second fault does not move the window), every
    corner."""
    fault = {"time": 1.0, "K_a_factor": 50.0, "K_t_factor": 50.0, "corner": corner}
    cfg, traj = _faulted_car_run(kind, [fault, {**fault, "time": 1.5, "K_a_factor": 2.0, "K_t_factor": 1.0}])
    m = compute_metrics(traj, cfg)
    json.dumps(m, allow_nan=False)
    c = traj.columns
    k_f = int(round(1.0 / cfg.sim.dt))  # the first fault's row, t = 1 s exactly (the window opens at the first fault)
    assert c["t"][k_f] == pytest.approx(1.0, abs=1e-12) and c["t"][k_f - 1] < 1.0
    static = static_tire_loads_N(cfg.vehicle, kind)
    for k in CORNERS[kind]:
        travel = (c[f"z_s_{k}"] - c[f"z_u_{k}"])[k_f:]
        dev = c[f"F_z_{k}"][k_f:] - static[k]
        assert m[f"travel_after_fault_peak_m_{k}"] == float(np.max(np.abs(travel)))
        assert m[f"travel_after_fault_rms_m_{k}"] == pytest.approx(float(np.sqrt(np.mean(travel**2))), rel=1e-12)
        assert m[f"fz_dev_after_fault_peak_N_{k}"] == float(np.max(np.abs(dev)))
        assert m[f"fz_dev_after_fault_rms_N_{k}"] == pytest.approx(float(np.sqrt(np.mean(dev**2))), rel=1e-12)
    healthy = "fr" if kind == "full_car" else "r"
    after, whole = m[f"travel_after_fault_peak_m_{corner}"], m[f"travel_peak_m_{corner}"]
    assert after < 0.5 * whole  # the whole-run peak is the start's, before the fault
    assert whole == pytest.approx(m[f"travel_peak_m_{healthy}"], rel=0.3)  # the same heave at every corner
    assert m[f"fz_dev_after_fault_rms_N_{corner}"] > 1.2 * m[f"fz_dev_rms_N_{corner}"]
    assert m[f"fz_dev_after_fault_rms_N_{healthy}"] < 0.5 * m[f"fz_dev_rms_N_{healthy}"]
    assert m[f"fz_dev_after_fault_peak_N_{corner}"] > 10 * m[f"fz_dev_after_fault_peak_N_{healthy}"]


def test_after_fault_metrics_are_left_out_without_a_fault_within_the_run():
    cfg, traj = _faulted_car_run("half_car", [], duration=0.6)
    healthy = compute_metrics(traj, cfg)
    cfg, traj = _faulted_car_run("half_car", [{"time": 5.0, "K_a_factor": 50.0}], duration=0.6)
    late = compute_metrics(traj, cfg)
    assert "travel_peak_m_f" in healthy and not any("after_fault" in k for k in healthy)
    assert late == healthy  # a fault after the end changes nothing, and names nothing
