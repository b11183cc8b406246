"""``python -m hctrl_sumo.cli``: the ``hctrl`` command."""

import sys

from hctrl_sumo.cli import main

sys.exit(main())
