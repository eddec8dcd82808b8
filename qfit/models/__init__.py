"""ODE models: the Model API (:mod:`qfit.models.base`) and the registry."""

from qfit.models.base import Model

__all__ = ["Model"]
