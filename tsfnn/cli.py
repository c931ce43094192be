"""``tsfnn``: the command line.

    tsfnn run EXPERIMENT.toml --out DIR [--set section.key=value ...] [--overwrite] [--no-record] [--no-figures]
    tsfnn batch SWEEP.toml --out DIR [--engine local|ray] [--workers N] [--pack K] [--address ADDR] [--resume]
                [--accept-changed-module] [--keep trajectories|recordings] [--case-timeout SECONDS]
    tsfnn report DIR [--max-rate HZ]
    tsfnn check CLAIMS.toml --out DIR [--from BATCH_DIR [--run-missing]] [--engine local|ray] [--workers N]
                [--address ADDR] [--resume] [--accept-changed-module]
    tsfnn compare RUN_DIR... --out FILE.rrd [--max-rate HZ] [--open]
    tsfnn view RUN_DIR | BATCH_DIR | FILE.rrd | RUN_DIR RUN_DIR...
    tsfnn --version

Exit codes: 0 success; 2 invalid input (one line on stderr naming the key and the reason, nothing written);
3 the simulation diverged or the controller raised (the message gives the time and the state; what was simulated
is written);
4 some cases of a batch failed (diverged, raised or timed out: each is a row with its error); 1 some cases of a
batch were lost (run again with --resume), or a claim of tsfnn check fails or is inconclusive, or tsfnn view
(or compare --open, after writing) found no display, or the disk is full (one line naming the file; nothing
half-written is left); 130 interrupted by a signal to tsfnn (a run writes nothing, a batch keeps the cases that
finished).
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
from pathlib import Path
from typing import Callable

from .configtools import ConfigError

__all__ = ["main"]

EXIT_OK, EXIT_INVALID, EXIT_DIVERGED, EXIT_CASES_FAILED, EXIT_INTERRUPTED = 0, 2, 3, 4, 130
EXIT_NO_DISPLAY = 1  # tsfnn view: no screen here (one line that says how to view the file elsewhere)
EXIT_DISK_FULL = 1  # the disk (or quota) is full: one line naming the file, what was being written removed
_RRD_MAGIC = (b"RRF2", b"RRF0", b"RRIS")  # rerun's file header (0.41 writes RRF2)


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):  # one line, exit 2, as for every invalid input
        self.exit(EXIT_INVALID, f"{self.prog}: error: {message}\n")


def _exit_codes() -> str:
    """The module docstring's paragraph on exit codes, for the end of every --help."""
    return "Exit codes: " + " ".join(__doc__.split("Exit codes: ", 1)[1].split())


def _parser() -> argparse.ArgumentParser:
    from . import __version__

    p = _Parser(
        prog="tsfnn",
        description="Validate active-suspension controllers (the T-S FNN of the paper and baselines) in MuJoCo.",
        epilog=_exit_codes(),
    )
    p.add_argument("--version", action="version", version=f"tsfnn {__version__}", help="print the version and exit")
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser, metavar="COMMAND", help="one of:")

    r = sub.add_parser("run", help="run one experiment and write its run folder", epilog=_exit_codes())
    r.add_argument("experiment", help="experiment TOML file (or a run's config.resolved.toml)")
    r.add_argument("--out", required=True, help="run folder to write: new or empty, or an earlier run with --overwrite")
    r.add_argument(
        "--overwrite",
        action="store_true",
        help="replace the earlier run in --out (kept until the new one is complete, then removed whole)",
    )
    r.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a dotted key, value read as TOML (repeatable)",
    )
    r.add_argument("--no-record", action="store_true", help="skip the rerun recording")
    r.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    r.add_argument("--quiet", action="store_true", help="no progress output")

    b = sub.add_parser("batch", help="run a sweep of experiments", epilog=_exit_codes())
    b.add_argument("sweep", help="sweep TOML file")
    b.add_argument("--out", required=True, help="batch folder to write")
    b.add_argument(
        "--engine",
        choices=("local", "ray"),
        default="local",
        help="where the cases run: a local process pool (default) or a Ray cluster (the ray extra)",
    )
    b.add_argument("--workers", type=int, default=None, help="parallel workers (default: all cores)")
    b.add_argument("--address", default=None, help="Ray cluster address (default: start a local Ray)")
    b.add_argument("--resume", action="store_true", help="skip cases already finished in --out")
    b.add_argument("--accept-changed-module", action="store_true", help=_ACCEPT_HELP)
    b.add_argument(
        "--keep",
        choices=("trajectories", "recordings"),
        default=None,
        help="also keep per-case trajectories (and recordings)",
    )
    b.add_argument(
        "--case-timeout",
        default=None,
        metavar="SECONDS",
        help="wall-time limit of each case's simulation (overrides the sweep's case_timeout_s); a case "
        "past it is a row with status error, the batch goes on, --resume runs it again",
    )
    b.add_argument(
        "--pack",
        type=int,
        default=None,
        metavar="K",
        help="cases stepped in one MuJoCo model, at most (default: up to 16, in packs of at least 100,000 "
        "case-rows; 1: each case alone); every row is the same",
    )
    b.add_argument("--quiet", action="store_true", help="no progress output")

    rep = sub.add_parser("report", help="tabulate and plot a batch folder", epilog=_exit_codes())
    rep.add_argument("dir", help="batch folder (with results.parquet)")
    rep.add_argument("--max-rate", type=_rate, default=None, metavar="HZ", help=_MAX_RATE_HELP)
    rep.add_argument("--trust", action="store_true", help=_TRUST_HELP)

    ch = sub.add_parser(
        "check", help="judge the claims of a claims file on its sweep's cases (docs/claims.md)", epilog=_exit_codes()
    )
    ch.add_argument("claims", help="claims TOML file")
    ch.add_argument("--out", required=True, help="folder for verdicts.md, verdicts.json, claims/ and batch/")
    ch.add_argument("--from", dest="from_dir", default=None, metavar="BATCH_DIR", help="judge this batch folder")
    ch.add_argument("--run-missing", action="store_true", help="run the cases --from lacks into --out/batch")
    ch.add_argument("--engine", choices=("local", "ray"), default="local", help="as for tsfnn batch")
    ch.add_argument("--workers", type=int, default=None, help="parallel workers (default: all cores)")
    ch.add_argument("--address", default=None, help="Ray cluster address (default: start a local Ray)")
    ch.add_argument("--resume", action="store_true", help="skip cases already finished in --out/batch")
    ch.add_argument("--accept-changed-module", action="store_true", help=_ACCEPT_HELP)
    ch.add_argument("--quiet", action="store_true", help="no progress output")

    c = sub.add_parser("compare", help="one rerun recording of several run folders, side by side", epilog=_exit_codes())
    c.add_argument("runs", nargs="+", metavar="RUN_DIR", help="run folders (tsfnn run output), two or more")
    c.add_argument("--out", required=True, metavar="FILE.rrd", help="the comparison recording to write")
    c.add_argument("--max-rate", type=_rate, default=None, metavar="HZ", help=_MAX_RATE_HELP)
    c.add_argument("--open", action="store_true", help="open the viewer on it when written")
    c.add_argument("--trust", action="store_true", help=_TRUST_HELP)

    v = sub.add_parser("view", help="open the rerun viewer on a recording", epilog=_exit_codes())
    v.add_argument(
        "path",
        nargs="+",
        help="run folder, batch folder (its comparison.rrd), .rrd file, or several run folders (compared)",
    )
    v.add_argument("--trust", action="store_true", help=_TRUST_HELP)
    return p


_ACCEPT_HELP = (
    "with --resume: go on although a controller module (or FMU) changed since finished cases ran; the report names "
    "the cases of each version"
)
_TRUST_HELP = (
    "import the controller modules the folders name (config.resolved.toml, the case files) and validate their "
    "parameters with them, as a re-run would; importing a module runs its code, so only for folders whose code "
    "you trust. Without it the folders are read as data only (labels, signals, figures from their files) and "
    "the outputs are the same"
)
_MAX_RATE_HELP = (
    "at most HZ rows per second of each case in the comparison (held signals sampled there too); "
    "default every row. The run's own recording keeps every row"
)


def _rate(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        value = float("nan")
    if not (value > 0 and value != float("inf")):
        raise argparse.ArgumentTypeError(f"must be a finite number of Hz > 0, got {text!r}")
    return value


def _check_out_dir(path: str) -> Path:
    """The output folder, checked before any work: it must be (or become) a folder we can write in."""
    from .io import check_path_name

    if not path.strip():
        raise ConfigError("--out", "must name a folder, got ''")
    out = check_path_name(path, "--out")
    if out.exists() and not out.is_dir():
        raise ConfigError("--out", f"{path} exists and is not a folder")
    existing = next(p for p in (out, *out.parents) if p.exists() or p == Path(p.anchor) or p == Path("."))
    if not existing.is_dir():
        raise ConfigError("--out", f"{path} cannot be a folder: {existing} is a file")
    if not os.access(existing, os.W_OK | os.X_OK):
        raise ConfigError("--out", f"{path} cannot be written: {existing} is read-only")
    try:  # permissions are not the whole story (root, /proc, read-only mounts): try without leaving a trace
        with tempfile.TemporaryDirectory(dir=existing, prefix=".tsfnn-check-"):
            pass
    except OSError as err:
        raise ConfigError("--out", f"{path} cannot be written: {err.strerror or err}") from None
    return out


def _cmd_run(args) -> int:
    from .config import load_experiment
    from .folder_lock import folder_lock
    from .runfolder import check_run_folder

    config = load_experiment(args.experiment, args.overrides)
    out = _check_out_dir(args.out)
    with folder_lock(out):  # from the check to the last file: one tsfnn per folder
        return _run_experiment(args, config, check_run_folder(out, args.overwrite))


def _warn_per_corner_instability(config) -> None:
    """A half or full car's per-corner linear design unstable on the vehicle, nominal or as a fault leaves it
    (tsfnn.analysis.per_corner_instability): a warning line naming each such plant and its pole."""
    from .vehicle_interface import vehicle_type

    if vehicle_type(config) == "quarter_car":
        return  # (tsfnn.analysis is not imported for it: scipy.signal stays out of a quarter car's run)
    from .analysis import per_corner_instability

    unstable = per_corner_instability(config)  # on the nominal vehicle, and after each fault
    if unstable:
        whole = hasattr(config.controller, "design")  # the types that have a whole-vehicle design
        print(
            f"tsfnn: warning: controller.type = {config.controller.TYPE}, designed on each corner's quarter car, is "
            f"unstable on the {config.vehicle.type}'s linear model: a closed-loop pole at "
            + ", ".join(map(str, unstable))
            + ('; controller.design = "vehicle" designs it on the whole vehicle' if whole else ""),
            file=sys.stderr,
        )


def _run_experiment(args, config, out: Path) -> int:
    from .config import changed_controller_source, unreached_events

    missed = unreached_events(config)
    if missed:
        print(
            f"tsfnn: warning: sim.duration = {config.sim.duration:g} s ends before {', '.join(missed)}: not simulated",
            file=sys.stderr,
        )
    changed = changed_controller_source(args.experiment, config)
    if changed:
        print(f"tsfnn: warning: controller.type = {config.controller.TYPE}: {changed}", file=sys.stderr)
    _warn_per_corner_instability(config)
    from .interrupts import from_signal
    from .plant import quiet_mujoco_log
    from .progress import Progress
    from .runfolder import write_run
    from .sim import simulate

    quiet_mujoco_log()

    duration = config.sim.duration
    # The clock starts at the first report, after the set-up: a first-run compile is not simulation time.
    bar = Progress(f"simulating {duration:g} s", duration, unit="s", enabled=not args.quiet, start_on_first_update=True)
    try:
        traj = simulate(config, progress=lambda fraction: bar.update(fraction * duration))
    except BaseException as err:
        if isinstance(err, Exception) or from_signal(err):
            raise
        # the controller's SystemExit, GeneratorExit or KeyboardInterrupt before its first step (its reset): its
        # failure, as a compute that raises is (a Ctrl-C is an Interrupted, raised on above)
        print(f"tsfnn: the controller raised {type(err).__name__}: {err} before the first step", file=sys.stderr)
        return EXIT_DIVERGED
    finally:
        bar.close()
    metrics = write_run(
        traj,
        config,
        out,
        record=not args.no_record,
        figures=not args.no_figures,
        overwrite=args.overwrite,
        experiment=args.experiment,
    )
    if traj.divergence is not None:
        print(f"tsfnn: {traj.divergence.message()}; {len(traj)} rows kept in {out}", file=sys.stderr)
        return EXIT_DIVERGED
    if not args.quiet:
        keys = (
            *("zs_rms_m", "zu_rms_m", "ddzs_wk_rms_mps2", "u_peak_N", "fz_dev_peak_N"),  # the quarter car
            *("seat_av_mps2", "ddz_wk_rms_mps2", "ddtheta_we_rms_radps2", "ddphi_we_rms_radps2"),  # half, full car
        )
        summary = ", ".join(f"{k} = {metrics[k]:.4g}" for k in keys if k in metrics)
        print(f"wrote {out} in {traj.wall_time_s:.2f} s of simulation: {summary}", file=sys.stderr)
    return EXIT_OK


def _cmd_batch(args) -> int:
    from .batch import load_sweep, run_batch

    if args.workers is not None and args.workers < 1:
        raise ConfigError("--workers", f"must be >= 1, got {args.workers}")
    case_timeout_s = None
    if args.case_timeout is not None:  # a number here; run_batch checks it is finite and > 0
        try:
            case_timeout_s = float(args.case_timeout)
        except ValueError:
            raise ConfigError(
                "--case-timeout", f"must be a finite number of seconds > 0, got {args.case_timeout!r}"
            ) from None
    sweep = load_sweep(args.sweep, progress=not args.quiet)
    _check_out_dir(args.out)
    result = run_batch(
        sweep,
        args.out,
        engine=args.engine,
        workers=args.workers,
        address=args.address,
        resume=args.resume,
        keep=args.keep,
        case_timeout_s=case_timeout_s,
        progress=not args.quiet,
        accept_changed_module=args.accept_changed_module,
        **({} if args.pack is None else {"pack": args.pack}),
    )
    if not args.quiet and not result.interrupted:  # as tsfnn run's last line: where, what, and what next
        skipped = f", {result.skipped} skipped (finished before)" if result.skipped else ""
        lost = f", {result.lost} lost (--resume runs them)" if result.lost else ""
        print(
            f"wrote {args.out}: {result.done} cases finished ({result.failed} failed){skipped}{lost} in"
            f" {result.elapsed_s:.3g} s; `tsfnn report {args.out}` tabulates them",
            file=sys.stderr,
        )
    return result.exit_code  # 130 interrupted, 4 some cases failed, 1 some lost (resume), else 0


def _cmd_report(args) -> int:
    from .report import write_report

    path = write_report(args.dir, max_rate_hz=args.max_rate, trust=args.trust)
    print(f"wrote {path}", file=sys.stderr)
    return EXIT_OK


def _cmd_check(args) -> int:
    from .claims import check, load_claims, summary

    if args.workers is not None and args.workers < 1:
        raise ConfigError("--workers", f"must be >= 1, got {args.workers}")
    claims = load_claims(args.claims)
    _check_out_dir(args.out)
    verdicts, code = check(
        claims,
        args.out,
        from_dir=args.from_dir,
        run_missing=args.run_missing,
        engine=args.engine,
        workers=args.workers,
        address=args.address,
        resume=args.resume,
        progress=not args.quiet,
        accept_changed_module=args.accept_changed_module,
    )
    if code == EXIT_INTERRUPTED:
        return code
    print((Path(args.out) / "verdicts.md").read_text(), end="")
    print(f"tsfnn: {summary(verdicts)}; wrote {Path(args.out) / 'verdicts.md'}", file=sys.stderr)
    return code


def _cmd_compare(args) -> int:
    from .comparison import run_folder_cases, write_comparison

    if len(args.runs) < 2:
        raise ConfigError("RUN_DIR", f"give two or more run folders to compare, got {len(args.runs)}")
    from .io import check_path_name

    out = check_path_name(args.out, "--out")
    if out.suffix != ".rrd":
        raise ConfigError("--out", f"must name an .rrd file, got {args.out!r}")
    if out.is_dir():
        raise ConfigError("--out", f"{out} is a folder")
    for folder in (out.parent, *out.parent.parents):  # their files are tsfnn's (a run's own recording.rrd)
        if (folder / "run.json").is_file() or (folder / "sweep.resolved.toml").is_file():
            raise ConfigError("--out", f"{out} is inside the run or batch folder {folder}; write it elsewhere")
    _check_out_dir(str(out.parent))
    cases = run_folder_cases(args.runs, trust=args.trust)
    write_comparison(cases, out, max_rate_hz=args.max_rate)
    print(f"wrote {out}: " + "; ".join(f"{c.label} ({c.source})" for c in cases), file=sys.stderr)
    if args.open:
        return _open(out)
    return EXIT_OK


def _view_several(paths: list[str], trust: bool = False) -> int:
    """Several run folders: their comparison, written to a temporary file that lives while the viewer is open."""
    from .comparison import run_folder_cases, write_comparison
    from .recording import _has_display

    cases = run_folder_cases(paths, trust=trust)  # bad input first, a missing display second, then the work
    if not _has_display():
        print(
            "tsfnn: no display here (neither DISPLAY nor WAYLAND_DISPLAY is set), so the rerun viewer cannot open; "
            "write the comparison with `tsfnn compare RUN_DIR... --out FILE.rrd`, copy it to a machine with a "
            "screen and run `rerun FILE.rrd` there",
            file=sys.stderr,
        )
        return EXIT_NO_DISPLAY
    with tempfile.TemporaryDirectory(prefix="tsfnn-compare-") as tmp:
        return _open(write_comparison(cases, Path(tmp) / "comparison.rrd"))


def _open(rrd: Path) -> int:
    from .recording import NoDisplayError, view

    try:
        return view(rrd) or EXIT_OK
    except NoDisplayError as err:  # not the input's fault, but one line all the same
        print(f"tsfnn: {err}", file=sys.stderr)
        return EXIT_NO_DISPLAY


def _cmd_view(args) -> int:
    from .comparison import COMPARISON_FILE

    if len(args.path) > 1:
        return _view_several(args.path, args.trust)
    path = Path(args.path[0])
    rrd = path / "recording.rrd" if path.is_dir() else path
    if path.is_dir() and not rrd.is_file() and ((path / "results.parquet").is_file() or (path / "cases").is_dir()):
        rrd = path / COMPARISON_FILE  # a batch folder
        if not rrd.is_file():
            raise ConfigError(
                "path",
                f"no {COMPARISON_FILE} in the batch folder {path}: write it with `tsfnn report {path}` "
                "(it needs two or more cases kept with --keep trajectories)",
            )
    if not rrd.is_file():
        raise ConfigError("path", f"no recording at {rrd}")
    try:
        with open(rrd, "rb") as f:
            magic = f.read(4)
    except OSError as err:
        raise ConfigError("path", f"cannot read {rrd}: {err.strerror or err}") from None
    if magic not in _RRD_MAGIC:
        raise ConfigError("path", f"{rrd} is not a rerun recording (.rrd)")
    return _open(rrd)


def run_main(command: Callable[[], int], prog: str = "tsfnn", interrupted: str = "interrupted") -> int:
    """``command()`` with the command line's error handling: a ConfigError is one line on stderr naming the key
    (exit 2), Ctrl-C exit 130 with the line ``interrupted`` (what the command leaves behind). The repository's
    table scripts (experiments/*.py) run their ``main`` through it. While it runs, a Ctrl-C raises
    :class:`tsfnn.interrupts.Interrupted`, so that a KeyboardInterrupt that a controller's code raises is that run's
    failure (exit 3), not an interruption."""
    from .interrupts import signals_as_interrupts

    try:
        with signals_as_interrupts():
            return command()
    except ConfigError as err:
        print(f"{prog}: error: {err}", file=sys.stderr)
        return EXIT_INVALID
    except KeyboardInterrupt:
        print(f"{prog}: {interrupted}", file=sys.stderr)
        return EXIT_INTERRUPTED
    except OSError as err:
        from .io import is_disk_full

        if not is_disk_full(err):
            raise
        where = getattr(err, "path", None) or err.filename or "a file"
        print(f"{prog}: error: {where}: no space left on device; nothing half-written is left", file=sys.stderr)
        return EXIT_DISK_FULL


#: What Ctrl-C leaves behind, by command (the others: the files they finished, each whole).
_INTERRUPTED = {
    "run": "interrupted; nothing written",
    "batch": "interrupted; the finished cases are kept (--resume runs the rest)",
}


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    commands = {
        "run": _cmd_run,
        "batch": _cmd_batch,
        "report": _cmd_report,
        "check": _cmd_check,
        "compare": _cmd_compare,
        "view": _cmd_view,
    }
    message = _INTERRUPTED.get(args.command, "interrupted")
    return run_main(lambda: commands[args.command](args), interrupted=message)


if __name__ == "__main__":
    sys.exit(main())
