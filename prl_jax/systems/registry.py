"""Plants by name: the paper's four, plus any a user registers or names as ``module:attr``."""

from __future__ import annotations

from collections.abc import Callable

from ..attributes import call_user, load_attribute
from .core import HybridSystem, PlantParams, validate_params

Plant = tuple[HybridSystem, PlantParams]
PlantFactory = Callable[[], Plant]

_REGISTRY: dict[str, PlantFactory] = {}


def register(name: str, plant: PlantFactory | Plant, *, overwrite: bool = False) -> None:
    """Register a plant under ``name``: a zero-argument factory returning
    ``(system, params)``, or that pair itself."""
    if not isinstance(name, str) or not name or ":" in name:
        raise ValueError(f"plant name must be a non-empty string without ':', got {name!r}")
    if name in _REGISTRY and not overwrite:
        raise ValueError(f"plant {name!r} is already registered (pass overwrite=True to replace it)")
    factory = plant if callable(plant) else (lambda: plant)
    _REGISTRY[name] = factory


def names() -> list[str]:
    """Registered plant names, sorted."""
    return sorted(_REGISTRY)


def _from_object(obj, where: str) -> Plant:
    if callable(obj) and not isinstance(obj, HybridSystem):
        obj = call_user(obj, where)
    if (isinstance(obj, tuple) and len(obj) == 2 and isinstance(obj[0], HybridSystem)
            and isinstance(obj[1], PlantParams)):
        return obj
    raise TypeError(f"{where} must be (HybridSystem, PlantParams) or a function returning "
                    f"that pair, got {type(obj).__name__}")


def make(name: str) -> Plant:
    """``(system, params)`` for a registered name or a ``package.module:attribute`` path."""
    if not isinstance(name, str):
        raise TypeError(f"plant must be given by name, got {type(name).__name__}")
    if ":" in name:
        obj = load_attribute(name, "plant")
        system, params = _from_object(obj, f"plant {name!r}")
    else:
        if name not in _REGISTRY:
            raise ValueError(f"unknown plant {name!r}; known plants: {', '.join(names())} "
                             f"(or give 'package.module:attribute')")
        system, params = _from_object(_REGISTRY[name], f"plant {name!r}")
    return system, validate_params(system, params)
