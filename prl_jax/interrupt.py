"""How the command-line entry points end on Ctrl-C: at any moment, the imports of JAX
included, with one line ("interrupted") and exit code 130, never a traceback."""

from __future__ import annotations

import os
import sys
from collections.abc import Callable


def _leave(code: int) -> None:
    """Exit at once: work dispatched to the devices may still be running; whatever a
    command keeps (finished sweep groups) is already on disk."""
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)


def _on_unraisable(hook):
    """A Ctrl-C that lands in a callback Python cannot raise from (JAX's garbage-collection
    hook, a finaliser) is otherwise printed as 'Exception ignored' and lost, and the
    command would go on: leave as a normal Ctrl-C does."""
    def on_unraisable(info):
        if issubclass(info.exc_type, KeyboardInterrupt):
            print("interrupted", file=sys.stderr)
            _leave(130)
        hook(info)
    return on_unraisable


def run_main(main: Callable[[], int]) -> None:
    """Run a command's ``main`` (its module imported lazily inside it, so that a Ctrl-C
    during the imports is caught too) and exit with its code, or 130 on Ctrl-C."""
    sys.unraisablehook = _on_unraisable(sys.unraisablehook)
    try:
        code = main()
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        code = 130
    if code == 130:
        _leave(code)
    sys.exit(code)
