"""``accelerate launch [--config_file recipes/accelerate/X.yaml] -m cleanmap_train.train ARGS``.

The same arguments as ``cleanmap train`` (``--config RECIPE.yaml [--output-dir DIR] ...``).
"""

import sys

from ..cli import main

sys.exit(main(["train", *sys.argv[1:]]))
