#!/usr/bin/env python3
"""Fit many images on Ray: the same as the ``thinlens-fit-batch`` console command.

    python scripts/fit_batch.py MANIFEST --out DIR [--address A] [--workers N] [--precision P] [--spp N] ...

MANIFEST: CSV or JSONL, a row per job: scene, target, and optionally id, init
(F,A), precision, mask, defines. See ``--help`` and docs/batch.md. Exit code 0
when every job converged, 1 when some did not, 2 on bad input.
"""
import sys

if __name__ == "__main__":
    from thinlens.batch.cli import main
    sys.exit(main())
