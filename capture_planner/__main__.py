"""``python -m capture_planner``: the suite entry script (same as ``capture-suite``)."""

import sys

from capture_planner.suite.run import main

sys.exit(main())
