"""The eigenvalue file ``PROJECT.eig.yaml`` that ``qfit eig`` writes and
``qfit plot`` reads.

``<stem>.eig.yaml`` (beside the project, or in ``-o DIR``) holds::

    times: [t_0, ...]                        # s
    eigenvalues_real: [[...], ...]           # one list per time, n_states each
    eigenvalues_imag: [[...], ...]           # (sorted by real, then imaginary part)
    clusters:
      - {kind: complex, f_min, f_max, damping_min, damping_max, count}
      - {kind: real, decay_min, decay_max, count}

:func:`eig_dict` is that content (the one list of its fields);
:mod:`qfit.io.yamlfile` writes it with numbers as ``%.9e`` (``.inf``/``-.inf``/``.nan`` for the non-finite decay
constants of zero or unstable eigenvalues) and the lists indented under
their keys (``EIG_STYLE``), so the file is deterministic and every value
parses as a YAML float.  ``count`` is the number of pairs (complex) or
eigenvalues (real) in the cluster over all times.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from qfit.io.numbers import Matrix
from qfit.io.yamlfile import write_yaml


def eig_dict(lin, summary) -> dict:
    """The content of ``<stem>.eig.yaml`` (module doc) as plain data."""
    clusters = [{"kind": "complex", "f_min": float(c.frequency_hz[0]),
                 "f_max": float(c.frequency_hz[1]), "damping_min": float(c.damping[0]),
                 "damping_max": float(c.damping[1]), "count": int(c.count)}
                for c in summary.oscillations]
    clusters += [{"kind": "real", "decay_min": float(c.decay_constant_s[0]),
                  "decay_max": float(c.decay_constant_s[1]), "count": int(c.count)}
                 for c in summary.real]
    return {"times": [float(t) for t in lin.t],
            "eigenvalues_real": Matrix(row.real.tolist() for row in lin.eigenvalues),
            "eigenvalues_imag": Matrix(row.imag.tolist() for row in lin.eigenvalues),
            "clusters": clusters}


#: how the eig file writes numbers and lists (module doc)
EIG_STYLE = {"float_format": "%.9e", "indent_sequences": True}


def write_eig(path, header: str, lin, summary) -> Path:
    """Write the eigenvalue file of a linearization and its clusters atomically."""
    return write_yaml(path, header, eig_dict(lin, summary), **EIG_STYLE)


def read_eigenvalues(path) -> dict:
    """``PROJECT.eig.yaml`` (keys times, eigenvalues_real, eigenvalues_imag: one
    list per time) as arrays ``times`` (M,) and ``eigenvalues`` (M, n) complex."""
    import yaml

    from qfit.errors import QfitError

    try:
        data = yaml.safe_load(Path(path).read_text(encoding="utf-8"))
        times = np.asarray(data["times"], dtype=float)
        real = np.asarray(data["eigenvalues_real"], dtype=float)
        imag = np.asarray(data["eigenvalues_imag"], dtype=float)
    except (OSError, KeyError, TypeError, ValueError, yaml.YAMLError) as exc:
        raise QfitError(f"{path}: cannot read the eigenvalues ({type(exc).__name__}: {exc})") \
            from None
    if real.shape != imag.shape or real.ndim != 2 or real.shape[0] != times.shape[0]:
        raise QfitError(f"{path}: eigenvalues_real, eigenvalues_imag and times do not match "
                        f"in shape")
    return {"times": times, "eigenvalues": real + 1j * imag}
