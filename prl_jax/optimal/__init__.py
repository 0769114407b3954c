"""Optimal open-loop control of the discrete switched problem (SPEC §1): ``solve``."""

from .dp import ValueGrid, greedy_rollout, solve_grid
from .schedule import forced_rollout, polish, probe_planes
from .solution import Solution
from .solver import solve, solve_continuation

__all__ = ["Solution", "solve", "solve_continuation", "ValueGrid", "solve_grid", "greedy_rollout",
           "forced_rollout", "polish", "probe_planes"]
