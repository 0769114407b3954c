"""Sweep descriptions: presets, TOML/JSON sweep files, and their expansion into runs.

A sweep is a product: plants x actors x settings (a_l, a_hid, bs) x temperatures, each
with ``seeds`` seeds and an episode count per plant, trained with one option set
(``prl_jax.options``) and ``config`` overrides of any other ``Config`` field. The plain
MLP actor does not depend on T, so its runs are expanded once per setting (temperature
null).
"""

from __future__ import annotations

import dataclasses
import json
import tomllib
from pathlib import Path
from typing import Any

from . import options as option_sets
from .config import Config

FIG3_SETTINGS = [[2, 64, 64], [2, 128, 128], [1, 64, 64]]

PRESETS: dict[str, dict[str, Any]] = {
    # The README's first command: fo, RL vs PRL, 5 seeds, about a minute on 2 CPU cores.
    "quick": {
        "plants": ["fo"], "actors": ["rl", "prl"], "seeds": 5,
        "temperatures": [0.01], "settings": [[2, 64, 64]],
        "episodes": {"default": 500}, "options": "paper", "config": {},
    },
    # The paper's Fig. 3, panels (a)-(f): three settings per actor, T = 0.01 and 0.001.
    "fig3": {
        "plants": ["fo", "mr", "spring"], "actors": ["rl", "prl"], "seeds": 5,
        "temperatures": [0.01, 0.001], "settings": FIG3_SETTINGS,
        "episodes": {"fo": 500, "mr": 300, "spring": 500, "default": 300}, "options": "paper",
        "config": {},
    },
}

SWEEP_KEYS = {"plants", "actors", "seeds", "temperatures", "settings", "episodes", "options", "config",
              "config_class"}
ALIASES = {"algos": "actors"}  # the paper's word for the actor
#: Config fields a sweep sets itself (its axes); the ``config`` table may not set them
AXIS_FIELDS = {"plant": "plants", "actor": "actors", "a_l": "settings", "a_hid": "settings",
               "batch_size": "settings", "temperature": "temperatures", "episodes": "episodes"}


def config_class(name: str | None) -> type[Config]:
    """The ``Config`` class a sweep's ``config_class`` names: ``package.module:attribute``,
    a subclass with fields of its own (a user rule's hyperparameters), or Config itself
    when None. Records name it (``class_name``), so ``load_policy`` rebuilds the config."""
    if name is None or name == class_name(Config):
        return Config
    from .attributes import load_attribute
    if not isinstance(name, str):
        raise ValueError(f"config_class: need 'package.module:attribute', got {name!r}")
    cls = load_attribute(name, "config_class")
    if not (isinstance(cls, type) and issubclass(cls, Config)):
        raise ValueError(f"config_class {name!r}: not a subclass of prl_jax.config.Config "
                         f"(got {type(cls).__name__} {cls!r})")
    return cls


def class_name(cls: type) -> str:
    return f"{cls.__module__}:{cls.__qualname__}"


@dataclasses.dataclass(frozen=True)
class RunSpec:
    """One run: a config and one seed."""

    config: Config
    seed: int

    @property
    def temperature(self):
        """The run's temperature, or None for an actor that does not use one."""
        from .networks import config_actor_info
        return self.config.temperature if config_actor_info(self.config).uses_temperature else None


def load_sweep_file(path: str | Path) -> dict[str, Any]:
    """Read a sweep description from TOML or JSON; raise ValueError saying what is wrong."""
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"config file {str(path)!r} does not exist")
    try:
        text = path.read_text()
        if path.suffix == ".toml":
            data = tomllib.loads(text)
        elif path.suffix == ".json":
            data = json.loads(text)
        else:
            raise ValueError(f"config file {str(path)!r}: use a .toml or .json file")
    except (tomllib.TOMLDecodeError, json.JSONDecodeError, UnicodeDecodeError) as e:
        raise ValueError(f"config file {str(path)!r} is malformed: {e}") from None
    except RecursionError:
        raise ValueError(f"config file {str(path)!r} is nested too deeply to be a sweep description") from None
    if not isinstance(data, dict):
        raise ValueError(f"config file {str(path)!r}: expected a table of sweep keys at the top, "
                         f"got a {type(data).__name__}")
    preset = data.pop("preset", "quick")
    if not isinstance(preset, str) or preset not in PRESETS:
        raise ValueError(f"config file {str(path)!r}: unknown preset {preset!r}; "
                         f"choose from {', '.join(PRESETS)}")
    base = json.loads(json.dumps(PRESETS[preset]))
    for old, new in ALIASES.items():
        if old in data:
            data[new] = data.pop(old)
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

    def names(key):
        v = sweep.get(key)
        need(isinstance(v, list) and v and all(isinstance(x, str) and x for x in v),
             f"{key}: need a non-empty list of names, got {v!r}")

    names("plants")
    names("actors")
    from . import registry
    for a in sweep["actors"]:
        need(registry.known("actor", a), f"actors: unknown actor {a!r}; choose from "
             f"{', '.join(registry.names('actor'))} or give 'package.module:attribute'")
    need(isinstance(sweep.get("seeds"), int) and not isinstance(sweep["seeds"], bool)
         and sweep["seeds"] >= 1, f"seeds: need an integer >= 1, got {sweep.get('seeds')!r}")
    temps = sweep.get("temperatures")
    need(isinstance(temps, list) and temps and all(
        isinstance(t, (int, float)) and not isinstance(t, bool) and t > 0 for t in temps),
        f"temperatures: need a non-empty list of numbers > 0, got {temps!r}")
    settings = sweep.get("settings")
    need(isinstance(settings, list) and settings and all(
        isinstance(s, (list, tuple)) and len(s) == 3
        and all(isinstance(v, int) and not isinstance(v, bool) and v >= 1 for v in s)
        for s in settings), f"settings: need a list of [a_l, a_hid, bs] positive integers, got {settings!r}")
    for key, flag in (("plants", "--plant"), ("actors", "--actor"), ("temperatures", "--temperature"),
                      ("settings", "--setting")):
        values = [tuple(v) if isinstance(v, list) else v for v in sweep[key]]
        repeated = sorted({str(list(v) if isinstance(v, tuple) else v) for v in values if values.count(v) > 1})
        need(not repeated, f"{key} ({flag}): {', '.join(repeated)} given more than once; each value once "
             f"(a repeated value trains the same seeds again and counts them as more seeds)")
    eps = sweep.get("episodes")
    ok_int = lambda v: isinstance(v, int) and not isinstance(v, bool) and v >= 1
    need(ok_int(eps) or (isinstance(eps, dict) and eps and all(ok_int(v) for v in eps.values())),
         f"episodes: need an integer >= 1 or a table plant -> episodes, got {eps!r}")
    opts = sweep.setdefault("options", "paper")
    need(isinstance(opts, str) and opts in option_sets.OPTION_SETS,
         f"options: unknown option set {opts!r}; choose from {', '.join(option_sets.OPTION_SETS)}")
    cfg = sweep.get("config", {})
    need(isinstance(cfg, dict), "config: need a table of Config fields")
    cls = config_class(sweep.get("config_class"))
    unknown = set(cfg) - {f.name for f in cls.fields_of()}
    need(not unknown, f"config: unknown {cls.__name__} fields {sorted(unknown)}"
         + ("" if cls is not Config else " (a field of your own: give config_class, a Config subclass)"))
    rule = cfg.get("rule", option_sets.values(opts)["rule"])
    need(isinstance(rule, str) and registry.known("rule", rule),
         f"config.rule: unknown learning rule {rule!r}; choose from {', '.join(registry.names('rule'))} or give "
         f"'package.module:attribute'")
    for field in sorted(set(cfg) & set(AXIS_FIELDS)):
        raise ValueError(f"config.{field}: set by the sweep's own '{AXIS_FIELDS[field]}' "
                         f"(give it there, or with its flag)")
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
    """Every run of a sweep, in a fixed order (plant, actor, setting, T, seed): the option
    set first, then the ``config`` table, then the sweep's own axes."""
    from .networks import config_actor_info
    sweep = validate_sweep(sweep)
    base = option_sets.values(sweep["options"])
    cls = config_class(sweep.get("config_class"))
    runs: list[RunSpec] = []
    for plant in sweep["plants"]:
        for actor in sweep["actors"]:
            for a_l, a_hid, bs in sweep["settings"]:
                fields = {**base, **sweep.get("config", {}), "plant": plant, "actor": actor,
                          "a_l": a_l, "a_hid": a_hid, "batch_size": bs, "episodes": episodes_for(sweep, plant)}
                # an actor that does not use the temperature is trained once, not once per T
                uses_t = config_actor_info(cls(**fields)).uses_temperature
                for T in sweep["temperatures"] if uses_t else [cls.temperature]:
                    config = cls(**fields, temperature=float(T))
                    runs += [RunSpec(config, s) for s in range(sweep["seeds"])]
    return runs
