"""``python -m tools.mockpx4``."""

import sys

from .cli import main

sys.exit(main())
