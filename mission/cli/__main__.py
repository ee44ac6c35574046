"""``python -m mission.cli``."""

import sys

from mission.cli.app import main

sys.exit(main())
