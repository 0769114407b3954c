"""How many CPU devices JAX gets: one per core by default, decided at run time.

On a CPU, XLA runs one program per device on one core at these network sizes, so
``execution.run`` (and the sweep) shard their runs over one host device per core. JAX fixes
its CPU device count when its backend starts -- at the first JAX operation, not at
``import jax`` -- so ``use_host_devices`` asks for it then: ``execution.run`` calls it before
it touches JAX. ``import prl_jax`` changes nothing.

Choose with ``PRL_JAX_HOST_DEVICES=N`` (``=off``: leave JAX's own choice, one CPU
device), ``jax.config.update("jax_num_cpu_devices", N)`` or ``XLA_FLAGS`` yourself, or
``use_host_devices(N)``. Once the backend has started (e.g. a ``jnp`` array made before
the first ``run``) the count cannot change; ``use_host_devices`` then says so once.

Reproducibility: a run's numbers depend on the device layout (how many devices, and so
how many runs share one: batched matmuls round differently for other batch sizes, and
training amplifies rounding), so results are bit-identical for the same seeds, config,
machine type and device count, and other layouts may or may not agree;
``RunResult.n_devices`` and every sweep record say which count produced them, and the
sweep refuses to resume an ``--out`` under another device count.
"""

from __future__ import annotations

import os
import warnings

_warned = False


def _requested() -> int | None:
    choice = os.environ.get("PRL_JAX_HOST_DEVICES", "auto").strip().lower()
    if choice == "off":
        return None
    if choice == "auto":
        return os.cpu_count() or 1
    try:
        n = int(choice)
    except ValueError:
        raise ValueError(f"PRL_JAX_HOST_DEVICES must be an integer, 'auto' or 'off', got {choice!r}") from None
    if n < 1:
        raise ValueError(f"PRL_JAX_HOST_DEVICES must be >= 1, got {n}")
    return n


def use_host_devices(n: int | None = None) -> int:
    """Ask JAX for ``n`` CPU devices (default: ``PRL_JAX_HOST_DEVICES``, else one per
    core) if its backend has not started and the user has not chosen; return the number
    of devices JAX has. Warns once when the backend had already started with fewer."""
    global _warned
    import jax

    want = _requested() if n is None else int(n)
    user_chose = (jax.config.jax_num_cpu_devices != -1
                  or "xla_force_host_platform_device_count" in os.environ.get("XLA_FLAGS", ""))
    if want is not None and want > 1 and not user_chose:
        try:
            jax.config.update("jax_num_cpu_devices", want)
        except RuntimeError:  # the backend has started: too late to change the count
            pass
    have = len(jax.devices())
    if (want is not None and not user_chose and jax.default_backend() == "cpu" and have < want
            and not _warned):
        _warned = True
        warnings.warn(
            f"prl_jax: JAX started with {have} CPU device(s) before prl_jax could ask for {want} "
            f"(a JAX operation ran first), so runs use {have} core(s), and their results may differ "
            f"from those of the same seeds laid out over {want} devices (e.g. by the sweep CLI): "
            f"rounding depends on the device layout. Call "
            f"prl_jax.devices.use_host_devices() before any JAX operation, or set "
            f"PRL_JAX_HOST_DEVICES.", stacklevel=3)
    return have


def memory_available() -> int:
    """Bytes of host memory available now (``MemAvailable``; total memory elsewhere)."""
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")


def fmt_bytes(n: float) -> str:
    return f"{n / 2 ** 30:.1f} GB" if n >= 2 ** 28 else f"{n / 2 ** 20:.0f} MB"
