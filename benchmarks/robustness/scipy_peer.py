"""The scipy peer for the robustness families: ``benchmarks/peers/peer_scipy.py``
(least_squares over single-shooting solve_ivp) with this benchmark's models
installed (scipy_models.py).

    python scipy_peer.py SPEC.json OUT.json
"""

import sys

import scipy_models

if __name__ == "__main__":
    scipy_models.install()
    scipy_models.peer_scipy.main(sys.argv[1], sys.argv[2])
