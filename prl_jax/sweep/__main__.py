"""Entry point of ``python -m prl_jax.sweep``: Ctrl-C at any moment, the imports of JAX
included, ends with one line and exit code 130, never a traceback."""

import os
import sys


def _leave(code: int) -> None:
    """Exit at once: training dispatched to the devices may still be running."""
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)


def _unraisable(hook):
    """A Ctrl-C that lands in a callback Python cannot raise from (JAX's garbage-collection
    hook, a finaliser) is otherwise printed as 'Exception ignored' and then lost, and the
    sweep would go on. Finished groups are already on disk, so leave as a normal Ctrl-C does."""
    def on_unraisable(info):
        if issubclass(info.exc_type, KeyboardInterrupt):
            print("interrupted", file=sys.stderr)
            _leave(130)
        hook(info)
    return on_unraisable


def _main() -> int:
    try:
        from .cli import main
        return main()
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.unraisablehook = _unraisable(sys.unraisablehook)
    code = _main()
    if code == 130:
        _leave(code)
    sys.exit(code)
