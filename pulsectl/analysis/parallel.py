"""Run independent evaluations and get the results back in order: in-process, a process pool, or Dask.

One interface, three runners, chosen by :func:`make_runner` from the CLI's
``--workers N`` and ``--scheduler URL``:

- :class:`SerialRunner` (``--workers 1``): in this process, no pickling.
- :class:`PoolRunner` (the default, ``--workers N``): a local
  :class:`concurrent.futures.ProcessPoolExecutor`; its workers ignore Ctrl-C,
  so only this process handles it, and stops them (running tasks included).
- :class:`DaskRunner` (``--scheduler tcp://HOST:8786``): an existing Dask
  distributed cluster through :class:`dask.distributed.Client` (install the
  ``dask`` extra; the workers need pulsectl installed too).

``runner.map(fn, tasks)`` calls ``fn(*task)`` for every task and returns the
results in the order of ``tasks`` on every runner. Ctrl-C during a map cancels
what has not finished and raises :class:`Interrupted`, which carries the results
finished so far, so a command can keep them. A progress bar (tqdm) is drawn on
stderr where stderr is a terminal and the map is given a description.
"""

from __future__ import annotations

import concurrent.futures
import contextlib
import os
import signal
import sys
from collections.abc import Callable, Iterator, Sequence
from typing import Any

from pulsectl.errors import PulsectlError

__all__ = [
    "DaskRunner",
    "Interrupted",
    "PoolRunner",
    "Runner",
    "SchedulerError",
    "SerialRunner",
    "longest_first",
    "make_runner",
    "split",
]


#: How long a Dask client waits for the scheduler, in s.
CONNECT_TIMEOUT_S = 10.0


class SchedulerError(PulsectlError, ConnectionError):
    """The Dask scheduler cannot be reached, Dask is not installed, or the worker count is bad."""


class Interrupted(KeyboardInterrupt):
    """Ctrl-C during :meth:`Runner.map`: ``results`` in task order, ``done[i]`` where task i finished."""

    def __init__(self, results: list[Any], done: list[bool]) -> None:
        super().__init__(f"interrupted after {sum(done)} of {len(done)} tasks")
        self.results = results
        self.done = done


def _progress(total: int, desc: str | None):
    """A tqdm bar on stderr where that is a terminal and a description is given, else None."""
    if desc is None or total < 2 or not sys.stderr.isatty():
        return None
    try:
        from tqdm import tqdm
    except ImportError:  # the bar is a nicety
        return None
    return tqdm(total=total, desc=desc, file=sys.stderr, leave=False, unit="task")


class Runner:
    """Base of the runners: :meth:`map` in order, :meth:`close`, and use as a context manager."""

    #: How many tasks run at once (a hint for splitting work).
    workers: int = 1
    #: Name shown in outputs.
    kind: str = "in-process"

    def map(
        self,
        fn: Callable[..., Any],
        tasks: Sequence[tuple],
        *,
        desc: str | None = None,
        costs: Sequence[float] | None = None,
    ) -> list[Any]:
        """``[fn(*task) for task in tasks]``, in order; see the module for Ctrl-C.

        ``costs`` (an estimate per task, any unit): a runner with several workers starts the
        costliest first, so that no long task starts last and runs alone; results stay in task order.
        """
        raise NotImplementedError

    def close(self) -> None:
        """Release the workers (or the connection)."""

    def describe(self) -> str:
        return f"{self.kind}, {self.workers} worker{'s' if self.workers != 1 else ''}"

    def __enter__(self) -> Runner:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class SerialRunner(Runner):
    """Every task in this process, one after the other."""

    def describe(self) -> str:
        return "in-process"

    def map(self, fn, tasks, *, desc=None, costs=None):
        results: list[Any] = [None] * len(tasks)
        done = [False] * len(tasks)
        bar = _progress(len(tasks), desc)
        try:
            for i, task in enumerate(tasks):
                results[i] = fn(*task)
                done[i] = True
                if bar is not None:
                    bar.update()
        except KeyboardInterrupt:
            raise Interrupted(results, done) from None
        finally:
            if bar is not None:
                bar.close()
        return results


#: What a worker does on its own with the two stop signals: ignore SIGINT (a terminal's Ctrl-C goes
#: to the whole process group; the parent stops the pool), die quietly on SIGTERM (how the parent
#: stops a worker at once). Not the parent's handlers, which a forked worker would inherit: there
#: SIGTERM raises KeyboardInterrupt, a traceback in every worker.
_STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)


def _init_worker() -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    signal.pthread_sigmask(signal.SIG_UNBLOCK, _STOP_SIGNALS)  # blocked by the parent while it forked


@contextlib.contextmanager
def _stop_signals_blocked() -> Iterator[None]:
    """Block SIGINT and SIGTERM in this thread while workers are made: a worker is born with them
    blocked (a signal to the group then waits for :func:`_init_worker` to set what it does), and the
    parent takes a signal that came meanwhile when the block ends."""
    old = signal.pthread_sigmask(signal.SIG_BLOCK, _STOP_SIGNALS)
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, old)


def _collect(futures: list, as_completed, cancel, desc: str | None) -> list[Any]:
    """Results of futures in their order, with a bar; on Ctrl-C cancel the rest and raise Interrupted."""
    index = {id(f): i for i, f in enumerate(futures)}
    results: list[Any] = [None] * len(futures)
    done = [False] * len(futures)
    bar = _progress(len(futures), desc)
    try:
        for future in as_completed(futures):
            i = index[id(future)]
            results[i] = future.result()
            done[i] = True
            if bar is not None:
                bar.update()
    except KeyboardInterrupt:
        cancel([f for i, f in enumerate(futures) if not done[i]])
        raise Interrupted(results, done) from None
    except Exception:
        cancel([f for i, f in enumerate(futures) if not done[i]])
        raise
    finally:
        if bar is not None:
            bar.close()
    return results


class PoolRunner(Runner):
    """A local process pool of ``workers`` processes (default: one per core), started on first use."""

    kind = "process pool"

    def __init__(self, workers: int | None = None) -> None:
        n = workers if workers is not None else (os.cpu_count() or 1)
        if n < 1:
            raise SchedulerError(f"--workers must be >= 1, got {n}")
        self.workers = n
        self._pool: concurrent.futures.ProcessPoolExecutor | None = None

    def _executor(self) -> concurrent.futures.ProcessPoolExecutor:
        if self._pool is None:
            self._pool = concurrent.futures.ProcessPoolExecutor(
                max_workers=self.workers, initializer=_init_worker
            )
        return self._pool

    def map(self, fn, tasks, *, desc=None, costs=None):
        pool = self._executor()
        futures: list[Any] = [None] * len(tasks)
        with _stop_signals_blocked():  # the first submit forks the workers
            for i in longest_first(len(tasks), costs):
                futures[i] = pool.submit(fn, *tasks[i])

        def cancel(pending):
            for f in pending:
                f.cancel()

        try:
            return _collect(futures, concurrent.futures.as_completed, cancel, desc)
        except Interrupted:
            self._stop_workers()  # Ctrl-C: the running tasks too, not only the queued ones
            raise

    def _stop_workers(self) -> None:
        """Terminate the workers and their running tasks (pure computations: nothing of theirs is lost).

        Without it, Ctrl-C waited for every running task (the workers ignore SIGINT, so that a
        terminal's Ctrl-C does not break the pool): 14 s for ``tune --method plant``.
        ``ProcessPoolExecutor`` has no public way to stop a running task before Python 3.14.
        """
        pool, self._pool = self._pool, None
        if pool is None:
            return
        terminate = getattr(pool, "terminate_workers", None)  # Python >= 3.14
        if terminate is not None:
            terminate()
            return
        for process in list((getattr(pool, "_processes", None) or {}).values()):
            process.terminate()
        pool.shutdown(wait=True, cancel_futures=True)

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None


class DaskRunner(Runner):
    """Tasks on an existing Dask distributed cluster.

    Parameters
    ----------
    address : str
        The scheduler, ``tcp://HOST:8786``.
    timeout_s : float, optional
        How long to wait for the scheduler to answer, in s; default :data:`CONNECT_TIMEOUT_S`.
    """

    kind = "dask"

    def __init__(self, address: str, *, timeout_s: float | None = None) -> None:
        try:
            from dask.distributed import Client
        except ImportError as exc:
            raise SchedulerError(
                "--scheduler needs dask.distributed: pip install 'pulsectl[dask]' (or 'dask[distributed]')"
            ) from exc
        self.address = address
        try:
            timeout = CONNECT_TIMEOUT_S if timeout_s is None else timeout_s
            self._client = Client(address, timeout=f"{timeout}s", set_as_default=False)
        except (OSError, TimeoutError, ValueError, TypeError) as exc:
            raise SchedulerError(f"cannot reach the Dask scheduler at {address}: {exc}") from exc
        workers = self._client.scheduler_info().get("workers", {})
        self.workers = max(1, sum(int(w.get("nthreads", 1)) for w in workers.values()))

    def describe(self) -> str:
        return f"dask at {self.address}, {self.workers} worker thread{'s' if self.workers != 1 else ''}"

    def map(self, fn, tasks, *, desc=None, costs=None):
        from dask.distributed import as_completed

        futures: list[Any] = [None] * len(tasks)
        for i in longest_first(len(tasks), costs):
            futures[i] = self._client.submit(fn, *tasks[i], pure=False)

        def completed(fs):
            return as_completed(fs, loop=self._client.loop)

        try:
            return _collect(futures, completed, self._client.cancel, desc)
        except (ImportError, RuntimeError) as exc:
            # A cluster without pulsectl (or with other versions) cannot unpickle the tasks.
            if isinstance(exc, RuntimeError) and "deserializ" not in str(exc).lower():
                raise
            why = "it cannot deserialize them" if isinstance(exc, RuntimeError) else str(exc).splitlines()[0]
            raise SchedulerError(
                f"the Dask cluster at {self.address} cannot run pulsectl's tasks ({why}): "
                "install pulsectl and the same library versions on its scheduler and workers"
            ) from exc

    def close(self) -> None:
        self._client.close()


def longest_first(n: int, costs: Sequence[float] | None) -> list[int]:
    """The order to start ``n`` tasks in: by decreasing cost (ties and no costs: task order).

    >>> longest_first(4, [1.0, 5.0, 2.0, 5.0])
    [1, 3, 2, 0]
    """
    if costs is None:
        return list(range(n))
    if len(costs) != n:
        raise ValueError(f"costs must have one estimate per task ({n}), got {len(costs)}")
    return sorted(range(n), key=lambda i: -costs[i])


def make_runner(workers: int | None = None, scheduler: str | None = None) -> Runner:
    """The runner the CLI flags ask for: Dask where ``scheduler`` is given, else a pool or in-process.

    ``workers`` None: one process per core; 1: in this process.
    """
    if workers is not None and workers < 1:  # refused with --scheduler too, where it is not used
        raise SchedulerError(f"--workers must be >= 1, got {workers}")
    if scheduler:
        return DaskRunner(scheduler)
    n = workers if workers is not None else (os.cpu_count() or 1)
    return SerialRunner() if n == 1 else PoolRunner(n)


def split(n: int, parts: int) -> list[slice]:
    """``parts`` (at most n, at least 1) contiguous slices of range(n), as equal as possible, in order.

    >>> split(10, 3)
    [slice(0, 4, None), slice(4, 7, None), slice(7, 10, None)]
    """
    parts = max(1, min(parts, n))
    base, extra = divmod(n, parts)
    out, start = [], 0
    for i in range(parts):
        stop = start + base + (1 if i < extra else 0)
        out.append(slice(start, stop))
        start = stop
    return out
