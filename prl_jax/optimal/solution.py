"""The result of ``optimal.solve``: plain numbers, arrays and a JSON-able round trip."""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np


class Solution(NamedTuple):
    """Optimal open-loop control of the discrete problem (forward Euler, u_k held over a
    step, u in the box).

    cost: C = sum L dt + psi of ``controls`` replayed with ``systems.rollout`` in the
        precision of the params given to ``solve`` (float32 by default) -- the number a
        user gets back; ``cost64`` is the same controls replayed in float64.
    controls (N, n_u), states (N+1, n_x), modes (N,): that replay.
    switch_times: ``systems.switch_times(modes, dt)``, [(t, from, to), ...].
    method: which start won ("dp", "gradient" or "init"), with "+schedule-search" when
        moving switching steps improved it.
    n_agree / n_starts: how many of the polished starts reached ``cost`` (rel. 1e-4).
    """

    cost: float
    controls: np.ndarray
    states: np.ndarray
    modes: np.ndarray
    switch_times: list
    method: str
    n_agree: int = 0
    n_starts: int = 0
    cost64: float = float("nan")
    margin: float = 0.0
    plant: str = ""
    dt: float = 0.0
    seconds: float = 0.0
    candidates: dict = {}

    @property
    def J(self) -> float:
        """J = -C (the sign of the paper's Fig. 3)."""
        return -self.cost

    def to_dict(self) -> dict[str, Any]:
        """Plain lists, ints, floats and strings only (strict JSON: a non-finite number
        is written as null)."""
        fin = lambda v: float(v) if np.isfinite(v) else None
        return {
            "cost": fin(self.cost),
            "controls": np.asarray(self.controls, float).tolist(),
            "states": np.asarray(self.states, float).tolist(),
            "modes": np.asarray(self.modes, int).tolist(),
            "switch_times": [[float(t), int(a), int(b)] for t, a, b in self.switch_times],
            "method": str(self.method), "n_agree": int(self.n_agree),
            "n_starts": int(self.n_starts), "cost64": fin(self.cost64),
            "margin": float(self.margin), "plant": str(self.plant), "dt": float(self.dt),
            "seconds": float(self.seconds),
            "candidates": {str(k): fin(v) for k, v in self.candidates.items()},
            "dtype": str(np.asarray(self.controls).dtype),
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Solution:
        """Inverse of ``to_dict``; controls and states come back in the dtype they had
        (JSON floats hold float32 and float64 values exactly)."""
        missing = [k for k in ("cost", "controls", "states", "modes", "method") if k not in d]
        if missing:
            raise ValueError(f"Solution.from_dict: missing keys {missing}")
        dtype = np.dtype(d.get("dtype", "float32"))
        num = lambda v: float("nan") if v is None else float(v)
        return cls(
            cost=num(d["cost"]),
            controls=np.asarray(d["controls"], dtype),
            states=np.asarray(d["states"], dtype),
            modes=np.asarray(d["modes"], np.int32),
            switch_times=[(float(t), int(a), int(b)) for t, a, b in d.get("switch_times", [])],
            method=str(d["method"]), n_agree=int(d.get("n_agree", 0)),
            n_starts=int(d.get("n_starts", 0)), cost64=num(d.get("cost64")),
            margin=float(d.get("margin", 0.0)), plant=str(d.get("plant", "")),
            dt=float(d.get("dt", 0.0)), seconds=float(d.get("seconds", 0.0)),
            candidates={str(k): num(v) for k, v in d.get("candidates", {}).items()})

    def __repr__(self):
        sw = ", ".join(f"{t:.4g}: R{a + 1}->R{b + 1}" for t, a, b in self.switch_times[:8])
        more = " ..." if len(self.switch_times) > 8 else ""
        return (f"Solution({self.plant or 'plant'}: C = {self.cost:.6g}, dt = {self.dt}, "
                f"switches [{sw}{more}], method {self.method!r}, "
                f"{self.n_agree}/{self.n_starts} starts agree)")
