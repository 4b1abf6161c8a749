"""``python -m cleanmap_train`` is the ``cleanmap`` command."""

import sys

from .cli import main

sys.exit(main())
