#!/usr/bin/env python3
"""``thinlens-fit``: see :mod:`thinlens.commands.fit` (this file runs it from a checkout)."""
import sys

from thinlens.commands.fit import main  # noqa: F401  (tests load main from here)

if __name__ == "__main__":
    from thinlens.cli import run
    sys.exit(run(main))
