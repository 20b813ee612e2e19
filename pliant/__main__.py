"""``python -m pliant``: the ``pliant`` command line."""

import sys

from pliant.server.cli import main

sys.exit(main())
