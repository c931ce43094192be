"""Whether MuJoCo's sleeping would make a pack's held cases free: bit for bit, and what a sleeping case costs.

    python benchmarks/pack_sleep.py [--cases 16] [--steps 4000] [--repeats 3]

A pack's stopped case is held (``tsfnn._numba``: its qpos and qvel written back every step), so it costs its physics
until the pack ends. MuJoCo's sleeping (``mjENBL_SLEEP``) could skip its trees. K paper quarter cars
(models/quarter_car.xml, Table 1) are packed by ``tsfnn.pack.pack_models``, each at its own state under its own road
(written every step), and stepped three ways for ``--steps`` steps of 0.5 ms (RK4 and Euler):

1. sleep off, against sleep on with every tree's policy ``mjSLEEP_NEVER``: every number of the data compared bit for
   bit (qpos, qvel, qacc, qacc_warmstart, sensordata);
2. case 3 put to sleep by hand at step 1000 and woken at step 3000 (:func:`put_to_sleep`, :func:`wake`), against
   the run where it never sleeps: the other cases' numbers bit for bit, and how many trees stay asleep; once with
   qacc_smooth zeroed, once without (the RK4 stages then wake the case at once: ``mj_fwdConstraint`` copies the whole
   qacc_smooth into qacc when there are no constraints, a stale one on sleeping dofs gives them a velocity in the
   stages, and ``mj_wake`` wakes a tree whose qvel is not zero bytes; MuJoCo then puts it back to sleep itself
   every ``mjMINAWAKE`` steps, and that sleep's ``mj_forwardSkip(mjSTAGE_POS)`` inside the RK4 step rewrites every
   case's sensordata from the last stage's positions: the others' acceleration rows differ);
3. the cost: K cars with half of them asleep against K/2 cars alone and K cars awake (us a step, best of
   ``--repeats``).

Putting a case's trees to sleep takes: its trees' ``tree_sleep_policy`` ``mjSLEEP_ALLOWED`` (the compiler's
``mjSLEEP_AUTO_NEVER`` for these trees, and ``mjSLEEP_NEVER``, make ``mj_wake`` wake them on the next step), its qvel,
qacc and qacc_smooth zero, its bodies' poses computed at the qpos it sleeps at (``mj_kinematics`` before it sleeps:
a pose that does not match its qpos wakes it), ``tree_asleep`` a cycle of its trees, then ``mj_updateSleep``
(exported by the library, not by the Python bindings: called through ctypes here).

Measured (mujoco 4.2.0, 16 and 64 cars): 1 and 2 hold bit for bit (with qacc_smooth zeroed), but a sleeping case
costs 0.85 to 0.96 of an awake one with RK4 and 1.3 to 1.5 with Euler, so a pack's held cases are held, not put to
sleep. ``perf`` (64 cars, 32 asleep, against 32 alone): ``mj_kinematics`` still computes every sleeping body's pose to
compare it with the stored one (the test that wakes a moved tree), ``mj_rnePostConstraint`` passes over every body,
the RK4 stages copy and integrate the whole state, and the sleep filter adds ``mj_sleepState`` per actuator and
sensor and the byte tests of ``mj_wake`` per sleeping tree (MuJoCo's source at its repository's head); the quarter
car's three dofs a case leave little else to skip.
"""

from __future__ import annotations

import argparse
import ctypes
import glob
import os
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from tsfnn.config import PlantConfig, SimConfig  # noqa: E402
from tsfnn.pack import pack_models  # noqa: E402
from tsfnn.plant import MODEL_PATH, QuarterCar  # noqa: E402

NEVER, ALLOWED = int(mujoco.mjtSleepPolicy.mjSLEEP_NEVER), int(mujoco.mjtSleepPolicy.mjSLEEP_ALLOWED)
JOINTS = ("road_z", "wheel_z", "chassis_z")
SLEEPER = 3  #: the case put to sleep in 2.
_LIB = ctypes.CDLL(glob.glob(os.path.join(os.path.dirname(mujoco.__file__), "libmujoco.so*"))[0])
for _f in ("mj_updateSleep", "mj_kinematics"):
    getattr(_LIB, _f).argtypes = [ctypes.c_void_p, ctypes.c_void_p]


def build(k: int, integrator: int, sleep: bool):
    """A pack of ``k`` paper quarter cars, with sleeping on (every tree mjSLEEP_NEVER) or off, and its data at
    each car's own state."""
    pack = pack_models(MODEL_PATH, [QuarterCar(PlantConfig(), SimConfig()).model for _ in range(k)])
    m = pack.model
    m.opt.integrator = integrator
    if sleep:
        m.opt.enableflags |= int(mujoco.mjtEnableBit.mjENBL_SLEEP)
        m.tree_sleep_policy[:] = NEVER
    d = mujoco.MjData(m)
    rng = np.random.default_rng(1)
    for c in range(k):
        for j in JOINTS[1:]:
            d.qpos[pack.qpos[c][j]] = rng.normal(0.0, 0.01)  # m
            d.qvel[pack.dof[c][j]] = rng.normal(0.0, 0.1)  # m/s
    return pack, d


def trees(pack, c: int) -> list[int]:
    m = pack.model
    return sorted({int(m.body_treeid[m.jnt_bodyid[m.joint(f"c{c}/{j}").id]]) for j in JOINTS})


def put_to_sleep(pack, d, cases, smooth: bool = True) -> None:
    """Put ``cases`` to sleep at rest at qpos0 (``smooth``: qacc_smooth zeroed too)."""
    m = pack.model
    for c in cases:
        dofs = [pack.dof[c][j] for j in JOINTS]
        for j in JOINTS:
            d.qpos[pack.qpos[c][j]] = m.qpos0[pack.qpos[c][j]]
        for field in (d.qvel, d.qacc, d.qacc_warmstart) + ((d.qacc_smooth,) if smooth else ()):
            field[dofs] = 0.0
        m.tree_sleep_policy[trees(pack, c)] = ALLOWED
    _LIB.mj_kinematics(m._address, d._address)
    for c in cases:
        t = trees(pack, c)
        d.tree_asleep[t] = t[1:] + t[:1]
    _LIB.mj_updateSleep(m._address, d._address)


def wake(pack, d, c: int) -> None:
    t = trees(pack, c)
    d.tree_asleep[t] = -(1 + mujoco.mjMINAWAKE)
    pack.model.tree_sleep_policy[t] = NEVER
    _LIB.mj_updateSleep(pack.model._address, d._address)


def roads(k: int, steps: int):
    """Each case's road (m) and its rate (m/s): sines of their own frequencies and phases."""
    t = np.arange(steps)[:, None] * SimConfig().dt
    z = 0.01 * np.sin(2 * np.pi * (1 + 0.3 * np.arange(k))[None, :] * t + np.arange(k)[None, :])
    return z, np.gradient(z, SimConfig().dt, axis=0)


def trajectory(k: int, steps: int, integrator: int, sleep: bool, sleeper: str = ""):
    """Rows of (qpos, qvel, qacc, qacc_warmstart, sensordata) per step, and the steps case SLEEPER slept; ``sleeper``
    "smooth" or "stale": case SLEEPER asleep from step 1000 to 3000 (its road not written meanwhile)."""
    pack, d = build(k, integrator, sleep)
    z, dz = roads(k, steps)
    slept, rows = 0, []
    for i in range(steps):
        if sleeper and i == 1000:
            put_to_sleep(pack, d, [SLEEPER], smooth=sleeper == "smooth")
        if sleeper and i == 3000:
            wake(pack, d, SLEEPER)
        for c in range(k):
            if not (sleeper and c == SLEEPER and 1000 <= i < 3000):
                d.qpos[pack.qpos[c]["road_z"]], d.qvel[pack.dof[c]["road_z"]] = z[i, c], dz[i, c]
        mujoco.mj_step(pack.model, d)
        rows.append(np.concatenate([d.qpos, d.qvel, d.qacc, d.qacc_warmstart, d.sensordata]))
        slept += bool(sleeper) and all(d.tree_asleep[t] >= 0 for t in trees(pack, SLEEPER))
    return pack, np.array(rows), slept


def columns(pack, cases) -> np.ndarray:
    """The columns of :func:`trajectory`'s rows that belong to ``cases``."""
    m = pack.model
    cols = [pack.qpos[c][j] for c in cases for j in JOINTS]
    cols += [m.nq + s * m.nv + pack.dof[c][j] for s in range(3) for c in cases for j in JOINTS]
    for i in range(m.nsensor):
        if int(m.sensor(i).name.split("/")[0][1:]) in cases:
            cols += [m.nq + 3 * m.nv + int(m.sensor_adr[i]) + j for j in range(int(m.sensor_dim[i]))]
    return np.array(cols)


def _loop_s(k: int, asleep, sleep: bool, integrator: int, steps: int) -> float:
    pack, d = build(k, integrator, sleep)
    if asleep:
        put_to_sleep(pack, d, asleep)
    awake = [c for c in range(k) if c not in asleep]
    q = np.array([pack.qpos[c]["road_z"] for c in awake])
    v = np.array([pack.dof[c]["road_z"] for c in awake])
    z = 0.01 * np.sin(np.arange(steps) * 0.01)
    t0 = time.perf_counter()
    for zk in z:
        d.qpos[q] = zk
        d.qvel[v] = 0.0
        mujoco.mj_step(pack.model, d)
    assert d.ntree_awake == pack.model.ntree - 3 * len(asleep)
    return time.perf_counter() - t0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", type=int, default=16)
    ap.add_argument("--steps", type=int, default=4000)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args(argv)
    if args.steps <= 3000 or args.cases <= SLEEPER:
        ap.error(
            f"--steps must be more than 3000 and --cases more than {SLEEPER}: "
            f"case {SLEEPER} sleeps from step 1000 to 3000"
        )
    k, steps = args.cases, args.steps
    print(f"load average {os.getloadavg()[0]:.2f}; mujoco {mujoco.__version__}; {k} quarter cars, {steps} steps")
    for name in ("RK4", "EULER"):
        integ = int(getattr(mujoco.mjtIntegrator, f"mjINT_{name}"))
        pack, ref, _ = trajectory(k, steps, integ, sleep=False)
        _, on, _ = trajectory(k, steps, integ, sleep=True)
        print(f"{name}: sleep on (every tree mjSLEEP_NEVER) bit for bit sleep off: {np.array_equal(on, ref)}")
        others = columns(pack, [c for c in range(k) if c != SLEEPER])
        for how in ("smooth", "stale"):
            _, out, slept = trajectory(k, steps, integ, sleep=True, sleeper=how)
            same = np.array_equal(out[:, others], ref[:, others])
            print(
                f"{name}: case {SLEEPER} asleep by hand ({how} qacc_smooth): the others bit for bit: {same}; "
                f"it slept {slept} of the 2000 steps"
            )
        half = list(range(0, k, 2))
        runs = {"all awake": (k, [], False), "half asleep": (k, half, True), "half alone": (k - len(half), [], False)}
        best = {key: min(_loop_s(*cfg, integ, steps) for _ in range(args.repeats)) for key, cfg in runs.items()}
        us = {key: s / steps * 1e6 for key, s in best.items()}
        held_us = (us["all awake"] - us["half alone"]) / len(half)
        asleep_us = (us["half asleep"] - us["half alone"]) / len(half)
        print(
            f"{name}: us a step: {k} awake {us['all awake']:.2f}, {k} with {len(half)} asleep {us['half asleep']:.2f}, "
            f"{k - len(half)} alone {us['half alone']:.2f}: a case costs {held_us:.2f} us a step awake, "
            f"{asleep_us:.2f} asleep"
        )
    print(f"load average {os.getloadavg()[0]:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
