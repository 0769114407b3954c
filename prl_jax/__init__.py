"""prl_jax: piecewise reinforcement learning for hybrid systems, in JAX."""

__version__ = "0.1.0"
