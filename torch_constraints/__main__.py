"""``python -m torch_constraints``: the ``torch-constraints`` command line (:mod:`.cli`)."""

import sys

from .cli import main

sys.exit(main())
