"""``python -m ecocruise``: the ``ecocruise`` command."""

import sys

from .cli import main

sys.exit(main())
