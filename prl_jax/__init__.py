"""prl_jax: piecewise reinforcement learning for hybrid systems, in JAX.

On a CPU, XLA runs one program per device on one core at these network sizes, so
importing prl_jax before JAX asks for one host device per core
(``--xla_force_host_platform_device_count``) and ``train.run`` shards the run axis
across them. Set ``PRL_JAX_HOST_DEVICES=N`` to choose N, ``=off`` to leave XLA_FLAGS
alone; it has no effect once JAX is imported, nor on GPU/TPU devices.
"""

import os
import sys

__version__ = "0.1.0"


def _host_devices() -> None:
    choice = os.environ.get("PRL_JAX_HOST_DEVICES", "auto")
    flags = os.environ.get("XLA_FLAGS", "")
    if choice == "off" or "jax" in sys.modules or "xla_force_host_platform_device_count" in flags:
        return
    n = os.cpu_count() or 1 if choice == "auto" else int(choice)
    if n > 1:
        os.environ["XLA_FLAGS"] = f"{flags} --xla_force_host_platform_device_count={n}".strip()


_host_devices()
