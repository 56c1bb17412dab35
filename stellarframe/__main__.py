"""``python -m stellarframe`` is the ``stellarframe`` command."""

import sys

from stellarframe.pipeline.cli import main

sys.exit(main())
