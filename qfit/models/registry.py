"""Find a model class from the project's ``model = ...`` spec.

A spec is one of
  * a built-in name (case-sensitive), see :data:`BUILTIN_MODELS`; the module
    of a built-in is imported only when it is asked for;
  * the name of an installed entry point in group ``qfit.models``;
  * ``path/to/file.py:ClassName``, the path relative to ``base_dir`` (the
    project file's folder) unless absolute.
:func:`load_model` returns an instance of the class.
"""

from __future__ import annotations

import hashlib
import importlib
import importlib.util
import pathlib
import sys

from qfit.errors import ModelError
from qfit.models.base import Model

ENTRY_POINT_GROUP = "qfit.models"

#: built-in model name -> "module:Class" (imported lazily)
BUILTIN_MODELS: dict[str, str] = {
    "DeadZoneOscillator": "qfit.models.examples:DeadZoneOscillator",
    "BouncingBall": "qfit.models.examples:BouncingBall",
    "SwitchedChain": "qfit.models.examples:SwitchedChain",
    "Powertrain": "qfit.models.powertrain:Powertrain",
    "SmallPowertrain": "qfit.models.powertrain:SmallPowertrain",
}

KINDS = ("states", "params", "controls", "outputs")


def _entry_points():
    # imported here: importlib.metadata costs 10 ms, and only a model name
    # that is neither a file nor a built-in needs it
    from importlib import metadata

    return {ep.name: ep for ep in metadata.entry_points(group=ENTRY_POINT_GROUP)}


def available_models() -> list[str]:
    """Built-in names followed by installed entry point names."""
    names = list(BUILTIN_MODELS)
    names += sorted(n for n in _entry_points() if n not in BUILTIN_MODELS)
    return names


def _instantiate(cls, origin: str) -> Model:
    if not (isinstance(cls, type) and issubclass(cls, Model)):
        raise ModelError(f"{origin} is not a subclass of qfit.Model")
    try:
        return cls()
    except Exception as exc:  # the user's constructor failed
        raise ModelError(f"{origin}: creating the model failed: {type(exc).__name__}: {exc}") from exc


def _load_file(spec: str, base_dir: pathlib.Path) -> Model:
    file_part, _, class_name = spec.rpartition(":")
    path = pathlib.Path(file_part)
    if not path.is_absolute():
        path = pathlib.Path(base_dir) / path
    if not class_name:
        raise ModelError(f"model spec '{spec}' names no class; write path/to/file.py:ClassName")
    if not path.is_file():
        raise ModelError(f"model file not found: {path} (from model spec '{spec}')")
    digest = hashlib.sha1(str(path.resolve()).encode()).hexdigest()[:12]
    module_name = f"qfit_user_model_{path.stem}_{digest}"
    module_spec = importlib.util.spec_from_file_location(module_name, path)
    module = importlib.util.module_from_spec(module_spec)
    sys.modules[module_name] = module
    try:
        module_spec.loader.exec_module(module)
    except Exception as exc:
        del sys.modules[module_name]
        raise ModelError(f"loading model file {path} failed: {type(exc).__name__}: {exc}") from exc
    cls = getattr(module, class_name, None)
    if cls is None:
        classes = sorted(n for n, v in vars(module).items()
                         if isinstance(v, type) and issubclass(v, Model) and v is not Model)
        hint = f"; Model classes there: {', '.join(classes)}" if classes else ""
        raise ModelError(f"model file {path} has no class '{class_name}'{hint}")
    return _instantiate(cls, f"{path}:{class_name}")


def load_model(spec: str, base_dir: pathlib.Path) -> Model:
    """The model named by ``spec`` (see module doc), instantiated."""
    spec = spec.strip()
    if ":" in spec and spec.rpartition(":")[0].endswith(".py"):
        return _load_file(spec, base_dir)
    if spec in BUILTIN_MODELS:
        module_name, _, class_name = BUILTIN_MODELS[spec].partition(":")
        try:
            cls = getattr(importlib.import_module(module_name), class_name)
        except (ImportError, AttributeError) as exc:
            raise ModelError(f"built-in model '{spec}' is not available: {exc}") from exc
        return _instantiate(cls, f"built-in model '{spec}'")
    entry = _entry_points().get(spec)
    if entry is not None:
        try:
            cls = entry.load()
        except Exception as exc:
            raise ModelError(f"loading entry point '{spec}' ({entry.value}) failed: "
                             f"{type(exc).__name__}: {exc}") from exc
        return _instantiate(cls, f"entry point '{spec}' ({entry.value})")
    names = available_models()
    close = _close_matches(spec, names, n=1)
    hint = f" (did you mean '{close[0]}'?)" if close else ""
    raise ModelError(f"unknown model '{spec}'{hint}; available models: {', '.join(names)}; "
                     f"or give path/to/file.py:ClassName")


def check_model_names(model: Model, kind: str, given_names) -> None:
    """Raise one ModelError unless ``given_names`` are exactly the model's
    names of ``kind`` (states, params, controls or outputs), in any order.
    The message lists missing names, extra names with near misses, and
    duplicates."""
    if kind not in KINDS:
        raise ValueError(f"kind must be one of {', '.join(KINDS)}, got {kind!r}")
    expected = list(getattr(model, kind))
    given = list(given_names)
    missing = [n for n in expected if n not in given]
    extra = [n for n in given if n not in expected]
    duplicates = sorted({n for n in given if given.count(n) > 1})
    if not (missing or extra or duplicates):
        return
    parts = []
    if missing:
        parts.append("missing: " + ", ".join(missing))
    if extra:
        described = []
        for name in extra:
            close = _close_matches(name, missing, n=1, cutoff=0.5)
            described.append(f"{name} (did you mean {close[0]}?)" if close else name)
        parts.append("not in the model: " + ", ".join(described))
    if duplicates:
        parts.append("given more than once: " + ", ".join(duplicates))
    raise ModelError(f"model {model.name}: {kind} do not match the model's {kind} "
                     f"({', '.join(expected) or 'none'}); " + "; ".join(parts))


def check_observes(model: Model) -> None:
    """Raise a ModelError unless the model's ``observes`` maps names of its
    outputs to names of its states (see :class:`qfit.models.base.Model`)."""
    observes = getattr(model, "observes", None) or {}
    if not isinstance(observes, dict):
        raise ModelError(f"model {model.name}: observes must be a dict of output name -> "
                         f"state name, e.g. {{'z_x': 'x'}}; got {type(observes).__name__}")
    for output, state in observes.items():
        if output not in model.outputs:
            raise ModelError(f"model {model.name}: observes: {output!r} is not an output of "
                             f"the model{_hint(output, model.outputs)} "
                             f"(outputs: {', '.join(model.outputs) or 'none'})")
        if state not in model.states:
            raise ModelError(f"model {model.name}: observes[{output!r}]: {state!r} is not a "
                             f"state of the model{_hint(state, model.states)} "
                             f"(states: {', '.join(model.states) or 'none'})")


def _hint(name, choices) -> str:
    close = _close_matches(str(name), list(choices), n=1, cutoff=0.5)
    return f"; did you mean {close[0]!r}?" if close else ""


def _close_matches(word, choices, **options):
    import difflib  # only for error messages

    return difflib.get_close_matches(word, choices, **options)
