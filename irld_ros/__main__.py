"""``python -m irld_ros`` = ``irld-ros``."""

import sys

from .cli import main

sys.exit(main())
