"""``accelerate launch [--config_file recipes/accelerate/X.yaml] -m cleanmap_train.train ARGS``.

An entry point, like ``cleanmap_train/__main__.py`` (``python -m cleanmap_train``): the same
arguments as ``cleanmap train`` (``--config RECIPE.yaml [--output-dir DIR] ...``), handed to the
command line front end. A ``__main__`` module runs only as a program; no library module imports
it (tests/test_import_graph.py), so the training library does not depend on its CLI.
"""

import sys

from ..cli import main

sys.exit(main(["train", *sys.argv[1:]]))
