"""ODE models: the Model API (:mod:`qfit.models.base`) and the registry
(:mod:`qfit.models.registry`: built-in names, entry points, file.py:Class)."""

from qfit.models.base import Model
from qfit.models.registry import BUILTIN_MODELS, check_model_names, load_model

__all__ = ["Model", "load_model", "check_model_names", "BUILTIN_MODELS"]
