"""``python -m sff ...`` is the ``sff`` command."""

import sys

from sff.scenarios.cli import main

sys.exit(main())
