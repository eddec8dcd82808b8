"""Executors: ``map(fn, payloads)`` in this process, in local worker
processes or on a Dask distributed cluster, with one contract.

Each task runs :func:`run_task` on the worker, which turns an exception
into a one-line message there (exceptions need not be picklable, and a
worker that cannot unpickle a foreign exception type loses nothing).  The
calling process collects the outcomes as they finish, calls
``on_result(index, outcome)`` for each, and returns them in payload order.

Ctrl-C: local workers ignore SIGINT (the terminal sends it to the whole
process group); the calling process cancels the tasks that have not
started, stops the workers, reports the tasks that had finished and
re-raises, so a caller that writes each result as it arrives keeps them.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

from qfit.errors import OptionError, QfitError

#: the thread pools of numpy's BLAS: one thread per worker process, since the
#: workers already use the cores
THREAD_VARIABLES = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")

DASK_MISSING = ("--scheduler needs the optional package dask.distributed: "
                "pip install 'qfit[dask]'")


@dataclass(frozen=True)
class TaskFailure:
    """A task that raised: its payload's index and what went wrong, in one line."""

    index: int
    message: str


def failure_message(exc: BaseException) -> str:
    """One line: a QfitError's message, or 'ExcType: text' for anything else."""
    text = str(exc) if isinstance(exc, QfitError) else f"{type(exc).__name__}: {exc}"
    lines = [line.strip() for line in text.splitlines() if line.strip()]
    return lines[0] if lines else type(exc).__name__


def run_task(fn, payload):
    """``(True, fn(payload))``, or ``(False, message)`` when fn raised."""
    try:
        return True, fn(payload)
    except Exception as exc:  # noqa: BLE001 - a task's failure is its outcome
        return False, failure_message(exc)


def _outcome(index: int, ok_value) -> object:
    ok, value = ok_value
    return value if ok else TaskFailure(index, value)


class Executor:
    """Runs ``fn(payload)`` for many payloads; a context manager."""

    workers: int = 1

    def map(self, fn, payloads: list, on_result=None) -> list:
        """``fn(payload)`` for every payload, in payload order, a
        :class:`TaskFailure` where fn raised.  ``on_result(index,
        outcome)`` is called in this process as each task finishes.  On
        KeyboardInterrupt the tasks not started are cancelled, on_result is
        called for those that had finished, and the interrupt re-raised."""
        raise NotImplementedError

    def close(self) -> None:
        pass

    def __enter__(self):
        return self

    def __exit__(self, *exc_info):
        self.close()
        return False


class SerialExecutor(Executor):
    """Every task in this process, one after the other: no pool, no pickling."""

    workers = 1

    def map(self, fn, payloads: list, on_result=None) -> list:
        results = []
        for index, payload in enumerate(payloads):
            results.append(_outcome(index, run_task(fn, payload)))
            if on_result is not None:
                on_result(index, results[-1])
        return results


def _collect(finished, count: int, on_result, stop, leftovers) -> list:
    """The outcomes that ``finished`` yields as ``(index, (ok, value))``, in
    index order.  On KeyboardInterrupt: ``stop()`` the rest, report what
    ``leftovers()`` (the finished, unreported ``(index, (ok, value))``) holds, re-raise."""
    results: list = [None] * count
    reported: set[int] = set()
    try:
        for index, ok_value in finished:
            results[index] = _outcome(index, ok_value)
            reported.add(index)
            if on_result is not None:
                on_result(index, results[index])
    except KeyboardInterrupt:
        stop()
        for index, ok_value in leftovers():
            if index not in reported and on_result is not None:
                reported.add(index)
                on_result(index, _outcome(index, ok_value))
        raise
    return results


def _worker_setup() -> None:
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    for name in THREAD_VARIABLES:
        os.environ.setdefault(name, "1")


def _lost(index: int, exc: BaseException):
    return index, (False, f"worker lost: {failure_message(exc)}")


class ProcessExecutor(Executor):
    """``workers`` local processes (concurrent.futures), started by forkserver
    where the platform has it, else spawn: a fork of a process that runs
    threads may inherit a held lock."""

    def __init__(self, workers: int):
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor

        method = ("forkserver" if "forkserver" in multiprocessing.get_all_start_methods()
                  else "spawn")
        self.workers = workers
        self._pool = ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context(method),
                                         initializer=_worker_setup)

    def map(self, fn, payloads: list, on_result=None) -> list:
        from concurrent.futures import as_completed

        futures = {self._pool.submit(run_task, fn, payload): index
                   for index, payload in enumerate(payloads)}

        def finished():
            for future in as_completed(futures):
                yield self._result(futures[future], future)

        def leftovers():
            return [self._result(index, future) for future, index in futures.items()
                    if future.done() and not future.cancelled()]

        return _collect(finished(), len(payloads), on_result, self._stop, leftovers)

    @staticmethod
    def _result(index, future):
        exc = future.exception()
        return _lost(index, exc) if exc is not None else (index, future.result())

    def _stop(self) -> None:
        # tasks under way are abandoned: the user asked to stop, not to wait
        processes = list(getattr(self._pool, "_processes", {}).values())
        self._pool.shutdown(wait=False, cancel_futures=True)
        for process in processes:
            process.terminate()

    def close(self) -> None:
        self._pool.shutdown(wait=True, cancel_futures=True)


class DaskExecutor(Executor):
    """The tasks on a Dask distributed cluster (``dask.distributed.Client``);
    ``workers`` is the number of worker threads the scheduler knows."""

    def __init__(self, address: str):
        try:
            from dask.distributed import Client
        except ImportError:
            raise OptionError(DASK_MISSING) from None
        try:
            self._client = Client(address, timeout=20)
        except (OSError, TimeoutError, ValueError) as exc:
            raise OptionError(f"--scheduler {address}: cannot connect "
                              f"({failure_message(exc)})") from None
        threads = self._client.nthreads()
        self.workers = max(1, sum(threads.values()))

    def map(self, fn, payloads: list, on_result=None) -> list:
        from dask.distributed import as_completed

        futures = [self._client.submit(run_task, fn, payload, pure=False)
                   for payload in payloads]
        index_of = {future.key: index for index, future in enumerate(futures)}

        def finished():
            for future in as_completed(futures):
                yield self._result(index_of[future.key], future)

        def leftovers():
            return [self._result(index, future) for index, future in enumerate(futures)
                    if future.status in ("finished", "error")]

        def stop():
            self._client.cancel(futures)

        return _collect(finished(), len(payloads), on_result, stop, leftovers)

    @staticmethod
    def _result(index, future):
        if future.status == "error":
            return _lost(index, future.exception())
        return index, future.result()

    def close(self) -> None:
        self._client.close()


def executor(jobs: int | None = None, scheduler: str | None = None) -> Executor:
    """The executor of ``-j jobs`` / ``--scheduler ADDRESS``: jobs None ->
    one process per core; 1 -> in this process; more -> local worker
    processes; a scheduler address ('tcp://host:port') -> that Dask cluster."""
    if scheduler is not None:
        if jobs is not None:
            raise OptionError("give -j or --scheduler, not both")
        return DaskExecutor(scheduler)
    if jobs is None:
        jobs = os.cpu_count() or 1
    if jobs < 1:
        raise OptionError(f"-j (worker processes) must be >= 1, got {jobs}")
    return SerialExecutor() if jobs == 1 else ProcessExecutor(jobs)
