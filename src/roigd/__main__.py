"""``python -m roigd …``: the same as the ``roigd`` command."""

import sys

from roigd.cli.main import main

sys.exit(main())
