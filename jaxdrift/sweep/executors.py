"""Executors: where the chunks of a study run, behind one interface.

(Over 300 lines: three executors that must keep one contract, retries and failure
records included; each is short, and they are read side by side. The checks that a
scheduler and its TLS files can be used are in :mod:`jaxdrift.sweep.scheduler_checks`;
their public names are importable from here too.)

``serial``      every chunk in this process, one after the other;
``processes``   the local default: one spawned worker process per core;
``local:N``     a ``dask.distributed.LocalCluster`` of N single-threaded worker processes;
``tls://H:P``   an existing Dask scheduler (``dask scheduler`` / ``dask worker``, or a
                dask-jobqueue cluster on SLURM/PBS), reached over TLS with the cluster's CA
                and a certificate it signed (:class:`TLSFiles`);
``tcp://H:P``   the same without TLS: for a scheduler only trusted hosts can reach, since a
                Dask scheduler runs whatever function any client that reaches it submits.

An executor takes picklable tasks and a function, runs each task, and reports each outcome
to the caller as it arrives: ``on_done(task, summary)`` or, after ``retries`` further tries,
``on_failed(task, error_text)``. A worker that dies mid-task costs that task one try;
the other tasks keep their workers. A task that returns
:class:`~jaxdrift.sweep.worker.Unrecoverable` (a full disk, no permission) is failed at once,
no further task is started, and ``map`` returns that error (``None`` otherwise): the tasks
it neither finished nor failed were not run. Workers started here end with their parent,
even when it is killed (see :func:`~jaxdrift.sweep.worker.die_with_parent`; a LocalCluster's
workers watch a pipe from their parent for the same purpose). Dask is imported only here,
and only when asked for.
"""

from __future__ import annotations

import logging
import multiprocessing as mp
import os
import pickle
import signal
import sys
import threading
import types
import uuid
import warnings
from collections import deque
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from contextlib import contextmanager
from functools import partial

from jaxdrift.storage.cache import CacheDirError, enable_compilation_cache, secure_cache_dir
from jaxdrift.sweep.scheduler_checks import (
    CONNECT_TIMEOUT_S,
    SchedulerError,
    TLSFiles,
    check_listening,
    check_scheduler,
    check_tls_files,
    default_worker_count,
    encryption_requirement,
    is_loopback,
    parse_scheduler,
)
from jaxdrift.sweep.worker import (
    Unrecoverable,
    die_with_parent,
    error_text,
    guarded,
    in_worker,
    worker_env,
)

LOST = "worker process died during the chunk"

# Dask settings for the workers of a LocalCluster started here. A worker's sampling
# profiler and its system/memory monitors take the GIL every few ms: on a 3-lap stadium
# study they made each chunk ~20 % slower than in a plain worker process, and with them
# off the gap was within the noise. (paper80 chunks still run ~15 % slower on Dask than on
# the processes executor, see bench_executors.py; the worker's event loop is the suspect.)
WORKER_CONFIG = {
    "distributed.worker.multiprocessing-method": "spawn",
    "distributed.worker.profile.enabled": False,
    "distributed.admin.system-monitor.interval": "5s",
    "distributed.worker.memory.monitor-interval": "5s",
}


def _warn(message: str) -> None:
    print(f"jaxdrift: warning: {message}", file=sys.stderr)


def make_executor(
    scheduler: str | None,
    workers: int | None = None,
    retries: int = 2,
    cache_dir: str | None = None,
    tls: TLSFiles | None = None,
    warn=_warn,
):
    """The executor a scheduler string names (``workers`` sizes ``processes``).

    ``tls`` is used by a ``tls://`` scheduler (and refused with a ``tcp://`` one, where it
    would protect nothing); ``cache_dir`` is created 0700 if missing and refused if other
    users could write it. A ``tcp://`` scheduler that is not on this host gets a warning.
    A ``tcp://`` or ``tls://`` scheduler is reached once here, through Dask's handshake
    (:func:`check_listening`, :func:`check_scheduler`): one that would refuse the study's
    client is a :class:`SchedulerError` naming why, before any chunk.
    """
    kind, value = parse_scheduler(scheduler)
    if cache_dir:
        try:
            secure_cache_dir(cache_dir)
        except CacheDirError as err:
            raise SchedulerError(str(err)) from None
    if kind == "serial":
        return SerialExecutor(retries, cache_dir)
    if kind == "processes":
        return ProcessExecutor(workers or default_worker_count(), retries, cache_dir)
    if kind == "local":
        return DaskExecutor(None, value, retries, cache_dir)
    host = f"[{value[0]}]" if ":" in value[0] else value[0]  # an IPv6 address keeps its []
    address = f"{kind}://{host}:{value[1]}"
    if kind == "tcp":
        if tls and any(tls):
            raise SchedulerError(
                f"TLS files were given but scheduler {address} is plain TCP; use "
                f"tls://{host}:{value[1]} (a scheduler started with --tls-ca-file etc.)"
            )
        required = encryption_requirement()
        if required:
            raise SchedulerError(
                f"{required} refuses {address}, which is unencrypted; use tls://{host}:"
                f"{value[1]} with the cluster's certificates (README 'On a cluster')"
            )
        if not is_loopback(value[0]):
            warn(
                f"scheduler {address} is unauthenticated: anyone who can reach it runs code "
                "on every worker; use it only among trusted hosts, or use tls://"
            )
        tls = security = context = None
    else:
        tls = check_tls_files(tls, address)
        security = tls.security()
        context = security.get_connection_args("client")["ssl_context"]
    check_listening(*value, scheme=kind, ssl_context=context)
    check_scheduler(address, tls)
    return DaskExecutor(address, None, retries, cache_dir, security=security)


STOP_NOTE = "not retried (a retry cannot fix it); no further chunk is started"


class _Tries:
    """Counts tries per task and decides between retrying and giving up."""

    def __init__(self, retries: int, on_failed, log):
        self.retries, self.on_failed, self.log = retries, on_failed, log
        self.count: dict[int, int] = {}

    def failed(self, task, error: str) -> bool:
        """Record a failed try; True if the task should run again."""
        n = self.count[task.index] = self.count.get(task.index, 0) + 1
        if n <= self.retries:
            self.log(
                f"chunk {task.index}: {error.splitlines()[-1]} (try {n} of "
                f"{self.retries + 1}); retrying"
            )
            return True
        self.on_failed(task, error)
        return False

    def unrecoverable(self, task, result: Unrecoverable) -> str:
        self.log(f"chunk {task.index}: {result.error}; {STOP_NOTE}")
        self.on_failed(task, result.error)
        return result.error


class SerialExecutor:
    """Every task in this process, in order (exceptions are retried like lost workers).

    With ``cache_dir`` this process uses the persistent compilation cache as well; its
    thread settings are left as they are.
    """

    name = "serial"

    def __init__(self, retries: int = 2, cache_dir: str | None = None):
        self.retries, self.cache_dir = retries, cache_dir

    def map(self, fn, tasks, on_done, on_failed, log=print) -> str | None:
        enable_compilation_cache(self.cache_dir)
        tries = _Tries(self.retries, on_failed, log)
        for task in tasks:
            while True:
                try:
                    result = guarded(fn, task)
                except Exception as err:  # noqa: BLE001  (recorded, the study goes on)
                    if not tries.failed(task, error_text(err)):
                        break
                    continue
                if isinstance(result, Unrecoverable):
                    return tries.unrecoverable(task, result)
                on_done(task, result)
                break
        return None


@contextmanager
def _environ(extra: dict):
    """Set variables for the processes spawned inside the block, then restore them."""
    old = {k: os.environ.get(k) for k in extra}
    os.environ.update(extra)
    try:
        yield
    finally:
        for k, v in old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def _needs_main(fn, tasks) -> bool:
    """Whether the work refers to the caller's ``__main__`` (a function or a task class
    defined in the script), so that a worker must import the script to unpickle it. Read
    off the pickles: a reference to ``__main__`` names it; one that does not pickle keeps
    the script too (the pool then raises as it would)."""
    try:
        return any(b"__main__" in pickle.dumps(x) for x in (fn, *tasks))
    except Exception:  # noqa: BLE001  (the pool's own pickling reports it)
        return True


@contextmanager
def _main_left_out(keep: bool = False):
    """Start worker processes without the caller's ``__main__`` where the work does not
    need it: a spawned process runs the parent's main script again (as ``__mp_main__``)
    unless told otherwise, so a script that calls ``jaxdrift.sweep`` at its top level,
    without an ``if __name__ == "__main__":`` guard, would start the sweep again in every
    worker, and every worker would die before its first chunk. A study's workers run
    jaxdrift's own functions on plain values (a chunk task), so they need nothing of the
    script. ``multiprocessing`` reads ``sys.modules["__main__"]`` when it starts a process
    (in ``submit``, for a spawning pool); for that moment a bare module stands in for it.
    ``keep`` (work defined in the script itself, :func:`_needs_main`) leaves it in."""
    if keep:
        yield
        return
    main = sys.modules.get("__main__")
    sys.modules["__main__"] = types.ModuleType("__main__")
    try:
        yield
    finally:
        if main is None:
            sys.modules.pop("__main__", None)
        else:
            sys.modules["__main__"] = main


class ProcessExecutor:
    """The local default: ``workers`` spawned processes, each running one task at a time.

    Each worker is a one-process pool of its own, so a worker that dies (killed, out of
    memory, a crash in native code) breaks only its own pool: the task it held is retried
    on a fresh worker and the other workers carry on with theirs. Workers persist across
    tasks, so each compiles the engine once (or loads it from the compilation cache).
    """

    name = "processes"

    def __init__(self, workers: int, retries: int = 2, cache_dir: str | None = None):
        self.workers, self.retries, self.cache_dir = max(1, int(workers)), retries, cache_dir
        self._kept: list | None = None  # worker pools kept between maps (``with executor:``)

    def __enter__(self):
        """Keep the workers between calls of :meth:`map` (a boundary study's rounds): each
        loads the engine once, not once a round."""
        self._kept = []
        return self

    def __exit__(self, *exc):
        kept, self._kept = self._kept or [], None
        for pool in kept:
            pool.shutdown(wait=True, cancel_futures=True)
        return False

    def _pool(self):
        # Spawn, never fork: the parent may have imported JAX, whose threads fork badly.
        # Its worker ends with this process, however this process ends.
        spawn = mp.get_context("spawn")
        return ProcessPoolExecutor(1, spawn, initializer=die_with_parent, initargs=(os.getpid(),))

    def map(self, fn, tasks, on_done, on_failed, log=print) -> str | None:
        tries = _Tries(self.retries, on_failed, log)
        queue = deque(tasks)
        stopped = None
        n = min(self.workers, len(queue))
        keep_main = _needs_main(fn, queue)  # once per map: every task is pickled to tell
        with _environ(worker_env(self.cache_dir)):
            if self._kept is not None:  # the kept list itself: a replaced pool stays replaced
                self._kept += [self._pool() for _ in range(n - len(self._kept))]
                pools = self._kept
            else:
                pools = [self._pool() for _ in range(n)]
            idle, running = list(range(n)), {}  # running: future -> (slot, task)

            def submit(slot, task):
                with _main_left_out(keep_main):  # a pool starts its worker in its first submit
                    try:
                        fut = pools[slot].submit(in_worker, fn, task)
                    except BrokenProcessPool:  # its worker died while idle: nothing lost
                        pools[slot] = self._pool()
                        fut = pools[slot].submit(in_worker, fn, task)
                running[fut] = (slot, task)

            try:
                while queue or running:
                    while queue and idle:
                        submit(idle.pop(), queue.popleft())
                    try:
                        finished, _ = wait(list(running), return_when=FIRST_COMPLETED)
                    except KeyboardInterrupt:
                        _finish_in_flight(running, pools, on_done, log)
                        raise
                    for fut in finished:
                        slot, task = running.pop(fut)
                        idle.append(slot)
                        try:
                            summary = fut.result()
                        except BrokenProcessPool:
                            pools[slot].shutdown(wait=False, cancel_futures=True)
                            pools[slot] = self._pool()
                            error = LOST
                        except Exception as err:  # noqa: BLE001  (recorded, the study goes on)
                            error = error_text(err)
                        else:
                            if isinstance(summary, Unrecoverable):
                                stopped = stopped or tries.unrecoverable(task, summary)
                                queue.clear()  # the chunks in flight still finish
                            else:
                                on_done(task, summary)
                            continue
                        if stopped:
                            on_failed(task, error)
                        elif tries.failed(task, error):
                            queue.appendleft(task)
            finally:
                if self._kept is None or stopped:
                    for pool in pools:
                        pool.shutdown(wait=True, cancel_futures=True)
                    if self._kept is not None:
                        self._kept.clear()
        return stopped


def _finish_in_flight(running: dict, pools: list, on_done, log) -> None:
    """After a first Ctrl-C: let the chunks in flight finish and be stored (say so); a
    second Ctrl-C ends their workers at once, keeping what is stored."""
    if not running:
        return
    log(
        f"interrupted: waiting for the {len(running)} chunk{'s' if len(running) > 1 else ''} "
        "in flight to be stored (Ctrl-C again to stop at once)"
    )
    try:
        for fut in wait(list(running)).done:
            slot, task = running.pop(fut)
            try:
                summary = fut.result()
            except Exception:  # noqa: BLE001  (not stored; the next run computes it)
                continue
            if not isinstance(summary, Unrecoverable):
                on_done(task, summary)
    except KeyboardInterrupt:
        log("stopping now; the chunks in flight are computed again on the next run")
        for slot, _ in running.values():
            for proc in list(getattr(pools[slot], "_processes", {}).values()):
                proc.terminate()
        running.clear()


# Imported by each worker of a LocalCluster started here: its dask_setup ignores SIGINT.
WORKER_PRELOAD = "jaxdrift.sweep.worker"


def _start_deaf(start):
    """``(start(), pressed)``: ``start()`` (it starts a LocalCluster) run in a thread that
    blocks SIGINT, and whether Ctrl-C was pressed meanwhile.

    A terminal's Ctrl-C reaches the whole process group, workers included, and a worker
    that takes it dies printing distributed's tracebacks. The signal mask is inherited by
    the threads a thread starts and, through fork and exec, by the processes it spawns:
    the cluster's event loop, which spawns (and respawns) the workers, runs in threads
    that ``start`` starts, so every worker begins with SIGINT blocked and no Ctrl-C reaches
    it, even while it imports, before its preload (:data:`WORKER_PRELOAD`) makes it ignore
    the signal. This thread keeps the signal, so a Ctrl-C while the workers start is heard
    here and acted on once they are up. (Ignoring SIGINT in this process while they spawn,
    which they would inherit too, can lose it: a signal ignored is discarded by whichever
    of this process's threads the kernel hands it to.)
    """
    out: dict = {}
    done = threading.Event()

    def run():
        try:
            out["value"] = start()
        except BaseException as err:  # noqa: BLE001  (raised again in the caller's thread)
            out["error"] = err
        finally:
            done.set()

    if not hasattr(signal, "pthread_sigmask"):  # Windows: no signal masks
        return start(), False
    # multiprocessing's resource tracker, when it is first launched, unblocks SIGINT in the
    # thread that launched it (it blocks it for its own child, then unblocks rather than
    # restores): a worker spawned from that thread would take Ctrl-C. Launched here, it
    # is left running, and no later spawn touches a mask.
    from multiprocessing import resource_tracker

    mask = signal.pthread_sigmask(signal.SIG_BLOCK, ())
    try:
        resource_tracker.ensure_running()
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, mask)
    thread = threading.Thread(target=run, name="jaxdrift-cluster-start", daemon=True)
    mask = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    try:
        thread.start()  # it begins with this thread's mask
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, mask)
    pressed = False
    # Not thread.join: in Python 3.11 a KeyboardInterrupt inside join() can mark a thread
    # that still runs as stopped. A timeout, so a signal another thread took is seen too.
    while True:
        try:
            while not done.wait(0.1):
                pass
            break
        except KeyboardInterrupt:
            pressed = True
    if "error" in out:
        raise out["error"]
    return out["value"], pressed


_NOISY_LOGGERS = ("distributed", "tornado", "asyncio")


@contextmanager
def _hushed():
    """Yield ``hush()``, which silences distributed's loggers in this process until the block
    ends (each keeps its own level, so every one of them is set, then restored)."""
    saved: dict[str, int] = {}

    def hush():
        names = [
            n for n in list(logging.root.manager.loggerDict) if n.split(".")[0] in _NOISY_LOGGERS
        ]
        for name in {*_NOISY_LOGGERS, *names}:
            logger = logging.getLogger(name)
            saved.setdefault(name, logger.level)
            logger.setLevel(logging.CRITICAL + 1)

    try:
        yield hush
    finally:
        for name, level in saved.items():
            logging.getLogger(name).setLevel(level)


def _end_workers(cluster) -> None:
    """Kill the worker processes of ``cluster`` (a LocalCluster) now: they ignore Ctrl-C and
    would finish their chunks, and the cluster's close waits seconds per busy worker before
    it kills them itself. What they computed is not stored; the next run computes it."""
    for nanny in list(getattr(cluster, "workers", {}).values()):
        pid = getattr(nanny, "pid", None)
        if pid:
            try:
                os.kill(pid, signal.SIGKILL)
            except (ProcessLookupError, PermissionError):
                pass


def local_security():
    """Throwaway TLS credentials for a cluster started here (``Security.temporary``: a
    new CA and key pair per run, never written to disk), so only this process and the
    workers it starts can reach the scheduler."""
    try:
        from distributed.security import Security

        return Security.temporary()
    except ImportError as err:  # Security.temporary needs the cryptography package
        raise SchedulerError(
            f"local:N needs the 'cryptography' package for its private TLS "
            f'({err}); pip install -e ".[cluster]"'
        ) from None


class DaskExecutor:
    """Tasks on a Dask cluster: an existing scheduler, or a ``LocalCluster`` started here.

    The scheduler reruns a task whose worker died (up to its ``allowed-failures``, set to
    ``retries`` for a cluster started here); a task that raises is retried ``retries``
    times. Each task carries a unique key, so no chunk is ever computed twice at once.
    ``security`` (a ``distributed.Security``) is how the client reaches a ``tls://`` address.
    """

    name = "dask"

    def __init__(
        self,
        address: str | None,
        n_workers: int | None,
        retries: int = 2,
        cache_dir: str | None = None,
        security=None,
    ):
        self.address, self.n_workers = address, n_workers
        self.retries, self.cache_dir, self.security = retries, cache_dir, security

    @contextmanager
    def _client(self):
        import dask
        from dask.distributed import Client, LocalCluster

        if self.address:
            try:
                client = Client(
                    self.address, timeout=f"{CONNECT_TIMEOUT_S:g}s", security=self.security
                )
            except Exception as err:  # noqa: BLE001  (one line, no traceback)
                raise SchedulerError(
                    f"the scheduler at {self.address} refused this client ({type(err).__name__}"
                    f": {err}); see README 'On a cluster'"
                ) from None
            with client:
                yield client
            return
        config = {**WORKER_CONFIG, "distributed.scheduler.allowed-failures": self.retries}
        # Private to this run: mutual TLS with a certificate authority made for it and kept
        # in memory. Plain TCP on 127.0.0.1 would let any local user connect and run code
        # in the workers, as this user.
        security = local_security()
        start = partial(
            LocalCluster,
            n_workers=self.n_workers,
            threads_per_worker=1,
            processes=True,
            host="127.0.0.1",
            dashboard_address=None,
            env=worker_env(self.cache_dir),
            security=security,
            protocol="tls://",
            preload=[WORKER_PRELOAD],
        )
        with _hushed() as hush, dask.config.set(config):
            with warnings.catch_warnings():
                # The scheduler's HTTP server takes another port when 8787 is in use (another
                # Dask on this machine) and warns; no one is told its port either way.
                warnings.filterwarnings("ignore", message=r"Port \d+ is already in use")
                # the workers start without the caller's script, as local processes do; a
                # worker the cluster restarts later (one killed) is spawned by Dask alone
                # and runs an unguarded script's top level again
                with _main_left_out():
                    cluster, pressed = _start_deaf(start)

            def stop():
                # The study stops at once (the CLI says so in one line); what the cluster
                # logs as it is torn down mid-task (closed comms, cancelled tasks, workers
                # killed) is no news to the user who pressed Ctrl-C.
                hush()
                _end_workers(cluster)

            with cluster:
                if pressed:
                    stop()
                    raise KeyboardInterrupt
                with Client(cluster, security=security) as client:
                    try:
                        yield client
                    except KeyboardInterrupt:
                        stop()
                        raise
                    finally:
                        # Every result is in (or the study stops): the teardown's records
                        # (a worker slow to exit is killed after 4 s, with a warning) are
                        # no news either.
                        hush()

    def map(self, fn, tasks, on_done, on_failed, log=print) -> str | None:
        from dask.distributed import as_completed

        tasks = list(tasks)
        if not tasks:
            return None
        token = uuid.uuid4().hex[:8]  # two runs of one study on one cluster never share keys
        with self._client() as client:
            n = len(client.scheduler_info().get("workers", {}))
            log(
                f"dask: {n} workers at {client.scheduler.address}"
                + ("; the chunks wait until workers join" if n == 0 else "")
            )
            run = partial(in_worker, fn)
            futures = {
                client.submit(run, t, key=f"{t.key}-{token}", retries=self.retries, pure=False): t
                for t in tasks
            }
            stopped = None
            for fut in as_completed(futures):
                task = futures[fut]
                if fut.status == "finished":
                    result = fut.result()
                    if isinstance(result, Unrecoverable):
                        if stopped is None:
                            stopped = _Tries(0, on_failed, log).unrecoverable(task, result)
                            # Chunks not yet started are dropped; those running may finish.
                            client.cancel([f for f in futures if not f.done()])
                        else:
                            on_failed(task, result.error)
                    else:
                        on_done(task, result)
                elif fut.status == "cancelled":  # e.g. the scheduler dropped it
                    if stopped is None:
                        on_failed(task, "task cancelled by the Dask scheduler")
                else:
                    on_failed(task, error_text(fut.exception()))
                fut.release()
        return stopped


# The executors' names, and those of the scheduler checks, importable from here as they were
# before the checks had a module of their own (the package imports them from there).
__all__ = ["CONNECT_TIMEOUT_S", "DaskExecutor", "LOST", "ProcessExecutor", "STOP_NOTE",
           "SchedulerError", "SerialExecutor", "TLSFiles", "WORKER_CONFIG", "WORKER_PRELOAD",
           "check_listening", "check_scheduler", "check_tls_files", "is_loopback",
           "local_security", "make_executor", "parse_scheduler"]  # fmt: skip
