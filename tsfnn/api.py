"""The public Python API: what a script needs to put a controller on the bench (docs/api.md).

    config = load_experiment("experiments/paper.toml", {"sim.duration": 5.0})
    traj = simulate(config, controller=MyController())       # or simulate(config): the [controller] it names
    metrics = compute_metrics(traj)
    write_run(traj, "runs/mine")                              # the run folder of `tsfnn run`
    record(traj, "runs/mine.rrd")                             # the rerun recording alone

A trajectory remembers the configuration that ran (``traj.config``), so the functions after ``simulate`` need no
config; a controller object given to ``simulate`` is named there by its class's import path (``module:Class``),
in config.resolved.toml, the figures' titles and the recording.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Callable, Mapping

from .config import ConfigError, ExperimentConfig, apply_overrides, experiment_from_mapping, parse_overrides, read_toml

__all__ = ["load_experiment", "simulate", "compute_metrics", "write_run", "record"]


def load_experiment(path: str | Path, overrides: Mapping[str, Any] | list[str] | None = None) -> ExperimentConfig:
    """Read and validate an experiment file with overrides.

    Parameters
    ----------
    path : str or Path
        The experiment file (TOML). A section it leaves out takes the defaults; the car starts at rest unless
        ``sim.initial_state`` says otherwise.
    overrides : mapping or list of str, optional
        ``{"sim.duration": 5.0, "controller.type": "skyhook"}`` (dotted keys, Python values) or the command line's
        ``["sim.duration=5", "controller.type=skyhook"]``. Setting a table's ``type`` starts that table afresh, as
        with ``--set``.

    Returns
    -------
    ExperimentConfig
        The validated configuration. An import-path controller's module is looked for on ``sys.path``, then beside
        ``path``, then in the working folder.

    Raises
    ------
    ConfigError
        One line naming the key and the reason (a missing file, bad TOML, a bad value, an unknown key).
    """
    path = Path(path)
    if overrides is None:
        pairs: list[tuple[str, Any]] = []
    elif isinstance(overrides, Mapping):
        pairs = list(overrides.items())
    else:
        pairs = parse_overrides(list(overrides))
    data = apply_overrides(read_toml(path), pairs)
    return experiment_from_mapping(data, base_dirs=(path.parent, Path.cwd()), folder=path.parent)


def simulate(
    config: ExperimentConfig | str | Path,
    controller: Any = None,
    *,
    progress: Callable[[float], None] | None = None,
):
    """Run one experiment.

    Parameters
    ----------
    config : ExperimentConfig, str or Path
        The configuration, or an experiment file (read by :func:`load_experiment`).
    controller : object, optional
        An object with ``compute(t, x, u_prev) -> force`` (N; optional ``reset``, ``signal_names``, ``signals``,
        ``close``: :class:`tsfnn.Controller`) used instead of the ``[controller]`` the config names.
    progress : callable, optional
        Called now and then with the fraction done (0..1).

    Returns
    -------
    Trajectory
        One row per physics step; ``traj.divergence`` is None when the run finished, else it says when and why
        the run stopped (the rows up to there are kept).
    """
    from .sim import simulate as _simulate

    if not isinstance(config, ExperimentConfig):
        config = load_experiment(config)
    return _simulate(config, controller=controller, progress=progress)


def _config_of(traj, config: ExperimentConfig | None) -> ExperimentConfig:
    config = config if config is not None else getattr(traj, "config", None)
    if config is None:
        raise ConfigError("config", "this trajectory does not say which configuration ran: pass config=")
    return config


def compute_metrics(traj, config: ExperimentConfig | None = None) -> dict[str, float]:
    """The named metrics of a trajectory.

    Parameters
    ----------
    traj : Trajectory
        What :func:`simulate` returned (or an episode of the Gymnasium environment).
    config : ExperimentConfig, optional
        The configuration that ran; by default ``traj.config``.

    Returns
    -------
    dict of str to float
        Metric name (its unit in the name, ``zs_rms_m``) to value; a metric undefined for the run is left out,
        never NaN. The metrics are listed in the documentation's Experiments page.
    """
    from .metrics import compute_metrics as _compute

    return _compute(traj, _config_of(traj, config))


def write_run(
    traj,
    out_dir: str | Path,
    config: ExperimentConfig | None = None,
    *,
    record: bool = True,
    figures: bool = True,
) -> dict[str, float]:
    """Write the run folder of ``tsfnn run``.

    Parameters
    ----------
    traj : Trajectory
        The run to write.
    out_dir : str or Path
        The run folder: new or empty (whole or nothing: written beside it and renamed onto it at the end).
    config : ExperimentConfig, optional
        The configuration that ran; by default ``traj.config``.
    record, figures : bool
        Write ``recording.rrd`` and ``figures/`` (both by default).

    Returns
    -------
    dict of str to float
        The metrics written to ``metrics.json`` (with trajectory.parquet, config.resolved.toml, run.json).
    """
    from .runfolder import write_run as _write_run

    return _write_run(traj, _config_of(traj, config), out_dir, record=record, figures=figures)


def record(traj, path: str | Path, config: ExperimentConfig | None = None) -> Path:
    """Write the rerun recording of a trajectory.

    Parameters
    ----------
    traj : Trajectory
        The run to record.
    path : str or Path
        The ``.rrd`` file to write (atomically).
    config : ExperimentConfig, optional
        The configuration that ran; by default ``traj.config``.

    Returns
    -------
    Path
        ``path``.
    """
    from .recording import write_recording

    path = Path(path)
    write_recording(traj, _config_of(traj, config), path)
    return path
