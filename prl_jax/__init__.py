"""prl_jax: piecewise reinforcement learning for hybrid systems, in JAX.

Importing prl_jax changes nothing global. ``execution.run`` and the sweep, when they first
run, choose the CPU device count (one host device per core by default,
``prl_jax.devices``) and turn on JAX's persistent compilation cache in prl_jax's cache
directory unless you set one (``PRL_JAX_CACHE=off`` leaves it off; see docs/speed.md),
and lower JAX's threefry hash on the CPU unrolled (``prl_jax.threefry``: the same random
bits, faster programs; ``PRL_JAX_THREEFRY=rolled`` keeps JAX's loop).
The figures use matplotlib's ``Figure`` API, leaving the user's backend alone.
"""

__version__ = "0.1.0"
