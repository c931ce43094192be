"""Packs: many cases in one MuJoCo model, each case's car its own independent trees.

MuJoCo's cost for one quarter car is mostly per call, not per degree of freedom, so K cars stepped by one
``mj_step`` cost far less than K steps of one car (``benchmarks/pack.py`` prints the figures). A pack is built from
K plants already configured for their cases (``tsfnn.plant.QuarterCar``: its masses, springs, dampers, force limit
written into its compiled model): the model file is attached K times into one :class:`mujoco.MjSpec` with the
prefixes ``c0/``, ``c1/``, ... (``MjSpec.attach``, each copy on a frame of its own at the origin: independent trees),
compiled, and every per-element number of case k's compiled model (``body_*``, ``jnt_*``, ``tendon_*``,
``actuator_*``, ``geom_*``, ``sensor_*``) copied into its prefixed elements. The flat arrays are copied, not the
named views: a two-column field such as ``tendon_lengthspring`` reads the wrong row through a view.

A case in a pack is its own run bit for bit (``tests/test_pack.py``: K cars of other masses, gains and faults,
40,000 RK4 steps each): the trees are independent and MuJoCo's operations on them elementwise or per tree.

This module builds the pack and says where each case lives (:class:`Pack`); stepping a pack in the simulation loop,
batches and vector environments is the next step of the packs work and is not here yet.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import mujoco
import numpy as np

__all__ = ["Pack", "pack_models", "prefix"]

#: Element kinds whose per-element arrays are copied: array-name prefix -> (object type, count attribute).
_KINDS = {
    "body": (mujoco.mjtObj.mjOBJ_BODY, "nbody"),
    "jnt": (mujoco.mjtObj.mjOBJ_JOINT, "njnt"),
    "tendon": (mujoco.mjtObj.mjOBJ_TENDON, "ntendon"),
    "actuator": (mujoco.mjtObj.mjOBJ_ACTUATOR, "nu"),
    "geom": (mujoco.mjtObj.mjOBJ_GEOM, "ngeom"),
    "sensor": (mujoco.mjtObj.mjOBJ_SENSOR, "nsensor"),
}
#: Floating-point arrays that are layout, not physics: the pack's own (frames, addresses) are kept.
_LAYOUT = {"body_pos", "body_quat", "body_ipos", "body_iquat", "jnt_pos", "geom_pos", "geom_quat"}
#: The options every case of a pack must share (one mj_step steps them all).
_SHARED_OPTIONS = ("timestep", "integrator", "gravity", "tolerance", "iterations", "solver")


def prefix(k: int) -> str:
    """The name prefix of case k's elements in a pack: ``c{k}/``."""
    return f"c{k}/"


@dataclass(frozen=True)
class Pack:
    """A compiled pack: the model, and per case the qpos and qvel addresses of each named joint and the actuator
    index of each named actuator (``qpos[case][joint]``, ``dof[case][joint]``, ``ctrl[case][actuator]``)."""

    model: mujoco.MjModel
    qpos: tuple[dict[str, int], ...]
    dof: tuple[dict[str, int], ...]
    ctrl: tuple[dict[str, int], ...]

    def __len__(self) -> int:
        return len(self.qpos)

    def write(self, case: int, model: mujoco.MjModel) -> None:
        """Write ``model``'s numbers (a case's plant changed at run time: a fault) into case ``case``'s elements."""
        _copy_elements(model, self.model, prefix(case))


def _names(model: mujoco.MjModel, obj, count: int) -> list[str]:
    return [mujoco.mj_id2name(model, obj, i) or "" for i in range(count)]


def pack_models(model_path: str | Path, models: Sequence[mujoco.MjModel]) -> Pack:
    """The pack of ``models``, each compiled from ``model_path`` (with any values written into it since).

    Raises ValueError when the models do not share the file's structure (their named elements) or the options one
    step shares (time step, integrator, gravity, solver settings).
    """
    if not models:
        raise ValueError("a pack needs at least one model")
    first = models[0]
    structure = {k: _names(first, obj, getattr(first, n)) for k, (obj, n) in _KINDS.items()}
    for i, m in enumerate(models):
        if {k: _names(m, obj, getattr(m, n)) for k, (obj, n) in _KINDS.items()} != structure:
            raise ValueError(f"case {i}: its model's named elements differ from case 0's; a pack holds one structure")
        for f in _integer_fields(first):  # flags and types (a contact tire's contype): only numbers are per case
            if not np.array_equal(getattr(m, f), getattr(first, f)):
                raise ValueError(f"case {i}: its model's {f} differs from case 0's; a pack holds one structure")
        for opt in _SHARED_OPTIONS:
            if not np.array_equal(getattr(m.opt, opt), getattr(first.opt, opt)):
                raise ValueError(f"case {i}: opt.{opt} differs from case 0's; one step steps every case of a pack")
    spec = mujoco.MjSpec()
    children = [mujoco.MjSpec.from_file(str(model_path)) for _ in models]
    for opt in ("timestep", "integrator", "gravity"):  # the file's, so that attaching it finds no conflict
        setattr(spec.option, opt, getattr(children[0].option, opt))
    for k, child in enumerate(children):
        spec.attach(child, prefix=prefix(k), frame=spec.worldbody.add_frame())
    pack = spec.compile()
    for opt in _SHARED_OPTIONS:
        setattr(pack.opt, opt, getattr(first.opt, opt))
    for k, single in enumerate(models):
        _copy_elements(single, pack, prefix(k))
    mujoco.mj_setConst(pack, mujoco.MjData(pack))
    joints = [n for n in structure["jnt"] if n]
    actuators = [n for n in structure["actuator"] if n]
    return Pack(
        pack,
        tuple({j: int(pack.joint(prefix(k) + j).qposadr[0]) for j in joints} for k in range(len(models))),
        tuple({j: int(pack.joint(prefix(k) + j).dofadr[0]) for j in joints} for k in range(len(models))),
        tuple({a: int(pack.actuator(prefix(k) + a).id) for a in actuators} for k in range(len(models))),
    )


def _integer_fields(model: mujoco.MjModel) -> list[str]:
    """The per-element integer arrays (types, flags, addresses) of the copied kinds."""
    return [
        f
        for f in dir(model)
        if f.startswith(tuple(k + "_" for k in _KINDS))
        and isinstance(getattr(model, f), np.ndarray)
        and getattr(model, f).dtype.kind in "iub"
    ]


def _copy_elements(single: mujoco.MjModel, pack: mujoco.MjModel, pre: str) -> None:
    """Every per-element floating-point number of ``single`` into the elements ``pre + name`` of ``pack``."""
    for kind, (obj, count) in _KINDS.items():
        n = getattr(single, count)
        fields = [f for f in dir(single) if f.startswith(kind + "_") and f not in _LAYOUT]
        arrays = [(getattr(single, f), getattr(pack, f)) for f in fields]
        arrays = [(a, b) for a, b in arrays if isinstance(a, np.ndarray) and a.ndim and a.shape[0] == n]
        for i in range(n):
            name = mujoco.mj_id2name(single, obj, i)
            j = mujoco.mj_name2id(pack, obj, pre + name) if name else -1
            if j < 0:  # the world body (the pack's own), an unnamed element
                continue
            for a, b in arrays:
                if a.dtype.kind == "f":
                    b[j] = a[i]
