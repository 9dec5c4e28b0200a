"""``python -m ck_attitude_monitor <command>``."""

import sys

from .cli import main

sys.exit(main())
