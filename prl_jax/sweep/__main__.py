"""Entry point of ``python -m prl_jax.sweep``: Ctrl-C at any moment, the imports of JAX
included, ends with one line and exit code 130, never a traceback."""

import os
import sys


def _main() -> int:
    try:
        from .cli import main
        return main()
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    code = _main()
    if code == 130:  # training dispatched to the devices may still be running: do not wait
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(code)
    sys.exit(code)
