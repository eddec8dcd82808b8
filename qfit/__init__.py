"""qfit: estimate unknown parameters of ODE models from measured time series.

The public API is imported lazily so that ``qfit --version`` and commands
that only read results do not pay for numpy, scipy, lark or matplotlib.
"""

__version__ = "0.1.0"

_LAZY = {
    "QfitError": "qfit.errors",
    "ProjectError": "qfit.errors",
    "DataError": "qfit.errors",
    "ModelError": "qfit.errors",
    "IntegrationError": "qfit.errors",
    "Model": "qfit.models.base",
    "load_project": "qfit.project",
}

__all__ = ["__version__", *_LAZY]


def __getattr__(name):
    module_name = _LAZY.get(name)
    if module_name is None:
        raise AttributeError(f"module 'qfit' has no attribute {name!r}")
    import importlib

    value = getattr(importlib.import_module(module_name), name)
    globals()[name] = value
    return value
