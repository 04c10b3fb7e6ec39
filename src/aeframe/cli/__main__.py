"""``python -m aeframe.cli``."""

import sys

from . import main

sys.exit(main())
