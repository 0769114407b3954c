"""Switched (hybrid) plants: structure, environment, rollouts and the plant registry."""

from . import ex1, fo, mr, spring
from .check import CheckReport, check, require_ok
from .core import HybridSystem, PlantParams, make_params, validate_params
from .env import EnvState, observations, observe, reset, step
from .fingerprint import fingerprint
from .margins import derive_margin, with_margins
from .registry import make, names, register
from .rollout import Trajectory, rollout, rollout_policy, switch_steps, switch_times

for _m in (fo, ex1, mr, spring):
    register(_m.__name__.rsplit(".", 1)[-1], _m.make)
del _m

__all__ = [
    "HybridSystem", "PlantParams", "EnvState", "Trajectory", "CheckReport",
    "make_params", "validate_params", "observe", "observations", "reset", "step", "rollout",
    "rollout_policy", "switch_steps", "switch_times", "make", "names", "register", "check", "require_ok",
    "fingerprint", "derive_margin", "with_margins",
]

#: the modules that define the built-in plants (each plant's fingerprint covers what it
#: computes); the rest of the package -- Euler steps, rewards, rollouts -- is code every
#: group runs (``prl_jax.sweep.runner.code_digest``)
PLANT_MODULES = tuple(f"{__name__}.{m.__name__.rsplit('.', 1)[-1]}" for m in (ex1, fo, mr, spring))
