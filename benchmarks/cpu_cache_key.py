"""Whether JAX's persistent-cache key for a CPU program follows the instruction set it is
compiled for: the key hashes the devices' topology fingerprint, printed here from fresh
processes under XLA flags that cap the instruction set and under flags that do not (the
flag string itself is hashed into the key too; this shows the fingerprint alone tells
CPUs apart, so a cache shared by nodes with different CPUs keeps an entry per CPU).

    python benchmarks/cpu_cache_key.py
"""

from __future__ import annotations

import os
import subprocess
import sys

PROBE = ("import jax\nfrom jax._src.lib import xla_client\n"
         "print(xla_client.get_topology_for_devices(jax.devices()).fingerprint())")
FLAGS = ["", "--xla_backend_optimization_level=1", "--xla_cpu_use_fusion_emitters=false",
         "--xla_cpu_max_isa=AVX512", "--xla_cpu_max_isa=AVX2", "--xla_cpu_max_isa=SSE4_2"]


def main() -> None:
    print("the CPU topology's fingerprint in a fresh process, by XLA_FLAGS")
    for flags in FLAGS:
        done = subprocess.run([sys.executable, "-c", PROBE], env={**os.environ, "XLA_FLAGS": flags},
                              capture_output=True, text=True)
        print(f"  {flags or '(none)':40s} {done.stdout.strip() or done.stderr.strip()[-200:]}")


if __name__ == "__main__":
    main()
