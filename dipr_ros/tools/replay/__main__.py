"""python -m dipr_ros.tools.replay: the dipr_replay command line."""

import sys

from .cli import main

sys.exit(main())
