"""A kernel kind registered from outside tsfnn runs in the compiled loop (tsfnn._numba.register_kernel), bit for
bit the Python loop around the same law."""

from collections import namedtuple

import numpy as np
import pytest

pytest.importorskip("numba")
import numba  # noqa: E402

from tsfnn import _numba  # noqa: E402
from tsfnn.config import experiment_from_mapping  # noqa: E402
from tsfnn.sim import Simulation  # noqa: E402

pytestmark = pytest.mark.skipif(bool(_numba.loop_unavailable()), reason="no compiled loop here")

#: a skyhook as a kernel: gain (1,) in N s/m, no signals
Sky = namedtuple("OutsideSky", "gain sig")


@numba.njit(nogil=True)
def sky_step(kern, t, x, u_prev):
    return -kern.gain[0] * x[1]


_numba.register_kernel(Sky, sky_step)


class SkyKernel:
    def __init__(self, gain, offer):
        self.kern = Sky(np.array([gain]), np.zeros(0))
        self.offer = offer

    def compute(self, t, x, u_prev):
        return -self.kern.gain[0] * x[1]

    def compiled_kernel(self):
        return self.kern if self.offer else None


def test_a_registered_kind_runs_compiled_and_equals_the_python_loop_bit_for_bit():
    cfg = experiment_from_mapping(
        {"sim": {"duration": 0.5, "initial_state": [0.02, 0.02, 0.02, 0.02]}, "controller": {"type": "passive"}}
    )
    fast, slow = (
        Simulation(cfg, controller=SkyKernel(2500.0, True)),
        Simulation(cfg, controller=SkyKernel(2500.0, False)),
    )
    assert fast.compiled and not slow.compiled
    fast.run()
    slow.run()
    a, b = fast.trajectory(), slow.trajectory()
    assert np.max(np.abs(a["u"])) > 10.0  # it acted
    for c in a.columns:
        np.testing.assert_array_equal(a[c], b[c], err_msg=c)


def test_an_unregistered_kind_is_not_offered_the_compiled_loop():
    Other = namedtuple("Other", "gain sig")
    ctl = SkyKernel(2500.0, True)
    ctl.kern = Other(np.array([2500.0]), np.zeros(0))
    cfg = experiment_from_mapping({"sim": {"duration": 0.01}})
    with pytest.raises(KeyError):
        _numba.warm_kernel(ctl.kern)
    assert not Simulation(cfg, controller=ctl).compiled


def test_an_outside_kind_never_enters_the_loops_disk_cache():
    # The cache's index pickles each signature's types: an outside kind in it made every later process that lacks
    # the kind's module fail to load the loop (ModuleNotFoundError) on its first compiled run.
    import subprocess
    import sys

    cfg = experiment_from_mapping({"sim": {"duration": 0.01}, "controller": {"type": "passive"}})
    Simulation(cfg, controller=SkyKernel(2500.0, True)).run()
    assert _numba.closed_loop(SkyKernel(1.0, True).kern) is _numba._closed_loop_per_process
    index = _numba._closed_loop._cache._cache_file._load_index()  # loads: no type from this module in it
    assert all("OutsideSky" not in repr(key) for key in index)
    assert any("OutsideSky" in repr(sig) for sig in _numba._closed_loop_per_process.signatures)  # it ran, named so
    code = (
        "from tsfnn.config import load_experiment; from tsfnn.sim import Simulation\n"
        "s = Simulation(load_experiment('experiments/paper.toml', ['sim.duration=0.01']))\n"
        "assert s.compiled; s.run(); print('ok')\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0 and out.stdout.strip() == "ok", out.stderr[-2000:]
