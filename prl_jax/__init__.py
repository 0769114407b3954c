"""prl_jax: piecewise reinforcement learning for hybrid systems, in JAX.

Importing prl_jax changes nothing global: the CPU device count (one host device per core
by default) is chosen when ``train.run`` or the sweep first runs (``prl_jax.devices``),
and the figures use matplotlib's ``Figure`` API, leaving the user's backend alone.
"""

__version__ = "0.1.0"
