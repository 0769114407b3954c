"""``package.module:attribute`` paths: how a user names a plant, an actor or a learning
rule of their own from the CLI or a sweep file."""

from __future__ import annotations

import ast
import hashlib
import importlib
import sys
import sysconfig
from pathlib import Path

from .errors import first_line


def load_attribute(path: str, what: str):
    """The object named by ``package.module:attribute``, or a ValueError of one line that
    says why not (``what`` names the kind of thing: "plant", "actor", "rule")."""
    mod_name, _, attr = path.partition(":")
    if not mod_name or not attr:
        raise ValueError(f"{what} {path!r}: expected 'package.module:attribute'")
    try:
        module = importlib.import_module(mod_name)
    except Exception as e:  # ImportError, SyntaxError, an error at the module's import
        detail = first_line(e)
        raise ValueError(f"{what} {path!r}: cannot import module {mod_name!r} "
                         f"({type(e).__name__}: {detail})") from None
    if not hasattr(module, attr):
        raise ValueError(f"{what} {path!r}: module {mod_name!r} has no attribute {attr!r}")
    return getattr(module, attr)


def is_own_module(name: str) -> bool:
    """``name`` is a module of prl_jax itself (not of a user package named ``prl_jax_...``)."""
    return name == "prl_jax" or name.startswith("prl_jax.")


def _is_user_file(file: str | None) -> bool:
    """A source file of the user's own: not the standard library, not an installed
    package (site-packages), not prl_jax itself."""
    if not file or not file.endswith(".py"):
        return False
    path = Path(file).resolve()
    installed = {Path(p).resolve() for key in ("stdlib", "platstdlib", "purelib", "platlib")
                 if (p := sysconfig.get_paths().get(key))}
    if any(root in path.parents for root in installed) or "site-packages" in path.parts:
        return False
    return Path(__file__).resolve().parent not in path.parents


def imported_modules(module) -> list[str]:
    """Names of the modules ``module``'s source imports (``import a.b``, ``from a import
    b``, relative imports), read from its syntax tree."""
    try:
        tree = ast.parse(Path(module.__file__).read_text())
    except (OSError, SyntaxError, ValueError, TypeError):
        return []
    package = module.__package__ or ""
    names = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names += [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parts = package.split(".") if package else []
                parts = parts[:len(parts) - node.level + 1]
                base = ".".join(parts + ([base] if base else []))
            names += [base] + [f"{base}.{a.name}" if base else a.name for a in node.names]
    return names


def _closure(module, include) -> list[Path]:
    """The source files of ``module`` and of every module it imports, directly or through
    modules that ``include(module)`` accepts, sorted by module name."""
    seen, todo, files = set(), [module], {}
    while todo:
        m = todo.pop()
        if m.__name__ in seen:
            continue
        seen.add(m.__name__)
        file = getattr(m, "__file__", None)
        if m is not module and not include(m):
            continue
        if file and Path(file).is_file():
            files[m.__name__] = Path(file)
        for n in imported_modules(m):
            if n not in sys.modules and n.startswith("prl_jax."):
                try:  # a lazily imported module of the package: import it to follow it
                    importlib.import_module(n)
                except ImportError:
                    continue
            if n in sys.modules and n not in seen:
                todo.append(sys.modules[n])
    return [files[n] for n in sorted(files)]


def user_sources(module) -> list[Path]:
    """The source files of ``module`` and of every user module it imports, directly or
    through other user modules (``_is_user_file``): what a digest must cover for an edit
    of a helper module to count."""
    return _closure(module, lambda m: _is_user_file(getattr(m, "__file__", None)))


def package_sources(name: str, exclude: tuple[str, ...] = ()) -> list[Path]:
    """The prl_jax source files that module ``name`` runs: it and the prl_jax modules it
    imports, transitively (lazy imports inside functions included), except those whose
    name is one of ``exclude`` or inside one (``prl_jax.systems.fo`` excludes
    ``prl_jax.systems.fo.x``, not ``prl_jax.systems.forward``)."""
    inside = lambda n: any(n == e or n.startswith(e + ".") for e in exclude)
    keep = lambda m: is_own_module(m.__name__) and not inside(m.__name__)
    return _closure(importlib.import_module(name), keep)


def digest_files(files) -> str:
    h = hashlib.sha1()
    for file in files:
        h.update(str(file.name).encode() + b"\0" + file.read_bytes() + b"\0")
    return h.hexdigest()[:12]


def source_digest(path: str) -> str:
    """A hash of the source of the module that ``package.module:attribute`` (or a module
    name alone) names and of the user modules it imports (``user_sources``): what a
    sweep's group ids include for a user's actor or rule, so that an edited module -- or
    an edited helper it imports -- is trained again rather than resumed."""
    module = importlib.import_module(path.partition(":")[0])
    sources = user_sources(module)
    if not sources:
        return hashlib.sha1(repr(module).encode()).hexdigest()[:12]
    return digest_files(sources)


def call_user(fn, where: str, *args):
    """``fn(*args)`` for a user's factory, with anything it raises turned into a ValueError
    of one line naming ``where`` (the module and attribute) and the error."""
    try:
        return fn(*args)
    except Exception as e:
        detail = first_line(e)
        raise ValueError(f"{where}: calling it raised {type(e).__name__}: {detail}") from None
