"""Road profiles: ISO 8608 spectra, exact derivatives, feature shapes, seeds, sequences, two tracks, config errors."""

from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np
import pytest
from scipy.signal import coherence, welch

from tsfnn.config import ConfigError, dumps_toml, experiment_from_mapping, to_mapping
from tsfnn.road import (
    DEFAULT_TRACK_WIDTH,
    ISO8608_GD0,
    Road,
    iso8608_psd,
    isotropic_coherence,
    make_road,
    road_config_from_mapping,
)


def make(**kw) -> Road:
    return Road(road_config_from_mapping(kw))


def test_iso8608_classes_are_the_standard_geometric_means():
    assert ISO8608_GD0 == pytest.approx(
        {c: v * 1e-6 for c, v in zip("ABCDEFGH", (16, 64, 256, 1024, 4096, 16384, 65536, 262144))}
    )
    assert iso8608_psd(0.1, "C") == pytest.approx(256e-6)
    assert iso8608_psd(0.2, "C") == pytest.approx(64e-6)  # waviness 2: a quarter per octave


@pytest.mark.parametrize(
    "road_class,track,right_track",
    [("A", "left", "coherent"), ("C", "left", "coherent"), ("E", "left", "coherent")]
    + [("C", "right", "coherent"), ("E", "right", "coherent"), ("C", "right", "independent")],
)
def test_iso8608_spatial_psd_matches_the_class(road_class, track, right_track):
    """Each track alone has the class PSD (the right one whatever its relation to the left)."""
    speed, ds = 20.0, 0.05  # m/s, m
    road = make(type="iso8608", road_class=road_class, speed=speed, seed=3, taper=0.0, right_track=right_track)
    period = road.config.n_harmonics / (2.83 - 0.011)  # m, one period of the equal-bin harmonic sum
    s = np.arange(int(2 * period / ds)) * ds
    z, _ = road.sample_track(s / speed, track)
    n, pxx = welch(z, fs=1 / ds, nperseg=4096)  # cycles/m, m^3
    band = (n >= 0.05) & (n <= 2.0)
    ratio = pxx[band] / iso8608_psd(n[band], road_class)
    assert abs(np.mean(ratio) - 1) < 0.25, np.mean(ratio)
    assert abs(np.exp(np.mean(np.log(ratio))) - 1) < 0.25  # on log axes too, as the standard plots it
    # The variance is the integral of Gd over the band.
    n_lo, n_hi = 0.011, 2.83
    var = ISO8608_GD0[road_class] * 0.1**2 * (1 / n_lo - 1 / n_hi)
    assert np.var(z) == pytest.approx(var, rel=0.15)


def test_iso8608_dz_is_the_derivative_of_z():
    dt = 2e-5  # s; the band reaches 2.83 cycles/m x 25 m/s = 71 Hz, so a fine step keeps the difference's error small
    road = make(type="iso8608", road_class="D", speed=25.0, start=0.5, length=200.0, seed=1)
    t = np.arange(int(10.0 / dt)) * dt
    z, dz = road.sample(t)
    fd = (z[2:] - z[:-2]) / (2 * dt)
    assert np.max(np.abs(fd - dz[1:-1])) < 1e-4 * np.max(np.abs(dz))
    # Continuous where the stretch begins (0.5 s) and ends (0.5 s + 200 m / 25 m/s = 8.5 s): the taper.
    assert np.max(np.abs(np.diff(z))) < 2 * dt * np.max(np.abs(dz))
    assert z[t < 0.5].tolist() == [0.0] * int(np.sum(t < 0.5))
    assert np.all(z[t >= 8.5] == 0.0)


def test_iso8608_fast_path_equals_the_direct_sum():
    """The chirp-z evaluation on a uniform grid equals the plain harmonic sum (non-uniform times take that path)."""
    road = make(type="iso8608", road_class="C", seed=7, taper=0.0)
    dt = 0.0005
    t = np.arange(80_000) * dt
    z, dz = road.sample(t)
    pick = np.array([0, 1, 12_345, 32_767, 32_768, 79_999])
    jitter = np.r_[t[pick], 1.0]  # not uniform: the direct path
    zd, dzd = road.sample(jitter)
    assert np.max(np.abs(z[pick] - zd[:-1])) < 1e-9 * np.std(z)
    assert np.max(np.abs(dz[pick] - dzd[:-1])) < 1e-8 * np.std(dz)


def test_iso8608_80_s_at_half_a_millisecond_is_fast_and_small():
    import tracemalloc

    road = make(type="iso8608", road_class="C", n_harmonics=2000)
    t = np.arange(160_000) * 0.0005
    road.sample(t[:1000])  # imports
    tracemalloc.start()
    t0 = time.perf_counter()
    z, dz = road.sample(t)
    wall = time.perf_counter() - t0
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert np.all(np.isfinite(z)) and np.all(np.isfinite(dz))
    assert peak < 64e6, f"{peak / 1e6:.1f} MB"
    assert wall < 2.0, f"{wall:.2f} s"


def test_seed_reproducibility():
    a = make(type="iso8608", seed=5).sample(np.arange(4000) * 0.001)
    b = make(type="iso8608", seed=5).sample(np.arange(4000) * 0.001)
    c = make(type="iso8608", seed=6).sample(np.arange(4000) * 0.001)
    assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])
    assert not np.allclose(a[0], c[0])


@pytest.mark.parametrize("kind,sign", [("bump", 1.0), ("pothole", -1.0)])
def test_bump_and_pothole_shape(kind, sign):
    speed, length, height, start = 20.0, 0.3, 0.03, 1.0
    road = make(type=kind, speed=speed, length=length, height=height, start=start)
    dt = 1e-5
    t = np.arange(int(2.0 / dt)) * dt
    z, dz = road.sample(t)
    dur = length / speed  # s over the feature
    assert z[t < start].max(initial=0) == 0 and z[t > start + dur + dt].max(initial=0) == 0
    peak = z.max() if sign > 0 else -z.min()
    assert peak == pytest.approx(height, rel=1e-6)
    i = np.argmax(sign * z)
    assert t[i] == pytest.approx(start + dur / 2, abs=2 * dt)  # peak in the middle
    # Raised cosine: z and dz continuous (C1), dz the derivative of z.
    assert np.max(np.abs(np.diff(z))) < 1.01 * dt * np.max(np.abs(dz))
    assert np.max(np.abs(np.diff(dz))) < 1e-2 * np.max(np.abs(dz))
    fd = (z[2:] - z[:-2]) / (2 * dt)
    ddz_max = 0.5 * height * (2 * math.pi / length * speed) ** 2  # m/s^2; it jumps at the edges (C1, not C2)
    assert np.max(np.abs(fd - dz[1:-1])) < dt * ddz_max
    tm = np.array([start + dur / 4])
    assert road.sample(tm)[0][0] == pytest.approx(sign * height / 2)
    assert road.sample(tm)[1][0] == pytest.approx(sign * height / 2 * 2 * math.pi / length * speed)


def test_sine_step_and_sequence():
    t = np.arange(0, 3, 0.0001)
    z, dz = make(type="sine", amplitude=0.02, frequency=1.5, start=0.5, end=2.5).sample(t)
    on = (t >= 0.5) & (t < 2.5)
    assert np.allclose(z[on], 0.02 * np.sin(2 * np.pi * 1.5 * (t[on] - 0.5)))
    assert np.all(z[~on] == 0)
    z, dz = make(type="step", height=0.05, start=1.0).sample(t)
    assert np.all(z[t >= 1.0] == 0.05) and np.all(z[t < 1.0] == 0) and np.all(dz == 0)
    # A plateau by distance: 2 m at 10 m/s from 1 s is 1.0 .. 1.2 s.
    z, _ = make(type="step", height=0.05, start=1.0, length=2.0, speed=10.0).sample(t)
    assert np.all(z[(t >= 1.0) & (t < 1.1999)] == 0.05) and np.all(z[t >= 1.2001] == 0)

    seq = make(
        type="sequence",
        speed=20.0,
        segments=[
            {"type": "bump", "height": 0.03, "length": 0.3, "start": 1.0},
            {"type": "pothole", "height": 0.03, "length": 0.5, "position": 30.0},  # 30 m at 20 m/s: 1.5 s
        ],
    )
    z, _ = seq.sample(t)
    assert z.max() == pytest.approx(0.03, rel=1e-3) and z.min() == pytest.approx(-0.03, rel=1e-3)
    assert t[np.argmin(z)] == pytest.approx(1.5 + 0.25 / 20, abs=0.0002)
    assert [e[0] for e in seq.events()] == [1.0, 1.5]


def test_segments_take_the_sequence_speed_and_position_means_distance():
    cfg = road_config_from_mapping(
        {
            "type": "sequence",
            "speed": 10.0,
            "segments": [{"type": "bump", "position": 50.0}, {"type": "bump", "speed": 5.0, "position": 50.0}],
        }
    )
    assert cfg.segments[0].speed == 10.0 and cfg.segments[0].t0 == 5.0
    assert cfg.segments[1].speed == 5.0 and cfg.segments[1].t0 == 10.0
    assert cfg.segments[0].length == 0.3  # the bump's default, written into the config


def test_paper_scenario_road():
    """docs/design.md's reading: at 10 s a 3 cm rock (0.3 m) and at 10.5 s a 3 cm pothole (0.5 m), at 20 m/s."""
    cfg = experiment_from_mapping(
        {
            "controller": {"type": "passive"},
            "road": {
                "type": "sequence",
                "speed": 20.0,
                "segments": [
                    {"type": "bump", "height": 0.03, "length": 0.3, "start": 10.0},
                    {"type": "pothole", "height": 0.03, "length": 0.5, "start": 10.5},
                ],
            },
        }
    )
    road = Road(cfg.road)
    t = np.arange(0, 20, 0.0005)
    z, dz = road.sample(t)
    assert np.all(z[t < 10] == 0) and np.all(z[t > 10.53] == 0)
    assert z.max() == pytest.approx(0.03, rel=1e-3) and z.min() == pytest.approx(-0.03, rel=1e-3)
    assert [label.split()[0] for _, label in road.events()] == ["bump", "pothole"]


def test_resolved_road_round_trips_through_toml():
    import tomllib

    cfg = experiment_from_mapping(
        {
            "controller": {"type": "passive"},
            "road": {
                "type": "sequence",
                "segments": [
                    {"type": "iso8608", "road_class": "B", "length": 100.0},
                    {"type": "bump", "position": 120.0},
                ],
            },
        }
    )
    text = dumps_toml(to_mapping(cfg))
    again = experiment_from_mapping(tomllib.loads(text))
    assert again.road == cfg.road


@pytest.mark.parametrize(
    "mapping,key",
    [
        ({"type": "iso8608", "road_class": "Z"}, "road.road_class"),
        ({"type": "bump", "speed": 0.0}, "road.speed"),
        ({"type": "bump", "length": -1.0}, "road.length"),
        ({"type": "bump", "length": 5e-324}, "road.length"),  # 2 pi / length would be inf: 0 x inf at the edge
        ({"type": "pothole", "height": -0.01}, "road.height"),
        ({"type": "bump", "start": 1.0, "position": 3.0}, "road.position"),
        ({"type": "bump", "end": 3.0}, "road.end"),
        ({"type": "sine", "end": 3.0, "length": 2.0}, "road.end"),
        ({"type": "iso8608", "length": 4.0}, "road.length"),  # shorter than the two 5 m fades
        ({"type": "iso8608", "n_harmonics": 0}, "road.n_harmonics"),
        ({"type": "iso8608", "seed": -1}, "road.seed"),
        ({"type": "sequence"}, "road.segments"),
        ({"type": "sequence", "segments": [{"type": "bump"}], "start": 2.0}, "road.start"),
        ({"type": "bump", "segments": [{"type": "bump"}]}, "road.segments"),
        (
            {"type": "sequence", "segments": [{"type": "bump"}, {"type": "bump", "length": 0.0}]},
            "road.segments.1.length",
        ),
        ({"type": "sequence", "segments": [{"type": "bumpp"}]}, "road.segments.0.type"),
        ({"type": "sequence", "segments": [{"type": "bump", "lenght": 1.0}]}, "road.segments.0.lenght"),
        ({"type": "sequence", "segments": "bump"}, "road.segments"),
        ({"type": "sequence", "segments": [{"type": "iso8608", "road_class": "Q"}]}, "road.segments.0.road_class"),
    ],
)
def test_bad_values_name_the_key(mapping, key):
    with pytest.raises(ConfigError) as err:
        experiment_from_mapping({"road": mapping, "controller": {"type": "passive"}})
    assert err.value.key == key, str(err.value)
    assert str(err.value).startswith(f"{key}: ")


@pytest.mark.parametrize(
    "road, key",
    [
        ({"amplitude": 0.01}, "road.amplitude"),  # no type: a flat road, which would have dropped it
        ({"type": "bump", "seed": 3}, "road.seed"),
        ({"type": "sine", "height": 0.02}, "road.height"),
        ({"type": "sequence", "seed": 1, "segments": [{"type": "bump"}]}, "road.seed"),
        (
            {"type": "sequence", "segments": [{"type": "bump"}, {"type": "pothole", "road_class": "D"}]},
            "road.segments.1.road_class",
        ),
    ],
)
def test_a_key_the_road_type_does_not_use_is_an_error_naming_it(road, key):
    with pytest.raises(ConfigError) as err:
        experiment_from_mapping({"road": road, "controller": {"type": "passive"}})
    assert err.value.key == key and "is not used by a" in str(err.value), str(err.value)
    # the keys a type uses, and a segment's inherited speed, are fine
    experiment_from_mapping(
        {"road": {"type": "sequence", "speed": 15.0, "segments": [{"type": "bump"}, {"type": "flat"}]}}
    )


def test_unknown_key_suggests_the_nearest():
    with pytest.raises(ConfigError, match=r"did you mean 'road_class'"):
        road_config_from_mapping({"type": "iso8608", "roadclass": "C"})


# --------------------------------------------------------------------------------------------- two tracks

#: The roads of tests/data/road_profiles_main.npz: their profiles as the main branch computed them at 8d85122 (before
#: the roads had two tracks), on the grid MAIN_GRID and at the times MAIN_DIRECT_TIMES (the direct sum), at the rows
#: ``<name>_idx`` of the grid.
MAIN_ROADS = {
    "iso_C": {"type": "iso8608"},
    "iso_D": {
        "type": "iso8608",
        "road_class": "D",
        "seed": 7,
        "speed": 25.0,
        "start": 0.5,
        "length": 200.0,
        "n_harmonics": 500,
    },
    "iso_A": {"type": "iso8608", "road_class": "A", "seed": 123456789, "taper": 0.0, "end": 30.0},
    "bump": {"type": "bump", "start": 1.0},
    "pothole": {"type": "pothole", "position": 30.0, "length": 0.5, "height": 0.04},
    "sine": {"type": "sine", "amplitude": 0.02, "frequency": 1.5, "start": 0.5, "end": 2.5},
    "step": {"type": "step", "height": 0.05, "start": 1.0, "length": 2.0, "speed": 10.0},
    "sequence": {
        "type": "sequence",
        "speed": 20.0,
        "segments": [
            {"type": "bump", "height": 0.03, "length": 0.3, "start": 10.0},
            {"type": "pothole", "height": 0.03, "length": 0.5, "start": 10.5},
            {"type": "iso8608", "road_class": "B", "seed": 3, "position": 220.0, "length": 300.0},
            {"type": "bump", "height": 0.02, "length": 0.2, "position": 250.0},
        ],
    },
}
MAIN_GRID = -0.5 + 0.0005 * np.arange(80_000)  # s, uniform (the chirp-z path, three blocks), from a negative time
MAIN_DIRECT_TIMES = np.random.default_rng(0).uniform(-1.0, 40.0, 300)  # s, not uniform (the direct sum)


@pytest.mark.parametrize("name", list(MAIN_ROADS))
def test_the_left_track_is_the_main_branch_profile_to_rounding(name):
    """To a few eps of each profile's peak, not to the last bit: the harmonic sums round by the CPU's SIMD kernels
    (seen: 1.4 eps of the peak on an AMD EPYC with AVX-512 against the machine that wrote the file; the shapes without
    harmonics, bit for bit). A changed profile, seed or phase moves it by orders of magnitude more."""
    main = np.load(Path(__file__).parent / "data" / "road_profiles_main.npz")
    road = make(**MAIN_ROADS[name])
    idx = main[f"{name}_idx"]

    def close(got, want):
        return got.shape == want.shape and np.all(np.abs(got - want) <= 8 * np.finfo(float).eps * np.abs(want).max())

    for sample in (road.sample, lambda t: road.sample_track(t, "left")):
        z, dz = sample(MAIN_GRID)
        assert close(z[idx], main[f"{name}_z"]) and close(dz[idx], main[f"{name}_dz"])
        z, dz = sample(MAIN_DIRECT_TIMES)
        assert close(z, main[f"{name}_z_direct"]) and close(dz, main[f"{name}_dz_direct"])
    assert np.count_nonzero(main[f"{name}_z"]) >= 3  # the picked rows do see the road


def test_isotropic_coherence_is_the_isotropic_integral():
    """gamma = x K1(x) against the cross-spectrum of the isotropic spectrum S ~ kappa^-3 integrated numerically."""
    from scipy.integrate import quad

    for n in (0.01, 0.05, 0.1, 0.3, 0.8):  # cycles/m
        for width in (0.5, 1.51, 3.0):  # m
            cross = quad(lambda m: (n * n + m * m) ** -1.5, 0, np.inf, weight="cos", wvar=2 * np.pi * width)[0]
            auto = quad(lambda m: (n * n + m * m) ** -1.5, 0, np.inf)[0]
            assert isotropic_coherence(n, width) == pytest.approx(cross / auto, rel=1e-6, abs=1e-9), (n, width)
    assert isotropic_coherence(0.0, 1.51) == 1.0
    assert isotropic_coherence(0.1, 1.51) == pytest.approx(0.6237, abs=1e-4)


def _measured_coherence(right_track: str, seeds=(0, 1, 2)) -> tuple[np.ndarray, np.ndarray]:
    """Magnitude-squared coherence of the two tracks (scipy.signal.coherence, Welch, 102 m segments) over one whole
    period of a 28000-harmonic road (9.9 km at 20 m/s), averaged over ``seeds``: (n cycles/m, coherence)."""
    speed, dt, K = 20.0, 0.005, 28_000  # m/s, s, harmonics
    t = np.arange(int(K / (2.83 - 0.011) / speed / dt)) * dt
    out = []
    for seed in seeds:
        road = make(type="iso8608", seed=seed, n_harmonics=K, taper=0.0, right_track=right_track, track_width=1.51)
        f, c = coherence(road.sample_track(t, "left")[0], road.sample_track(t, "right")[0], fs=1 / dt, nperseg=1024)
        out.append(c)
    return f / speed, np.mean(out, axis=0)


def test_measured_coherence_of_the_two_tracks_is_the_isotropic_model():
    """Measured over 4-bin bands (0.039 cycles/m) from 0.015 to 1.5 cycles/m, against gamma(n)^2 within 0.05 (the
    estimate over three seeds scatters by about 0.02 where gamma^2 is 0.5; Welch's bias is about +0.01)."""
    n, c = _measured_coherence("coherent")
    band = np.flatnonzero((n >= 0.015) & (n <= 1.5))
    band = band[: band.size // 4 * 4].reshape(-1, 4)  # (bands, 4)
    model = isotropic_coherence(n, 1.51) ** 2
    err = c[band].mean(axis=1) - model[band].mean(axis=1)
    assert np.max(np.abs(err)) < 0.05, (n[band].mean(axis=1), err)
    assert abs(np.mean(err)) < 0.02
    assert c[band[0, 0]] > 0.9 and c[(n > 0.5) & (n < 1.5)].mean() < 0.03  # it does fall from ~1 to ~0


def test_independent_tracks_have_no_coherence_and_identical_ones_are_the_same():
    n, c = _measured_coherence("independent")
    band = (n >= 0.015) & (n <= 1.5)
    assert np.mean(c[band]) < 0.02 and np.max(c[band]) < 0.1
    road = make(type="iso8608", seed=4, right_track="identical")
    t = np.arange(40_000) * 0.0005
    left, right = road.sample_track(t, "left"), road.sample_track(t, "right")
    assert np.array_equal(left[0], right[0]) and np.array_equal(left[1], right[1])
    _, c = coherence(left[0], right[0], fs=2000.0, nperseg=4096)
    assert np.allclose(c[1:200], 1.0)


def test_the_right_track_is_exact_on_both_paths_and_its_derivative_is_exact():
    dt = 2e-5  # s
    road = make(type="iso8608", road_class="D", speed=25.0, start=0.5, length=100.0, seed=1)
    t = np.arange(int(5.0 / dt)) * dt
    z, dz = road.sample_track(t, "right")
    fd = (z[2:] - z[:-2]) / (2 * dt)
    assert np.max(np.abs(fd - dz[1:-1])) < 1e-4 * np.max(np.abs(dz))
    assert not np.allclose(z, road.sample(t)[0])
    pick = np.array([0, 12_345, 32_767, 32_768, 200_000, t.size - 1])
    zd, dzd = road.sample_track(np.r_[t[pick], 1.0], "right")  # not uniform: the direct sum
    assert np.max(np.abs(z[pick] - zd[:-1])) < 1e-9 * np.std(z)
    assert np.max(np.abs(dz[pick] - dzd[:-1])) < 1e-8 * np.std(dz)


def test_a_rear_wheel_sees_the_front_track_delayed_at_negative_times_too():
    """sample_track(t - lag) on the grid (negative times first) is the front profile ``lag`` later."""
    dt, speed = 0.0005, 20.0
    lag = 2.814 / speed  # s, (a + b) / speed of the default sedan, not a whole number of steps
    road = make(
        type="sequence",
        speed=speed,
        segments=[{"type": "iso8608", "road_class": "C", "seed": 2}, {"type": "bump", "track": "right", "start": 1.0}],
    )
    t = np.arange(10_000) * dt
    for track in ("left", "right"):
        z_rear, dz_rear = road.sample_track(t - lag, track)
        assert np.all(z_rear[t < lag] == 0) and np.any(z_rear[t >= lag] != 0)  # behind the start: no road
        z, dz = road.sample_track(t[t >= lag] - lag, track)  # the same times, from a grid that starts at 0
        assert np.max(np.abs(z_rear[t >= lag] - z)) < 1e-9 * np.max(np.abs(z))
        zd, _ = road.sample_track(np.r_[t[::97] - lag, 5.0], track)  # the direct sum at the same times
        assert np.max(np.abs(z_rear[::97] - zd[:-1])) < 1e-9 * np.max(np.abs(z))


def test_features_lie_under_their_track():
    t = np.arange(0, 2, 1e-4)
    segments = [
        {"type": "bump", "start": 0.5, "track": "left"},
        {"type": "pothole", "start": 1.0, "track": "right"},
        {"type": "step", "start": 1.5, "height": 0.01},
        {"type": "sine", "start": 1.2, "end": 1.4, "track": "right", "amplitude": 0.005},
    ]
    road = make(type="sequence", speed=20.0, segments=segments)
    left, right = road.sample_track(t, "left")[0], road.sample_track(t, "right")[0]
    alone = {i: make(**{**seg, "speed": 20.0, "track": "both"}).sample(t)[0] for i, seg in enumerate(segments)}
    assert np.array_equal(left, alone[0] + alone[2]) and np.array_equal(road.sample(t)[0], left)
    assert np.allclose(right, alone[1] + alone[2] + alone[3], atol=1e-15)
    assert left.max() == pytest.approx(0.03, rel=1e-3) and right.min() == pytest.approx(-0.03, rel=1e-3)
    labels = [label for _, label in road.events()]
    assert labels == [
        "bump 3 cm x 0.3 m (left track)",
        "pothole 3 cm x 0.3 m (right track)",
        "sine 0.5 cm 2 Hz (right track)",
        "end of sine 0.5 cm 2 Hz (right track)",
        "step 1 cm",
    ]
    with pytest.raises(ValueError, match="track must be 'left' or 'right'"):
        road.sample_track(t, "both")


def test_the_track_width_is_the_roads_else_the_vehicles_else_the_default():
    cfg = road_config_from_mapping({"type": "iso8608", "seed": 1})
    assert make_road(cfg).track_width == DEFAULT_TRACK_WIDTH
    assert make_road(cfg, track_width=1.6).track_width == 1.6
    assert make_road(road_config_from_mapping({"type": "iso8608", "track_width": 1.2}), 1.6).track_width == 1.2
    seq = make_road(road_config_from_mapping({"type": "sequence", "segments": [{"type": "iso8608"}]}), 1.7)
    assert seq._segments[0].track_width == 1.7
    t = np.arange(4000) * 0.001
    wide, narrow = make_road(cfg, 3.0).sample_track(t, "right")[0], make_road(cfg, 0.5).sample_track(t, "right")[0]
    left = make_road(cfg).sample(t)[0]
    assert np.std(wide - left) > np.std(narrow - left) > 0  # the wider, the less alike


@pytest.mark.parametrize(
    "mapping,key",
    [
        ({"type": "bump", "track": "middle"}, "road.track"),
        ({"type": "iso8608", "right_track": "mirrored"}, "road.right_track"),
        ({"type": "iso8608", "track_width": 0.0}, "road.track_width"),
        ({"type": "iso8608", "track_width": 50.0}, "road.track_width"),
        ({"type": "sequence", "segments": [{"type": "step", "track": "up"}]}, "road.segments.0.track"),
    ],
)
def test_bad_track_values_name_the_key(mapping, key):
    with pytest.raises(ConfigError) as err:
        experiment_from_mapping({"road": mapping, "controller": {"type": "passive"}})
    assert err.value.key == key, str(err.value)


def test_track_keys_round_trip_and_belong_to_their_types():
    import tomllib

    road = {
        "type": "sequence",
        "segments": [
            {"type": "iso8608", "right_track": "independent", "track_width": 1.4},
            {"type": "bump", "track": "left"},
        ],
    }
    cfg = experiment_from_mapping({"controller": {"type": "passive"}, "road": road})
    again = experiment_from_mapping(tomllib.loads(dumps_toml(to_mapping(cfg))))
    assert again.road == cfg.road and again.road.segments[0].right_track == "independent"
    assert "track" in cfg.road.segments[1].resolved_keys() and "track" not in cfg.road.segments[0].resolved_keys()
    assert "right_track" not in cfg.road.segments[1].resolved_keys()


def test_random_two_track_roads_are_finite_and_keep_the_left_track():
    from hypothesis import given, settings
    from hypothesis import strategies as st

    @settings(max_examples=40, deadline=None)
    @given(
        seed=st.integers(0, 2**63 - 1),
        n_harmonics=st.integers(1, 300),
        right_track=st.sampled_from(["coherent", "independent", "identical"]),
        track_width=st.floats(0.01, 10.0),
        taper=st.floats(0.0, 5.0),
        t=st.lists(st.floats(-100.0, 100.0), min_size=1, max_size=80),
    )
    def check(seed, n_harmonics, right_track, track_width, taper, t):
        mapping = dict(type="iso8608", seed=seed, n_harmonics=n_harmonics, taper=taper)
        road = make(**mapping, right_track=right_track, track_width=track_width)
        left, right = road.sample_track(np.array(t), "left"), road.sample_track(np.array(t), "right")
        assert all(np.all(np.isfinite(a)) for a in (*left, *right))
        plain = make(**mapping).sample(np.array(t))  # the right track's keys change nothing on the left
        assert np.array_equal(left[0], plain[0]) and np.array_equal(left[1], plain[1])
        if right_track == "identical":
            assert np.array_equal(left[0], right[0])

    check()
