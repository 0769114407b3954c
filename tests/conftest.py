import sys
from pathlib import Path

import prl_jax  # noqa: F401  -- before JAX: one host device per core, as users get it

sys.path.insert(0, str(Path(__file__).parent))
