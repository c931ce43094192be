"""``hinf``: H-infinity output feedback on the nominal quarter car, after MATLAB's "Robust Control of an Active
Suspension" (Robust Control Toolbox example), scaled to Table 1.

The example's structure, kept whole (the interconnection ``qcaric`` of the example, signal for signal):

    inputs   d1 (road, r = Wroad d1), d2 (sd noise), d3 (ab noise), u (actuator command, kN)
    plant    eq. (4) with the force fs = ActNom u, ActNom = 1 / (1 + s / 60)            (fs in kN, as the example)
    outputs  e1 = Wact u,  e2 = Wab ab,  e3 = Wsd sd,  y1 = sd + Wd2 d2,  y2 = ab + Wd3 d3

with sd = z_s - z_u (suspension deflection, m), ab = ddz_s (body acceleration, m/s^2) and the weights

    Wroad = 0.07                                  road amplitude, m per unit d1
    Wact  = 0.8 (s + 50) / (s + 500)              actuator effort, 1/kN; rises above 50 rad/s
    Wd2   = 0.01,  Wd3 = 0.5                      sensor noise, m and m/s^2
    HandlingTarget = 0.04 (s/8 + 1) / (s/80 + 1)  closed-loop target sd / r
    ComfortTarget  = 0.4 (s/0.45 + 1) / (s/150 + 1)  closed-loop target ab / r
    Wsd = beta / HandlingTarget,  Wab = (1 - beta) / ComfortTarget

beta trades handling (1) against comfort (0). Two measurements (y1, y2) and one control (u): the controller K(s)
minimises gamma = ||T_{d -> e}||_inf. Synthesis is slycot's ``sb10ad`` in fixed-gamma mode (``job=4``: the
suboptimal central controller for the gamma given, or failure) inside a bisection on gamma written here; every
controller the bisection accepts is verified by the H-infinity norm of the closed loop that python-control builds
from P and K (``interconnect``, ``linfnorm``) and by its poles. python-control's own ``hinfsyn`` is not used: it
reports sb10ad's gamma estimate, which its controller need not reach on this problem (python-control issue #367).
The controller is designed at ``(1 + gamma_margin)`` times the smallest gamma found: at the optimum itself the
central controller has poles that run off to infinity.

**The example on its own plant** (m_b 300 kg, m_w 60 kg, b_s 1000 N s/m, k_s 16000 N/m, k_t 190000 N/m, no tire
damper): :func:`matlab_example_plant`. The example prints gamma = 0.9405 / 0.6727 / 0.8892 for beta = 0.01 / 0.5 /
0.99; the bisection here (bracket 1e-3, no margin) gives closed-loop norms 0.9397 / 0.6722 / 0.8852, 0.1 / 0.1 /
0.4 % lower (the test suite asks for 5 %). The difference is the stopping rule: MATLAB's hinfsyn stops its gamma
iteration at a relative tolerance (RelTol, 1 % by default) and reports the norm its returned controller reaches,
which may sit up to that far above the optimum; this bisection brackets the optimum to 0.1 %.

**Scaled to Table 1** (how): the same interconnection and the same weights on the nominal PlantConfig. Every weight
is per physical unit (m of road, m of travel, m/s^2, kN), so the weights carry over unchanged; only the plant
changes: m_s, m_us, K_a, C_a, K_t of Table 1, plus the tire damper C_t that the example does not have. With C_t the
road enters eq. (4) through dz_r as well as z_r (E = [E_0, E_1]); the design model takes the road displacement
alone as its input in the coordinates xi = x - E_1 z_r, in which

    dxi/dt = A xi + (A E_1 + E_0) z_r + B fs,   sd = C_sd xi,   ab = A[1, :] xi + (A E_1)[1] z_r + B[1] fs

(E_1 = [0, 0, 0, C_t / m_us]: the C_t dz_r term cancels; with C_t = 0, xi = x and this is the example's qcar). The
design's force unit stays kN (Wact is per kN); the controller converts to N.

**In the loop.** The bench's actuator applies the commanded force at once; the design's actuator model ActNom is
realised inside the controller (its output is fs = ActNom u, in N), so the nominal closed loop is exactly the one
synthesised, and the force the bench applies has ActNom's roll-off. The controller measures from x what a car
measures: sd = z_s - z_u (a travel sensor) and ab, the body acceleration, as the mean acceleration over the last
control period, (dz_s(t_k) - dz_s(t_k - T)) / T (what a sampled accelerometer averaged over the period reads; 0 at
the first call). It does not read z_s, z_u or the road.

**Discretisation**: the continuous controller ActNom K (order n_K + 1) becomes a discrete state space at the control
period T by zero-order hold (``control.c2d(..., "zoh")``): the measurements are sampled once per period and held
between samples, which is exactly ZOH's assumption on the input, and a fast controller pole p maps to exp(p T),
near 0, where Tustin would put it near -1 (a lightly damped oscillation at the Nyquist frequency).

**Default beta = 0.01**, the example's comfort design. Measured on ISO 8608 class C at 20 m/s (20 s, seed 0, Table 1,
1 kHz; ISO 2631-1 Wk-weighted RMS body acceleration, passive 0.663 m/s^2; travel RMS, passive 16.1 mm):

    beta                    0.01    0.1     0.3     0.5     0.9
    Wk RMS (m/s^2)          0.538   0.541   0.640   0.762   0.991
    travel RMS (mm)         16.0    14.0    11.6    10.2    8.7
    peak |u| (N)            887     866     786     866     1365
    gamma (Table 1)         0.299   0.288   0.431   0.563   0.796
    stable with K_a, K_t x  1.075   1.150   17.6    10.4    6.2     (tsfnn.analysis, docs/robustness.md)

Only beta <= 0.3 beats passive in comfort; the comfort designs buy it by cancelling most of K_a, and lose stability
when the spring stiffens by 8 % (a real pole crosses zero; K_a alone x1.1 is enough). No beta keeps the paper's x50
fault stable: the nominal H-infinity design is not robust to it, which is what the robustness tables show.

**Order**: ``order = 0`` keeps the full order (the generalized plant's, 8 with the example's weights); a positive
``order`` reduces K by balanced truncation (``control.balred``, slycot ab09ad/ab09md) before ActNom is appended;
the reduced controller is checked to stabilise the design plant and its closed-loop norm is reported.

**The whole vehicle** (``design = "vehicle"`` on a half or full car; :func:`design_vehicle`, :func:`build_vehicle`;
the default ``design = "corner"`` runs the quarter-car design above on each corner's quarter car through
tsfnn.controllers.base.PerCorner). The same interconnection on the vehicle's whole linear model
(tsfnn.vehicles.vehicle_matrices: x = [q, dq], q = [z, theta(, phi), z_u_c...]), one synthesis and one gamma for
the whole car: the quarter car's blocks repeated at every corner c, nothing else added,

    inputs   d1_c (the road under wheel c, r_c = Wroad d1_c), d2_c, d3_c (corner c's sensor noises), u_c (kN)
    plant    the vehicle, fs_c = ActNom u_c on actuator c
    outputs  e1_c = Wact u_c,  e2_c = Wab ab_c,  e3_c = Wsd sd_c,  y1_c = sd_c + Wd2 d2_c,  y2_c = ab_c + Wd3 d3_c

grouped (every corner's d1, then d2, d3, u; every corner's e1, e2, e3, y1, y2). The choices left open:

- *Comfort outputs*: ab_c, the vertical acceleration of the chassis point above corner c, J_s,c ddq (J_s: the
  small-angle lever arms, z - x_c theta + y_c phi), not heave, pitch and roll. It is the quarter car's ab at each
  corner, so the example's weights (per m/s^2) apply unchanged; it is what an accelerometer above each wheel reads;
  and it makes a car whose corners decouple (half car with I_yy = m a b) exactly its quarter cars side by side, so
  that the whole-vehicle gamma is the worse of the two quarter-car gammas (tests/test_hinf_vehicle.py). Heave, pitch
  and roll outputs would need weights in rad/s^2 that the example does not have, and would couple the corners'
  outputs even where the dynamics do not. The four points of the full car's three-degree-of-freedom chassis are
  linearly dependent (ab_fl - ab_fr and ab_rl - ab_rr are both the roll acceleration times a track); as outputs that
  is harmless, and as measurements each has its own noise d3_c, so D21 keeps full row rank.
- *Measurements*: per corner the travel sd_c = z_s_c - z_u_c (J_a,c q) and ab_c, 2 n_corners in all: y =
  [sd_c..., ab_c...]. The controller reads no angle, no z and no road; ab_c is measured in the loop as the quarter
  car's is, (dz_s_c(t_k) - dz_s_c(t_k - T)) / T from the chassis point's velocity.
- *Weights per corner*: the example's, the same at every corner (they are per physical unit: m of road, m of
  travel, m/s^2, kN), with one beta for the car; not scaled by a corner's load.
- *Roads*: one independent input per wheel. The design does not know that the rear wheels see the front wheels'
  road (a + b) / speed later, nor the left / right coherence: its worst case is over every road under every wheel,
  which is more than the road can do (conservative; a delay is not a finite-order model anyway).
- With C_t the same change of coordinates as the quarter car's, xi = x - E_1 z_r with E_1 the dz_r_c columns of E:
  E_1 acts on the wheels' velocity rows only, so the travel has no road term and ab_c only (J_s A E_1)_c z_r.

Order: the generalized plant's, 2 n + 4 n_corners (half car 16, full car 30) for K, and n_corners ActNom states more
in the law. Measured on the default vehicle (beta 0.01): half car gamma_min 0.567, closed-loop norm 0.572; full car
gamma_min 0.646, norm 0.653; against the per-corner designs' norms 0.293 (front corner's quarter car) and 0.546
(rear; gamma_min 0.290 and 0.541), which are norms of a different problem (each corner's quarter car, not the car).
A full-car synthesis takes about 3 s (some 12 sb10ad calls on 30 states, each verified by linfnorm on the 60-state
closed loop). In the loop the law is ``c2d(..., "zoh")`` at the control period as above and returns one force per
actuator (:class:`HinfVehicleController`); signals ``sd_m_c``, ``ab_mps2_c`` per corner, as PerCorner names them.
"""

from __future__ import annotations

import dataclasses
import functools
from dataclasses import dataclass
from typing import TYPE_CHECKING, ClassVar, Literal, NamedTuple

import numpy as np

from ..configtools import ConfigError, require
from ..linear_model import plant_matrices
from ..numba_switch import NUMBA
from . import Controller
from .base import RUN_PERIODS

if TYPE_CHECKING:
    from ..config import PlantConfig

__all__ = [
    "Config",
    "ExamplePlant",
    "HinfController",
    "HinfDesign",
    "HinfVehicleController",
    "VehicleModel",
    "Synthesis",
    "build",
    "build_vehicle",
    "law_step",
    "design",
    "design_vehicle",
    "generalized_plant",
    "generalized_vehicle_plant",
    "matlab_example_plant",
    "synthesize",
    "EXTRA",
]

#: The pip extra that installs python-control and slycot.
EXTRA = "robust"

#: Force unit of the design (the example's fs is in kN), N.
FORCE_UNIT_N = 1000.0

#: The law's measurements of x = [z_s, dz_s, z_u, dz_u] for the compiled kernel, y = My x + Md (x - x_prev) / T:
#: sd = z_s - z_u (m), ab = (dz_s - dz_s,prev) / T (m/s^2; 0 at the first call).
MEASURE = (((1.0, 0.0, -1.0, 0.0), (0.0, 0.0, 0.0, 0.0)), ((0.0, 0.0, 0.0, 0.0), (0.0, 1.0, 0.0, 0.0)))


def _control(key: str = "controller.type"):
    """python-control, or a one-line ConfigError naming the extra."""
    try:
        import control
        import slycot  # noqa: F401
    except ImportError as err:
        raise ConfigError(
            key,
            f"'hinf' needs python-control and slycot ({err.name} is missing): pip install -e '.[{EXTRA}]'",
        ) from None
    return control


@dataclass(frozen=True)
class Config:
    TYPE: ClassVar[str] = "hinf"
    beta: float = 0.01  # 1, trade-off: 0 comfort (Wab only) .. 1 handling (Wsd only); the example's 0.01/0.5/0.99
    actuator_bandwidth: float = 60.0  # rad/s, ActNom = 1 / (1 + s / actuator_bandwidth)
    road_weight: float = 0.07  # m, Wroad
    act_weight_gain: float = 0.8  # 1/kN, Wact = act_weight_gain (s + act_weight_zero) / (s + act_weight_pole)
    act_weight_zero: float = 50.0  # rad/s
    act_weight_pole: float = 500.0  # rad/s
    sd_noise: float = 0.01  # m, Wd2
    ab_noise: float = 0.5  # m/s^2, Wd3
    handling_gain: float = 0.04  # 1 (m/m), HandlingTarget = gain (s/zero + 1) / (s/pole + 1)
    handling_zero: float = 8.0  # rad/s
    handling_pole: float = 80.0  # rad/s
    comfort_gain: float = 0.4  # 1/s^2 ((m/s^2)/m), ComfortTarget = gain (s/zero + 1) / (s/pole + 1)
    comfort_zero: float = 0.45  # rad/s
    comfort_pole: float = 150.0  # rad/s
    order: int = 0  # controller order before ActNom; 0: full (the generalized plant's); else balanced truncation
    gamma_margin: float = 0.01  # 1, the controller is designed at (1 + gamma_margin) gamma_min
    gamma_rtol: float = 1e-3  # 1, relative width of the bisection's final gamma bracket
    design: Literal["corner", "vehicle"] = "corner"  # a half or full car: each corner apart, or the whole vehicle

    def validate(self) -> None:
        _control("type")  # the extra, before anything else
        require(0.0 <= self.beta <= 1.0, "beta", f"must be in [0, 1], got {self.beta!r}")
        for name in (
            "actuator_bandwidth",
            "road_weight",
            "act_weight_gain",
            "act_weight_zero",
            "act_weight_pole",
            "sd_noise",
            "ab_noise",
            "handling_gain",
            "handling_zero",
            "handling_pole",
            "comfort_gain",
            "comfort_zero",
            "comfort_pole",
            "gamma_margin",
            "gamma_rtol",
        ):
            value = getattr(self, name)
            require(value > 0, name, f"must be > 0, got {value!r}")
        require(self.order >= 0, "order", f"must be >= 0 (0: full order), got {self.order!r}")
        require(self.gamma_rtol < 0.1, "gamma_rtol", f"must be < 0.1, got {self.gamma_rtol!r}")

    def resolved_keys(self) -> tuple[str, ...]:
        """Every key; ``design`` only when it is "vehicle" (a per-corner or quarter-car design reads as before)."""
        keys = tuple(f.name for f in dataclasses.fields(self) if f.name != "design")
        return keys + (("design",) if self.design != "corner" else ())


class ExamplePlant(NamedTuple):
    """The quarter-car parameters a design reads (a PlantConfig has the same names), SI units."""

    m_s: float  # kg
    m_us: float  # kg
    K_a: float  # N/m
    C_a: float  # N s/m
    K_t: float  # N/m
    C_t: float  # N s/m


def matlab_example_plant() -> ExamplePlant:
    """The example's quarter car: m_b 300 kg, m_w 60 kg, b_s 1000 N s/m, k_s 16000 N/m, k_t 190000 N/m, no C_t."""
    return ExamplePlant(m_s=300.0, m_us=60.0, K_a=16000.0, C_a=1000.0, K_t=190000.0, C_t=0.0)


def _lead(control, gain: float, zero: float, pole: float):
    """gain (s/zero + 1) / (s/pole + 1)."""
    return control.tf([gain / zero, gain], [1.0 / pole, 1.0])


def _corner_blocks(control, config: Config, s: str = "") -> list:
    """The example's actuator, weights and sensors at one corner, every signal and block name suffixed ``s``:
    u -> ActNom -> fs, d1 -> Wroad -> r, u -> Wact -> e1, sd -> Wsd -> e3, ab -> Wab -> e2, d2 -> Wd2 -> n2,
    d3 -> Wd3 -> n3, y1 = sd + n2, y2 = ab + n3."""
    ct = control
    act = ct.tf2ss(
        ct.tf([1.0], [1.0 / config.actuator_bandwidth, 1.0]), inputs="u" + s, outputs="fs" + s, name="act" + s
    )
    wroad = ct.ss([], [], [], [[config.road_weight]], inputs="d1" + s, outputs="r" + s, name="Wroad" + s)
    wact = ct.tf2ss(
        ct.tf([config.act_weight_gain, config.act_weight_gain * config.act_weight_zero], [1.0, config.act_weight_pole]),
        inputs="u" + s,
        outputs="e1" + s,
        name="Wact" + s,
    )
    handling = _lead(ct, config.handling_gain, config.handling_zero, config.handling_pole)
    comfort = _lead(ct, config.comfort_gain, config.comfort_zero, config.comfort_pole)
    wsd = ct.tf2ss(config.beta / handling, inputs="sd" + s, outputs="e3" + s, name="Wsd" + s)
    wab = ct.tf2ss((1.0 - config.beta) / comfort, inputs="ab" + s, outputs="e2" + s, name="Wab" + s)
    wd2 = ct.ss([], [], [], [[config.sd_noise]], inputs="d2" + s, outputs="n2" + s, name="Wd2" + s)
    wd3 = ct.ss([], [], [], [[config.ab_noise]], inputs="d3" + s, outputs="n3" + s, name="Wd3" + s)
    sdmeas = ct.summing_junction(["sd" + s, "n2" + s], "y1" + s, name="sdmeas" + s)
    abmeas = ct.summing_junction(["ab" + s, "n3" + s], "y2" + s, name="abmeas" + s)
    return [act, wroad, wact, wsd, wab, wd2, wd3, sdmeas, abmeas]


def generalized_plant(config: Config, plant: "PlantConfig | ExamplePlant"):
    """The example's interconnection ``qcaric`` for ``plant``: inputs d1 d2 d3 u, outputs e1 e2 e3 y1 y2.

    A python-control StateSpace (u in kN, y1 in m, y2 in m/s^2). States: the quarter car in xi = x - E_1 z_r
    (module docstring), ActNom, Wact, Wab, Wsd.
    """
    ct = _control()
    A, b, E = plant_matrices(plant)
    E0, E1 = E[:, [0]], E[:, [1]]  # (4, 1) each
    B = np.hstack([A @ E1 + E0, b[:, None] * FORCE_UNIT_N])  # (4, 2): inputs r (m), fs (kN)
    C = np.vstack([[1.0, 0.0, -1.0, 0.0], A[1, :]])  # (2, 4): sd, ab
    D = np.vstack([[0.0, 0.0], [(A @ E1)[1, 0], b[1] * FORCE_UNIT_N]])  # (2, 2)
    qcar = ct.ss(A, B, C, D, inputs=["r", "fs"], outputs=["sd", "ab"], name="qcar")
    P = ct.interconnect(
        [qcar, *_corner_blocks(ct, config)],
        inplist=["d1", "d2", "d3", "u"],
        outlist=["e1", "e2", "e3", "y1", "y2"],
        name="qcaric",
    )
    return ct.ss(P.A, P.B, P.C, P.D, inputs=P.input_labels, outputs=P.output_labels, name="qcaric")


@dataclass(frozen=True)
class VehicleModel:
    """What a whole-vehicle design reads of a half or full car (hashable, so that a design is cached by it): the
    nominal linear model dx/dt = A x + B u + E w of ``tsfnn.vehicles`` (x = [q, dq], u one force per corner in N,
    w = [z_r_c, dz_r_c per corner]) and the corner maps over q: ``J_a`` (the suspension travel z_s_c - z_u_c) and
    ``J_s`` (the chassis point above corner c). Nested tuples of floats; :meth:`arrays` gives them as arrays."""

    corners: tuple[str, ...]
    A: tuple
    B: tuple
    E: tuple
    J_a: tuple
    J_s: tuple

    @classmethod
    def of(cls, vehicle) -> "VehicleModel":
        """From a plant with the vehicle interface (``linear_model()``, ``J_a``, ``J_s``, ``corner_names``), read
        before any fault: ``tsfnn.sim`` builds the controller on the plant as compiled, with its nominal values."""
        A, B, E = vehicle.linear_model()
        tup = lambda m: tuple(map(tuple, np.asarray(m, dtype=float).tolist()))  # noqa: E731
        return cls(tuple(vehicle.corner_names), tup(A), tup(B), tup(E), tup(vehicle.J_a), tup(vehicle.J_s))

    def arrays(self) -> tuple[np.ndarray, ...]:
        """A, B, E, J_a, J_s as float arrays."""
        return tuple(np.array(m, dtype=float) for m in (self.A, self.B, self.E, self.J_a, self.J_s))


def generalized_vehicle_plant(config: Config, model: VehicleModel):
    """The example's interconnection lifted to a whole half or full car (module docstring, "The whole vehicle").

    Inputs d1_c (every corner's road), d2_c, d3_c (every corner's noises), u_c (every actuator, kN), in that order;
    outputs e1_c, e2_c, e3_c, y1_c (every corner's travel, m), y2_c (the body acceleration above every corner,
    m/s^2); c in ``model.corners`` order within each group. States: the vehicle in xi = x - E_1 z_r, then each
    corner's ActNom, Wact, Wab, Wsd.
    """
    ct = _control()
    A, Bu, E, J_a, J_s = model.arrays()
    n, corners = A.shape[0] // 2, model.corners
    E0, E1 = E[:, 0::2], E[:, 1::2]  # (2 n, n_c) each: z_r_c and dz_r_c
    B = np.hstack([A @ E1 + E0, Bu * FORCE_UNIT_N])  # (2 n, 2 n_c): inputs r_c (m), fs_c (kN)
    zero = np.zeros_like(J_a)
    C = np.vstack([np.hstack([J_a, zero]), J_s @ A[n:]])  # (2 n_c, 2 n): sd_c, ab_c
    D = np.vstack([np.zeros((len(corners), B.shape[1])), J_s @ B[n:]])  # J_s E[n:] = 0: no road in ab_c but A E1
    s = [f"_{c}" for c in corners]
    car = ct.ss(
        A,
        B,
        C,
        D,
        inputs=[f"r{c}" for c in s] + [f"fs{c}" for c in s],
        outputs=[f"sd{c}" for c in s] + [f"ab{c}" for c in s],
        name="car",
    )
    blocks = [b for c in s for b in _corner_blocks(ct, config, c)]
    group = lambda *names: [f"{name}{c}" for name in names for c in s]  # noqa: E731
    P = ct.interconnect(
        [car, *blocks], inplist=group("d1", "d2", "d3", "u"), outlist=group("e1", "e2", "e3", "y1", "y2"), name="carc"
    )
    return ct.ss(P.A, P.B, P.C, P.D, inputs=P.input_labels, outputs=P.output_labels, name="carc")


@dataclass(frozen=True)
class Synthesis:
    """A verified H-infinity controller of a generalized plant."""

    K: object  # python-control StateSpace, inputs y (nmeas), output u (ncon)
    gamma_min: float  # smallest gamma sb10ad accepted in the bisection (within gamma_rtol)
    gamma_design: float  # the gamma K was computed for, (1 + gamma_margin) gamma_min
    gamma_achieved: float  # ||T_{w -> e}||_inf of the closed loop P * K, by python-control's linfnorm
    closed_loop_poles: np.ndarray  # (n_P + n_K,) complex


def _closed_loop(ct, P, K, nmeas: int, ncon: int):
    """T_{w -> e} of P with u = K y, built by python-control (not by sb10ad)."""
    n_w, n_e = P.ninputs - ncon, P.noutputs - nmeas
    Pn = ct.ss(P.A, P.B, P.C, P.D, inputs=[f"w{i}" for i in range(n_w)] + [f"u{i}" for i in range(ncon)],
               outputs=[f"e{i}" for i in range(n_e)] + [f"y{i}" for i in range(nmeas)], name="P")  # fmt: skip
    Kn = ct.ss(K.A, K.B, K.C, K.D, inputs=[f"y{i}" for i in range(nmeas)], outputs=[f"u{i}" for i in range(ncon)],
               name="K")  # fmt: skip
    return ct.interconnect([Pn, Kn], inplist=[f"w{i}" for i in range(n_w)], outlist=[f"e{i}" for i in range(n_e)])


def _try(ct, slycot, P, nmeas: int, ncon: int, gamma: float):
    """The central controller of sb10ad for ``gamma`` and its verified closed loop, or None if gamma is too small."""
    n, m, p = P.nstates, P.ninputs, P.noutputs
    try:
        out = slycot.sb10ad(n, m, p, ncon, nmeas, gamma, P.A, P.B, P.C, P.D, job=4)
    except (slycot.exceptions.SlycotArithmeticError, ValueError):
        return None
    _, Ak, Bk, Ck, Dk = out[:5]
    K = ct.ss(Ak, Bk, Ck, Dk)
    cl = _closed_loop(ct, P, K, nmeas, ncon)
    poles = np.linalg.eigvals(cl.A)
    if not np.all(poles.real < 0):
        return None
    norm = float(ct.linfnorm(cl)[0])
    if not norm <= gamma * (1.0 + 1e-6):
        return None
    return K, norm, poles


def synthesize(P, nmeas: int, ncon: int, *, gamma_margin: float = 0.01, gamma_rtol: float = 1e-3) -> Synthesis:
    """Bisection on gamma with sb10ad in fixed-gamma mode; every accepted controller verified by linfnorm.

    A gamma is accepted when sb10ad returns a controller, the closed loop (python-control's interconnection) is
    stable and its H-infinity norm does not exceed gamma. The bracket starts at [0, 1] and doubles its upper end
    until it is accepted; it is halved until (hi - lo) / hi <= gamma_rtol.
    """
    ct = _control()
    import slycot

    lo, hi = 0.0, 1.0
    while _try(ct, slycot, P, nmeas, ncon, hi) is None:
        lo, hi = hi, 2.0 * hi
        if hi > 1e8:
            raise ValueError("no stabilising H-infinity controller for gamma up to 1e8")
    while hi - lo > gamma_rtol * hi:
        mid = 0.5 * (lo + hi)
        if _try(ct, slycot, P, nmeas, ncon, mid) is None:
            lo = mid
        else:
            hi = mid
    gamma_design = (1.0 + gamma_margin) * hi
    found = _try(ct, slycot, P, nmeas, ncon, gamma_design)
    if found is None:  # accepted at hi, so a larger gamma is feasible too; numerical trouble if not
        raise ValueError(f"sb10ad accepted gamma = {hi:.6g} but not {gamma_design:.6g}")
    K, norm, poles = found
    return Synthesis(K=K, gamma_min=hi, gamma_design=gamma_design, gamma_achieved=norm, closed_loop_poles=poles)


@dataclass(frozen=True)
class HinfDesign:
    """The design of the module docstring."""

    P: object  # generalized plant (python-control StateSpace)
    synthesis: Synthesis  # full-order controller, verified
    K: object  # the controller used (full or reduced), y = [sd (m), ab (m/s^2)] -> u (kN)
    gamma_K: float  # closed-loop norm with K (= synthesis.gamma_achieved at full order)
    controller: object  # continuous ActNom K in N: y -> fs (N), the law the loop runs (discretised)

    @property
    def order(self) -> int:
        return int(self.K.nstates)


@functools.lru_cache(maxsize=32)
def design(config: Config, plant: "PlantConfig | ExamplePlant") -> HinfDesign:
    """Synthesise the H-infinity controller of the module docstring on the nominal ``plant``.

    A pure function of its two frozen arguments, cached in the process (a synthesis takes about 2-3 s: some 12
    sb10ad calls of the bisection, each verified): the cases of a batch that share a design pay for it once per
    worker. The returned design is shared: do not modify its arrays.
    """
    return _design(config, generalized_plant(config, plant), nmeas=2, ncon=1)


@functools.lru_cache(maxsize=8)
def design_vehicle(config: Config, model: VehicleModel) -> HinfDesign:
    """The whole-vehicle design (module docstring, "The whole vehicle") on ``model`` (:meth:`VehicleModel.of`);
    cached as :func:`design` (the full car's synthesis takes about 3 s). K: y = [sd_c..., ab_c...] -> u_c (kN)."""
    n_c = len(model.corners)
    return _design(config, generalized_vehicle_plant(config, model), nmeas=2 * n_c, ncon=n_c)


def _design(config: Config, P, nmeas: int, ncon: int) -> HinfDesign:
    """Synthesis on the generalized plant P, the order reduction asked, ActNom (in N) on every control output."""
    ct = _control()
    syn = synthesize(P, nmeas=nmeas, ncon=ncon, gamma_margin=config.gamma_margin, gamma_rtol=config.gamma_rtol)
    K, gamma_K = syn.K, syn.gamma_achieved
    if config.order and config.order < K.nstates:
        try:
            K = ct.balred(K, config.order)
        except ValueError as err:
            raise ConfigError("controller.order", f"balanced truncation to {config.order} failed: {err}") from None
        cl = _closed_loop(ct, P, K, nmeas, ncon)
        if not np.all(np.linalg.eigvals(cl.A).real < 0):
            raise ConfigError(
                "controller.order",
                f"the controller reduced to order {config.order} does not stabilise the design plant "
                f"(full order {syn.K.nstates})",
            )
        gamma_K = float(ct.linfnorm(cl)[0])
    act = ct.tf2ss(ct.tf([FORCE_UNIT_N], [1.0 / config.actuator_bandwidth, 1.0]))
    if ncon > 1:  # one ActNom per actuator
        act = ct.append(*[act] * ncon)
    law = ct.series(ct.ss(K.A, K.B, K.C, K.D), act)  # y -> fs (N)
    return HinfDesign(P=P, synthesis=syn, K=K, gamma_K=gamma_K, controller=law)


def law_step(Ad, Bd, Cd, Dd, xk: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, float]:
    """One control period of the discrete law, as written: (xk(k+1), u(k)) = (Ad xk + Bd y, Cd xk + Dd y).

    The reference :class:`HinfController` is tested equal to (tests/test_controller_hinf.py).
    """
    return Ad @ xk + Bd @ y, float(Cd[0] @ xk + Dd[0] @ y)


class HinfController(Controller):
    """The discrete law (:func:`law_step`), one matrix-vector product per control period:

        [xk(k+1); u(k)] = M [xk(k); y(k)],  M = [[Ad, Bd], [Cd, Dd]],  y(k) = [z_s - z_u, (dz_s(k) - dz_s(k-1)) / T]

    (sd in m, ab in m/s^2, u in N; Dd = 0 here, since ActNom makes the law strictly proper).

    With numba (``tsfnn.numba_switch.NUMBA``), ``compute`` is the compiled
    :func:`tsfnn.controllers.linear_kernel.linear_step` with this
    law's arrays bound (y = My x + Md (x - x_prev) / T with My, Md the rows of :data:`MEASURE`), and the ideal loop
    runs compiled whole around the same step (:meth:`compiled_kernel`): bit for bit the Python loop's rows. The
    20 s paper run then costs 1.00-1.06x the bare ``mj_step`` loop (``benchmarks/controllers.py hinf``, load
    5.7-1.1; the Python loop with the numpy law 2.15x at load 5.7, 1.85x quiet; docs/speed.md): the time is the
    physics, the law's some 120 multiply-adds a period cost about 0.1 us. Without numba, ``compute`` is
    :meth:`compute_numpy`, the reference the kernel is tested equal to (within rounding: BLAS sums in another
    order): two buffers of n + 2 entries, [xk, sd, ab]; the period's y is written into the current one, and
    ``numpy.dot(M, current, out=...)`` writes [xk(k+1), u(k)] into the first n + 1 entries of the other, which
    becomes the current one (its last two entries are the next period's y).
    """

    signal_names = ("sd_m", "ab_mps2")

    def __init__(self, hinf: HinfDesign, control_period: float):
        ct = _control()
        self.design = hinf
        self.period = float(control_period)
        d = ct.c2d(hinf.controller, self.period, method="zoh")
        self.Ad, self.Bd, self.Cd, self.Dd = (np.asarray(m, dtype=float) for m in (d.A, d.B, d.C, d.D))
        self._n = n = self.Ad.shape[0]
        self._M = np.block([[self.Ad, self.Bd], [self.Cd, self.Dd]])  # (n + 1, n + 2)
        self._bufs = (np.zeros(n + 2), np.zeros(n + 2))  # [xk (n), sd, ab] each
        self._outs = tuple(b[: n + 1] for b in self._bufs)  # where the product [xk(k+1), u(k)] is written
        self._kernel = None
        self.backend = "numpy"
        if NUMBA.wanted(RUN_PERIODS.get()):  # a run long enough to be worth numba's start-up (tsfnn.numba_switch)
            from .. import _numba  # only here: numba is imported when a controller with a kernel is built
            from . import linear_kernel

            My, Md = MEASURE
            self._kernel = linear_kernel.linear_kernel(self.Ad, self.Bd, self.Cd[0], self.Dd[0], My, Md, self.period)
            _numba.warm_kernel(self._kernel)
            self.compute = self._bound = functools.partial(linear_kernel.linear_step, *self._kernel)
            self.backend = "numba"
        self.reset()

    def compiled_kernel(self):
        """The law's arrays (a :class:`tsfnn.controllers.linear_kernel.Linear`) when ``compute`` is the compiled step
        itself, else None:
        ``tsfnn.sim`` then may run its ideal loop compiled whole around it; ``signals()`` and ``xk`` read the same
        arrays after it."""
        return self._kernel if self._kernel is not None and self.compute is self._bound else None

    @property
    def xk(self) -> np.ndarray:
        """The controller state for the next period, (n,) (a copy)."""
        if self._kernel is not None:
            return self._kernel.xc.copy()
        return self._bufs[self._cur][: self._n].copy()

    def reset(self) -> None:
        if self._kernel is not None:
            from .linear_kernel import reset_linear

            reset_linear(self._kernel)
        for b in self._bufs:
            b[:] = 0.0
        self._cur = 0
        self._v_prev = None
        self._sd = self._ab = 0.0

    def compute_numpy(self, t: float, x: np.ndarray, u_prev: float) -> float:
        """``compute`` without numba: the law in numpy (the class docstring)."""
        n, cur = self._n, self._cur
        z = self._bufs[cur]
        z_s, v, z_u, _ = x.tolist()
        z[n] = sd = z_s - z_u  # m
        z[n + 1] = ab = 0.0 if self._v_prev is None else (v - self._v_prev) / self.period  # m/s^2
        self._v_prev = v
        nxt = 1 - cur
        np.dot(self._M, z, out=self._outs[nxt])  # [xk(k+1), u(k)] into the other buffer
        self._cur = nxt
        self._sd, self._ab = sd, ab
        return float(self._bufs[nxt][n])

    compute = compute_numpy

    def signals(self) -> np.ndarray:
        if self._kernel is not None:
            return self._kernel.sig.copy()
        return np.array((self._sd, self._ab))


class HinfVehicleController(Controller):
    """The whole-vehicle law (module docstring, "The whole vehicle"): a discrete state space at the control period,

        xk(k+1) = Ad xk(k) + Bd y(k),  u(k) = Cd xk(k) + Dd y(k),  y(k) = [sd_c(k)..., ab_c(k)...],

    with sd_c = z_s_c - z_u_c (m) and ab_c = (dz_s_c(k) - dz_s_c(k-1)) / T (m/s^2, 0 at the first call) of each
    corner (``vehicle.corner_states``: the chassis point above the wheel), u one force per actuator (N).

    Args:
        hinf: the design (:func:`design_vehicle`).
        control_period: s.
        corner_states: x -> (n_corners, 4) [z_s_c, dz_s_c, z_u_c, dz_u_c] (the plant's ``corner_states``).
        corners: the corner names, which suffix the signal names.
    """

    def __init__(self, hinf: HinfDesign, control_period: float, corner_states, corners: tuple[str, ...]):
        ct = _control()
        self.design = hinf
        self.period = float(control_period)
        self.corner_states = corner_states
        d = ct.c2d(hinf.controller, self.period, method="zoh")
        self.Ad, self.Bd, self.Cd, self.Dd = (np.asarray(m, dtype=float) for m in (d.A, d.B, d.C, d.D))
        self.signal_names = tuple(f"{name}_{c}" for c in corners for name in HinfController.signal_names)
        self.reset()

    def reset(self) -> None:
        self.xk = np.zeros(self.Ad.shape[0])
        self._v_prev = None
        self._y = np.zeros(self.Bd.shape[1])

    def compute(self, t: float, x: np.ndarray, u_prev) -> np.ndarray:
        xs = self.corner_states(x)  # (n_corners, 4)
        v = xs[:, 1]
        ab = np.zeros_like(v) if self._v_prev is None else (v - self._v_prev) / self.period
        self._v_prev = v
        self._y = y = np.concatenate([xs[:, 0] - xs[:, 2], ab])
        self.xk, u = self.Ad @ self.xk + self.Bd @ y, self.Cd @ self.xk + self.Dd @ y
        return u

    def signals(self) -> np.ndarray:
        """[sd_c, ab_c] of each corner in turn (``signal_names``), as :class:`~tsfnn.controllers.base.PerCorner`."""
        return self._y.reshape(2, -1).T.ravel()


def build(config: Config, plant, control_period: float) -> HinfController:
    return HinfController(design(config, plant), control_period)


def build_vehicle(config: Config, vehicle, control_period: float) -> HinfVehicleController:
    """The whole-vehicle design on a half or full car (``design = "vehicle"``), given the plant itself (tsfnn.sim)."""
    model = VehicleModel.of(vehicle)
    return HinfVehicleController(design_vehicle(config, model), control_period, vehicle.corner_states, model.corners)
