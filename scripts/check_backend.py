#!/usr/bin/env python3
"""Probe Dr.Jit's LLVM backend without importing thinlens (which needs a working backend).

Exit 0 and print the libLLVM in use, or exit 2 with the fix. Used by scripts/setup.sh.
"""
import importlib.util
import sys
from pathlib import Path

spec = importlib.util.spec_from_file_location(
    "thinlens_backend", Path(__file__).resolve().parent.parent / "thinlens" / "backend.py")
backend = importlib.util.module_from_spec(spec)
spec.loader.exec_module(backend)
sys.exit(backend.main())
