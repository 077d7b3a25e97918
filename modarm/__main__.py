"""``python -m modarm``: the ``modarm`` command."""
import sys

from .cli import main

sys.exit(main())
