"""``python -m bicrl.cli``: the ``bicrl`` command."""

import sys

from bicrl.cli import main

sys.exit(main())
