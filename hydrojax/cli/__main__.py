"""``python -m hydrojax.cli``: the console script."""

import sys

from hydrojax.cli.app import entry

sys.exit(entry())
