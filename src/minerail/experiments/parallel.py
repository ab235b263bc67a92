"""Run independent jobs (one training run per schedule and seed) on the local cores or on Ray.

A job is a top-level function and keyword arguments of picklable data (plain data, a
:class:`~minerail.config.Config`, a frozen spec); it returns a JSON-able result. Jobs are
deterministic in their arguments, so the backend never changes results, only where and when
they are computed. Progress: a job may accept ``progress``, a callable taking
the number of units (episodes) it finished since the last call; the local backend forwards it
through a queue, Ray reports per finished job.
"""

from __future__ import annotations

import inspect
import multiprocessing as mp
import os
import queue
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

from minerail.config import Config
from minerail.errors import ConfigError


@dataclass
class Job:
    key: str
    func: Callable[..., Any]
    kwargs: dict[str, Any] = field(default_factory=dict)
    units: int = 1  # e.g. episodes, for progress


def _accepts_progress(func: Callable) -> bool:
    try:
        return "progress" in inspect.signature(func).parameters
    except (TypeError, ValueError):
        return False


_WORKER_QUEUE = None
_PR_SET_PDEATHSIG = 1  # linux/prctl.h


def die_with_parent(parent_pid: int, interval_s: float = 0.5) -> None:
    """End this (worker) process when the process ``parent_pid`` dies, also when it is
    killed with SIGKILL and cannot tell its pool: the kernel's parent-death signal on Linux
    (``prctl(PR_SET_PDEATHSIG, SIGKILL)``), and everywhere a daemon thread that notices the
    re-parenting (``os.getppid()`` changes) within ``interval_s``. A worker left behind would
    go on training and writing checkpoints into a folder nobody is waiting for."""
    import signal

    if sys.platform.startswith("linux"):
        try:
            import ctypes

            libc = ctypes.CDLL(None, use_errno=True)
            libc.prctl(_PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0)
        except (OSError, AttributeError):  # pragma: no cover - no libc prctl: the thread acts
            pass
    if os.getppid() != parent_pid:  # the parent died before the signal was armed
        os._exit(1)

    def watch() -> None:
        while True:
            time.sleep(interval_s)
            if os.getppid() != parent_pid:
                os._exit(1)

    threading.Thread(target=watch, name="minerail-parent-watch", daemon=True).start()


def _init_worker(q, parent_pid: int | None = None) -> None:
    global _WORKER_QUEUE
    _WORKER_QUEUE = q
    if parent_pid is not None:
        die_with_parent(parent_pid)


def _run_local_job(job: Job) -> tuple[str, Any]:
    q = _WORKER_QUEUE
    kwargs = dict(job.kwargs)
    if q is not None and _accepts_progress(job.func):
        key = job.key
        kwargs["progress"] = lambda n=1: q.put((key, n))
    return job.key, job.func(**kwargs)


def default_workers() -> int:
    return max(1, len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity")
               else (os.cpu_count() or 1))


def run_jobs(jobs: Sequence[Job], backend: str = "local", workers: int | None = None,
             address: str | None = None, on_progress: Callable[[int], None] | None = None,
             on_done: Callable[[str, Any], None] | None = None) -> dict[str, Any]:
    """Run ``jobs``; returns {job key: result}. ``on_done`` is called as each job finishes."""
    if backend == "local":
        return _run_local(jobs, workers or default_workers(), on_progress, on_done)
    if backend == "ray":
        return _run_ray(jobs, address, on_progress, on_done)
    raise ConfigError(f"--backend {backend!r} is not allowed; choose local or ray.")


def _pool_context():
    """The local pool's start method: fork (fast, the compiled code already loaded) unless
    torch is loaded in this process, then spawn: a forked child that uses torch after its
    parent did can hang for good in torch's thread pool (seen: ``evaluate --matrix --sb3 DIR
    --jobs 2`` stalled with its workers asleep, because checking the run folder had loaded the
    policy)."""
    if "fork" in mp.get_all_start_methods() and "torch" not in sys.modules:
        return mp.get_context("fork")
    return mp.get_context("spawn")


def _run_local(jobs, workers, on_progress, on_done) -> dict[str, Any]:
    results: dict[str, Any] = {}
    if not jobs:
        return results
    if workers <= 1 or len(jobs) == 1:
        for job in jobs:
            kwargs = dict(job.kwargs)
            if on_progress and _accepts_progress(job.func):
                kwargs["progress"] = lambda n=1: on_progress(n)
            res = job.func(**kwargs)
            results[job.key] = res
            if on_done:
                on_done(job.key, res)
        return results
    ctx = _pool_context()
    manager_q = ctx.Queue() if on_progress else None
    stop = threading.Event()

    def pump() -> None:
        assert manager_q is not None  # the pump runs only with on_progress
        while not stop.is_set():
            try:
                _, n = manager_q.get(timeout=0.1)
            except queue.Empty:
                continue
            except (EOFError, OSError):
                return
            on_progress(n)

    pumper = None
    if manager_q is not None:
        pumper = threading.Thread(target=pump, daemon=True)
        pumper.start()
    try:
        with ctx.Pool(processes=min(workers, len(jobs)), initializer=_init_worker,
                      initargs=(manager_q, os.getpid())) as pool:
            pending = [pool.apply_async(_run_local_job, (job,)) for job in jobs]
            for fut in pending:
                key, res = fut.get()
                results[key] = res
                if on_done:
                    on_done(key, res)
            # let the workers exit on their own, so that each flushes the progress it queued
            # (the pool's exit terminates them, which can drop what is still in a feeder thread)
            pool.close()
            pool.join()
    finally:
        if pumper is not None and manager_q is not None and on_progress is not None:
            stop.set()
            pumper.join(timeout=5.0)
            while True:  # what the workers flushed as they exited
                try:
                    _, n = manager_q.get(timeout=0.05)
                except (queue.Empty, EOFError, OSError):
                    break
                on_progress(n)
    return results


#: keyword arguments holding a file or folder (relative ones are made absolute for Ray)
_PATH_KEYS = ("out_dir", "run_dir", "model_dir", "fmu_path", "qtable")


def absolute_paths(value: Any, key: str = "") -> Any:
    """``value`` with every path entry (a key in ``_PATH_KEYS`` or ending in ``_dir``, also
    nested in dicts and lists) made absolute against this process's working
    folder: a Ray worker starts in another folder (the cluster's), where a relative path
    names something else. A :class:`~minerail.config.Config` gets its FMU file
    (``backend.fmu_path``) made absolute."""
    if isinstance(value, Config):
        fmu = value.backend.fmu_path
        if fmu and not os.path.isabs(fmu):
            return value.replace(**{"backend.fmu_path": os.path.abspath(fmu)})
        return value
    if isinstance(value, dict):
        return {k: absolute_paths(v, str(k)) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return type(value)(absolute_paths(v, key) for v in value)
    if isinstance(value, str | os.PathLike) and value != "" and (
            key in _PATH_KEYS or key.endswith("_dir")):
        return os.path.abspath(os.fspath(value))
    return value


RAY_HELP = ("start a local cluster with 'ray start --head --num-cpus N' (it writes its "
            "token to ~/.ray/auth_token; on another machine copy the output of "
            "'ray get-auth-token' there or point RAY_AUTH_TOKEN_PATH at it), then pass "
            "--address auto or the head's host:port")


def running_cluster(temp_dir: str = "/tmp/ray", timeout_s: float = 1.0) -> str | None:
    """The address of a local cluster started with ``ray start`` (``RAY_ADDRESS``, else the
    address Ray records in ``/tmp/ray/ray_current_cluster``) if its GCS port answers, else
    None: a cluster that was killed leaves that file behind, and connecting to it would
    retry for minutes."""
    import socket

    address = os.environ.get("RAY_ADDRESS") or ""
    if not address:
        try:
            with open(os.path.join(temp_dir, "ray_current_cluster")) as fh:
                address = fh.read().strip()
        except OSError:
            return None
    host, _, port = address.rpartition(":")
    if address.startswith(("ray://", "http://", "https://")) or not port.isdigit():
        return address or None  # a client or dashboard address: let Ray judge it
    try:
        with socket.create_connection((host or "127.0.0.1", int(port)), timeout=timeout_s):
            return address
    except OSError:
        return None


def connect_ray(ray, address: str | None) -> bool:
    """Connect to the cluster at ``address``; without one, to a running local cluster if
    there is one, else start a private local instance. True if this call started Ray."""
    if ray.is_initialized():
        return False
    kwargs: dict[str, Any] = {"include_dashboard": False, "log_to_driver": False,
                              "configure_logging": False}
    try:
        if address:
            ray.init(address=address, **kwargs)
            return True
        found = running_cluster()
        if found is not None:
            try:
                ray.init(address=found, **kwargs)  # a cluster started with 'ray start'
                return True
            except ConnectionError:
                pass
        ray.init(address="local", num_cpus=default_workers(), **kwargs)
        return True
    except (ConnectionError, RuntimeError, ValueError, TimeoutError) as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        where = f"--address {address!r}" if address else "a local Ray instance"
        raise ConfigError(f"cannot connect to {where} ({first}); {RAY_HELP}.") from None


def _run_ray(jobs, address, on_progress, on_done) -> dict[str, Any]:
    try:
        import ray
    except ImportError:
        raise ConfigError("--backend ray needs the 'ray' extra: pip install 'minerail[ray]'.") \
            from None
    started = connect_ray(ray, address)
    try:
        remote = ray.remote(_ray_job)
        refs = {remote.remote(job.func, absolute_paths(job.kwargs)): job for job in jobs}
        results: dict[str, Any] = {}
        waiting = list(refs)
        while waiting:
            done, waiting = ray.wait(waiting, num_returns=1)
            for ref in done:
                job = refs[ref]
                res = ray.get(ref)
                results[job.key] = res
                if on_progress:
                    on_progress(job.units)
                if on_done:
                    on_done(job.key, res)
        return results
    finally:
        if started:
            ray.shutdown()


def _ray_job(func, kwargs):
    return func(**kwargs)
