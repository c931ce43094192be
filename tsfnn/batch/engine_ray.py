"""The Ray engine: join a Ray cluster (or start a local one) and run the cases as Ray tasks."""

from __future__ import annotations

import contextlib
import logging
import os
import shutil
import sys
import tempfile
import time
from collections import deque
from pathlib import Path
from typing import Any, Callable, Iterator

from ..config import ConfigError
from .worker import _one_line

#: The first Ray with token authentication (RAY_AUTH_MODE=token); the ray extra requires it.
RAY_MIN_VERSION = (2, 52)


def _check_ray_installed() -> None:
    """ConfigError("--engine") when Ray is missing or too old; does not import it (see :func:`_import_ray`)."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        installed = version("ray")
    except PackageNotFoundError:
        raise ConfigError("--engine", "ray is not installed; install the extra: pip install 'tsfnn[ray]'") from None
    numbers = tuple(int(part) for part in installed.split(".")[:2] if part.isdigit())
    if numbers < RAY_MIN_VERSION:
        need = ".".join(map(str, RAY_MIN_VERSION))
        raise ConfigError(
            "--engine", f"ray {installed} has no token authentication; install ray >= {need}: pip install 'tsfnn[ray]'"
        )


def _import_ray(local: bool = False):
    """``import ray``; ``local``: for a cluster started here, with token authentication on.

    Ray reads RAY_AUTH_MODE once, when it is imported (Ray 2.61: setting it later changes nothing in this process),
    and the cluster's processes read it when ray.init starts them; so it is set before the import and left set (it
    is this process's Ray mode from then on). A process that imported Ray with authentication off cannot start an
    authenticated cluster: ConfigError.
    """
    _check_ray_installed()
    if local and "ray" not in sys.modules:
        os.environ["RAY_AUTH_MODE"] = "token"
    import ray

    if local:
        from ray._private.authentication.authentication_utils import is_token_auth_enabled

        if not is_token_auth_enabled():
            raise ConfigError(
                "--engine",
                f"this process imported ray with token authentication off (RAY_AUTH_MODE="
                f"{os.environ.get('RAY_AUTH_MODE', '')!r}); tsfnn starts a local Ray only with it on: set "
                "RAY_AUTH_MODE=token before importing ray",
            )
    return ray


@contextlib.contextmanager
def ray_session(workers: int | None, address: str | None, modules: list[str] = ()) -> Iterator[Any]:
    """Ray for one batch: the cluster at ``address`` joined, or a local one started (see :func:`_start_local_ray`);
    yields the ``ray`` module. A Ray this process already runs (a caller's) is used as it is and left running.
    ``modules``: the files and folders of import-path controllers, shipped to every worker by the job's runtime
    environment (``py_modules``; Ray takes local paths only at ``ray.init``, so a Ray the caller already started
    must have been given them there).

    Entered before anything is written. A cluster that cannot be reached, or that refuses this client (no token,
    a wrong one), is a ConfigError naming --address: first a TCP probe of the address (ray.init retries a refused
    port for many minutes), then ray.init itself.
    """
    with tempfile.TemporaryDirectory(prefix="tsfnn-ship-") as staging:
        with _ray_session(workers, address, _python_files_of(modules, Path(staging))) as ray:
            yield ray


@contextlib.contextmanager
def _ray_session(workers: int | None, address: str | None, modules: list[str]) -> Iterator[Any]:
    if address:
        ray = _import_ray()
        if ray.is_initialized():
            yield ray
            return
        loopback_only = _probe_ray_address(address)
        try:
            with _single_node() if loopback_only else contextlib.nullcontext():
                ray.init(
                    address=address,
                    logging_level=logging.WARNING,
                    log_to_driver=False,
                    runtime_env={"py_modules": list(modules)} if modules else None,
                )
        except (ConnectionError, RuntimeError, ValueError) as err:  # unreachable, not Ray, refused: one line
            try:
                ray.shutdown()  # whatever a failed init left behind
            except Exception:  # noqa: BLE001 - best effort
                pass
            raise ConfigError(
                "--address", f"cannot connect to a Ray cluster at {address!r}: {_one_line(err)}"
            ) from None
        try:
            yield ray
        finally:
            ray.shutdown()
        return
    already = "ray" in sys.modules and sys.modules["ray"].is_initialized()
    ray = _import_ray() if already else _import_ray(local=True)
    if already:
        yield ray
        return
    stop = _start_local_ray(ray, workers, modules)
    try:
        yield ray
    finally:
        stop()


#: The largest file shipped with a controller's package, bytes: a bigger one is data, not the controller's code.
SHIP_MAX_BYTES = 1_000_000


def _python_files_of(modules, into: Path) -> list[str]:
    """What Ray ships for ``modules`` (:func:`tsfnn.controllers.shipped_modules`): a module file, and the package
    of FMU files tsfnn made (:func:`tsfnn.controllers.fmu.files_package`), as they are; of a package folder, a copy
    in ``into`` of its Python files alone, never a dotfile or anything under a dot-folder
    (``.env``, ``.git``), ``__pycache__``, a symbolic link, another file (data, notes) or one over
    :data:`SHIP_MAX_BYTES`. Says on stderr, in one line, what it ships and what it leaves out."""
    shipped: list[str] = []
    left: list[str] = []
    size = 0
    out = []
    from ..controllers.fmu import SHIPPED_PACKAGE

    for module in modules:
        src = Path(module)
        if not src.is_dir():
            out.append(module)
            shipped.append(src.name)
            size += src.stat().st_size
            continue
        if src.name == SHIPPED_PACKAGE and src.parent.name.startswith("tsfnn-ship-"):  # tsfnn's copy of FMU files
            out.append(module)
            files = sorted(p for p in src.iterdir() if p.is_file())
            shipped += [f"{src.name}/{p.name}" for p in files]
            size += sum(p.stat().st_size for p in files)
            continue
        dest = into / src.name
        for folder, dirs, files in os.walk(src):
            rel = Path(folder).relative_to(src)
            for d in sorted(dirs):
                if d.startswith(".") or d == "__pycache__" or (Path(folder) / d).is_symlink():
                    left.append(f"{src.name}/{(rel / d).as_posix()}/")
            dirs[:] = [d for d in dirs if not (d.startswith(".") or d == "__pycache__")]
            for name in sorted(files):
                f = Path(folder) / name
                label = f"{src.name}/{(rel / name).as_posix()}"
                if (
                    name.startswith(".")
                    or not name.endswith(".py")
                    or f.is_symlink()
                    or f.stat().st_size > SHIP_MAX_BYTES
                ):
                    left.append(label)
                    continue
                (dest / rel).mkdir(parents=True, exist_ok=True)
                shutil.copyfile(f, dest / rel / name)
                shipped.append(label)
                size += f.stat().st_size
        dest.mkdir(parents=True, exist_ok=True)
        out.append(str(dest))
    if shipped:
        line = f"tsfnn: shipping to the Ray workers {_listed(shipped)} ({_count(shipped)}, {size / 1e3:.3g} kB)"
        if left:
            line += f"; not shipped: {_listed(left)}"
        print(line, file=sys.stderr, flush=True)
    return out


def _count(names: list[str]) -> str:
    return "1 file" if len(names) == 1 else f"{len(names)} files"


def _listed(names: list[str], most: int = 20) -> str:
    return ", ".join(names[:most]) + (f" and {len(names) - most} more" if len(names) > most else "")


def _start_local_ray(ray, workers: int | None, modules: list[str] = ()) -> Callable[[], None]:
    """Start a Ray of ``workers`` CPUs (default: all) on this machine for one batch; returns the function stopping it.

    Ray runs any code for whoever reaches its ports, so the cluster has token authentication on (RAY_AUTH_MODE=token,
    whatever the Ray version's default; the token is Ray's, ``~/.ray/auth_token`` or RAY_AUTH_TOKEN) and listens on
    loopback only: Ray on Linux takes the node's address from its route to the outside and turns a given 127.0.0.1
    into it (``ray._private.services.resolve_ip_for_localhost``), except when its multi-node support is off
    (``ray_constants.ENABLE_RAY_CLUSTER``, as on macOS and Windows), so that switch is off while ray.init starts the
    node. Measured with Ray 2.61 (``ss -ltnp``): GCS, raylet, workers and agents on 127.0.0.1 with it, the GCS,
    raylet and workers on every interface without it (docs/reliability.md).
    """
    # A local Ray: its workers find this very tsfnn, installed or not (a checkout run from its folder).
    root = str(Path(__file__).resolve().parents[2])
    path = os.pathsep.join(p for p in (root, os.environ.get("PYTHONPATH")) if p)
    # Ray's session folder (logs, sockets, a copy of each shipped module) inside a folder of this user's alone
    # (mkdtemp: 0700), not the shared /tmp/ray; Ray makes its own temp folder world-writable (0777, for clusters
    # shared between users, also after ray.init), so it is one level down, out of others' reach. Removed with the
    # cluster's processes when the batch ends.
    temp = tempfile.mkdtemp(prefix="tsfnn-ray-")
    try:
        with _single_node():
            ray.init(
                num_cpus=workers or os.cpu_count() or 1,
                include_dashboard=False,
                logging_level=logging.WARNING,
                log_to_driver=False,
                # TMPDIR: what a worker makes there (the folder of its case process's forkserver, which a Ray worker
                # killed at shutdown cannot remove) goes with the rest
                runtime_env={
                    "env_vars": {"PYTHONPATH": path, "TMPDIR": temp},
                    **({"py_modules": list(modules)} if modules else {}),
                },
                _temp_dir=os.path.join(temp, "ray"),
            )
    except BaseException:
        _stop_local_ray(ray, temp)
        raise
    return lambda: _stop_local_ray(ray, temp)


@contextlib.contextmanager
def _single_node() -> Iterator[None]:
    """Ray's multi-node support off while ray.init runs: a loopback address stays loopback (see
    :func:`_start_local_ray`)."""
    from ray._private import ray_constants

    multi_node = getattr(ray_constants, "ENABLE_RAY_CLUSTER", None)
    try:
        if multi_node is not None:
            ray_constants.ENABLE_RAY_CLUSTER = False
        yield
    finally:
        if multi_node is not None:
            ray_constants.ENABLE_RAY_CLUSTER = multi_node


#: Seconds the processes of a local Ray get to end after ray.shutdown before they are killed.
_RAY_EXIT_S = 5.0


def _stop_local_ray(ray, temp: str) -> None:
    """Shut the local Ray down, end whatever of it still runs (its agents outlive ray.shutdown for a while), and
    remove its session folder ``temp``."""
    try:
        ray.shutdown()
    finally:
        _end_processes_of(temp, _RAY_EXIT_S)
        shutil.rmtree(temp, ignore_errors=True)


def _end_processes_of(temp: str, wait_s: float) -> None:
    """SIGKILL the processes whose command line names ``temp`` (every process of a Ray started with that
    ``_temp_dir`` does), after ``wait_s`` for them to end by themselves. Linux (/proc); elsewhere nothing."""
    import signal

    proc = Path("/proc")
    if not proc.is_dir():
        return
    needle = temp.encode()

    def left() -> list[int]:
        pids = []
        for p in proc.iterdir():
            if p.name.isdigit() and int(p.name) != os.getpid():
                try:
                    if needle in (p / "cmdline").read_bytes():
                        pids.append(int(p.name))
                except OSError:  # gone meanwhile, or not ours to read
                    pass
        return pids

    deadline = time.monotonic() + wait_s
    while (pids := left()) and time.monotonic() < deadline:
        time.sleep(0.1)
    for pid in pids:
        with contextlib.suppress(OSError):
            os.kill(pid, signal.SIGKILL)


#: Seconds a TCP connection to a Ray address may take before the address counts as unreachable.
_ADDRESS_PROBE_TIMEOUT_S = 5.0


def _probe_ray_address(address: str) -> bool:
    """ConfigError("--address") when nothing accepts a TCP connection at the host and port ray.init would use;
    returns whether the cluster is reachable on loopback only (see below).

    ray.init answers a refused or unreachable port only after its 20 attempts of about 40 s each (Ray 2.61: still
    retrying 127.0.0.1:1 after 5 minutes); this answers in at most ``_ADDRESS_PROBE_TIMEOUT_S``. Addresses it
    cannot read ("auto", "local", other schemes) are left to ray.init.

    ray.init turns a loopback host (127.0.0.1, localhost, ::1) into this node's network address, which a cluster
    listening on loopback only (as the local Ray tsfnn starts does) does not answer; such an address is tried as
    given too, and when only that answers the result is True: ray.init must then join with Ray's multi-node
    support off (:func:`_single_node`), which keeps loopback as it is.
    """
    import socket

    target = address
    given = None  # the loopback host:port as written, when ray.init would rewrite it
    if "://" in address:
        scheme, _, target = address.partition("://")
        if scheme != "ray":  # a Ray Client address is host:port as given; others are not ours to read
            return False
        target = target.split("/", 1)[0]
    else:
        try:  # the host:port ray.init connects to (it replaces localhost by this node's address)
            from ray._private.services import canonicalize_bootstrap_address, is_localhost, parse_address
        except ImportError:
            pass
        else:
            try:
                target = canonicalize_bootstrap_address(address)
            except ValueError as err:
                raise ConfigError(
                    "--address", f"cannot connect to a Ray cluster at {address!r}: {_one_line(err)}"
                ) from None
            except Exception:  # noqa: BLE001 - "auto" without a cluster and the like: ray.init says it better
                return False
            if target is None:  # "local" (or "auto" naming none): ray.init starts a Ray here
                return False
            parsed = parse_address(address)
            if parsed is not None and is_localhost(parsed[0]):
                given = f"{parsed[0]}:{parsed[1]}"
    failure = _connect_error(target, socket)
    if failure is None:
        return False
    if given is not None and given != target and _connect_error(given, socket) is None:
        return True
    if failure:
        raise ConfigError("--address", f"cannot connect to a Ray cluster at {address!r}: {failure}") from None
    return False


def _connect_error(target: str, socket) -> str | None:
    """None when ``host:port`` accepts a TCP connection; else why not ("" when it is not host:port at all)."""
    host, _, port = target.rpartition(":")
    host = host.strip("[]")
    if not host or not port.isdigit() or not 0 < int(port) < 65536:
        return ""  # not host:port; ray.init gives its own error
    try:
        socket.create_connection((host, int(port)), timeout=_ADDRESS_PROBE_TIMEOUT_S).close()
    except OSError as err:
        reason = (
            "timed out" if isinstance(err, TimeoutError) else (err.strerror or _one_line(err) or type(err).__name__)
        )
        return f"{host}:{port}: {reason}"
    return None


#: This Ray worker's case process (engine_local._Worker), kept from one task to the next (a Ray worker runs one
#: task at a time), and started again after it dies.
_CHILD = None


class _Job:
    """What a case process needs of a case (Case itself holds config objects, which Ray need not ship)."""

    def __init__(self, case_id: str, mapping: dict[str, Any]):
        self.case_id, self.mapping = case_id, mapping


def _supervised_task(jobs, keep_of, timeout_s, search_dirs=()) -> tuple[str, Any, list]:
    """A Ray task: a task of cases (one, or a pack: :func:`tsfnn.batch.worker.run_pack`) run in a process of its
    own under this Ray worker, as the local engine runs it.

    Returns (what, value, records): the (case, record) pairs finished, and what ended the task: ("done", None);
    ("died", how) when the process died running a case alone (the first unfinished: the driver charges it);
    ("pack", how) when it died stepping a pack, or the pack passed its time (the driver runs its cases alone); or
    ("timed out", wall_s) when a case alone passed ``timeout_s`` plus grace without stopping (its process was
    ended). The Ray worker itself survives whatever the case does, and says how the case's process died (a dead Ray
    worker says only that it died).
    """
    import multiprocessing as mp

    from .engine_local import _SingleThreadedBlas, _Worker
    from .worker import PRELOAD, how_it_died

    global _CHILD
    if _CHILD is None or _CHILD.process.exitcode is not None:
        ctx = mp.get_context("forkserver")
        ctx.set_forkserver_preload(list(PRELOAD))
        with _SingleThreadedBlas():
            _CHILD = _Worker(ctx, (os.getpid(), tuple(search_dirs)))
    w = _CHILD
    w.give(jobs, keep_of, timeout_s)
    records = []
    while True:
        mp.connection.wait([w.conn, w.process.sentinel], 1.0)
        done, dead = w.dead()
        records += [(case.case_id, record) for case, record in done]
        if not w.cases:
            return "done", None, records
        if dead:
            _CHILD = None
            w.end("reap")
            return ("pack" if w.pack else "died"), how_it_died(w.process.exitcode), records
        if w.overdue():
            _CHILD = None
            w.end("kill")
            if w.pack:
                return "pack", f"the pack passed its time ({len(w.pack)} cases)", records
            return "timed out", time.monotonic() - w.started_at, records


def _run_ray(ray, todo, workers: int | None, keep_of, timeout_s, sink) -> None:
    """Run the tasks ``todo`` (lists of cases: ``engine_local.packed_tasks``) as Ray tasks on a connected Ray
    (:func:`_supervised_task`: a pack is the unit of work), every case to its row.

    ``workers`` caps the cases in flight (None: all); ``keep_of``, ``timeout_s`` and ``sink`` as for
    :func:`tsfnn.batch.engine_local._run_local`, and as there a case whose process dies is charged an attempt
    (also when the Ray worker running it dies: killed from outside, or by Ray's memory monitor), no other case.
    Raises KeyboardInterrupt after cancelling what is in flight.
    """
    from ..controllers import search_dirs
    from .engine_local import charge
    from .worker import timed_out_record

    # Ray retries nothing: a case's deaths are counted here, one case at a time
    remote = ray.remote(num_cpus=1, max_retries=0)(_supervised_task)
    dirs = search_dirs()
    limit = workers or len(todo)  # on a cluster (or a Ray already running) --workers caps the tasks in flight
    queue = deque(todo)
    in_flight: dict[Any, list] = {}
    attempts: dict[str, int] = {}
    try:
        while queue or in_flight:
            while queue and len(in_flight) < limit:
                task = queue.popleft()
                jobs = [_Job(c.case_id, c.mapping) for c in task]
                in_flight[remote.remote(jobs, {c.case_id: keep_of[c.case_id] for c in task}, timeout_s, dirs)] = task
            ready, _ = ray.wait(list(in_flight), num_returns=1, timeout=1.0)
            for ref in ready:
                task = in_flight.pop(ref)
                try:
                    what, value, records = ray.get(ref)
                except ray.exceptions.RayError as err:  # the Ray worker (or its node) died under the task
                    how = f"the Ray worker died: {_one_line(err)[:200]}"
                    if len(task) > 1:  # a pack's: its cases alone, none charged
                        queue.extendleft(reversed([[c] for c in task]))
                    else:
                        queue.extendleft([[c] for c in charge(task[0], how, attempts, sink)])
                    continue
                by_id = {c.case_id: c for c in task}
                for case_id, record in records:
                    sink.on_record(by_id.pop(case_id), record)
                left = [c for c in task if c.case_id in by_id]
                if what == "pack":
                    sink.message(f"tsfnn: a pack of {len(left)} cases stopped ({value}); running them alone")
                    queue.extendleft(reversed([[c] for c in left]))
                elif what == "died":
                    queue.extendleft(reversed([[c] for c in charge(left[0], value, attempts, sink) + left[1:]]))
                elif what == "timed out":
                    sink.on_record(left[0], timed_out_record(left[0].case_id, timeout_s, value))
                    queue.extendleft(reversed([[c] for c in left[1:]]))
            sink.tick()
    except BaseException:
        for ref in in_flight:
            try:
                ray.cancel(ref, force=True)
            except Exception:  # noqa: BLE001 - best effort while stopping
                pass
        raise
