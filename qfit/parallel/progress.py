"""The live line of many tasks on a terminal's stderr:
``qfit: fits 12/64 done, best objective 1.234e-03, 4 s elapsed, ~18 s to go``.

The remaining time is the mean time per finished task so far times the
tasks to go (tasks run side by side, so it is wall time per task, not a
task's own time).  Rewritten as each task finishes and every second;
cleared at the end.  Off the terminal (a log, a file) and with -q nothing
is shown: the command's summary says what became of each task.
"""

from __future__ import annotations

import math
import threading
import time

TICK_SECONDS = 1.0


class TaskProgress:
    """Counts ``total`` tasks on ``progress.stream`` when ``progress`` (a
    :class:`qfit.commands.progress.Progress`) shows live lines."""

    def __init__(self, progress, total: int, what: str = "tasks", clock=time.monotonic):
        self.stream = progress.stream
        self.live = bool(progress.enabled and progress.live)
        self.total, self.what, self.clock = total, what, clock
        self.started = clock()
        self.done = 0
        self.best: float | None = None
        self._lock = threading.Lock()
        self._timer: threading.Timer | None = None
        if self.live:
            progress.end()
            self._tick()

    def task_done(self, objective: float | None = None) -> None:
        with self._lock:
            self.done += 1
            if objective is not None and math.isfinite(objective):
                self.best = objective if self.best is None else min(self.best, objective)
            self._show()

    def line(self) -> str:
        elapsed = self.clock() - self.started
        parts = [f"qfit: {self.what} {self.done}/{self.total} done"]
        if self.best is not None:
            parts.append(f"best objective {self.best:.4e}")
        parts.append(f"{elapsed:.0f} s elapsed")
        if 0 < self.done < self.total:
            parts.append(f"~{elapsed / self.done * (self.total - self.done):.0f} s to go")
        return ", ".join(parts)

    def close(self) -> None:
        with self._lock:
            if self._timer is not None:
                self._timer.cancel()
                self._timer = None
            if self.live:
                self._write("\r\x1b[K")
                self.live = False

    def _tick(self) -> None:
        with self._lock:
            if not self.live:
                return
            self._show()
            self._timer = threading.Timer(TICK_SECONDS, self._tick)
            self._timer.daemon = True
            self._timer.start()

    def _show(self) -> None:
        if self.live:
            self._write("\r\x1b[K" + self.line())

    def _write(self, text: str) -> None:
        try:
            self.stream.write(text)
            self.stream.flush()
        except (OSError, ValueError):  # the terminal went away: the work goes on
            self.live = False

    def __enter__(self):
        return self

    def __exit__(self, *exc_info):
        self.close()
        return False
