"""``python -m saps_mjx.cli``: the same as ``saps-mjx``."""

import sys

from saps_mjx.cli import main

sys.exit(main())
