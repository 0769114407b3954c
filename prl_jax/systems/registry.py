"""Plants by name: the paper's four, plus any a user registers or names as ``module:attr``."""

from __future__ import annotations

from collections.abc import Callable

from .. import registry
from ..attributes import call_user
from .core import HybridSystem, PlantParams, validate_params

Plant = tuple[HybridSystem, PlantParams]
PlantFactory = Callable[[], Plant]


def register(name: str, plant: PlantFactory | Plant, *, overwrite: bool = False) -> None:
    """Register a plant under ``name``: a zero-argument factory returning
    ``(system, params)``, or that pair itself."""
    registry.register("plant", name, plant if callable(plant) else (lambda: plant), overwrite=overwrite)


def names() -> list[str]:
    """Registered plant names, sorted."""
    return sorted(registry.names("plant"))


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
    system, params = _from_object(registry.resolve("plant", name), f"plant {name!r}")
    return system, validate_params(system, params)
