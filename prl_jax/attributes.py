"""``package.module:attribute`` paths: how a user names a plant, an actor or a learning
rule of their own from the CLI or a sweep file."""

from __future__ import annotations

import hashlib
import importlib
from pathlib import Path


def load_attribute(path: str, what: str):
    """The object named by ``package.module:attribute``, or a ValueError of one line that
    says why not (``what`` names the kind of thing: "plant", "actor", "rule")."""
    mod_name, _, attr = path.partition(":")
    if not mod_name or not attr:
        raise ValueError(f"{what} {path!r}: expected 'package.module:attribute'")
    try:
        module = importlib.import_module(mod_name)
    except Exception as e:  # ImportError, SyntaxError, an error at the module's import
        detail = str(e).splitlines()[0] if str(e) else ""
        raise ValueError(f"{what} {path!r}: cannot import module {mod_name!r} "
                         f"({type(e).__name__}: {detail})") from None
    if not hasattr(module, attr):
        raise ValueError(f"{what} {path!r}: module {mod_name!r} has no attribute {attr!r}")
    return getattr(module, attr)


def source_digest(path: str) -> str:
    """A hash of the source file of the module that ``package.module:attribute`` names:
    what a sweep's group ids include for a user's actor or rule, so that an edited module
    is trained again rather than resumed."""
    module = importlib.import_module(path.partition(":")[0])
    file = getattr(module, "__file__", None)
    data = Path(file).read_bytes() if file and Path(file).is_file() else repr(module).encode()
    return hashlib.sha1(data).hexdigest()[:12]


def call_user(fn, where: str, *args):
    """``fn(*args)`` for a user's factory, with anything it raises turned into a ValueError
    of one line naming ``where`` (the module and attribute) and the error."""
    try:
        return fn(*args)
    except Exception as e:
        detail = str(e).splitlines()[0] if str(e) else ""
        raise ValueError(f"{where}: calling it raised {type(e).__name__}: {detail}") from None
