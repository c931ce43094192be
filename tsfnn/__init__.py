"""tsfnn: the robust adaptive T-S fuzzy-neural active-suspension controller, validated in MuJoCo physics.

The public API (docs/api.md). Names load on first use, so that ``import tsfnn`` stays cheap.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # the names as type checkers and the API reference see them; at run time __getattr__ loads them
    from .api import compute_metrics as compute_metrics
    from .api import load_experiment as load_experiment
    from .api import record as record
    from .api import simulate as simulate
    from .api import write_run as write_run
    from .batch import load_sweep as load_sweep
    from .batch import run_batch as run_batch
    from .config import ConfigError as ConfigError
    from .config import ExperimentConfig as ExperimentConfig
    from .config import require as require
    from .controllers import Controller as Controller
    from .sim import Trajectory as Trajectory

__version__ = "0.1.0"
"""The package's version (PEP 440)."""

#: public name -> the module that defines it
_EXPORTS = {
    "load_experiment": "tsfnn.api",
    "simulate": "tsfnn.api",
    "compute_metrics": "tsfnn.api",
    "write_run": "tsfnn.api",
    "record": "tsfnn.api",
    "load_sweep": "tsfnn.batch",
    "run_batch": "tsfnn.batch",
    "Controller": "tsfnn.controllers",
    "ExperimentConfig": "tsfnn.config",
    "ConfigError": "tsfnn.config",
    "require": "tsfnn.config",
    "Trajectory": "tsfnn.sim",
}

__all__ = ["__version__", *_EXPORTS]


def __getattr__(name: str):
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'tsfnn' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__():
    return sorted(__all__)
