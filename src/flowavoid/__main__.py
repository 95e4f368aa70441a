"""``python -m flowavoid``."""

import sys

from flowavoid.cli import main

sys.exit(main())
