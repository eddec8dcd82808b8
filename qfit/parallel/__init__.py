"""Independent tasks (fits) run in parallel: in this process, in local worker
processes (``-j N``) or on a Dask distributed cluster (``--scheduler ADDRESS``).

Every task is ``fn(payload)`` with a module-level ``fn`` (pickled by
reference: qfit is installed on the workers) and a picklable payload.
:meth:`Executor.map` returns the results in payload order, whatever the
number of workers and the order the tasks finish in, so a command's output
does not depend on either.  A task that raises gives a :class:`TaskFailure`
in its place and the other tasks go on.

A worker needs no shared file system: a :class:`ProblemShipment` carries
the project file's text and the bytes of every file it reads (the inputs of
``qfit deps``), and rebuilds the :class:`~qfit.fit.problem.Problem` on the
worker once per process.
"""

from __future__ import annotations

from qfit.parallel.executors import (Executor, DaskExecutor, ProcessExecutor,
                                     SerialExecutor, TaskFailure, executor)
from qfit.parallel.shipment import ProblemShipment

__all__ = ["TaskFailure", "Executor", "SerialExecutor", "ProcessExecutor", "DaskExecutor",
           "executor", "ProblemShipment"]
