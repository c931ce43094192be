"""Sweeps: expand a sweep file into cases, run them on a local process pool or on Ray, write results as they end.

A sweep file (TOML) names a base experiment and the overrides that make its cases::

    base = "paper.toml"                   # experiment file, relative to this sweep file
    name = "fault_factor"                 # optional; default: the file's stem
    description = "..."                   # optional, copied into the report

    [set]                                 # overrides applied to every case
    "sim.duration" = 12.0

    [grid]                                # dotted key -> list of values; the cartesian product (last key fastest)
    "faults.0.K_t_factor" = [1.0, 10.0, 50.0]

    [zip]                                 # optional: keys varied together (one axis), arrays of one length
    "faults.0.K_a_factor" = [1.0, 50.0]
    "faults.0.K_t_factor" = [1.0, 50.0]

    [[cases]]                             # optional explicit cases, each crossed with the grid
    name = "passive"
    "controller.type" = "passive"

    [[cases]]
    name = "tsfnn"
    "controller.type" = "tsfnn"
    [cases.grid]                          # a grid of this case only (keys only this controller has)
    "controller.k" = [0.0, 1.0]

    seeds = [0, 1, 2]                     # optional replicates (or repeats = 3 for seeds 0..2)
    seed_keys = ["sim.seed", "road.seed"] # which keys each seed sets (this is the default)
    keep = "trajectories"                 # optional: what every case keeps (--keep overrides)
    case_timeout_s = 600                  # optional: wall-time limit of one case's simulation, s (--case-timeout
                                          # overrides); a case over it is a row with status "error"

Cases = [[cases]] (or one unnamed case) x [grid] x [zip] x the case's own grid x seeds. Overrides of one case apply
in the order base < [set] < [grid] < [zip] < the case's keys < the case's grid < seeds (a later layer wins on the
same key).
Keys may be written quoted (``"faults.0.K_t_factor"``) or as TOML dotted keys; both mean the same override. A value
that is a table (``controller = {type = "skyhook", c_sky = 2000.0}`` as one grid value) replaces the whole table.
Setting a table's ``type`` to another value starts that table afresh from the new type's defaults (see
:func:`tsfnn.config.apply_overrides`), so a case ``"controller.type" = "passive"`` drops the T-S FNN's
parameters; parameters of one controller therefore belong in that controller's case (or its ``[cases.grid]``),
and giving one to a controller that lacks it is an error that names the key and the case.

Every case's resolved configuration is built and validated by :func:`load_sweep` before anything runs, so a typo
costs a second, not a night. A case is a pure function of its resolved configuration and is identified by
:func:`case_id`, a hash of that configuration's canonical mapping: the same configuration always has the same id,
whatever the order of the keys or the layer that set them.

The batch folder (``run_batch``):

    DIR/sweep.resolved.toml        the sweep as read, each case's id and overrides, and provenance
    DIR/cases/<case_id>.json       one per finished case (written atomically): status, error, wall time, the
                                   overrides, the metrics, the resolved config, the worker's provenance
    DIR/results.parquet            one row per finished case, rewritten atomically from the above
    DIR/cases/<case_id>/           only with keep: trajectory.parquet (and recording.rrd)

``results.parquet`` columns: ``case_id``, ``status`` ("ok" | "diverged" | "error": an exception, or the case's
``case_timeout_s`` reached), ``error`` (one line, null when ok), ``wall_s`` (s, the case's time in its worker),
``name`` (the case name, null for unnamed cases), ``label`` (the name, else the controller type),
``controller.type``, every overridden dotted key (the resolved
value: 1 written for a float key reads 1.0; a table value as inline TOML text; null where the key does not exist
in that case), then every metric of
:func:`tsfnn.metrics.compute_metrics` (null for cases that did not finish: a diverged case's metrics over part of
the run are not comparable with the others). The Parquet metadata ``tsfnn.override_keys``, ``tsfnn.metric_keys``
and ``tsfnn.seed_keys`` (JSON lists) tell the report which column is which; each column carries its unit and the
file says where each row's config hash, label and controller are (:mod:`tsfnn.tablemeta`).

The package: :mod:`~tsfnn.batch.sweep` (sweep files into cases), :mod:`~tsfnn.batch.worker` (one case in a worker),
:mod:`~tsfnn.batch.results` (the results table), :mod:`~tsfnn.batch.run` (a batch from start to end),
:mod:`~tsfnn.batch.engine_local` (the process pool) and :mod:`~tsfnn.batch.engine_ray` (Ray).
"""

from .results import FIXED_COLUMNS, decode_cell, read_results, read_rows
from .run import BatchResult, run_batch
from .sweep import DEFAULT_SEED_KEYS, Case, Sweep, case_id, load_sweep, sweep_from_mapping
from .worker import PRELOAD, run_case

__all__ = [
    "Case",
    "Sweep",
    "BatchResult",
    "case_id",
    "load_sweep",
    "sweep_from_mapping",
    "run_batch",
    "run_case",
    "decode_cell",
    "read_results",
    "read_rows",
    "FIXED_COLUMNS",
    "DEFAULT_SEED_KEYS",
    "PRELOAD",
]
