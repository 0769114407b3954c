import sys
from pathlib import Path

from prl_jax.devices import use_host_devices

use_host_devices()  # one host device per core, as train.run and the CLI get them

sys.path.insert(0, str(Path(__file__).parent))
