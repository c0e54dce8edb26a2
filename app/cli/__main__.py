"""``python -m app.cli …``: the ``pumpsched`` command."""

import sys

from app.cli import main

sys.exit(main())
