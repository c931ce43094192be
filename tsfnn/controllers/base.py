"""The controller interface: what the loop calls, what a controller may offer. No MuJoCo here.

A controller is built as ``Controller(params, plant, control_period)`` (``params`` its frozen config, ``plant`` the
*nominal* :class:`tsfnn.config.PlantConfig`: what a designer knows, not the faulted truth; ``control_period`` in
s). Every control period the loop (:mod:`tsfnn.sim`) calls

    ``compute(t, x, u_prev) -> force``

- ``t``: time, s;
- ``x``: the state vector, for the quarter car ``[z_s, dz_s, z_u, dz_u]`` (m, m/s, m, m/s) as deviations from the
  static equilibrium; a float64 array the controller must neither keep nor modify (the loop reuses it). With
  ``[sensors]`` it is the latest sample the controller may see, not the true state;
- ``u_prev``: the force applied over the last period (N, after saturation; 0 at t = 0);
- returns the force of this period, before saturation (N): a float for a plant with one actuator (the quarter
  car), else one force per actuator (an array of the plant's ``input_names`` order). The loop saturates it at
  +-``plant.u_max`` and holds it for one period (zero-order hold).

Sign convention: u > 0 pushes the chassis up and the wheel down (it stretches the suspension).

Optional:

- ``reset()``: forget all internal state (adaptation, filters); called once before the first ``compute``.
- ``signal_names`` (tuple of str) and ``signals()`` (a float array of that length, the values after the last
  ``compute``): the controller's internals, logged every control period and held between them (recordings,
  ``Trajectory.signals``).
- ``attach_road(road_ahead)``: road preview. If the controller has this method, the loop calls it once, after
  ``reset()`` and before the first ``compute``, with ``road_ahead(t, tau_s) -> (z_r, dz_r)``: the road under the
  wheel at the times ``t + tau_s`` (``tau_s`` an array of s, >= 0 for preview), as two arrays of the shape of
  ``tau_s`` (m, m/s), from the run's road profile: sampled once on the physics time grid from 0 to the run's end
  plus the controller's ``preview_s`` (an optional attribute, s, default 0) and interpolated linearly, so exact at
  the physics step times (the values the loop writes under the wheel) and the last value beyond the table. A
  controller without the method is run exactly as before: the hook changes nothing else.

While :class:`tsfnn.sim.Simulation` builds its controller, :data:`RUN_PERIODS` holds the run's length in control
periods (``RUN_PERIODS.get()``; None outside a Simulation). A controller may choose its implementation by it, never
its law: the T-S FNN runs its grid on numba only for a run long enough to be worth numba's start-up.

:class:`Controller` is the contract, declared as a :class:`typing.Protocol`: ``compute`` is required, the rest
optional. Subclassing it explicitly gives the optional members their defaults (nothing to reset, no signals,
nothing to close); any object with ``compute`` works too, and the loop reads the optional members with ``getattr``.
``close()`` is called once when the run (or the environment) ends, also after a failure: where a controller frees
what it holds outside Python (an FMU's instance, a file). :class:`PerCorner` runs a quarter-car controller on each
corner of a vehicle.
"""

from __future__ import annotations

import contextvars
from typing import Any, Callable, Protocol, runtime_checkable

import numpy as np

from ..configtools import ConfigError
from .contract import force, signal_values

__all__ = ["Controller", "PerCorner", "RoadAhead", "RUN_PERIODS", "check_declared"]

RUN_PERIODS: contextvars.ContextVar[int | None] = contextvars.ContextVar("tsfnn_run_periods", default=None)
"""The length, in control periods, of the run whose controller is being built (see the module docstring)."""

RoadAhead = Callable[[float, np.ndarray], tuple[np.ndarray, np.ndarray]]
"""``road_ahead(t, tau_s) -> (z_r, dz_r)``: the road preview given to ``attach_road`` (see the module docstring)."""


@runtime_checkable
class Controller(Protocol):
    """The controller contract: a force (N) per actuator from the state, every control period.

    Only :meth:`compute` is required; a class that subclasses this protocol inherits the defaults of the others.
    See the module docstring for the arguments' meaning, units and sign convention, and for the road preview hook
    ``attach_road``.

    Attributes
    ----------
    signal_names : tuple of str
        The names of the values :meth:`signals` returns, in that order (empty: no signals).

    Examples
    --------
    >>> import numpy as np
    >>> class Skyhook(Controller):
    ...     def compute(self, t, x, u_prev):
    ...         return float(-2500.0 * x[1])  # N, from dz_s (m/s)
    >>> Skyhook().compute(0.0, np.array([0.0, 0.1, 0.0, 0.0]), 0.0)
    -250.0
    >>> isinstance(Skyhook(), Controller)
    True
    """

    signal_names: tuple[str, ...] = ()

    def compute(self, t: float, x: np.ndarray, u_prev: float | np.ndarray) -> float | np.ndarray:
        """The force of this period (N, before saturation); u > 0 pushes the chassis up and the wheel down.

        Parameters
        ----------
        t : float
            Time, s.
        x : numpy.ndarray
            The state (or the latest sensor sample) in the plant's ``state_names`` order; read only, not kept.
        u_prev : float or numpy.ndarray
            The force applied over the last period (N, after saturation; 0 at t = 0), one per actuator.

        Returns
        -------
        float or numpy.ndarray
            One finite force (N) for a plant with one actuator, else one per actuator.
        """
        raise NotImplementedError

    def reset(self) -> None:
        """Forget all internal state (adaptation, filters); called once before the first :meth:`compute`."""

    def signals(self) -> np.ndarray:
        """The values of :attr:`signal_names` after the last :meth:`compute` (a float array of that length)."""
        return np.zeros(0)

    def close(self) -> None:
        """Free what the controller holds outside Python; called once when the run ends, also after a failure."""


class PerCorner(Controller):
    """One quarter-car controller per corner of a vehicle: corner c's controller sees that corner's state
    [z_s_c, dz_s_c, z_u_c, dz_u_c] (``vehicle.corner_states(x)[c]``) and the force applied at its own actuator over
    the last period, and gives that actuator's force. On the quarter car (one corner) it is the controller itself,
    bit for bit.

    Args:
        build: ``build(corner_plant, control_period) -> Controller``, called once per corner with the corner's
            nominal quarter-car parameters (``vehicle.corner_plants()``).
        vehicle: the plant's vehicle interface (``corner_names``, ``corner_states``, ``corner_plants``; see
            :class:`tsfnn.plant.QuarterCar`); only those three are used, so no MuJoCo is touched here.
        control_period: s.

    ``signal_names`` are each corner's, suffixed ``_<corner>`` (none for the quarter car's corner ``""``).
    """

    def __init__(
        self, build: Callable[[object, float], Controller], vehicle, control_period: float, type_name: str | None = None
    ):
        self.type_name = type_name  # the [controller] type, named when a corner's return is refused
        self.corners = tuple(vehicle.corner_names)
        self.corner_states = vehicle.corner_states
        self.controllers = tuple(build(p, control_period) for p in vehicle.corner_plants())
        self._sizes = [len(getattr(c, "signal_names", ())) for c in self.controllers]
        self._computes = tuple(c.compute for c in self.controllers)  # bound once, as the loop binds its compute
        # A controller whose compute is the T-S FNN's compiled kernel keeps its signals in the kernel's ``sig``
        # array (its signals() is a copy of it): when every corner's are such, signals() concatenates them directly.
        kernels = [getattr(c, "compiled_kernel", lambda: None)() for c, n in zip(self.controllers, self._sizes) if n]
        self._live_signals = tuple(k.sig for k in kernels) if all(k is not None for k in kernels) else None
        self.signal_names = tuple(
            f"{name}_{corner}" if corner else name
            for corner, c in zip(self.corners, self.controllers)
            for name in getattr(c, "signal_names", ())
        )

    def reset(self) -> None:
        """Reset every corner's controller that has ``reset``."""
        for c in self.controllers:
            reset = getattr(c, "reset", None)
            if reset is not None:
                reset()

    def close(self) -> None:
        """Close every corner's controller that has ``close``."""
        for c in self.controllers:
            close = getattr(c, "close", None)
            if close is not None:
                close()

    @property
    def preview_s(self) -> float:
        """The farthest any corner's controller looks ahead (s; 0 without preview)."""
        return max((float(getattr(c, "preview_s", 0.0)) for c in self.controllers), default=0.0)

    def attach_road(self, road_ahead) -> None:
        """Road preview for the corners that take it: one ``road_ahead`` per corner (a sequence in
        ``corner_names`` order, the road under each wheel), or one function for the quarter car's one corner."""
        roads = (road_ahead,) if callable(road_ahead) else tuple(road_ahead)
        for c, road in zip(self.controllers, roads, strict=True):
            attach = getattr(c, "attach_road", None)
            if attach is not None:
                attach(road)

    def compute(self, t: float, x: np.ndarray, u_prev):
        """The force of every actuator (N, ``input_names`` order; a float on the quarter car): each corner's
        controller on its corner's state and the last command of its own actuator."""
        xs = self.corner_states(x)  # (n_corners, 4); its rows are the corners' x
        computes = self._computes
        if len(computes) == 1:  # one actuator: a float, as the controller's own
            return force(computes[0](t, xs[0], u_prev), 1, self.controllers[0], self.type_name)
        up = np.asarray(u_prev, dtype=float).tolist() if np.ndim(u_prev) else [float(u_prev)] * len(computes)
        cs, name = self.controllers, self.type_name
        return np.array([force(f(t, xc, uc), 1, c, name) for f, c, xc, uc in zip(computes, cs, xs, up)])

    def compiled_kernel(self):
        """The corners' compiled kernels (``tsfnn._numba``) when every corner's ``compute`` is one, all of one kind:
        on the quarter car its one kernel (the controller itself), else a tuple in ``corner_names`` order, which the
        loop (tsfnn.sim) may run compiled whole with the vehicle's lever arms; else None."""
        kernels = [getattr(c, "compiled_kernel", lambda: None)() for c in self.controllers]
        if any(k is None for k in kernels) or len({type(k) for k in kernels}) != 1:
            return None
        return kernels[0] if len(kernels) == 1 else tuple(kernels)

    def signals(self) -> np.ndarray:
        """The corners' signals after the last ``compute``, in ``signal_names`` order (each corner's, suffixed)."""
        parts = self._live_signals
        if parts is None:
            parts = [signal_values(c.signals, n, c, self.type_name) for c, n in zip(self.controllers, self._sizes) if n]
        return np.concatenate(parts) if parts else np.zeros(0)


def check_declared(controller: Any, type_name: str) -> None:
    """ConfigError on ``controller.type`` when the controller has ``signals()`` without ``signal_names`` or the
    reverse (a controller subclassing the Protocol inherits an empty ``signals()``, which declares nothing)."""
    for c in controller.controllers if isinstance(controller, PerCorner) else (controller,):
        names = tuple(getattr(c, "signal_names", ()) or ())
        signals = getattr(c, "signals", None)
        defines = callable(signals) and getattr(signals, "__func__", None) is not Controller.signals
        if defines and not names:
            raise ConfigError(
                "controller.type", f"{type_name!r}: {type(c).__name__} has signals() but no signal_names to name them"
            )
        if names and not defines:
            raise ConfigError(
                "controller.type", f"{type_name!r}: {type(c).__name__} has signal_names {names} but no signals()"
            )
