"""Sweep descriptions: presets, TOML/JSON sweep files, and their expansion into runs.

A sweep is a product: plants x algorithms x settings (a_l, a_hid, bs) x temperatures,
each with ``seeds`` seeds, episodes per plant, and ``config`` overrides for every run.
RL does not depend on T, so its runs are expanded once per setting (temperature null).
"""

from __future__ import annotations

import dataclasses
import json
import tomllib
from pathlib import Path
from typing import Any

from .train import ALGOS, Config

FIG3_SETTINGS = [[2, 64, 64], [2, 128, 128], [1, 64, 64]]

PRESETS: dict[str, dict[str, Any]] = {
    # The README's first command: fo, RL vs PRL, 5 seeds, about a minute on 2 CPU cores.
    "quick": {
        "plants": ["fo"], "algos": ["rl", "prl"], "seeds": 5,
        "temperatures": [0.01], "settings": [[2, 64, 64]],
        "episodes": {"default": 500}, "config": {},
    },
    # SPEC §5: the paper's Fig. 3, panels (a)-(f).
    "fig3": {
        "plants": ["fo", "mr", "spring"], "algos": ["rl", "prl"], "seeds": 5,
        "temperatures": [0.01, 0.001], "settings": FIG3_SETTINGS,
        "episodes": {"fo": 500, "mr": 300, "spring": 500, "default": 300}, "config": {},
    },
}

SWEEP_KEYS = {"plants", "algos", "seeds", "temperatures", "settings", "episodes", "config"}
CONFIG_FIELDS = {f.name for f in dataclasses.fields(Config)}


@dataclasses.dataclass(frozen=True)
class RunSpec:
    """One run: a config and one seed."""

    config: Config
    seed: int

    @property
    def temperature(self):
        return None if self.config.algo == "rl" else self.config.temperature


def load_sweep_file(path: str | Path) -> dict[str, Any]:
    """Read a sweep description from TOML or JSON; raise ValueError saying what is wrong."""
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"config file {str(path)!r} does not exist")
    text = path.read_text()
    try:
        if path.suffix == ".toml":
            data = tomllib.loads(text)
        elif path.suffix == ".json":
            data = json.loads(text)
        else:
            raise ValueError(f"config file {str(path)!r}: use a .toml or .json file")
    except (tomllib.TOMLDecodeError, json.JSONDecodeError) as e:
        raise ValueError(f"config file {str(path)!r} is malformed: {e}") from None
    preset = data.pop("preset", "quick")
    if preset not in PRESETS:
        raise ValueError(f"config file {str(path)!r}: unknown preset {preset!r}; "
                         f"choose from {', '.join(PRESETS)}")
    base = json.loads(json.dumps(PRESETS[preset]))
    unknown = set(data) - SWEEP_KEYS
    if unknown:
        raise ValueError(f"config file {str(path)!r}: unknown keys {sorted(unknown)}; "
                         f"allowed: {sorted(SWEEP_KEYS | {'preset'})}")
    base.update(data)
    return validate_sweep(base)


def validate_sweep(sweep: dict[str, Any]) -> dict[str, Any]:
    """Type-check a sweep description (one clear ValueError per problem)."""
    def need(cond, msg):
        if not cond:
            raise ValueError(msg)

    need(isinstance(sweep.get("plants"), list) and sweep["plants"], "plants: need a non-empty list")
    need(isinstance(sweep.get("algos"), list) and sweep["algos"], "algos: need a non-empty list")
    for a in sweep["algos"]:
        need(a in ALGOS, f"algos: unknown algorithm {a!r}; choose from {', '.join(ALGOS)}")
    need(isinstance(sweep.get("seeds"), int) and sweep["seeds"] >= 1, "seeds: need an integer >= 1")
    temps = sweep.get("temperatures")
    need(isinstance(temps, list) and temps and all(isinstance(t, (int, float)) and t > 0 for t in temps),
         f"temperatures: need a non-empty list of numbers > 0, got {temps!r}")
    settings = sweep.get("settings")
    need(isinstance(settings, list) and settings and all(
        isinstance(s, (list, tuple)) and len(s) == 3 and all(isinstance(v, int) and v >= 1 for v in s)
        for s in settings), f"settings: need a list of [a_l, a_hid, bs] positive integers, got {settings!r}")
    eps = sweep.get("episodes")
    need(isinstance(eps, (int, dict)), "episodes: need an integer or a table plant -> episodes")
    cfg = sweep.get("config", {})
    need(isinstance(cfg, dict), "config: need a table of Config fields")
    unknown = set(cfg) - CONFIG_FIELDS
    need(not unknown, f"config: unknown Config fields {sorted(unknown)}")
    return sweep


def episodes_for(sweep: dict[str, Any], plant: str) -> int:
    eps = sweep["episodes"]
    if isinstance(eps, int):
        return eps
    if plant in eps:
        return int(eps[plant])
    if "default" in eps:
        return int(eps["default"])
    raise ValueError(f"episodes: no episode count for plant {plant!r} (give one, or 'default')")


def expand(sweep: dict[str, Any]) -> list[RunSpec]:
    """Every run of a sweep, in a fixed order (plant, algo, setting, T, seed)."""
    sweep = validate_sweep(sweep)
    runs: list[RunSpec] = []
    for plant in sweep["plants"]:
        for algo in sweep["algos"]:
            for a_l, a_hid, bs in sweep["settings"]:
                temps = [Config.temperature] if algo == "rl" else sweep["temperatures"]
                for T in temps:
                    fields = {**sweep.get("config", {}), "plant": plant, "algo": algo,
                              "a_l": a_l, "a_hid": a_hid, "batch_size": bs,
                              "temperature": float(T), "episodes": episodes_for(sweep, plant)}
                    config = Config(**fields)
                    runs += [RunSpec(config, s) for s in range(sweep["seeds"])]
    return runs
