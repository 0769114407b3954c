"""Entry point of ``python -m prl_jax.sweep`` (Ctrl-C: one line, exit code 130)."""

from ..interrupt import run_main


def _load():
    from .cli import main  # imported under run_main's guard: Ctrl-C during JAX's imports
    return main


if __name__ == "__main__":
    from .. import gc_tuning
    gc_tuning.tune()  # before JAX's imports: this process is the sweep's own
    run_main(_load)
