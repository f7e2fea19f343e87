"""``python -m voxcast``: the same as the ``voxcast`` console script."""
import sys

from .cli import main

sys.exit(main())
