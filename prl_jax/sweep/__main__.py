"""Entry point of ``python -m prl_jax.sweep`` (Ctrl-C: one line, exit code 130)."""

from ..interrupt import run_main


def _main() -> int:
    from .cli import main  # imported here, so a Ctrl-C during JAX's imports is caught
    return main()


if __name__ == "__main__":
    run_main(_main)
