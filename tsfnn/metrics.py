"""Named metrics of a run, each with its unit in its name, and the ISO 2631-1 Wk and We frequency weightings.

:func:`compute_metrics` returns a flat ``{name: float}`` for ``metrics.json``. A metric that is undefined for a
run is **left out**, never NaN (NaN is not JSON): a time window the run does not cover completely, a settling time
with no fault or one that does not settle within the run, the identification error of a controller without the
``A_hat_ij`` signals, any metric of an empty trajectory. So ``json.dumps(compute_metrics(...))`` is always valid
JSON, and a missing key means "does not apply to this run".

Signals: x = [z_s, dz_s, z_u, dz_u] (deviation from static equilibrium), travel = z_s - z_u (m, positive when
the suspension extends), F_z of eq. (2), u the applied (saturated) force, u_cmd the command. Sums over rows are
left Riemann sums with the physics step dt (u is held over each step, so this is exact for the applied force).

Units in the names: ``_m`` m, ``_mps`` m/s, ``_mps2`` m/s^2, ``_mps1p75`` m/s^1.75, ``_radps2`` rad/s^2,
``_radps1p75`` rad/s^1.75, ``_N`` N, ``_Nps`` N/s, ``_J`` J, ``_s`` s, ``_m2s`` m^2 s, ``_m2ps`` m^2/s, ``_ratio``
dimensionless, ``_count`` a count, ``_si`` a sum or norm of SI numbers of mixed units (said where used). A
vehicle's per-corner metric ends in the corner after its unit: ``travel_peak_m_fl``.

Metrics (whole run unless a window is named; windows and bands are parameters of :func:`compute_metrics`):

==============================  =================================================================================
name                            definition
==============================  =================================================================================
zs_rms_m, zs_peak_m             RMS and max |z_s|, body displacement
zu_rms_m, zu_peak_m             RMS and max |z_u|, wheel displacement
ddzs_rms_mps2, ddzs_peak_mps2   RMS and max |ddz_s|, unweighted body acceleration
ddzs_wk_rms_mps2                RMS of Wk-weighted ddz_s (ISO 2631-1 a_w), causal filter from rest at t = 0
ddzs_wk_peak_mps2               max |a_w|
ddzs_wk_crest_ratio             max |a_w| / RMS a_w (ISO 2631-1: above 9, the RMS underrates shocks)
ddzs_wk_vdv_mps1p75             vibration dose value (sum a_w^4 dt)^(1/4), m/s^1.75
travel_rms_m, travel_peak_m     RMS and max |z_s - z_u|, suspension travel from static
fz_dev_rms_N, fz_dev_peak_N     RMS and max |F_z - (m_s + m_us) g|
tire_load_dyn_ratio             std(F_z) / ((m_s + m_us) g), the dynamic tire load ratio
fz_neg_count                    number of separate intervals with F_z <= 0 (off the road: the tendon tire's F_z < 0
                                would pull it, the contact tire's is 0 in the air)
fz_neg_time_s                   total time with F_z <= 0 (rows x dt)
u_peak_N, u_cmd_peak_N          max |u| applied, max |u_cmd| commanded
u_rms_N                         RMS of u
u_saturated_ratio               fraction of rows with |u_cmd| > u_max
actuator_energy_abs_J           sum |u (dz_s - dz_u)| dt: energy the actuator supplies or absorbs (no regeneration)
actuator_work_net_J             sum u (dz_s - dz_u) dt: net work on the masses (negative: the actuator dissipates)
ise_zs_m2s, ise_zu_m2s          sum z^2 dt of z_s and z_u, m^2 s
ise_dzs_m2ps, ise_dzu_m2ps      sum v^2 dt of dz_s and dz_u, m^2/s
ise_e_si                        sum ||e||^2 dt, e = x - r with r = 0 (the paper's): the four ISEs added as numbers
zs_settle_1mm_s                 time from the last fault until |z_s| <= 1 mm for good (band: ``settle_band_m``)
zs_settle_2pct_s                the same with the band 2% of max |z_s| after the last fault (``settle_band_frac``)
fz_dev_17_19s_peak_N, _rms_N    max and RMS |F_z - static| over 17 <= t < 19 s (``fz_window``)
u_tv_10_20s_Nps                 chattering: sum |u_{k+1} - u_k| over 10 <= t < 20 s, divided by 10 s
                                (``chatter_window``)
fz_dev_<a>_<b>s_peak_N, _rms_N  the same over each window [a, b] s of the experiment's ``[metrics] fz_windows``
u_tv_<a>_<b>s_Nps               the same over each window of ``[metrics] chatter_windows`` (e.g. 12-20 s: after
                                the pothole's transient)
ident_err_end_si                ||sum_i w_i A_i - A||_F at the last row, A of eq. (4) with the current
                                coefficients (entries in 1/s and 1/s^2 added as numbers)
ident_err_end_ratio             the same divided by ||A||_F
duration_s                      rows x dt
==============================  =================================================================================

Vehicles (``[vehicle] type`` half_car or full_car, or their columns; :func:`vehicle_metrics`). From the vehicles'
columns: the chassis' ddz (m/s^2, the centre of gravity's, gravity removed), ddtheta, ddphi
(rad/s^2), and per corner c (fl, fr, rl, rr; the half car's f, r) z_s_c, z_u_c, F_z_c, u_c. The seat is the point
(seat_x, seat_y) of ``[vehicle]`` (m, forward and left of the CG), whose vertical acceleration is
ddz - seat_x ddtheta + seat_y ddphi (small angles). The half car has no roll: its ``ddphi_*`` are left out.

==================================  =============================================================================
name                                definition
==================================  =============================================================================
ddz_rms_mps2, ddz_peak_mps2         unweighted heave acceleration at the CG
ddz_wk_{rms,peak}_mps2,             Wk-weighted ddz: RMS, max, crest factor, VDV (as the quarter car's ddzs_wk_*)
ddz_wk_crest_ratio,
ddz_wk_vdv_mps1p75
seat_ddz_rms_mps2, _peak_mps2       unweighted vertical acceleration at the seat
seat_ddz_wk_{rms,peak}_mps2, ...    Wk-weighted at the seat: RMS, max, crest factor, VDV
ddtheta_rms_radps2, _peak_radps2    unweighted pitch acceleration
ddtheta_we_{rms,peak}_radps2,       We-weighted pitch acceleration (ISO 2631-1 rotational weighting): RMS, max,
ddtheta_we_crest_ratio,             crest factor, VDV in rad/s^1.75
ddtheta_we_vdv_radps1p75
ddphi_*                             the same for roll (full car)
seat_av_mps2                        the seat's vibration total value (ISO 2631-1 6.5, eq. (10)):
                                    sqrt(a_wz^2 + (0.40 a_w,pitch)^2 + (0.63 a_w,roll)^2), a_wz the seat's
                                    Wk RMS, a_w the We RMS, 0.40 and 0.63 m/rad the comfort multiplying factors
                                    of the seat's r_y and r_x (8.2.2; :data:`ROTATION_FACTORS`)
travel_rms_m_c, travel_peak_m_c     suspension travel z_s_c - z_u_c of corner c
fz_dev_rms_N_c, fz_dev_peak_N_c     F_z_c minus its static share (:func:`static_tire_loads_N`)
liftoff_count_c, liftoff_time_s_c   separate intervals, and the time (rows x dt), with F_z_c <= 0
u_rms_N_c, u_peak_N_c               the applied force of corner c's actuator
travel_after_fault_rms_m_c,         RMS and max |z_s_c - z_u_c| over the rows from the first fault of the run
travel_after_fault_peak_m_c         (t >= its time) to the end; every corner, the faulted or not; left out when
                                    no fault happens within the run
fz_dev_after_fault_rms_N_c,         RMS and max |F_z_c - static share| over the same rows
fz_dev_after_fault_peak_N_c
duration_s                          rows x dt
==================================  =============================================================================

The seat's total leaves out its fore-aft and lateral accelerations (the models have neither degree of freedom;
pitch and roll about a CG below the seat would add some) and yaw (r_z, k 0.20 m/rad, no degree of freedom). We
(f1 0.4 Hz, f2 100 Hz, f3 = f4 1 Hz, Q4 0.63; no upward step) is the same bilinear design as Wk: within 0.1% of
the analog We up to 40 Hz at 2 kHz, within 2% of ISO 2631-1's Table 4 up to fs/16 and 6% up to fs/8 at any rate
from 20 Hz (above 1 Hz We falls as 1/f, where the bilinear map's frequency warping shows in full; tested).

A window's metrics are computed only when the run covers the whole window; the names follow the parameters
(``fz_window=(17.5, 18)`` gives ``fz_dev_17p5_18s_peak_N``; ``settle_band_m=0.0005`` gives ``zs_settle_0p5mm_s``).
A vehicle's window after its first fault is named by what opens it, ``after_fault`` (:data:`AFTER_FAULT`), not by
its times, so that a sweep over the fault's time has one column per metric; it always reaches the end of the run.

The Wk weighting (ISO 2631-1:1997 Annex A, vertical whole-body, seated; the same filter in ISO 8041) is the
product of four analog sections, s = j 2 pi f, omega_i = 2 pi f_i:

    band limit   Hh = s^2 / (s^2 + s omega_1 / Q_1 + omega_1^2)                f1 = 0.4 Hz,  Q1 = 1/sqrt(2)
                 Hl = omega_2^2 / (s^2 + s omega_2 / Q_1 + omega_2^2)           f2 = 100 Hz
    a-v trans.   Ht = (1 + s / omega_3) / (1 + s / (Q_4 omega_4) + (s / omega_4)^2)   f3 = f4 = 12.5 Hz, Q4 = 0.63
    upward step  Hs = (s^2 + s omega_5 / Q_5 + omega_5^2) / (s^2 + s omega_6 / Q_6 + omega_6^2)
                                                         f5 = 2.37 Hz, Q5 = 0.91, f6 = 3.35 Hz, Q6 = 0.91

Hs goes from (f5/f6)^2 = 0.50 below f5 to 1 above f6, which gives the tabulated |Wk(0.5 Hz)| = 0.418.
In the time domain (:func:`wk_filter`) each second-order polynomial (numerator and denominator of each section) is
mapped by the bilinear transform prewarped at its own corner frequency, so every pole and zero pair has its exact
natural frequency; a corner above fs/4 (f2 = 100 Hz when dt > 2.5 ms) is prewarped at fs/4 instead, so the filter
exists at every rate the simulation allows. At fs = 2 kHz the digital |Wk| is within 0.1% of the analog one up to
40 Hz; at any rate from 20 Hz up it is within 2% of ISO 2631-1's table up to fs/8 (both tested). The filter is
causal and starts from rest, as a vibration meter would (:func:`sos_filter`, numpy only: scipy.signal alone takes
about a second to import); ``method="fft"`` multiplies the spectrum by Wk(f) instead (zero phase, circular).
"""

from __future__ import annotations

import math

import numpy as np

from .vehicle_interface import CORNERS, corner_column, static_tire_loads_N, vehicle_type

__all__ = [
    "compute_metrics",
    "wk_weighting",
    "wk_sos",
    "wk_filter",
    "weighting_response",
    "weighting_sos",
    "weighted",
    "vehicle_metrics",
    "runs",
    "WE_PARAMETERS",
    "AFTER_FAULT",
    "WEIGHTINGS",
    "ROTATION_FACTORS",
    "sos_filter",
    "WK_PARAMETERS",
    "settling_time",
    "total_variation_rate",
    "window_mask",
    "PAPER_FZ_WINDOW",
    "PAPER_CHATTER_WINDOW",
]

#: ISO 2631-1:1997 Table A.2 / ISO 8041, Wk: corner frequencies (Hz) and quality factors.
WK_PARAMETERS = {
    "f1": 0.4, "f2": 100.0, "Q1": 1 / math.sqrt(2),
    "f3": 12.5, "f4": 12.5, "Q4": 0.63,
    "f5": 2.37, "Q5": 0.91, "f6": 3.35, "Q6": 0.91,
}  # fmt: skip
#: ISO 2631-1:1997 Table A.2 / ISO 8041 (Table 3 there), We, the rotational weighting: band limits and an
#: acceleration-velocity transition at 1 Hz, no upward step.
WE_PARAMETERS = {"f1": 0.4, "f2": 100.0, "Q1": 1 / math.sqrt(2), "f3": 1.0, "f4": 1.0, "Q4": 0.63}
#: The weightings by name.
WEIGHTINGS = {"Wk": WK_PARAMETERS, "We": WE_PARAMETERS}
#: ISO 2631-1:1997 8.2.2 (comfort, seated), the multiplying factors k of the seat's rotational axes, m/rad: roll
#: (r_x) 0.63, pitch (r_y) 0.40 (yaw, r_z, 0.20, is no degree of freedom here). k a_w is then in m/s^2 and enters
#: the vibration total value of 6.5, eq. (10), beside the translational axes.
ROTATION_FACTORS = {"roll": 0.63, "pitch": 0.40}

#: The window of a vehicle's per-corner metrics from the first fault of the run to its end, as it appears in their
#: names (``travel_after_fault_peak_m_fl``): one name whatever the fault's time, so that runs with faults at
#: different times share their columns.
AFTER_FAULT = "after_fault"

#: The paper's windows: Fig. 6(a) zooms F_z around 18 s; the chattering after the 10 s rock, to the end (20 s).
PAPER_FZ_WINDOW = (17.0, 19.0)  # s
PAPER_CHATTER_WINDOW = (10.0, 20.0)  # s


# --------------------------------------------------------------------------------------------- Wk weighting


def _factors(name: str = "Wk") -> list[tuple[np.ndarray, float, np.ndarray, float]]:
    """The sections of weighting ``name`` as (numerator, its corner omega, denominator, its corner omega);
    polynomials in s, descending. Band limits Hh, Hl always; the a-v transition Ht and the upward step Hs where the
    weighting has them (Wk both, We only Ht)."""
    p = WEIGHTINGS[name]
    w1, w2 = (2 * math.pi * p[k] for k in ("f1", "f2"))
    q1 = p["Q1"]
    out = [
        (np.array([1.0, 0.0, 0.0]), w1, np.array([1.0, w1 / q1, w1**2]), w1),  # Hh
        (np.array([0.0, 0.0, w2**2]), w2, np.array([1.0, w2 / q1, w2**2]), w2),  # Hl
    ]
    if "f3" in p:
        w3, w4, q4 = 2 * math.pi * p["f3"], 2 * math.pi * p["f4"], p["Q4"]
        out.append((np.array([0.0, 1.0 / w3, 1.0]), w3, np.array([1.0 / w4**2, 1.0 / (q4 * w4), 1.0]), w4))  # Ht
    if "f5" in p:
        w5, w6, q5, q6 = 2 * math.pi * p["f5"], 2 * math.pi * p["f6"], p["Q5"], p["Q6"]
        out.append((np.array([1.0, w5 / q5, w5**2]), w5, np.array([1.0, w6 / q6, w6**2]), w6))  # Hs
    return out


def weighting_response(f_hz, name: str = "Wk") -> np.ndarray:
    """The complex analog response of weighting ``name`` ("Wk" or "We") at frequencies ``f_hz`` (Hz)."""
    s = 2j * math.pi * np.asarray(f_hz, dtype=float)
    h = np.ones_like(s)
    for num, _, den, _ in _factors(name):
        h = h * np.polyval(num, s) / np.polyval(den, s)
    return h


def wk_weighting(f_hz) -> np.ndarray:
    """The complex analog response Wk(j 2 pi f) = Hh Hl Ht Hs at frequencies ``f_hz`` (Hz), dimensionless."""
    return weighting_response(f_hz, "Wk")


def _bilinear_quadratic(poly: np.ndarray, omega: float, fs_hz: float) -> np.ndarray:
    """a s^2 + b s + c under s = K (1 - z^-1) / (1 + z^-1), K = omega_p / tan(omega_p / (2 fs)), times (1 + z^-1)^2.

    omega_p is the polynomial's own corner omega when that is below fs/4, else 2 pi fs/4. Returns the coefficients of
    z^0, z^-1, z^-2. The common factor (1 + z^-1)^2 cancels between a section's numerator and denominator, so each
    polynomial may have its own prewarping constant K.
    """
    a, b, c = poly
    omega_p = min(omega, 2 * math.pi * fs_hz * _PREWARP_LIMIT)
    K = omega_p / math.tan(omega_p / (2 * fs_hz))
    return np.array([a * K * K + b * K + c, 2 * (c - a * K * K), a * K * K - b * K + c])


# Prewarping at a corner maps that corner exactly but squeezes the frequencies below it by omega_p / (2 fs K); at a
# corner near the Nyquist frequency (f2 = 100 Hz at fs = 200 Hz) the squeeze reaches the whole band and K -> 0. A
# corner above fs/4 is prewarped at fs/4 instead: the low frequencies stay close, the top of the band is the price.
_PREWARP_LIMIT = 0.25  # of fs


def weighting_sos(fs_hz: float, name: str = "Wk") -> np.ndarray:
    """Second-order sections (one per analog section, 6 columns) of the digital weighting ``name`` at sampling rate
    ``fs_hz`` (Hz), [b0 b1 b2 1 a1 a2] per row: the bilinear transform of each second-order polynomial, prewarped at
    its own corner (at fs/4 for a corner above that), at any ``fs_hz`` > 0."""
    if not (fs_hz > 0 and math.isfinite(fs_hz)):
        raise ValueError(f"fs_hz must be a finite rate > 0, got {fs_hz!r}")
    rows = []
    for num, wn, den, wd in _factors(name):
        b = _bilinear_quadratic(num, wn, fs_hz)
        a = _bilinear_quadratic(den, wd, fs_hz)
        rows.append(np.concatenate([b / a[0], a / a[0]]))
    return np.array(rows)


def wk_sos(fs_hz: float) -> np.ndarray:
    """Second-order sections (4, 6) of the digital Wk at sampling rate ``fs_hz`` (Hz), [b0 b1 b2 1 a1 a2] per row.

    The bilinear transform of each second-order polynomial, prewarped at its own corner (at fs/4 for a corner above
    that), at any ``fs_hz`` > 0. Within 0.1% of the analog |Wk| up to 40 Hz at 2 kHz; within 2% of ISO 2631-1's
    table up to fs/8 at any rate down to 20 Hz (tested).
    """
    return weighting_sos(fs_hz, "Wk")


def sos_filter(sos: np.ndarray, x: np.ndarray, block: int = 4096) -> np.ndarray:
    """The cascade of second-order sections ``sos`` (rows [b0 b1 b2 1 a1 a2]) applied to ``x`` from rest.

    The same result as ``scipy.signal.sosfilt`` (to rounding, tested), without importing scipy.signal (about 1 s).
    Each section with distinct poles p, q has the impulse response h[0] = b0, h[k] = c_p p^k + c_q q^k for k >= 1.
    ``x`` is taken in blocks of ``block`` samples: within a block y = h * x by FFT; what the earlier blocks add is
    Re(c_p p^n S_p + c_q q^n S_q) with the modal sums S_r = sum_{m < 0} r^-m x[m] (m counted from the block's
    start), carried from block to block.
    """
    y = np.asarray(x, dtype=float)
    for row in np.asarray(sos, dtype=float):
        y = _section_filter(row, y, block)
    return y


def _section_filter(row: np.ndarray, x: np.ndarray, block: int) -> np.ndarray:
    b0, b1, b2, _, a1, a2 = row
    p, q = np.roots([1.0, a1, a2]).astype(complex)  # the section's poles
    if abs(p - q) <= 1e-12 * max(abs(p), 1e-300):
        raise ValueError("sos_filter needs distinct poles in each section")
    h1 = b1 - a1 * b0
    h2 = b2 - a1 * h1 - a2 * b0
    det = p * q * (q - p)
    c_p = (h1 * q * q - h2 * q) / det
    c_q = (h2 * p - h1 * p * p) / det
    n = x.size
    m = min(block, max(n, 1))
    log_p, log_q = np.log(p), np.log(q)
    k = np.arange(m)
    pk, qk = np.exp(k * log_p), np.exp(k * log_q)  # p^k, q^k (m,); numpy's complex power is 20x slower
    h = np.real(c_p * pk + c_q * qk)  # (m,)
    h[0] = b0
    size = 1 << (2 * m - 1).bit_length()  # linear (not circular) convolution of two length-m blocks
    H = np.fft.rfft(h, size)
    y = np.empty(n)
    s_p = s_q = 0j  # modal sums of the earlier blocks
    for lo in range(0, n, m):
        xb = x[lo : lo + m]
        nb = xb.size
        yb = np.fft.irfft(np.fft.rfft(xb, size) * H, size)[:nb]
        yb += np.real(c_p * s_p * pk[:nb] + c_q * s_q * qk[:nb])  # what the earlier blocks add
        y[lo : lo + nb] = yb
        # S' = r^nb S + sum_j r^(nb - j) x[j]
        s_p = np.exp(nb * log_p) * s_p + np.dot(pk[nb:0:-1] if nb < m else p * pk[::-1], xb)
        s_q = np.exp(nb * log_q) * s_q + np.dot(qk[nb:0:-1] if nb < m else q * qk[::-1], xb)
    return y


def weighted(signal: np.ndarray, fs_hz: float, name: str = "Wk", method: str = "bilinear") -> np.ndarray:
    """``signal`` (sampled at ``fs_hz``) weighted by ``name`` ("Wk" or "We"), in the signal's unit.

    ``method="bilinear"``: causal IIR of :func:`weighting_sos` from rest (the default, a meter's filter), any rate.
    ``method="fft"``: the spectrum times the analog response (zero phase; treats the record as periodic).
    """
    x = np.asarray(signal, dtype=float)
    if method == "bilinear":
        return sos_filter(weighting_sos(fs_hz, name), x)
    if method == "fft":
        n = x.size
        f = np.fft.rfftfreq(n, 1.0 / fs_hz)
        return np.fft.irfft(np.fft.rfft(x) * weighting_response(f, name), n)
    raise ValueError(f"method must be 'bilinear' or 'fft', got {method!r}")


def wk_filter(signal: np.ndarray, fs_hz: float, method: str = "bilinear") -> np.ndarray:
    """The Wk-weighted acceleration (same unit as ``signal``, sampled at ``fs_hz``); see :func:`weighted`."""
    return weighted(signal, fs_hz, "Wk", method)


# --------------------------------------------------------------------------------------------- helpers


def _rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(x)))) if len(x) else math.nan


def _peak(x: np.ndarray) -> float:
    return float(np.max(np.abs(x))) if len(x) else math.nan


def window_mask(t: np.ndarray, window: tuple[float, float], dt: float) -> np.ndarray | None:
    """Rows with window[0] <= t < window[1], or None when the run does not cover the whole window.

    Covered means the first row is at or before window[0] and the last row at or after window[1] - dt (the last
    row of a run of duration T is at T - dt).
    """
    a, b = window
    if len(t) == 0 or t[0] > a + 1e-9 or t[-1] < b - dt - 1e-9:
        return None
    return (t >= a - 1e-9) & (t < b - 1e-9)


def runs(mask: np.ndarray) -> tuple[int, int]:
    """(number of maximal runs of consecutive True rows of ``mask``, number of True rows)."""
    mask = np.asarray(mask, dtype=bool)
    starts = int(np.count_nonzero(mask[1:] & ~mask[:-1])) + int(mask[:1].sum())
    return starts, int(np.count_nonzero(mask))


def total_variation_rate(u: np.ndarray, duration_s: float) -> float:
    """sum_k |u_{k+1} - u_k| / duration_s: the chattering index (N/s for a force in N)."""
    return float(np.sum(np.abs(np.diff(u))) / duration_s) if len(u) > 1 else math.nan


def settling_time(t: np.ndarray, x: np.ndarray, t_event: float, band: float) -> float:
    """Time from ``t_event`` until |x| stays within ``band`` to the end of the record, s.

    0 when |x| never leaves the band after ``t_event``; NaN when it is outside the band at the last row
    (it has not settled within the record) or the record ends before ``t_event``.
    """
    after = t >= t_event - 1e-12
    if not np.any(after):
        return math.nan
    ta, xa = t[after], np.abs(x[after])
    outside = np.flatnonzero(xa > band)
    if outside.size == 0:
        return 0.0
    last = outside[-1]
    if last == xa.size - 1:
        return math.nan
    return float(ta[last + 1] - t_event)


def _tag(window: tuple[float, float]) -> str:
    """'17_19s' for (17, 19); '17p5_19s' for (17.5, 19)."""
    return "_".join(f"{v:g}".replace(".", "p").replace("-", "m") for v in window) + "s"


# --------------------------------------------------------------------------------------------- metrics


def compute_metrics(
    traj,
    config,
    *,
    fz_window: tuple[float, float] = PAPER_FZ_WINDOW,
    chatter_window: tuple[float, float] = PAPER_CHATTER_WINDOW,
    settle_band_m: float = 0.001,
    settle_band_frac: float = 0.02,
    wk_method: str = "bilinear",
) -> dict[str, float]:
    """A flat mapping name -> value for ``metrics.json``; every name carries its unit; undefined ones left out.

    Args:
        traj: a :class:`tsfnn.sim.Trajectory` (its ``columns``; ``signals`` for the identification error).
        config: the resolved :class:`tsfnn.config.ExperimentConfig` (plant, sim.dt, faults).
        fz_window: (start, end) s of the F_z deviation window (the paper's Fig. 6(a) zoom: 17-19 s).
        chatter_window: (start, end) s of the chattering index (after the rock at 10 s to the end: 10-20 s).
        settle_band_m: absolute settling band of z_s, m (named in the metric: ``zs_settle_1mm_s``).
        settle_band_frac: relative settling band, a fraction of the peak |z_s| after the last fault
            (``zs_settle_2pct_s``).
        wk_method: ``"bilinear"`` or ``"fft"``, see :func:`wk_filter`.

    The names, with unit and definition, are in the module docstring's table.
    """
    if vehicle_type(config, traj.columns) != "quarter_car":
        return vehicle_metrics(traj, config, wk_method=wk_method)
    c = traj.columns
    t = np.asarray(c["t"])
    dt = float(config.sim.dt)
    plant = config.truth_plant  # the car driven: [plant] with the [mismatch] masses
    corner = _Corner(c, "", static_tire_loads_N(config, "quarter_car")[""])  # the one corner; static (m_s + m_us) g, N
    travel_rate = c["dz_s"] - c["dz_u"]  # m/s
    u, u_cmd = corner.u, c["u_cmd"]
    n = len(t)
    out: dict[str, float] = {
        "zs_rms_m": _rms(c["z_s"]),
        "zs_peak_m": _peak(c["z_s"]),
        "zu_rms_m": _rms(c["z_u"]),
        "zu_peak_m": _peak(c["z_u"]),
        "ddzs_rms_mps2": _rms(c["ddz_s"]),
        "ddzs_peak_mps2": _peak(c["ddz_s"]),
        **corner.travel_metrics(),
        **corner.fz_dev_metrics(),
        "u_peak_N": _peak(u),
        "u_cmd_peak_N": _peak(u_cmd),
        "u_rms_N": _rms(u),
        "duration_s": float(n * dt),
    }
    if n == 0:
        return _finite(out)

    # Ride comfort, ISO 2631-1: Wk-weighted RMS, its crest factor and the vibration dose value (for shocks,
    # ISO 2631-1 6.3: a crest factor above 9 means the RMS underrates them).
    out.update(_weighted_metrics("ddzs_wk", c["ddz_s"], "Wk", dt, wk_method, "mps"))

    # Road holding: the dynamic tire load ratio std(F_z) / ((m_s + m_us) g); lift-off F_z <= 0 (as the vehicles'):
    # the contact tire reads exactly 0 in the air, never below, so F_z < 0 would never count it.
    out["tire_load_dyn_ratio"] = float(np.std(c["F_z"]) / corner.static_N)
    out["fz_neg_count"], out["fz_neg_time_s"] = corner.liftoff(dt)

    # Actuator: saturation, energy (gross: the actuator supplies or absorbs |P|; net: the work it does on the
    # masses, P = u (dz_s - dz_u) since u pushes the body up and the wheel down).
    power = u * travel_rate  # W
    out["u_saturated_ratio"] = float(np.mean(np.abs(u_cmd) > plant.u_max))
    out["actuator_energy_abs_J"] = float(np.sum(np.abs(power)) * dt)
    out["actuator_work_net_J"] = float(np.sum(power) * dt)

    # Tracking of the paper's reference r = 0: ISE per state and the paper's ||e||^2 (SI numbers of m^2 s and
    # m^2/s added, as the paper's 2-norm of the stacked state does).
    ise = {k: float(np.sum(np.square(c[k])) * dt) for k in ("z_s", "dz_s", "z_u", "dz_u")}
    out["ise_zs_m2s"] = ise["z_s"]
    out["ise_dzs_m2ps"] = ise["dz_s"]
    out["ise_zu_m2s"] = ise["z_u"]
    out["ise_dzu_m2ps"] = ise["dz_u"]
    out["ise_e_si"] = sum(ise.values())

    # Settling of z_s after the last fault that happened within the run.
    faults = [f.time for f in config.faults if f.time <= t[-1]]
    if faults:
        t_f = faults[-1]
        after = t >= t_f - 1e-12
        peak_after = _peak(c["z_s"][after])
        out[f"zs_settle_{settle_band_m * 1000:g}mm_s".replace(".", "p")] = settling_time(
            t, c["z_s"], t_f, settle_band_m
        )
        out[f"zs_settle_{settle_band_frac * 100:g}pct_s".replace(".", "p")] = settling_time(
            t, c["z_s"], t_f, settle_band_frac * peak_after
        )

    # F_z around 18 s (the paper's Fig. 6(a): "F_z stays fixed"), and the windows of the config's [metrics].
    extra = getattr(config, "metrics", None)
    for window in (fz_window, *(extra.fz_windows if extra else ())):
        m = window_mask(t, window, dt)
        if m is not None:
            out[f"fz_dev_{_tag(window)}_peak_N"] = _peak(corner.fz_dev[m])
            out[f"fz_dev_{_tag(window)}_rms_N"] = _rms(corner.fz_dev[m])

    # Chattering: total variation of the applied force per second.
    for window in (chatter_window, *(extra.chatter_windows if extra else ())):
        m = window_mask(t, window, dt)
        if m is not None:
            out[f"u_tv_{_tag(window)}_Nps"] = total_variation_rate(u[m], window[1] - window[0])

    # Identification error ||sum_i w_i A_i - A||_F at the last row (entries in 1/s and 1/s^2), and relative to ||A||_F.
    from .linear_model import A_HAT_SIGNALS, identification_error

    if all(name in traj.signals for name in A_HAT_SIGNALS):
        err = identification_error(traj, plant)
        out["ident_err_end_si"] = float(err[-1])
        a_norm = _a_norm_last(c, plant)
        out["ident_err_end_ratio"] = float(err[-1] / a_norm) if a_norm > 0 else math.nan
    return _finite(out)


def _weighted_metrics(prefix: str, x: np.ndarray, name: str, dt: float, method: str, unit: str) -> dict[str, float]:
    """RMS, peak, crest factor and VDV of ``x`` weighted by ``name``: ``{prefix}_rms_{unit}2``, ``_peak_{unit}2``,
    ``_crest_ratio``, ``_vdv_{unit}1p75`` (``unit`` "mps" for m/s^2, "radps" for rad/s^2)."""
    aw = weighted(x, 1.0 / dt, name, method=method)
    aw_rms = _rms(aw)
    return {
        f"{prefix}_rms_{unit}2": aw_rms,
        f"{prefix}_peak_{unit}2": _peak(aw),
        f"{prefix}_crest_ratio": _peak(aw) / aw_rms if aw_rms > 0 else math.nan,
        f"{prefix}_vdv_{unit}1p75": float(np.sum(aw**4) * dt) ** 0.25,
    }


# --------------------------------------------------------------------------------------------- vehicles


class _Corner:
    """One corner's series in a trajectory, for the metrics every vehicle has per corner (the quarter car's one
    corner ``""`` without a suffix): suspension travel z_s_c - z_u_c (m), the tire load F_z_c (N) and its deviation
    from the static share, the applied force u_c (N)."""

    def __init__(self, columns, corner: str, static_N: float):
        col = lambda name: columns[corner_column(name, corner)]  # noqa: E731
        self.corner, self.static_N = corner, static_N
        self.travel = col("z_s") - col("z_u")  # m
        self.fz = np.asarray(col("F_z"))  # N
        self.fz_dev = self.fz - static_N  # N
        self.u = col("u")  # N

    def name(self, metric: str) -> str:
        return f"{metric}_{self.corner}" if self.corner else metric

    def travel_metrics(self, rows=None, window: str = "") -> dict[str, float]:
        x = self.travel if rows is None else self.travel[rows]
        return {self.name(f"travel{window}_rms_m"): _rms(x), self.name(f"travel{window}_peak_m"): _peak(x)}

    def fz_dev_metrics(self, rows=None, window: str = "") -> dict[str, float]:
        x = self.fz_dev if rows is None else self.fz_dev[rows]
        return {self.name(f"fz_dev{window}_rms_N"): _rms(x), self.name(f"fz_dev{window}_peak_N"): _peak(x)}

    def liftoff(self, dt: float) -> tuple[float, float]:
        """(separate intervals, time s) with F_z_c <= 0: the contact tire reads exactly 0 in the air, never below,
        so F_z < 0 would never count it."""
        episodes, rows = runs(self.fz <= 0)
        return float(episodes), rows * dt


def vehicle_metrics(traj, config, *, wk_method: str = "bilinear") -> dict[str, float]:
    """The half car's and the full car's metrics (module docstring, "Vehicles") from the vehicle columns of
    ``traj`` and ``config.vehicle`` (seat_x, seat_y, masses and geometry for the static tire loads) and
    ``config.sim.dt``."""
    kind = vehicle_type(config, traj.columns)
    c = traj.columns
    v = config.vehicle
    dt = float(config.sim.dt)
    n = len(c["t"])
    out: dict[str, float] = {"duration_s": float(n * dt)}
    if n == 0:
        return out
    roll = kind == "full_car"
    ddz, ddtheta = np.asarray(c["ddz"]), np.asarray(c["ddtheta"])  # m/s^2, rad/s^2
    seat = ddz - v.seat_x * ddtheta  # m/s^2: the seat point (seat_x, seat_y) moves z - x theta + y phi
    if roll:
        seat = seat + v.seat_y * c["ddphi"]

    # Comfort, ISO 2631-1: heave at the CG and at the seat (Wk), pitch and roll (We, rad/s^2), and the seat's
    # vibration total value over its vertical and rotational axes (6.5 eq. (10), k of 8.2.2: ROTATION_FACTORS).
    out["ddz_rms_mps2"], out["ddz_peak_mps2"] = _rms(ddz), _peak(ddz)
    out.update(_weighted_metrics("ddz_wk", ddz, "Wk", dt, wk_method, "mps"))
    out["seat_ddz_rms_mps2"], out["seat_ddz_peak_mps2"] = _rms(seat), _peak(seat)
    out.update(_weighted_metrics("seat_ddz_wk", seat, "Wk", dt, wk_method, "mps"))
    out["ddtheta_rms_radps2"], out["ddtheta_peak_radps2"] = _rms(ddtheta), _peak(ddtheta)
    out.update(_weighted_metrics("ddtheta_we", ddtheta, "We", dt, wk_method, "radps"))
    total = out["seat_ddz_wk_rms_mps2"] ** 2 + (ROTATION_FACTORS["pitch"] * out["ddtheta_we_rms_radps2"]) ** 2
    if roll:
        ddphi = np.asarray(c["ddphi"])
        out["ddphi_rms_radps2"], out["ddphi_peak_radps2"] = _rms(ddphi), _peak(ddphi)
        out.update(_weighted_metrics("ddphi_we", ddphi, "We", dt, wk_method, "radps"))
        total += (ROTATION_FACTORS["roll"] * out["ddphi_we_rms_radps2"]) ** 2
    out["seat_av_mps2"] = math.sqrt(total)

    # Per corner: suspension travel, tire load about its static share, lift-off (F_z_c <= 0), the actuator; and
    # travel and tire load after the first fault of the run (a fault's effect is not hidden by what came before).
    static = static_tire_loads_N(config, kind)
    t = np.asarray(c["t"])
    faults = [f.time for f in getattr(config, "faults", ()) or () if f.time <= t[-1] + 1e-12]
    after = t >= min(faults) - 1e-12 if faults else None
    for k in CORNERS[kind]:
        corner = _Corner(c, k, static[k])
        out.update(corner.travel_metrics())
        out.update(corner.fz_dev_metrics())
        out[f"liftoff_count_{k}"], out[f"liftoff_time_s_{k}"] = corner.liftoff(dt)
        out[f"u_rms_N_{k}"], out[f"u_peak_N_{k}"] = _rms(corner.u), _peak(corner.u)
        if after is not None:
            out.update(corner.travel_metrics(after, f"_{AFTER_FAULT}"))
            out.update(corner.fz_dev_metrics(after, f"_{AFTER_FAULT}"))
    return _finite(out)


def _a_norm_last(c, plant) -> float:
    """||A||_F of eq. (4) with the coefficients of the last row."""
    from .linear_model import state_matrix

    A = state_matrix(plant.m_s, plant.m_us, c["K_a"][-1], c["C_a"][-1], c["K_t"][-1], c["C_t"][-1])
    return float(np.linalg.norm(A))


def _finite(out: dict[str, float]) -> dict[str, float]:
    """Leave out what is undefined (NaN) or infinite: metrics.json stays valid JSON."""
    return {k: float(v) for k, v in out.items() if math.isfinite(v)}
