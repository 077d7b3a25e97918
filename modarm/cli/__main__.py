"""``python -m modarm.cli``: the ``modarm`` command."""
import sys

from . import main

sys.exit(main())
