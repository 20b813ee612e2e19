"""``python -m pliant``: the ``pliant`` command line."""

import sys

from pliant.cli import main

sys.exit(main())
