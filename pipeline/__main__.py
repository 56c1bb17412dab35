"""``python -m stellarframe.pipeline`` is the ``stellarframe`` command."""

import sys

from .cli import main

sys.exit(main())
