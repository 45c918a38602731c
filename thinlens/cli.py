"""Shared command-line plumbing: one line and exit code 2 for bad input (1 when the renderer fails), never a traceback."""
from __future__ import annotations

import sys


class UsageError(ValueError):
    """Bad command-line input (exit code 2)."""


def run(main, argv=None) -> int:
    """Run ``main(argv)``; bad input of any kind becomes ``error: ...`` on stderr and exit code 2."""
    from .backend import BackendError
    from .render import RenderError
    try:
        return int(main(argv) or 0)
    except RenderError as e:  # the renderer failed on valid input: a failed run (exit 1), in one line
        print(f"error: {str(e).strip().splitlines()[0]}", file=sys.stderr)
        return 1
    except (ValueError, BackendError, OSError, FloatingPointError) as e:
        msg = str(e).strip().splitlines()
        print(f"error: {msg[0] if msg else type(e).__name__}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


def parse_pair(text: str, name: str) -> tuple[float, float]:
    """``"F,A"`` -> (F, A), or UsageError naming ``name``."""
    try:
        a, b = (float(x) for x in text.split(","))
    except ValueError:
        raise UsageError(f"{name}: expected two numbers 'F,A', got {text!r}") from None
    return a, b


def parse_defines(items) -> dict:
    """``["width=128", ...]`` -> {"width": "128"} for the scene's $-parameters."""
    out = {}
    for item in items or []:
        name, sep, value = item.partition("=")
        if not sep or not name.strip():
            raise UsageError(f"-D: expected NAME=VALUE, got {item!r}")
        out[name.strip()] = value.strip()
    return out
