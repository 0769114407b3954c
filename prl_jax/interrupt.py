"""How the command-line entry points end on Ctrl-C: at any moment, the imports of JAX
included, with one line ("interrupted") and exit code 130, never a traceback."""

from __future__ import annotations

import atexit
import os
import signal
import sys
import threading
from collections.abc import Callable


def _leave(code: int) -> None:
    """Exit at once: work dispatched to the devices may still be running (on Ctrl-C);
    whatever a command keeps (finished sweep groups) is already on disk."""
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


def _interrupted_now(signum, frame) -> None:
    print("interrupted", file=sys.stderr)
    _leave(130)


def run_main(load: Callable[[], Callable[[], int]]) -> None:
    """Import a command (``load()`` returns its ``main``), run it, and exit with its code,
    or 130 on Ctrl-C. While the command imports (JAX, XLA's C++ extensions), Ctrl-C exits
    at once from a signal handler: a KeyboardInterrupt raised into a half-done extension
    import can leave the process to crash or carry on. Once imported, Ctrl-C raises
    KeyboardInterrupt again, so the command can keep what it finished."""
    sys.unraisablehook = _on_unraisable(sys.unraisablehook)
    previous = signal.signal(signal.SIGINT, _interrupted_now)
    try:
        main = load()
        signal.signal(signal.SIGINT, previous)
        code = main()
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        code = 130
    if code == 130:
        _leave(code)
    _finish(code)


def _finish(code: int) -> None:
    """Exit with ``code`` once the command is done, without the interpreter's teardown:
    freeing JAX's and XLA's objects module by module costs 0.2-0.3 s at the end of every
    command, after everything is written (benchmarks/README.md, 2026-12-23). The atexit
    handlers still run (a tracker's, Ray's) and the streams are flushed; if a thread that
    Python would wait for is still running, the interpreter ends as usual."""
    others = [t for t in threading.enumerate() if t is not threading.main_thread() and not t.daemon]
    if any(t.is_alive() for t in others):
        sys.exit(code)
    atexit._run_exitfuncs()
    _leave(code)
