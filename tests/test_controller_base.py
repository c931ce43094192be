"""The controller interface (tsfnn.controllers.base): the road preview hook and what the loop calls when."""

from __future__ import annotations

import numpy as np

from tsfnn.config import experiment_from_mapping
from tsfnn.controllers.base import Controller
from tsfnn.road import make_road
from tsfnn.sim import simulate

X0 = [0.02, 0.02, 0.02, 0.02]  # the paper's initial state (m, m/s, m, m/s)

ROCK = {"type": "bump", "start": 0.1, "height": 0.03, "length": 0.3, "speed": 20.0}


def _config(duration=0.2):
    return experiment_from_mapping(
        {"controller": {"type": "passive"}, "sim": {"duration": duration, "initial_state": X0}, "road": ROCK}
    )


class _Previewing(Controller):
    """Zero force; records the calls and the road it is shown 5 ms ahead at every control step."""

    def __init__(self):
        self.calls = []
        self.seen = []
        self.road_ahead = None

    def reset(self):
        self.calls.append("reset")

    def attach_road(self, road_ahead):
        self.calls.append("attach_road")
        self.road_ahead = road_ahead

    def compute(self, t, x, u_prev):
        if self.calls[-1] != "compute":
            self.calls.append("compute")
        self.seen.append((t, *self.road_ahead(t, np.array([0.0, 0.005]))))
        return 0.0


def test_attach_road_is_called_once_after_reset_with_the_profile_ahead():
    cfg = _config()
    c = _Previewing()
    traj = simulate(cfg, controller=c)
    assert c.calls == ["reset", "attach_road", "compute"]
    road = make_road(cfg.road)
    t = np.array([s[0] for s in c.seen])
    z = np.array([s[1] for s in c.seen])
    dz = np.array([s[2] for s in c.seen])
    z_want, dz_want = road.sample(t[:, None] + np.array([0.0, 0.005]))
    # linear interpolation between the physics steps: exact on them up to the rounding of t + tau
    np.testing.assert_allclose(z, z_want, rtol=0, atol=1e-12)
    np.testing.assert_allclose(dz, dz_want, rtol=0, atol=1e-9)
    # tau = 0 is the road the loop writes under the wheel at that row
    every = cfg.sim.control_every
    np.testing.assert_array_equal(z[:, 0], traj["z_r"][::every])
    assert np.any(z[:, 1] != z[:, 0])  # the preview sees the rock before the wheel does


def test_a_controller_with_the_hook_runs_the_same_trajectory_as_one_without():
    cfg = _config()
    with_hook = simulate(cfg, controller=_Previewing())
    without = simulate(cfg)  # the passive controller: no attach_road
    for name in without.column_names:
        assert with_hook[name].tobytes() == without[name].tobytes(), name


def test_importing_the_controllers_loads_neither_mujoco_nor_numba_nor_the_law():
    import os
    import subprocess
    import sys

    code = (
        "import sys, tsfnn.controllers, tsfnn.controllers.base; "
        "heavy = ('mujoco', 'numba', 'tsfnn.controllers.fuzzy_neural.controller', 'tsfnn._numba'); "
        "print(sorted(m for m in heavy if m in sys.modules))"
    )
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=root).stdout
    assert out.strip() == "[]"


# ------------------------------------------------------------------ the declared protocol


def test_the_protocol_gives_a_subclass_its_optional_members_and_accepts_a_duck_typed_object():

    class Mine(Controller):
        def compute(self, t, x, u_prev):
            return 1.0

    class Duck:  # no base class: compute alone is the contract
        def compute(self, t, x, u_prev):
            return 2.0

    mine = Mine()
    mine.reset()
    mine.close()
    assert mine.signal_names == () and mine.signals().shape == (0,)
    assert isinstance(mine, Controller)
    assert not isinstance(
        Duck(), Controller
    )  # the protocol names the optional members too; the loop does not need them
    cfg = experiment_from_mapping({"sim": {"duration": 0.01}})
    assert np.all(simulate(cfg, controller=Duck())["u_cmd"] == 2.0)


CLOSING = """
CLOSED = []

class Closing:
    def __init__(self, params, plant, control_period):
        self.raise_at = params.get("raise_at", -1.0)

    def compute(self, t, x, u_prev):
        if 0 <= self.raise_at <= t:
            raise RuntimeError("boom")
        return 0.0

    def close(self):
        CLOSED.append(1)
"""


def test_a_run_closes_the_controller_it_built_once_also_after_a_failure_and_never_one_it_was_given(tmp_path):
    import sys

    (tmp_path / "closing_ctl.py").write_text(CLOSING)
    sys.path.insert(0, str(tmp_path))
    try:
        import closing_ctl

        ok = experiment_from_mapping({"sim": {"duration": 0.02}, "controller": {"type": "closing_ctl:Closing"}})
        assert simulate(ok).divergence is None and closing_ctl.CLOSED == [1]
        bad = experiment_from_mapping(
            {"sim": {"duration": 0.02}, "controller": {"type": "closing_ctl:Closing", "raise_at": 0.005}}
        )
        assert "RuntimeError" in simulate(bad).divergence.reason and closing_ctl.CLOSED == [1, 1]
        given = closing_ctl.Closing({}, None, 0.001)
        simulate(ok, controller=given)
        assert closing_ctl.CLOSED == [1, 1]  # the caller's object: the caller closes it
    finally:
        sys.path.remove(str(tmp_path))
        sys.modules.pop("closing_ctl", None)
