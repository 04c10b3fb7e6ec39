"""Where study jobs run: in this process, on a local process pool, or on a Dask cluster.

An executor is a strategy object handed to the study runner (the emcee habit: the pool is an
object passed in, not a flag). Every executor does one thing: apply a picklable function to a
sequence of items and yield ``(index, outcome)`` pairs *as they complete*, where ``outcome`` is
the function's return value or the exception that prevented it from returning (a crashed worker
process, a lost Dask worker). The study runner writes each outcome as soon as it arrives, so
completion order never matters for the results and an interruption loses only jobs in flight.

Only a bounded window of items is in flight at once, so stopping early (a job limit, Ctrl-C)
leaves nothing queued and memory does not grow with the study size.
"""

from __future__ import annotations

import multiprocessing
import os
from abc import ABC, abstractmethod
from collections.abc import Callable, Iterator, Sequence
from typing import TYPE_CHECKING, Any

from ..core.errors import AeframeError, InputError, PluginError

if TYPE_CHECKING:
    from concurrent.futures import ProcessPoolExecutor

EXECUTORS = ("local", "dask", "serial")


class Executor(ABC):
    """Runs ``fn(item)`` for many items; see the module docstring."""

    #: short name used in run logs and benchmarks
    kind: str = ""

    @abstractmethod
    def imap_unordered(self, fn: Callable[[Any], Any], items: Sequence[Any]
                       ) -> Iterator[tuple[int, Any]]:
        """Yield ``(index into items, result or exception)`` in completion order."""

    def start(self) -> None:  # noqa: B027 - optional hook, a no-op for executors without workers
        """Start workers now rather than at the first job (before a progress bar starts threads)."""

    def close(self) -> None:  # noqa: B027 - optional hook, a no-op for executors without workers
        """Release workers (idempotent)."""

    def describe(self) -> str:
        return self.kind

    def __enter__(self) -> Executor:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class SerialExecutor(Executor):
    """Every job in the calling process, one after the other.

    Useful for debugging (a debugger or a profiler sees the job) and for plugins registered at run
    time with :func:`aeframe.core.registry.register`, which worker processes started afresh do not see.
    """

    kind = "serial"

    def imap_unordered(self, fn, items):
        for i, item in enumerate(items):
            try:
                yield i, fn(item)
            except Exception as exc:    # the caller records it like any other failed job
                yield i, exc


def _exit_with_parent(parent_pid: int, interval: float = 0.5) -> None:
    """Worker initializer: end this worker when the study's process dies.

    A ProcessPoolExecutor worker blocks on its call queue forever once its parent is SIGKILLed
    (hundreds of MB each, never freed). On Linux ``PR_SET_PDEATHSIG`` has the kernel send
    SIGKILL when the parent goes; the daemon thread is the portable fallback (and covers
    forkserver workers, whose parent is the fork server): it polls ``parent_pid``.
    """
    import signal
    import sys
    import threading
    import time
    if sys.platform.startswith("linux"):
        try:
            import ctypes
            libc = ctypes.CDLL(None, use_errno=True)
            libc.prctl(1, int(signal.SIGKILL), 0, 0, 0)      # 1 = PR_SET_PDEATHSIG
        except (OSError, AttributeError):    # pragma: no cover - no libc prctl
            pass

    ppid = os.getppid()

    def alive() -> bool:
        if os.getppid() != ppid:             # re-parented (to init or a subreaper): parent gone
            return False
        try:
            os.kill(parent_pid, 0)
        except ProcessLookupError:
            return False
        except PermissionError:              # pragma: no cover - pid reused by another user
            return False
        return True

    def watch() -> None:
        while alive():
            time.sleep(interval)
        os._exit(1)

    if not alive():                          # the parent died before this worker started
        os._exit(1)
    threading.Thread(target=watch, name="aeframe-parent-watch", daemon=True).start()


def _default_workers() -> int:
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:      # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)


class LocalExecutor(Executor):
    """A process pool over the local cores (:class:`concurrent.futures.ProcessPoolExecutor`).

    Parameters
    ----------
    workers
        Number of worker processes (default: the cores this process may use).
    start_method
        ``multiprocessing`` start method. Default: ``"fork"`` when the calling process runs no
        other thread (quickest; workers also see plugins registered at run time), otherwise
        ``"forkserver"`` (forking a process with threads can deadlock), whose workers fork from a
        server that has imported aeframe already. With ``forkserver``/``spawn`` a calling script
        needs the usual ``if __name__ == "__main__":`` guard.
    window
        Jobs in flight per worker.
    """

    kind = "local"

    def __init__(self, workers: int | None = None, start_method: str | None = None,
                 window: int = 4) -> None:
        if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int)
                                    or workers < 1):
            raise InputError(f"workers must be a positive integer, got {workers!r}",
                             field="--workers", fix="e.g. --workers 2")
        self.workers = workers or _default_workers()
        methods = multiprocessing.get_all_start_methods()
        if start_method is not None and start_method not in methods:
            raise InputError(f"start method {start_method!r} is not available here",
                             field="start_method", fix=f"use one of {methods}")
        self.start_method = start_method
        self.window = max(1, int(window))
        #: extra modules a forkserver imports before forking workers (the study runner names
        #: the heavy ones its jobs need)
        self.preload: list[str] = []
        self._pool: ProcessPoolExecutor | None = None

    def _choose_start_method(self) -> str:
        import threading
        methods = multiprocessing.get_all_start_methods()
        if "fork" in methods and threading.active_count() == 1:
            return "fork"
        return "forkserver" if "forkserver" in methods else methods[0]

    def start(self) -> None:
        self._ensure_pool()

    def _ensure_pool(self):
        if self._pool is None:
            from concurrent.futures import ProcessPoolExecutor
            self.start_method = self.start_method or self._choose_start_method()
            ctx = multiprocessing.get_context(self.start_method)
            if self.start_method == "forkserver":
                # workers fork from a server that has numpy, scipy and aeframe imported already
                ctx.set_forkserver_preload(["aeframe.studies.runner", *self.preload])
            self._pool = ProcessPoolExecutor(max_workers=self.workers, mp_context=ctx,
                                             initializer=_exit_with_parent,
                                             initargs=(os.getpid(),))
        return self._pool

    def imap_unordered(self, fn, items):
        from concurrent.futures import FIRST_COMPLETED, wait
        pool = self._ensure_pool()
        pending: dict[Any, int] = {}
        it = iter(enumerate(items))
        limit = self.workers * self.window

        def top_up() -> None:
            while len(pending) < limit:
                try:
                    i, item = next(it)
                except StopIteration:
                    return
                pending[pool.submit(fn, item)] = i

        from concurrent.futures.process import BrokenProcessPool
        try:
            try:
                top_up()
                while pending:
                    done, _ = wait(pending, return_when=FIRST_COMPLETED)
                    for fut in done:
                        i = pending.pop(fut)
                        exc = fut.exception()
                        yield i, (exc if exc is not None else fut.result())
                    top_up()
            except BrokenProcessPool as exc:
                for fut in list(pending):        # in-flight jobs are recorded as failed
                    yield pending.pop(fut), exc
                self._pool = None
                raise AeframeError(
                    f"the local worker pool broke ({exc}): a worker process died (out of memory, "
                    "killed) or could not start (a script run without the "
                    "'if __name__ == \"__main__\":' guard). Finished jobs are saved; fix the "
                    "cause and rerun with --resume") from None
        finally:
            for fut in pending:
                fut.cancel()

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None

    def describe(self) -> str:
        return f"local ({self.workers} worker processes, {self.start_method or 'fork/forkserver'})"


class DaskExecutor(Executor):
    """Jobs on a Dask distributed cluster (optional extra: ``pip install 'aeframe[dask]'``).

    Parameters
    ----------
    address
        Scheduler address (``tcp://host:8786``) of a running cluster. Without one a
        :class:`distributed.LocalCluster` is started on this machine and closed afterwards.
    workers
        Workers of the LocalCluster (ignored with an address).
    processes
        LocalCluster workers as processes (default) or threads of this process.
    window
        Jobs in flight per worker (on a remote cluster: per core the scheduler reports).

    Notes
    -----
    Workers only compute and return each job's outcome; the client writes the files, so a remote
    cluster needs aeframe (and the study's plugins) installed but no shared file system.
    """

    kind = "dask"

    def __init__(self, address: str | None = None, workers: int | None = None,
                 processes: bool = True, window: int = 4) -> None:
        try:
            import distributed  # noqa: F401
        except ImportError as exc:
            raise PluginError("the Dask executor needs dask.distributed, which is not installed "
                              f"({exc}). Fix: pip install 'aeframe[dask]'") from None
        if address is not None and not isinstance(address, str):
            raise InputError(f"scheduler address must be a string, got {address!r}",
                             field="--scheduler", fix="e.g. --scheduler tcp://10.0.0.5:8786")
        self.address = address
        self.workers = workers or _default_workers()
        self.processes = processes
        self.window = max(1, int(window))
        self._client: Any = None       # distributed.Client (optional dependency)
        self._cluster: Any = None

    def _ensure_client(self):
        if self._client is None:
            from distributed import Client, LocalCluster
            if self.address:
                try:
                    self._client = Client(self.address, timeout="20s")
                except OSError as exc:
                    raise InputError(f"cannot connect to the Dask scheduler at {self.address} "
                                     f"({exc})", field="--scheduler",
                                     fix="check the address and that the scheduler is running, "
                                         "or omit --scheduler for a local cluster") from None
            else:
                self._cluster = LocalCluster(n_workers=self.workers, threads_per_worker=1,
                                             processes=self.processes, dashboard_address=":0")
                self._client = Client(self._cluster)
        return self._client

    def start(self) -> None:
        self._ensure_client()

    def _cores(self) -> int:
        try:
            info = self._client.scheduler_info()
            return max(1, sum(w.get("nthreads", 1) for w in info.get("workers", {}).values()))
        except Exception:    # pragma: no cover - scheduler gone
            return self.workers

    def imap_unordered(self, fn, items):
        from distributed import as_completed
        client = self._ensure_client()
        it = iter(enumerate(items))
        live: dict[str, tuple[Any, int]] = {}
        limit = self._cores() * self.window

        def submit_next():
            try:
                i, item = next(it)
            except StopIteration:
                return None
            fut = client.submit(fn, item, pure=False)
            live[fut.key] = (fut, i)
            return fut

        first = [f for f in (submit_next() for _ in range(limit)) if f is not None]
        ac = as_completed(first)
        try:
            for fut in ac:
                _, i = live.pop(fut.key)
                if fut.status == "finished":
                    out = fut.result()
                else:
                    try:
                        out = fut.exception()
                    except Exception as exc:     # cancelled, lost worker
                        out = exc
                    if out is None:             # pragma: no cover - defensive
                        out = RuntimeError(f"dask future ended with status {fut.status}")
                fut.release()
                yield i, out
                nxt = submit_next()
                if nxt is not None:
                    ac.add(nxt)
        finally:
            if live:
                client.cancel([f for f, _ in live.values()])
                live.clear()

    def close(self) -> None:
        if self._client is not None:
            self._client.close()
            self._client = None
        if self._cluster is not None:
            self._cluster.close()
            self._cluster = None

    def describe(self) -> str:
        if self.address:
            return f"dask (scheduler {self.address})"
        return f"dask (LocalCluster, {self.workers} {'processes' if self.processes else 'threads'})"


def make_executor(kind: str = "local", workers: int | None = None, scheduler: str | None = None,
                  **options: Any) -> Executor:
    """Build an executor by name: ``"local"`` (default), ``"dask"`` or ``"serial"``.

    Raises
    ------
    InputError
        Unknown executor, a bad worker count, or ``scheduler`` given without ``"dask"``.
    """
    if kind not in EXECUTORS:
        raise InputError(f"unknown executor {kind!r}", field="--executor",
                         fix=f"use one of {', '.join(EXECUTORS)}")
    if scheduler and kind != "dask":
        raise InputError("a scheduler address only applies to the Dask executor",
                         field="--scheduler", fix="add --executor dask, or drop --scheduler")
    if kind == "serial":
        return SerialExecutor()
    if kind == "local":
        return LocalExecutor(workers, **options)
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int)
                                or workers < 1):
        raise InputError(f"workers must be a positive integer, got {workers!r}",
                         field="--workers", fix="e.g. --workers 2")
    return DaskExecutor(scheduler, workers, **options)
