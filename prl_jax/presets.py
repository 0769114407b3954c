"""Sweep descriptions: presets, TOML/JSON sweep files, and their expansion into runs.

A sweep is a grid: the product of its axes, each with ``seeds`` seeds, an episode count
per plant, one option set (``prl_jax.options``) and ``config`` overrides of any other
``Config`` field. Four axes every sweep has (the paper's Fig. 3 legend): ``plant``,
``actor``, ``setting`` ([a_l, a_hid, bs]) and ``temperature``; any other ``Config``
field may be an axis too (``n_step = [1, 5, 10]``), and an axis of several fields set
together takes a list of tables (``critic = [{c_l = 1, c_hid = 32}, {c_l = 2, c_hid = 64}]``).
The grouping into compiled programs follows the fields' declaration: static values
split into groups, traced ones stack into one program. An actor that does not use the
temperature is expanded once per point of the other axes (temperature null).
"""

from __future__ import annotations

import dataclasses
import itertools
import json
import tomllib
from pathlib import Path
from typing import Any

from . import options as option_sets
from .config import Config, field_problem

FIG3_SETTINGS = [[2, 64, 64], [2, 128, 128], [1, 64, 64]]

PRESETS: dict[str, dict[str, Any]] = {
    # The README's first command: fo, RL vs PRL, 5 seeds, about a minute on 2 CPU cores.
    "quick": {
        "grid": {"plant": ["fo"], "actor": ["rl", "prl"], "setting": [[2, 64, 64]], "temperature": [0.01]},
        "seeds": 5, "episodes": {"default": 500}, "options": "paper", "config": {},
    },
    # The paper's Fig. 3, panels (a)-(f): three settings per actor, T = 0.01 and 0.001.
    "fig3": {
        "grid": {"plant": ["fo", "mr", "spring"], "actor": ["rl", "prl"], "setting": FIG3_SETTINGS,
                 "temperature": [0.01, 0.001]},
        "seeds": 5, "episodes": {"fo": 500, "mr": 300, "spring": 500, "default": 300}, "options": "paper",
        "config": {},
    },
}

#: the axes every sweep has: their older top-level keys (``plants = [...]``, still read),
#: their flags, and the Config fields each sets; records have columns of their own for them
BUILTIN_AXES = {"plant": ("plants", "--plant", ("plant",)), "actor": ("actors", "--actor", ("actor",)),
                "setting": ("settings", "--setting", ("a_l", "a_hid", "batch_size")),
                "temperature": ("temperatures", "--temperature", ("temperature",))}
SWEEP_KEYS = {"grid", "seeds", "episodes", "options", "config", "config_class"} | {
    legacy for legacy, _, _ in BUILTIN_AXES.values()}
ALIASES = {"algos": "actors"}  # the paper's word for the actor
#: Config fields a sweep sets itself (its built-in axes, and episodes per plant): neither
#: the ``config`` table nor another axis may set them
AXIS_FIELDS = {field: axis for axis, (_, _, fields) in BUILTIN_AXES.items() for field in fields} | {
    "episodes": "episodes"}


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
    """One run: a config and one seed; ``axes`` names the sweep's axes and the Config fields
    each sets (the same for every run of a sweep; not part of a run's identity)."""

    config: Config
    seed: int
    axes: tuple[tuple[str, tuple[str, ...]], ...] = dataclasses.field(default=(), compare=False)

    @property
    def temperature(self):
        """The run's temperature, or None for an actor that does not use one."""
        from .networks import config_actor_info
        return self.config.temperature if config_actor_info(self.config).uses_temperature else None

    def axis_values(self) -> dict[str, Any]:
        """The run's point on the grid, ``{axis: value}`` (a table for an axis of several
        fields, [a_l, a_hid, bs] for ``setting``, None for an unused temperature)."""
        out = {}
        for name, fields in self.axes:
            if name == "temperature":
                out[name] = self.temperature
            elif name == "setting":
                out[name] = [getattr(self.config, f) for f in fields]
            elif fields == (name,):
                out[name] = getattr(self.config, name)
            else:
                out[name] = {f: getattr(self.config, f) for f in fields}
        return out


def load_sweep_file(path: str | Path, preset: str | None = None) -> dict[str, Any]:
    """Read a sweep description from TOML or JSON; raise ValueError saying what is wrong.
    It is based on the preset its ``preset`` key names, or else on ``preset`` (the CLI's
    ``--preset``), else ``quick``; both naming different ones is refused. Its keys replace
    the preset's; its ``grid`` table adds axes to the preset's grid (or replaces the
    preset's values of an axis it names)."""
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
    named = data.pop("preset", None)
    if named is not None and (not isinstance(named, str) or named not in PRESETS):
        raise ValueError(f"config file {str(path)!r}: unknown preset {named!r}; "
                         f"choose from {', '.join(PRESETS)}")
    if named is not None and preset is not None and named != preset:
        raise ValueError(f"config file {str(path)!r} is based on preset {named!r} and --preset names "
                         f"{preset!r}; give one of them")
    preset = named or preset or "quick"
    base = json.loads(json.dumps(PRESETS[preset]))
    for old, new in ALIASES.items():
        if old in data:
            data[new] = data.pop(old)
    unknown = set(data) - SWEEP_KEYS
    if unknown:
        raise ValueError(f"config file {str(path)!r}: unknown keys {sorted(unknown)}; "
                         f"allowed: {sorted(SWEEP_KEYS | {'preset'})}")
    grid = data.pop("grid", {})
    if not isinstance(grid, dict):
        raise ValueError(f"config file {str(path)!r}: grid: need a table of axis = [values], got {grid!r}")
    for axis, (legacy, _, _) in BUILTIN_AXES.items():
        if legacy in data and axis in grid:
            raise ValueError(f"config file {str(path)!r}: both {legacy} and grid.{axis} given; give the axis once")
    base.update(data)
    base["grid"] = {**base["grid"], **grid}
    return validate_sweep(base)


def _axes(sweep: dict[str, Any]) -> dict[str, list]:
    """The sweep's grid, with the built-in axes' older top-level keys moved into it (an
    older key replaces the grid's values of its axis, in place)."""
    grid = dict(sweep.get("grid") or {})
    for axis, (legacy, _, _) in BUILTIN_AXES.items():
        if legacy in sweep:
            grid[axis] = sweep[legacy]
    return grid


def _axis_fields(name: str, values: list, cls: type[Config]) -> tuple[str, ...]:
    """The Config fields an axis sets, after checking its values one by one (one clear
    ValueError per problem)."""
    fields = {f.name: f for f in cls.fields_of()}
    if name in BUILTIN_AXES:
        return BUILTIN_AXES[name][2]
    if name in fields:
        for v in values:
            if isinstance(v, (list, dict)):
                raise ValueError(f"grid.{name}: each value is one {name}, got {v!r}")
            msg = field_problem(fields[name], v)
            if msg is not None:
                raise ValueError(f"grid.{name}: {msg}")
        return (name,)
    if not all(isinstance(v, dict) and v for v in values):
        raise ValueError(f"grid.{name}: unknown {cls.__name__} field" + (
            " (a field of your own: give config_class, a Config subclass)" if cls is Config else "")
            + "; an axis of several fields takes a list of tables, e.g. "
              "critic = [{c_l = 1, c_hid = 32}, {c_l = 2, c_hid = 64}]")
    keys = list(values[0])
    for v in values:
        if sorted(v) != sorted(keys):
            raise ValueError(f"grid.{name}: every table sets the same fields; got {sorted(keys)} and {sorted(v)}")
        for k, x in v.items():
            if k not in fields:
                raise ValueError(f"grid.{name}: unknown {cls.__name__} field {k!r}")
            msg = field_problem(fields[k], x)
            if msg is not None:
                raise ValueError(f"grid.{name}.{k}: {msg}")
    return tuple(keys)


def validate_sweep(sweep: dict[str, Any]) -> dict[str, Any]:
    """Type-check a sweep description (one clear ValueError per problem) and return it
    with its axes in ``grid`` (the built-in axes' older keys moved there)."""
    def need(cond, msg):
        if not cond:
            raise ValueError(msg)

    sweep = {k: v for k, v in sweep.items() if k not in {legacy for legacy, _, _ in BUILTIN_AXES.values()}} | {
        "grid": _axes(sweep)}
    grid = sweep["grid"]
    missing = [f"{axis} ({legacy}, {flag})" for axis, (legacy, flag, _) in BUILTIN_AXES.items()
               if axis not in grid and axis != "temperature"]
    need(not missing, f"grid: no {', '.join(missing)} given")
    grid.setdefault("temperature", [Config.temperature])

    def names(key):
        v = grid[key]
        need(isinstance(v, list) and v and all(isinstance(x, str) and x for x in v),
             f"{BUILTIN_AXES[key][0]}: need a non-empty list of names, got {v!r}")

    names("plant")
    names("actor")
    from . import registry
    for a in grid["actor"]:
        need(registry.known("actor", a), f"actors: unknown actor {a!r}; choose from "
             f"{', '.join(registry.names('actor'))} or give 'package.module:attribute'")
    need(isinstance(sweep.get("seeds"), int) and not isinstance(sweep["seeds"], bool)
         and sweep["seeds"] >= 1, f"seeds: need an integer >= 1, got {sweep.get('seeds')!r}")
    temps = grid["temperature"]
    need(isinstance(temps, list) and temps and all(
        isinstance(t, (int, float)) and not isinstance(t, bool) and t > 0 for t in temps),
        f"temperatures: need a non-empty list of numbers > 0, got {temps!r}")
    settings = grid["setting"]
    need(isinstance(settings, list) and settings and all(
        isinstance(s, (list, tuple)) and len(s) == 3
        and all(isinstance(v, int) and not isinstance(v, bool) and v >= 1 for v in s)
        for s in settings), f"settings: need a list of [a_l, a_hid, bs] positive integers, got {settings!r}")
    cfg = sweep.get("config", {})
    need(isinstance(cfg, dict), "config: need a table of Config fields")
    cls = config_class(sweep.get("config_class"))
    set_by: dict[str, str] = {}  # Config field -> the axis that sets it
    for axis, values in grid.items():
        legacy, flag, _ = BUILTIN_AXES.get(axis, (f"grid.{axis}", f"--{axis.replace('_', '-')}", ()))
        need(isinstance(values, list) and values, f"grid.{axis}: need a non-empty list of values, got {values!r}")
        keyed = [v if isinstance(v, str) else json.dumps(v, sort_keys=True) for v in values]
        repeated = sorted({k for k in keyed if keyed.count(k) > 1})
        need(not repeated, f"{legacy} ({flag}): {', '.join(repeated)} given more than once; each value once "
             f"(a repeated value trains the same seeds again and counts them as more seeds)")
        for field in _axis_fields(axis, values, cls):
            owner = set_by.get(field) or (AXIS_FIELDS[field] if field in AXIS_FIELDS and axis not in BUILTIN_AXES
                                          else None)
            need(owner is None, f"grid.{axis}: sets {field}, which the sweep's '{owner}' "
                 f"{'axis ' if owner != 'episodes' else ''}sets; give it in one place")
            need(field not in cfg or axis in BUILTIN_AXES,  # those are named below
                 f"config.{field}: also an axis of the grid ({axis}); give it in one place")
            set_by[field] = axis
    eps = sweep.get("episodes")
    ok_int = lambda v: isinstance(v, int) and not isinstance(v, bool) and v >= 1
    need(ok_int(eps) or (isinstance(eps, dict) and eps and all(ok_int(v) for v in eps.values())),
         f"episodes: need an integer >= 1 or a table plant -> episodes, got {eps!r}")
    opts = sweep.setdefault("options", "paper")
    need(isinstance(opts, str) and opts in option_sets.OPTION_SETS,
         f"options: unknown option set {opts!r}; choose from {', '.join(option_sets.OPTION_SETS)}")
    unknown = set(cfg) - {f.name for f in cls.fields_of()}
    need(not unknown, f"config: unknown {cls.__name__} fields {sorted(unknown)}"
         + ("" if cls is not Config else " (a field of your own: give config_class, a Config subclass)"))
    for rule in grid.get("rule", [cfg.get("rule", option_sets.values(opts, cls)["rule"])]):
        need(isinstance(rule, str) and registry.known("rule", rule),
             f"{'grid' if 'rule' in grid else 'config'}.rule: unknown learning rule {rule!r}; choose from "
             f"{', '.join(registry.names('rule'))} or give 'package.module:attribute'")
    for field in sorted(set(cfg) & set(AXIS_FIELDS)):
        axis = AXIS_FIELDS[field]
        legacy, flag, _ = BUILTIN_AXES.get(axis, (axis, "--" + axis, ()))
        raise ValueError(f"config.{field}: set by the sweep's own '{legacy}' "
                         f"({'grid.' + axis + ', ' if axis in BUILTIN_AXES else ''}or {flag}; give it there)")
    return sweep


def plants(sweep: dict[str, Any]) -> list[str]:
    """The plants of a (validated) sweep."""
    return list(sweep["grid"]["plant"])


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
    """Every run of a sweep, in a fixed order: the product of the grid's axes in their
    order (the presets: plant, actor, setting, T), seeds innermost. Each run's fields: the
    option set first, then the ``config`` table, then its point on the grid."""
    from .networks import config_actor_info
    sweep = validate_sweep(sweep)
    cls = config_class(sweep.get("config_class"))
    base = option_sets.values(sweep["options"], cls)
    grid = sweep["grid"]
    axes = tuple((name, _axis_fields(name, values, cls)) for name, values in grid.items())
    runs: list[RunSpec] = []
    seen: set[Config] = set()
    for point in itertools.product(*grid.values()):
        fields = {**base, **sweep.get("config", {})}
        for (name, names), value in zip(axes, point):
            fields.update(zip(names, value) if name == "setting" else value.items() if isinstance(value, dict)
                          else [(name, value)])
        fields["temperature"] = float(fields["temperature"])
        fields["episodes"] = episodes_for(sweep, fields["plant"])
        config = cls(**fields)
        # an actor that does not use the temperature is trained once, not once per T
        if not config_actor_info(config).uses_temperature:
            config = config.replace(temperature=float(cls.temperature))
        if config in seen:
            continue
        seen.add(config)
        runs += [RunSpec(config, s, axes) for s in range(sweep["seeds"])]
    return runs
