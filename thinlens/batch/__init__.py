"""Many images: batch fitting (:func:`fit_many`) and shots (:func:`fit_sequence`) on Ray.

``jobs``      Job and the CSV/JSONL manifest reader
``store``     the output folder: atomic result files, the log, the summary
``worker``    FitWorker, the Ray actor's work (scene cache, warm compiled steps)
``engine``    Ray: local instance or cluster, the worker pool, retries
``many``      fit_many
``sequence``  fit_sequence (warm starts frame to frame, chunks in parallel)
``cli``       thinlens-fit-batch

Needs Ray: ``pip install 'thinlens[batch]'`` (``scripts/setup.sh`` installs it).
"""
from __future__ import annotations

from .engine import EngineConfig, shutdown_workers
from .jobs import Job, read_manifest
from .many import BatchReport, fit_many
from .store import Row

__all__ = ["EngineConfig", "Job", "read_manifest", "fit_many", "BatchReport", "Row", "shutdown_workers",
           "fit_sequence", "SequencePolicy", "SequenceResult", "main"]


def __getattr__(name):
    # sequence imports matplotlib for its plot, cli argparse: neither needed by fit_many
    if name in ("fit_sequence", "SequencePolicy", "SequenceResult", "FrameResult"):
        from . import sequence
        return getattr(sequence, name)
    if name == "main":
        from .cli import main
        return main
    raise AttributeError(f"module 'thinlens.batch' has no attribute {name!r}")
