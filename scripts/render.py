#!/usr/bin/env python3
"""``thinlens-render``: see :mod:`thinlens.commands.render` (this file runs it from a checkout)."""
import sys

from thinlens.commands.render import main  # noqa: F401  (tests load main from here)

if __name__ == "__main__":
    from thinlens.cli import run
    sys.exit(run(main))
