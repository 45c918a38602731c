"""Command-line tools behind the console entry points ``thinlens-fit`` and ``thinlens-render``."""
