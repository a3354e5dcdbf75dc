"""``python -m ecocruise.cli``: the ``ecocruise`` command."""

import sys

from ._main import main

sys.exit(main())
