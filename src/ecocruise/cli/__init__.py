"""The ``ecocruise`` command: argument parsing, the one-line errors (exit 2) and ``--json`` of every
sub-command. The top layer: it may import every other one, and none imports it.
"""

from __future__ import annotations

from ._main import main

__all__ = [
    "main",
]
