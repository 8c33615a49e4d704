"""python -m dipr_ros.tools.batch: the dipr_batch command line."""

import sys

from . import main

sys.exit(main())
