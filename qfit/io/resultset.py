"""The result files of one fit as one set: ``PROJECT.m``, ``.plot``,
``.residuals``, ``.restart.json`` and ``.yaml``, written so that a reader can
tell whether they all come from the same fit.

Five renames cannot be made atomic together, so a fit killed while it puts
its files in place can leave some files of the new fit beside some of the
old one.  Such a mix is detected, never silently used:

* **Run id.**  Every file carries the same ``run_id``: the first 16 hex
  digits of SHA-256 over the five texts as they are without it (in the
  order of :data:`KINDS`).  Files with different content have different ids;
  the same fit gives the same id, so the files stay byte-identical from run
  to run.  The id is a line near the top of each file
  (:data:`qfit.io.runid.ID_LINES`):
  ``qfit.run_id = '…';`` in the .m, ``run_id: …`` after ``format:`` in the
  .yaml, ``# run_id: …`` in the .plot and .residuals headers, ``"run_id"``
  after ``"format"`` in the restart JSON.
* **Readers compare.**  ``qfit plot``, ``qfit diff``, ``-c`` and ``qfit eig
  --from-fit`` call :func:`qfit.io.runid.check_result_set`: the files present must carry
  one run id, else a :class:`~qfit.io.runid.MixedResultsError` (exit status 2).  A set in
  which no file carries an id was written by an earlier qfit version and is
  read as before; a file without an id beside files with one is a mix.
* **make.**  The files are written to locked temporary files
  (:mod:`qfit.atomic`) whose mtime is set to the epoch; the old result files
  get that mtime too; then the temporary files are renamed in the order of
  :data:`KINDS` (the .yaml, the manifest, last), and only when all are in
  place do they get the current time, again the .yaml last.  So a result
  file is newer than the fit's inputs only if the whole set is complete, and
  whichever result file a Makefile names as its goal, an interrupted set is
  out of date.
* **Orphans.**  Before it writes, the fit removes the temporary files that
  killed runs left in the output folder (:func:`qfit.atomic.remove_orphans`).
"""

from __future__ import annotations

import os
import time
from pathlib import Path

from qfit.atomic import PendingFile, remove_orphans
from qfit.io.runid import kind_of, ordered, run_id, with_run_id


def result_texts(result, unknowns) -> dict[str, str]:
    """The five files of a fit result, without run ids."""
    from qfit.io.matlab import format_matlab
    from qfit.io.plotfile import format_plot
    from qfit.io.residuals import format_residuals
    from qfit.io.restart import format_restart
    from qfit.io.summary import format_summary

    plots = ({f"plot:{part.name}": format_plot(result.experiment_result(part.name))
              for part in result.experiments} if result.experiments
             else {"plot": format_plot(result)})
    return {"m": format_matlab(result), **plots, "residuals": format_residuals(result),
            "restart": format_restart(result, unknowns), "yaml": format_summary(result)}


def write_result_set(result, unknowns, paths: dict[str, Path]) -> list[Path]:
    """Write the result files of ``result`` to ``paths`` (:func:`qfit.io.paths.result_paths`)
    as the module doc describes; returns the .m, .yaml, .plot and .residuals paths."""
    texts = result_texts(result, unknowns)
    ident = run_id(texts)
    kinds = ordered(texts)
    names = {paths[kind].name for kind in kinds}
    remove_orphans(paths["yaml"].parent, legacy_targets=names.__contains__)
    pending = {}
    try:
        for kind in kinds:
            text = with_run_id(kind, texts[kind], ident)
            pending[kind] = PendingFile(paths[kind])
            pending[kind].write(lambda handle, text=text: handle.write(text))
            pending[kind].set_mtime(0)
        for kind in kinds:
            _set_mtime(paths[kind], 0)
        for kind in kinds:
            pending[kind].commit()
            del pending[kind]
    finally:
        for left in pending.values():
            left.discard()
    now = time.time_ns()
    for kind in kinds:
        _set_mtime(paths[kind], now)
    plots = [paths[kind] for kind in kinds if kind_of(kind) == "plot"]
    return [paths["m"], paths["yaml"], *plots, paths["residuals"]]


def _set_mtime(path: Path, ns: int) -> None:
    """Best effort: a file that is not ours to touch (a symlink, another
    owner's file) keeps its time; the rename replaces it all the same."""
    try:
        if not path.is_symlink():
            os.utime(path, ns=(ns, ns))
    except OSError:
        pass


