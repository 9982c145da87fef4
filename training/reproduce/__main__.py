"""``python -m commgen_swarm.training.reproduce``: the same as ``commgen-swarm reproduce``."""

import sys

from commgen_swarm.training.reproduce.pipeline import main

sys.exit(main())
